"""Closed-loop behaviour in the paper's two scenarios (Section 4), float32.

Setup throughout: paper gains, x0 = (2, 2, 3, 3), x_hat0 = 0, dt = 1e-3 RK4,
10 s horizon, every 10th step saved. "Settled" means t >= 3 s.

The cases are :mod:`heli_jax.evaluation.scenarios`' ``"regulation"`` (the paper's Case
1, set-point (1, 2)) and ``"tracking"`` (Case 2, (sin t, cos t)). The runs come
from conftest's session fixtures (``paper_runs``: both cases, zero disturbance
and four seeds of bounded random disturbance, in one vmapped compile). The thresholds were measured over 16 seeds,
``jax.random.split(jax.random.key(0), 16)``, by the slow test at the end of
this file, which asserts the same thresholds and prints the measured values:

    python -m pytest tests/test_closed_loop.py -m slow -s

The numbers are quoted next to each assertion.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

T_SETTLED = 3.0
D_BAR = hj.scenarios.get("tracking").dist_bound


def _settled(traj):
    """Tracking and observer errors over t >= T_SETTLED, batch axes leading."""
    t = traj.t.reshape(-1, traj.t.shape[-1])[0]
    mask = t >= T_SETTLED
    err = traj.x[..., mask, :][..., [0, 2]] - traj.ref[..., mask, :]
    obs = traj.x[..., mask, :] - traj.x_hat[..., mask, :]
    return err, obs


def test_regulation_zero_disturbance_settles_within_001(paper_runs):
    traj = paper_runs["regulation"]
    np.testing.assert_array_equal(traj.ref, np.broadcast_to([1.0, 2.0], traj.ref.shape))
    assert np.all(traj.d == 0)
    assert int(traj.diverged_at) == -1
    err, obs = _settled(traj)
    # The 0.01 rad criterion. Measured max |theta - 1|, |alpha - 2| = 4.8e-7, 9.5e-7
    # (float32 rounding of the angles).
    assert np.max(np.abs(err)) < 0.01
    # Observer errors converge: from (2, 2, 3, 3) at t = 0 to (measured) 0 in the
    # angles and < 5e-7 rad/s in the rates.
    np.testing.assert_array_less(np.max(np.abs(obs), axis=0), [1e-5, 1e-4, 1e-5, 1e-4])


def test_regulation_disturbed_band(paper_runs):
    traj = paper_runs["regulation_dist"]
    assert np.all(traj.diverged_at == -1)
    assert np.max(np.abs(traj.d)) <= D_BAR
    err, _ = _settled(traj)
    band = np.max(np.abs(err), axis=(0, 1))
    # Measured band over 16 seeds: max |theta - 1| = 0.0047, |alpha - 2| = 0.0048
    # (per seed 0.0035..0.0048). Asserted: 0.01 rad, a factor 2 of margin.
    np.testing.assert_array_less(band, 0.01)
    # ... and the disturbance is really felt (per-seed minimum measured 0.0035).
    np.testing.assert_array_less(1e-3, band)


def test_tracking_zero_disturbance_rms(tracking_f32):
    assert np.all(tracking_f32.d == 0)
    assert int(tracking_f32.diverged_at) == -1
    err, _ = _settled(tracking_f32)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    # Measured RMS over t in [3, 10]: 1.5e-7, 1.6e-7 rad (float32 resolution of
    # angles of size 1). Threshold 1e-5: still 1000x below the disturbed case.
    np.testing.assert_array_less(rms, 1e-5)


def test_tracking_disturbed_rms(paper_runs):
    traj = paper_runs["tracking_dist"]
    assert np.all(traj.diverged_at == -1)
    err, _ = _settled(traj)
    rms = np.sqrt(np.mean(err ** 2, axis=1))        # (seed, channel)
    # Measured worst RMS over 16 seeds: 0.0018 (theta), 0.0020 (alpha); max |err| 0.0048.
    np.testing.assert_array_less(rms, 0.004)
    np.testing.assert_array_less(np.max(np.abs(err)), 0.01)


@pytest.mark.parametrize("case", ["regulation_dist", "tracking_dist"])
def test_observer_errors_converge_under_disturbance(case, paper_runs):
    _, obs = _settled(paper_runs[case])
    worst = np.max(np.abs(obs), axis=(0, 1))
    # The NSO cannot see d: once sat() is linear the rate error settles near
    # D_bar / l_i = 2 / 40 = 0.05 rad/s and the angle error near
    # eps_o D_bar / (l_i kappa_i) = 2.5e-4 rad (the linear error dynamics at rest).
    # Measured over 16 seeds, both cases: angles 2.5e-4 rad, rates 0.049 rad/s.
    # Initial errors are (2, 2, 3, 3).
    np.testing.assert_array_less(worst, [1e-3, 0.075, 1e-3, 0.075])


def test_tracking_zero_disturbance_observer_converges(tracking_f32):
    _, obs = _settled(tracking_f32)
    # Measured max over t >= 3 s: 3e-8 rad, 1.6e-6 rad/s.
    np.testing.assert_array_less(np.max(np.abs(obs), axis=0), [1e-5, 1e-4, 1e-5, 1e-4])


def test_float32_matches_float64(tracking_f32, tracking_f64):
    """Tracking, 10 s: the float32 trajectory stays within a documented band of float64."""
    f32, f64 = tracking_f32, tracking_f64
    assert f32.x.dtype == np.float32 and f64.x.dtype == np.float64
    diff = np.max(np.abs(f32.x - f64.x), axis=0)
    # Measured max |x32 - x64| over the 10 s: 1.6e-6, 1.1e-5, 2.1e-6, 2.4e-5
    # (theta, theta_dot, alpha, alpha_dot), largest during the 1 s transient where
    # the voltages peak at 1144 V. Tolerance: 10x.
    np.testing.assert_array_less(diff, [2e-5, 2e-4, 2e-5, 2e-4])
    diff_hat = np.max(np.abs(f32.x_hat - f64.x_hat), axis=0)
    np.testing.assert_array_less(diff_hat, [2e-5, 2e-4, 2e-5, 2e-4])
    # Voltages: measured 0.18 V of a 1144 V peak (1.6e-4 relative).
    v_scale = np.max(np.abs(f64.V))
    assert np.max(np.abs(f32.V - f64.V)) < 2e-3 * v_scale


def _check_disturbed(traj):
    """The disturbed-run assertions (shared by the 4-seed and the 16-seed tests)."""
    assert np.all(traj.diverged_at == -1)
    err, obs = _settled(traj)
    band = np.max(np.abs(err), axis=(0, 1))
    rms = np.sqrt(np.mean(err ** 2, axis=1))
    worst_obs = np.max(np.abs(obs), axis=(0, 1))
    np.testing.assert_array_less(band, 0.01)
    np.testing.assert_array_less(rms, 0.004)
    np.testing.assert_array_less(worst_obs, [1e-3, 0.075, 1e-3, 0.075])
    return band, rms, worst_obs


@pytest.mark.slow
@pytest.mark.parametrize("case", ["regulation", "tracking"])
def test_disturbed_bands_over_16_seeds(case):
    """Where the thresholds above come from: 16 seeds, printed with -s."""
    ref = hj.scenarios.reference(case)
    config = hj.SimConfig(t_final=10.0, save_every=10)

    def one(key):
        return hj.simulate(hj.paper_gains(), ref, jnp.array(hj.PAPER_X0),
                           disturbance=hj.disturbances.bounded_random(key, D_BAR), config=config)

    keys = jax.random.split(jax.random.key(0), 16)
    traj = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(one))(keys))
    band, rms, worst_obs = _check_disturbed(traj)
    per_seed = np.max(np.abs(_settled(traj)[0]), axis=1)
    print(f"\n{case}: band (theta, alpha) = {band}, per-seed min {per_seed.min(axis=0)}, "
          f"worst rms = {rms.max(axis=0)}, worst observer error = {worst_obs}")
