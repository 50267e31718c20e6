"""heli_jax.evaluation.metrics: hand-computed values, analytic integrals, NumPy and JAX paths, batch layouts."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import metrics

T11 = np.linspace(0.0, 1.0, 11)


def test_settling_time_hand_computed():
    e = np.array([1.0, 0.5, 0.1, 0.03, 0.01, 0.01, 0.03, 0.0, 0.0, 0.0, 0.0])
    # tol = 0.02 * |e(0)| = 0.02: the last sample outside is index 6 (t = 0.6).
    assert metrics.settling_time(T11, e) == pytest.approx(0.7)
    assert metrics.settling_time(T11, e, band=0.0, atol=0.05) == pytest.approx(0.3)
    assert metrics.settling_time(T11, np.zeros(11) + 1e-3, scale=1.0) == 0.0   # never out
    assert np.isinf(metrics.settling_time(T11, np.ones(11)))                  # out at the end


def test_settling_time_batch_last_matches_columns():
    e = np.stack([np.linspace(1, 0, 11), np.linspace(-2, 0, 11) ** 2,
                  np.r_[np.ones(10), 0.0]], axis=-1)                        # (11, 3)
    eb = np.stack([e, 2 * e], axis=-1)                                     # (11, 3, 2)
    scale = np.array([1.0, 4.0, 1.0])
    got = metrics.settling_time(T11, eb, scale=scale)
    for j in range(3):
        want = metrics.settling_time(T11, e[:, j], scale=scale[j])
        np.testing.assert_allclose(got[j], want)
    # Per-component tolerances broadcast against (n, c, B): column 1 scaled by 4.
    np.testing.assert_allclose(got[:, 0], got[:, 1])


def test_integrals_hand_computed():
    t = np.linspace(0.0, 1.0, 101)
    h = t[1] - t[0]
    assert metrics.ise(t, np.full(101, 2.0)) == pytest.approx(4.0)
    # Trapezoid of t^2 on a uniform grid: 1/3 + h^2/6, exactly.
    assert metrics.ise(t, t) == pytest.approx(1 / 3 + h ** 2 / 6, rel=1e-12)
    assert metrics.ise(t, t, t_start=0.5) == pytest.approx(7 / 24 + 0.5 * h ** 2 / 6, rel=1e-9)
    assert metrics.rms(t, np.full(101, -2.0)) == pytest.approx(2.0)
    t10 = np.linspace(0.0, 10.0, 1001)
    assert metrics.steady_state_error(t10, -t10, window=2.0) == pytest.approx(9.0)
    v = np.stack([np.where(np.arange(101) % 2, 1.0, -1.0), 5 * t], axis=-1)
    np.testing.assert_allclose(metrics.chattering_index(t, v), [200.0, 5.0])
    np.testing.assert_allclose(metrics.chattering_index(t, v, t_start=0.5), [200.0, 5.0])
    np.testing.assert_allclose(metrics.peak_abs(t, v), [1.0, 5.0])
    np.testing.assert_allclose(metrics.peak_abs(t, v, t_start=0.5), [1.0, 5.0])


def test_metrics_numpy_and_jax_agree_under_jit():
    t = np.linspace(0.0, 2.0, 201)
    e = np.stack([np.exp(-3 * t), np.cos(5 * t) * np.exp(-t)], axis=-1).astype(np.float32)
    for fn in (lambda t, e: metrics.settling_time(t, e), lambda t, e: metrics.ise(t, e, 0.3),
               lambda t, e: metrics.chattering_index(t, e, 1.0),
               lambda t, e: metrics.steady_state_error(t, e, 0.5)):
        want = fn(t, e)
        assert isinstance(want, np.ndarray)
        got = jax.jit(fn)(jnp.asarray(t), jnp.asarray(e))
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-6)


def test_trajectory_metrics_synthetic():
    n = 201
    t = np.linspace(0.0, 2.0, n)
    decay = np.exp(-5 * t)
    traj = hj.Trajectory(
        t=t, x=np.stack([1 + decay, 0 * t, 2 + 2 * decay, 0 * t], axis=1),
        x_hat=np.stack([1 + decay, 0 * t, 2 + 2 * decay, 0 * t], axis=1) * 0.0,
        V=np.stack([t, -3 * t], axis=1), ref=np.tile([1.0, 2.0], (n, 1)),
        psi=np.zeros((n, 4)), d=np.zeros((n, 2)), metrics=None, diverged_at=-1)
    m = metrics.trajectory_metrics(traj, ss_window=0.5)
    # |e| = decay * (1, 2) < 0.02 * (1, 2) once exp(-5 t) < 0.02: t > ln(50)/5.
    t_s = t[np.searchsorted(t, np.log(50) / 5)]
    np.testing.assert_allclose(m["settling_time"], [t_s, t_s])
    np.testing.assert_allclose(m["ise"], [1 / 10, 4 / 10], rtol=2e-3)
    np.testing.assert_allclose(m["v_peak"], [2.0, 6.0])
    np.testing.assert_allclose(m["chattering"], [1.0, 3.0])
    assert np.isinf(m["observer_time_max"])          # x_hat = 0 never converges


def test_rms_voltage_is_the_per_channel_quadratic_mean():
    # V = (a sin wt, b cos wt) over whole periods: int V_p^2 + V_y^2 dt = (a^2 + b^2) t_f / 2,
    # so the RMS voltage per channel is sqrt((a^2 + b^2) / 4).
    a, b, t_f = 3.0, 4.0, 2 * np.pi
    effort = (a ** 2 + b ** 2) * t_f / 2
    assert metrics.rms_voltage(effort, t_f) == pytest.approx(np.sqrt((a ** 2 + b ** 2) / 4),
                                                             rel=1e-15)
    # ... and the quadratic mean of the per-channel RMS values of trajectory_metrics.
    t = np.linspace(0.0, t_f, 20001)
    v = np.stack([a * np.sin(t), b * np.cos(t)], axis=-1)
    per_channel = metrics.rms_abs(t, v)
    np.testing.assert_allclose(per_channel, [a / np.sqrt(2), b / np.sqrt(2)], rtol=1e-8)
    np.testing.assert_allclose(metrics.rms_voltage(effort, t_f),
                               np.sqrt(np.mean(per_channel ** 2)), rtol=1e-8)
    # Constant voltages (V, V): the RMS voltage is V, not sqrt(2) V.
    assert metrics.rms_voltage(2 * 5.0 ** 2 * 3.0, 3.0) == pytest.approx(5.0)


def test_rms_voltage_of_a_simulation_and_under_jit():
    """From the online effort of a simulation: the quadratic mean of the saved V's channel RMS."""
    cfg = hj.SimConfig(t_final=0.5, save_every=1)
    traj = hj.simulate(hj.paper_gains(), hj.references.sinusoid(), hj.PAPER_X0, config=cfg)
    got = metrics.rms_voltage(traj.metrics.effort, cfg.t_final)
    assert isinstance(got, jax.Array)
    # The online effort sums dt V_k^2 (left rectangles), the saved-grid RMS uses the
    # trapezoid: they differ by O(dt) of the 1000 V transient at t = 0.
    v_rms = metrics.rms_abs(np.asarray(traj.t), np.asarray(traj.V))
    np.testing.assert_allclose(float(got), np.sqrt(np.mean(v_rms ** 2)), rtol=2e-2)
    batch = jnp.asarray([4.0, 16.0, 0.0])
    np.testing.assert_allclose(jax.jit(metrics.rms_voltage, static_argnums=1)(batch, 2.0),
                               [1.0, 2.0, 0.0], rtol=1e-6)
