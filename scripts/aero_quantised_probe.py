"""How far the Aero output-error fit recovers a synthetic Aero through the rig's encoders.

    python scripts/aero_quantised_probe.py [--counts 2048 4096] [--noise 1e-4] [--seconds 16]

A plant of the family (lag, gravity, tilt, offsets, Coulomb friction) is simulated from
rest under random voltage steps; its angles get Gaussian noise and are quantised to the
encoders' counts; the fit (:func:`heli_jax.identify.aero_fit.fit`, 2-s windows, the
Savitzky-Golay rates of the quantised angles at each window's start) starts 25-30 % off
every value. Prints each quantity's relative error. ``--counts 0 0 --noise 0`` is the
exact-measurement case. A measurement, not a test: with the Aero's encoders the fit is
biased beyond the 2 % that exact angles give.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np
from scipy.signal import savgol_filter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from heli_jax.identify import aero_fit  # noqa: E402

TERMS = ("lag", "gravity", "tilt", "offsets", "coulomb")
TRUE = dict(D_p=0.6, D_y=0.35, K_pp=0.25, K_py=-0.08, K_yp=0.06, K_yy=0.12, k_sin=2.5,
            k_cos=0.1, o_p=0.05, o_y=-0.02, tau_p=0.17, tau_y=0.12, c_p=0.05, c_y=0.08)


def synthetic(counts, noise, seconds, dt=0.002, seed=0):
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt)) + 1
    V = np.repeat(rng.uniform(-8, 10, (n // 250 + 1, 2)), 250, axis=0)[:n]
    rest = aero_fit.AeroRun("syn", dt, V, np.zeros((n, 2)), np.zeros((n, 2)))
    y_hat, idx = aero_fit.predict(aero_fit.plant_from(TRUE, TERMS), rest, (n - 1) * dt)
    y = np.zeros((n, 2))
    y[idx[0]] = np.asarray(y_hat[0])
    y[-1] = y[-2]
    y = y + noise * rng.normal(size=y.shape)
    if min(counts) > 0:
        step = 2 * np.pi / np.asarray(counts, float)
        y = np.round(y / step) * step
    return rest._replace(y=y, rates=savgol_filter(y, 31, 3, deriv=1, delta=dt, axis=0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", type=int, nargs=2, default=(2048, 4096))
    ap.add_argument("--noise", type=float, default=1e-4, help="angle noise std [rad]")
    ap.add_argument("--seconds", type=float, default=16.0)
    ap.add_argument("--estimate-starts", action="store_true",
                    help="also fit each window's start (aero_fit.fit's estimate_starts)")
    a = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    run = synthetic(a.counts, a.noise, a.seconds)
    start = {k: v * (1.3 if i % 2 else 0.75) for i, (k, v) in enumerate(TRUE.items())}
    res = aero_fit.fit([run], TERMS, start, window=2.0, max_nfev=80,
                       estimate_starts=a.estimate_starts)
    print(f"counts {a.counts}, noise {a.noise:g} rad, {a.seconds:g} s: "
          f"{'converged' if res.converged else 'NOT converged'}; fit of the training log at 1 s "
          f"{' / '.join(f'{v:.1f}' for v in aero_fit.nrmse_fit(res.plant, run, 1.0))} %")
    for k, v in TRUE.items():
        print(f"{k:>6} true {v:8.4g} fitted {res.values[k]:8.4g} error {100 * (res.values[k] / v - 1):+7.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
