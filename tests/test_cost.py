"""heli_jax.evaluation.cost: the log parameterisation and its box, the per-sample cost by hand, the robust mean."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost


def test_log_parameters_round_trip_and_project_into_the_box():
    g = hj.make_gains(T=[0.08, 0.1, 0.5, 0.02], kappa=[2.0, 3.0], l=[40.0, 7.0], D=[2.0, 0.1])
    back = cost.from_log(cost.to_log(g))
    for a, b in zip(g, back):
        np.testing.assert_allclose(b, a, rtol=1e-6)
    wild = hj.Gains(T=jnp.array([1e-4, 0.08, 5.0, 0.08]), kappa=jnp.array([0.1, 2.0]),
                    l=jnp.array([40.0, 1e4]), D=jnp.array([2.0, 20.0]))
    clipped = cost.from_log(cost.to_log(wild))
    np.testing.assert_allclose(clipped.T, [0.01, 0.08, 1.0, 0.08], rtol=1e-6)
    np.testing.assert_allclose(clipped.kappa, [0.5, 2.0], rtol=1e-6)
    np.testing.assert_allclose(clipped.l, [40.0, 500.0], rtol=1e-6)
    np.testing.assert_allclose(clipped.D, [2.0, 10.0], rtol=1e-6)


def test_kappa_bound_is_rk4_stability():
    # kappa <= 2.5 eps_o / dt: 25 at the defaults, 50 with half the step.
    assert cost.bounds(hj.SimConfig()).kappa == pytest.approx((0.5, 25.0))
    assert cost.bounds(hj.SimConfig(dt=5e-4)).kappa == pytest.approx((0.5, 50.0))
    assert cost.bounds(hj.SimConfig(dt=1e-5)).kappa == (0.5, 100.0)    # the box's own cap
    assert cost.bounds(hj.SimConfig()).T == cost.BOUNDS.T


def test_sample_cost_by_hand():
    m = hj.Metrics(ise=jnp.array([2.0, 4.0]), effort=jnp.array([100.0, 300.0]),
                   obs_err=jnp.array([1.0, 3.0]), v_peak=jnp.zeros(2),
                   sat_excess=jnp.array([0.0, 576.0]))
    refs = cost.CostRefs(ise=2.0, msv=10.0, obs_err=2.0)
    w = cost.CostWeights(rho=0.1, w_sat=1.0, w_obs=0.5)
    t_f = 10.0
    # ISE/ISE_ref + rho (effort/t_f)/MSV_ref + w_obs obs/OBS_ref (+ w_sat sat/(t_f v_max^2))
    want = np.array([1 + 0.1 * 1.0 + 0.5 * 0.5, 2 + 0.1 * 3.0 + 0.5 * 1.5])
    np.testing.assert_allclose(cost.sample_cost(m, refs, w, t_f), want, rtol=1e-6)
    np.testing.assert_allclose(cost.sample_cost(m, refs, w, t_f, v_max=24.0),
                               want + [0.0, 576.0 / (10.0 * 24.0 ** 2)], rtol=1e-6)
    # At the calibration point (metrics equal to the refs) the paper's gains score 1 + rho.
    at_ref = hj.Metrics(ise=2.0, effort=100.0, obs_err=2.0, v_peak=0.0, sat_excess=0.0)
    assert float(cost.sample_cost(at_ref, refs, cost.CostWeights(), t_f)) == pytest.approx(1.1)


def test_robust_mean_clips_to_the_median_and_drops_non_finite_samples():
    # Per-sample norms 1, 2, 3, 100 and one NaN sample: median of the finite ones 2.5,
    # so the clip level is 3 * 2.5 = 7.5 and only the 100 is scaled down.
    g = {"a": jnp.array([[1.0, 0.0], [0.0, 2.0], [3.0, 0.0], [0.0, 100.0], [np.nan, 1.0]]),
         "b": jnp.zeros((5, 3))}
    mean, norms, n_finite = cost.robust_mean(g, clip_factor=3.0)
    np.testing.assert_allclose(norms[:4], [1.0, 2.0, 3.0, 100.0])
    assert np.isnan(norms[4]) and int(n_finite) == 4
    np.testing.assert_allclose(mean["a"], [(1 + 3) / 4, (2 + 7.5) / 4], rtol=1e-6)
    np.testing.assert_array_equal(mean["b"], 0.0)
    # Without outliers it is the plain mean; it runs under jit.
    plain = jnp.array([[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_allclose(jax.jit(cost.robust_mean)(plain)[0], [2.0, 3.0], rtol=1e-6)


def test_voltage_budget_by_hand_and_off_by_default():
    # effort 100 V^2 s over 10 s: msv 10 V^2 (both channels), RMS |V| sqrt(5) V.
    m = hj.Metrics(ise=jnp.array([2.0]), effort=jnp.array([100.0]), obs_err=jnp.array([1.0]),
                   v_peak=jnp.zeros(1), sat_excess=jnp.zeros(1))
    refs = cost.CostRefs(ise=2.0, msv=10.0, obs_err=2.0)
    t_f, base = 10.0, 1.0 + 0.1 * 1.0
    off = cost.sample_cost(m, refs, cost.CostWeights(), t_f)
    assert float(off[0]) == np.float32(base)
    # Budget 2 V: allowed msv 2 * 2^2 = 8, excess (10 - 8) / MSV_ref = 0.2, penalty W 0.2^2.
    at = lambda v: float(cost.sample_cost(m, refs, cost.CostWeights(v_budget=v), t_f)[0])
    assert at(2.0) == pytest.approx(base + cost.W_BUDGET * 0.2 ** 2, rel=1e-6)
    # budget_excess is that 0.2 (the residual a least-squares tuner squares), 0 when off.
    ex = lambda v: float(cost.budget_excess(m, refs, cost.CostWeights(v_budget=v), t_f)[0])
    assert ex(2.0) == pytest.approx(0.2, rel=1e-6) and ex(float("inf")) == 0.0
    # The budget is the RMS |V| of heli_jax.evaluation.metrics: at the sample's own RMS the penalty is 0.
    rms = float(hj.metrics.rms_voltage(100.0, t_f))
    assert rms == pytest.approx(np.sqrt(5.0))
    assert at(rms * (1 + 1e-6)) == pytest.approx(base, rel=1e-6)
    assert at(3.0) == pytest.approx(base, rel=1e-6)
    # 10 % excess of mean squared voltage at MSV_ref costs one paper ISE (the docstring's scale).
    assert at(np.sqrt(10.0 / 1.1 / 2)) == pytest.approx(base + cost.W_BUDGET * (0.1 / 1.1) ** 2,
                                                        rel=1e-5)


def test_voltage_budget_gradient():
    # d c / d effort: rho / (t_f MSV_ref) below the budget (and off), plus the hinge's
    # 2 W excess / (t_f MSV_ref) above it; finite everywhere, including the inf of "off".
    refs = cost.CostRefs(ise=2.0, msv=10.0, obs_err=2.0)
    t_f = 10.0

    def c(effort, v):
        m = hj.Metrics(ise=2.0, effort=effort, obs_err=1.0, v_peak=0.0, sat_excess=0.0)
        return cost.sample_cost(m, refs, cost.CostWeights(v_budget=v), t_f)

    g = jax.grad(c)
    lin = 0.1 / (t_f * 10.0)
    assert float(g(100.0, float("inf"))) == pytest.approx(lin, rel=1e-6)
    assert float(g(100.0, 3.0)) == pytest.approx(lin, rel=1e-6)
    assert float(g(100.0, 2.0)) == pytest.approx(lin + 2 * cost.W_BUDGET * 0.2 / (t_f * 10.0),
                                                 rel=1e-5)
    e = 100.0
    fd = (float(c(e + 1e-1, 2.0)) - float(c(e - 1e-1, 2.0))) / 2e-1
    assert float(g(e, 2.0)) == pytest.approx(fd, rel=1e-3)


def test_voltage_budget_option_is_checked_and_off_by_default():
    from tuning.options import TuneOptions, UsageError
    from tuning.problem import cost_weights
    for bad in (-1.0, 0.0, float("inf"), float("nan")):
        with pytest.raises(UsageError, match="--v-budget must be > 0"):
            TuneOptions.create(v_budget=bad)
    off = cost_weights(TuneOptions.create())
    assert np.isinf(off.v_budget) and off.v_budget.dtype == off.rho.dtype
    assert float(cost_weights(TuneOptions.create(v_budget=9.5)).v_budget) == pytest.approx(9.5)
