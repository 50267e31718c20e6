"""The Aero identification (heli_jax.identify.aero_fit): it recovers a synthetic Aero from its
own windows, its fit measure against NumPy, and, with the published logs present (skipped
otherwise, saying where they come from), the rotor lags the open-loop speeds show."""
from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.signal import savgol_filter

from heli_jax.identify import aero_data, aero_fit

TERMS = ("lag", "gravity", "tilt", "offsets")
TRUE = dict(D_p=0.6, D_y=0.35, K_pp=0.25, K_py=-0.08, K_yp=0.06, K_yy=0.12, k_sin=2.5,
            k_cos=0.1, o_p=0.05, o_y=-0.02, tau_p=0.17, tau_y=0.12)


def _synthetic(seed=0, n=2001, dt=0.002):
    """A run of the true plant under random voltage steps, simulated from rest."""
    rng = np.random.default_rng(seed)
    V = np.repeat(rng.uniform(-8, 10, (n // 250 + 1, 2)), 250, axis=0)[:n]
    rest = aero_fit.AeroRun("syn", dt, V, np.zeros((n, 2)), np.zeros((n, 2)))
    plant = aero_fit.plant_from(TRUE, TERMS)
    y_hat, idx = aero_fit.predict(plant, rest, (n - 1) * dt)
    y = np.zeros((n, 2))
    y[idx[0]] = np.asarray(y_hat[0])
    y[-1] = y[-2]
    return rest._replace(y=y, rates=savgol_filter(y, 31, 3, deriv=1, delta=dt, axis=0))


def test_fit_recovers_a_synthetic_aero_from_a_perturbed_start():
    with jax.enable_x64(True):
        run = _synthetic()
        start = {k: v * (1.3 if i % 2 else 0.75) for i, (k, v) in enumerate(TRUE.items())}
        res = aero_fit.fit([run], TERMS, start, window=1.0, max_nfev=60)
        assert res.converged and not res.at_bounds, res.message
        for k, v in TRUE.items():
            assert res.values[k] == pytest.approx(v, rel=0.02, abs=2e-3), k
        np.testing.assert_array_less(95.0, aero_fit.nrmse_fit(res.plant, run, 1.0))


def test_nrmse_fit_is_the_compare_measure():
    with jax.enable_x64(True):
        run = _synthetic(n=1001)
        plant = aero_fit.plant_from(TRUE, TERMS)
        y_hat, idx = aero_fit.predict(plant, run, 0.5)
        y = run.y[idx].reshape(-1, 2)
        e = np.asarray(y_hat).reshape(-1, 2) - y
        want = 100 * (1 - np.sqrt((e ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)))
        np.testing.assert_allclose(aero_fit.nrmse_fit(plant, run, 0.5), want, rtol=1e-12)
        assert idx.shape == (4, 250)            # whole windows only


DATA = aero_data.find()


@pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
def test_open_loop_rotor_speeds_give_the_lags():
    run = aero_fit.load_runs(["open_loop"])["open_loop"]
    assert run.speeds is not None and run.speeds.shape == run.V.shape
    tau = aero_fit.lags_from_speeds(run)
    # The README's reading of the same speeds: 63 % of a step in 0.16-0.18 s.
    assert all(0.15 < t < 0.19 for t in tau), tau


@pytest.mark.slow
@pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
@pytest.mark.parametrize("train, held_out", [(("open_loop", "nominal_pd"), "nominal_pid"),
                                             (("open_loop", "nominal_pid"), "nominal_pd")])
def test_held_out_two_second_fit_meets_the_target(train, held_out):
    """The issue's target on the published logs: 2-s fit >= 88 % pitch, >= 95 % yaw on the
    held-out closed-loop log; whole open-loop run >= 55 % / 45 %. About 2-3 min each."""
    with jax.enable_x64(True):
        runs = aero_fit.load_runs(list(train) + [held_out])
        final, _ = aero_fit.identify([runs[n] for n in train])
        fit2 = aero_fit.nrmse_fit(final.plant, runs[held_out], 2.0)
        assert fit2[0] >= 88.0 and fit2[1] >= 95.0, fit2
        ol = runs["open_loop"]
        whole = aero_fit.nrmse_fit(final.plant, ol, (len(ol.y) - 2) * ol.dt)
        assert whole[0] >= 55.0 and whole[1] >= 45.0, whole


def test_fit_recovers_a_synthetic_aero_through_its_encoders():
    """What a real rig logs: quantised angles (2048 / 4096 counts) with noise, so the
    Savitzky-Golay rates at each window's start are off; with the windows' starts fitted
    as nuisance parameters every quantity comes back within 2 % (2e-3 absolute for the
    small offsets), friction and gravity included. The measurement without them:
    scripts/aero_quantised_probe.py."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import aero_quantised_probe as probe
    with jax.enable_x64(True):
        run = probe.synthetic((2048, 4096), 1e-4, 16.0)
        start = {k: v * (1.3 if i % 2 else 0.75) for i, (k, v) in enumerate(probe.TRUE.items())}
        res = aero_fit.fit([run], probe.TERMS, start, window=2.0, max_nfev=80,
                           estimate_starts=True)
    # The true c_p = 0.05 lies within 1 % of its range (0, 5) of the bound 0: flagged.
    assert res.converged and set(res.at_bounds) <= {"c_p"}, res.message
    for k, v in probe.TRUE.items():
        assert res.values[k] == pytest.approx(v, rel=0.02, abs=2e-3), k
    assert set(res.std) == set(probe.TRUE)          # no error bars for the nuisance starts
