"""Robust training, a first step: each sample's own plant (--param-spread), drawn per key, the
model nominal, and still one compile per tuner step."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from heli_jax.studies import mc_spec
from tuning import options, problem as tp, samples


def test_plants_are_drawn_per_key_and_spread():
    p = tp.Problem(param_spread=0.1)
    a, b = tp.sample_batch(jax.random.key(0), 16, p), tp.sample_batch(jax.random.key(1), 16, p)
    nominal = hj.PlantParams()
    for f in mc_spec.PERTURBED_FIELDS:
        va, vb = np.asarray(getattr(a.params, f)), np.asarray(getattr(b.params, f))
        ratio = va / getattr(nominal, f)
        assert va.shape == (16,) and np.all(np.abs(ratio - 1) <= 0.1 + 1e-6), f
        assert len(np.unique(va)) == 16 and not np.allclose(va, vb), f     # per sample, per key
    assert float(a.params.g) == pytest.approx(nominal.g)
    # The same initial states and disturbances as without a spread; sample j is the same
    # in a batch of any size.
    nom = tp.sample_batch(jax.random.key(0), 16, tp.Problem())
    assert nom.params is None
    np.testing.assert_array_equal(np.asarray(a.x0), np.asarray(nom.x0))
    small = tp.sample_batch(jax.random.key(0), 4, p)
    np.testing.assert_array_equal(np.asarray(small.params.J_p), np.asarray(a.params.J_p)[:4])
    # The law and the observer keep the nominal model; without a spread, the nominal plant.
    plant, model = tp.plants(a, p)
    assert plant is a.params and model == p.params
    assert tp.plants(nom, tp.Problem()) == (hj.PlantParams(), None)


def test_param_spread_option():
    o = options.TuneOptions.create(param_spread=0.1)
    assert tp.Problem.from_options(o).param_spread == 0.1
    assert tp.Problem.from_options(options.TuneOptions.create()).param_spread == 0.0
    assert "param_spread" in options.RESUME_KEYS
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(options.UsageError, match="--param-spread must lie in"):
            options.TuneOptions.create(param_spread=bad)


@pytest.mark.slow
def test_robust_step_compiles_once_and_sees_other_plants():
    p, p0 = tp.Problem(horizon=0.3, eval_horizon=0.5, param_spread=0.2), \
        tp.Problem(horizon=0.3, eval_horizon=0.5)
    theta = cost.to_log(hj.paper_gains(), p.box)
    f = lambda v: jnp.asarray(v, jnp.float32)
    refs = cost.CostRefs(f(1.0), f(100.0), f(1.0))
    w = cost.CostWeights(f(0.1), f(1.0), f(0.0), f(np.inf), f([np.inf, np.inf]))
    step, step0 = tp.make_train_step(p, 4), tp.make_train_step(p0, 4)
    state = tp.init_opt_state(theta, 0.05)
    costs = [float(step(theta, state, jax.random.key(i), refs, w)[2].cost) for i in range(3)]
    assert step._cache_size() == 1 and len(set(costs)) == 3
    c0 = float(step0(theta, state, jax.random.key(0), refs, w)[2].cost)
    assert np.isfinite(c0) and c0 != costs[0]          # the same samples on other plants


RIG = hj.get_rig("quanser_2dof")


def test_lag_and_coulomb_are_drawn_per_key_within_their_ranges():
    p = tp.Problem(case="rig-tracking", rig=RIG, param_spread=0.1, lag_bounds=(0.0, 0.1),
                   coulomb_torques=(0.003, 0.024))
    a, b = tp.sample_batch(jax.random.key(0), 16, p), tp.sample_batch(jax.random.key(1), 16, p)
    assert a.params.terms == frozenset({"lag", "coulomb"}) and a.params.n_state == 6
    for name, lo, hi in (("tau_p", samples.LAG_FLOOR, 0.1), ("tau_y", samples.LAG_FLOOR, 0.1),
                         ("c_p", 0.0, 0.003), ("c_y", 0.0, 0.024)):
        va, vb = (np.asarray(getattr(x.params.coeffs, name)) for x in (a, b))
        assert va.shape == (16,) and np.all((va >= lo) & (va <= hi)), name
        assert len(np.unique(va)) == 16 and not np.allclose(va, vb), name  # per sample, per key
    # The spread of eq. (1)'s constants stays in the base, drawn as without a lag.
    spread = tp.sample_batch(jax.random.key(0), 16, tp.Problem(case="rig-tracking", rig=RIG,
                                                               param_spread=0.1))
    np.testing.assert_array_equal(np.asarray(a.params.base.J_p), np.asarray(spread.params.J_p))
    np.testing.assert_array_equal(np.asarray(a.x0), np.asarray(spread.x0))
    plant, model = tp.plants(a, p)
    assert plant is a.params and model == RIG.params
    # A lag alone: the nominal constants in the base, no friction term.
    lag = tp.sample_batch(jax.random.key(0), 4, tp.Problem(case="rig-tracking", rig=RIG,
                                                           lag_bounds=(0.05, 0.05)))
    assert lag.params.terms == frozenset({"lag"}) and lag.params.base == RIG.params
    np.testing.assert_allclose(np.asarray(lag.params.coeffs.tau_p), 0.05, rtol=1e-6)


def test_lagged_rotors_start_at_the_voltages_that_hold_x0():
    from heli_jax.model.aero import AeroPlant
    x0 = jnp.asarray([[-0.69, 0.0, 0.3, 0.0], [0.2, 0.0, -1.0, 0.0]])
    plant = AeroPlant.create(["lag", "coulomb"], base=RIG.params, tau_p=0.1, tau_y=0.1,
                             c_p=0.003, c_y=0.024)
    x = samples.start_state(x0, plant, hold=True)
    assert x.shape == (2, 6)
    np.testing.assert_array_equal(np.asarray(x[:, :4]), np.asarray(x0))
    xd = np.asarray(plant.vector_field(x.T, x[:, 4:].T, jnp.zeros((2, 2))))   # V = w: steady
    np.testing.assert_allclose(xd[[1, 3, 4, 5]], 0.0, atol=1e-5)    # no acceleration at rest
    # The hold voltage of the pitch at -0.69 rad is gravity's, within the rig's limits.
    assert 0 < float(x[0, 4]) < RIG.v_max[0]
    assert samples.start_state(x0, RIG.params) is x0                # eq. (1): nothing to add


def test_lag_and_coulomb_options():
    o = options.TuneOptions.create(rig="quanser_2dof", lag_range="0,0.1", coulomb="aero")
    p = tp.Problem.from_options(o)
    assert p.lag_bounds == (0.0, 0.1)
    assert p.coulomb_torques == pytest.approx(samples.aero_coulomb(RIG.params))
    # 0.035 and 0.267 rad/s^2 times a1 = J_p + m l^2 and b1(0) = J_y + m l^2 of the rig
    ml2 = 1.3872 * 0.186 ** 2
    assert p.coulomb_torques == pytest.approx((0.035 * (0.0384 + ml2), 0.267 * (0.0432 + ml2)))
    o = options.TuneOptions.create(rig="quanser_2dof", coulomb="0.01,0.02")
    assert tp.Problem.from_options(o).coulomb_torques == (0.01, 0.02)
    assert tp.Problem.from_options(options.TuneOptions.create()).lag_bounds is None
    assert {"lag_range", "coulomb"} <= set(options.RESUME_KEYS)
    for flag_, bad in (("lag_range", "0.1,0"), ("lag_range", "0.1"), ("lag_range", "a,b"),
                       ("lag_range", "0,1.5"), ("coulomb", "-1,0"), ("coulomb", "nan,1")):
        with pytest.raises(options.UsageError, match=f"--{flag_.replace('_', '-')} must be"):
            options.TuneOptions.create(rig="quanser_2dof", **{flag_: bad})
    # A rig with its own Coulomb term (the Aero) takes none added; its lags are drawn in
    # place of the identified ones (tests/test_aero_step.py).
    with pytest.raises(options.UsageError, match="has its own"):
        options.TuneOptions.create(rig="quanser_aero", case="aero-step", coulomb="0.01,0.02")
    assert options.TuneOptions.create(rig="quanser_aero", case="aero-step",
                                      lag_range="0,0.1").lag_bounds == (0.0, 0.1)


def test_rig_lm_step_on_lagged_plants_compiles_once():
    from tuning import lm
    p = tp.Problem(case="rig-tracking", rig=RIG, horizon=0.2, eval_horizon=0.2, remat=False,
                   lag_bounds=(0.0, 0.1), coulomb_torques=(0.003, 0.024))
    theta = cost.to_log(hj.paper_gains(), p.box)
    f = lambda v: jnp.asarray(v, jnp.float32)
    refs = cost.CostRefs(f(1e-3), f(100.0), f(1.0))
    w = cost.CostWeights(f(0.1), f(1.0), f(0.0), f(np.inf), f([np.inf, np.inf]))
    step = lm.make_step(p, 2)
    state = lm.init_state()
    costs = []
    for i in range(3):                       # other plants (keys) and other weights
        wi = w._replace(rho=f(0.1 * (i + 1)))
        costs.append(float(step(theta, state, jax.random.key(i), refs, wi)[2].cost))
    assert step._cache_size() == 1 and np.all(np.isfinite(costs)) and len(set(costs)) == 3
    # Held-out evaluation of separately drawn plants: one compile for two sets.
    ev = tp.make_evaluate(p)
    held = tp.sample_batch(jax.random.key(7), 2, p)
    test = tp.sample_batch(jax.random.key(8), 2, p)
    m1, m2 = ev(hj.paper_gains(), held).metrics, ev(hj.paper_gains(), test).metrics
    assert ev._cache_size() == 1 and np.all(np.isfinite(np.asarray(m1.ise)))
    assert not np.allclose(np.asarray(held.params.coeffs.tau_p),
                           np.asarray(test.params.coeffs.tau_p))
    assert not np.allclose(np.asarray(m1.ise), np.asarray(m2.ise))
