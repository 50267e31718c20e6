"""Feasibility probe: how well a grey-box Aero model predicts the real Quanser Aero logs.

This is a measurement, not the project's identifier (``python -m tuning.identify``
fits eq. (1)'s model). It answers, before the plant family is built into the
library, which of the effects the Aero logs show a model needs in order to
predict logs it was not fitted on. It reads the logs from
``../shared/data/quanser_aero`` (``heli_jax.identify.aero_data`` says where they come
from) through the library's log reader and the shipped mappings, and commits
none of them.

The model, per unit inertia, with each rotor's state ``w_i`` a first-order lag
of its clipped voltage (``tau_i w_i' = V_i - w_i``, in volts) and its thrust
``F_i = w_i + beta_i w_i |w_i|``::

    theta'' = -k_s sin(theta) - k_c cos(theta) - d_p theta' - c_p tanh(theta'/eps)
              + g_pm F_m + g_pt F_t + r_pm w_m' + r_pt w_t' + o_p
    psi''   = -d_y psi' - (c_y + s_y exp(-(psi'/v_s)^2)) tanh(psi'/eps)
              + (g_ym F_m + g_yt F_t) cos(theta) + r_ym w_m' + r_yt w_t' + o_y

(gravity about a centre of mass below and along the beam, viscous, Coulomb and
Stribeck friction smoothed at ``eps = 0.01 rad/s``, both rotors on both axes,
the reaction torque of a rotor that speeds up or slows down, constant offsets).
``--drop`` removes a term to measure what it is worth.

Fit: output error over consecutive windows of ``--window`` seconds, each
restarted from the measured angles, the rates from a Savitzky-Golay derivative
and the rotor states from the lag run over the whole log (the lag is decoupled
from the mechanics, so the rotor states are known once ``tau`` is); RK4 at the
log's 2 ms with the voltage held over each step; SciPy's Levenberg-Marquardt
with a forward-mode Jacobian. Positive quantities are fitted in log
coordinates, the lags in ``(0.02, 1)`` s through a logistic map.

Validation: the NRMSE fit ``100 (1 - |y - y_hat| / |y - mean y|)`` per channel,
``y_hat`` simulated from the measured state at the start of every window of a
horizon ``H`` (MATLAB's ``compare(data, sys, H)``), on every log, the
validation log held out of the fit.

    python scripts/aero_probe.py                                  # train open loop + PD, validate PID
    python scripts/aero_probe.py --train open_loop,nominal_pid --validate nominal_pd
    python scripts/aero_probe.py --drop reaction                  # without the reaction torque
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
jax.config.update("jax_enable_x64", True)

from heli_jax.identify import aero_data
from heli_jax.identify.log_mapping import load_mapping  # noqa: E402
from heli_jax.identify.log_sources import read_run  # noqa: E402

NAMES = ("k_s", "k_c", "d_p", "c_p", "g_pm", "g_pt", "r_pm", "r_pt", "o_p",
         "d_y", "c_y", "s_y", "g_ym", "g_yt", "r_ym", "r_yt", "o_y",
         "tau_m", "tau_t", "beta_m", "beta_t")
POSITIVE = ("k_s", "d_p", "c_p", "d_y", "c_y", "s_y")
START = dict(k_s=2.0, k_c=0.0, d_p=0.5, c_p=0.01, g_pm=0.3, g_pt=-0.1, r_pm=0.0, r_pt=0.0,
             o_p=0.0, d_y=0.3, c_y=0.01, s_y=0.01, g_ym=0.05, g_yt=0.1, r_ym=0.0, r_yt=0.0,
             o_y=0.0, tau_m=0.15, tau_t=0.15, beta_m=0.0, beta_t=0.0)
TERMS = {"reaction": ("r_pm", "r_pt", "r_ym", "r_yt"), "stribeck": ("s_y",),
         "coulomb": ("c_p", "c_y", "s_y"), "thrust_map": ("beta_m", "beta_t"),
         "cross": ("g_pt", "g_ym", "r_pt", "r_ym"), "cos_gravity": ("k_c",),
         "offsets": ("o_p", "o_y")}
TAU_MIN, TAU_MAX, EPS, V_S, V_MAX = 0.02, 1.0, 0.01, 0.05, 24.0
HORIZONS = (0.5, 2.0, 5.0)


def to_internal(p: dict) -> np.ndarray:
    z = []
    for k in NAMES:
        v = p[k]
        if k in POSITIVE:
            v = np.log(max(v, 1e-6))
        elif k.startswith("tau"):
            u = (v - TAU_MIN) / (TAU_MAX - TAU_MIN)
            v = np.log(u / (1 - u))
        z.append(v)
    return np.array(z)


def physical(z, dropped=()):
    p = {}
    for i, k in enumerate(NAMES):
        v = z[i]
        if k in POSITIVE:
            v = jnp.exp(v)
        elif k.startswith("tau"):
            v = TAU_MIN + (TAU_MAX - TAU_MIN) * jax.nn.sigmoid(v)
        p[k] = 0.0 * v if k in dropped else v
    return p


def vector_field(s, V, p, lag=True):
    th, thd, ps, psd, wm, wt = s
    w = jnp.stack([wm, wt])
    wd = (V - w) / jnp.stack([p["tau_m"], p["tau_t"]]) if lag else jnp.zeros(2)
    F = w + jnp.stack([p["beta_m"], p["beta_t"]]) * w * jnp.abs(w)
    thdd = (-p["k_s"] * jnp.sin(th) - p["k_c"] * jnp.cos(th) - p["d_p"] * thd
            - p["c_p"] * jnp.tanh(thd / EPS) + p["g_pm"] * F[0] + p["g_pt"] * F[1]
            + p["r_pm"] * wd[0] + p["r_pt"] * wd[1] + p["o_p"])
    friction = (p["c_y"] + p["s_y"] * jnp.exp(-(psd / V_S) ** 2)) * jnp.tanh(psd / EPS)
    psdd = (-p["d_y"] * psd - friction + (p["g_ym"] * F[0] + p["g_yt"] * F[1]) * jnp.cos(th)
            + p["r_ym"] * wd[0] + p["r_yt"] * wd[1] + p["o_y"])
    return jnp.stack([thd, thdd, psd, psdd, wd[0], wd[1]])


def rk4(f, s, dt):
    k1 = f(s)
    k2 = f(s + dt / 2 * k1)
    k3 = f(s + dt / 2 * k2)
    k4 = f(s + dt * k3)
    return s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class Run:
    def __init__(self, name, log):
        self.name, self.dt = name, float(log.dt)
        self.V = np.clip(np.asarray(log.V, float), -V_MAX, V_MAX)
        self.y = np.asarray(log.y, float)
        self.rates = savgol_filter(self.y, 31, 3, deriv=1, delta=self.dt, axis=0)

    def windows(self, H):
        n = int(round(H / self.dt))
        starts = np.arange((len(self.y) - 1) // n) * n
        return starts, n


def predict(z, run, H, dropped, lag):
    p = physical(z, dropped)
    V = jnp.asarray(run.V)
    if lag:
        def lag_step(w, v):
            return rk4(lambda w_: (v - w_) / jnp.stack([p["tau_m"], p["tau_t"]]), w, run.dt), w
        _, w_all = jax.lax.scan(lag_step, V[0], V)
    else:
        w_all = V
    starts, n = run.windows(H)
    idx = starts[:, None] + np.arange(n)[None]
    s0 = jnp.concatenate([jnp.stack([run.y[starts, 0], run.rates[starts, 0],
                                     run.y[starts, 1], run.rates[starts, 1]], 1),
                          w_all[starts]], 1)

    def window(s0, Vw):
        def step(s, v):
            s_next = rk4(lambda s_: vector_field(s_, v, p, lag), s, run.dt)
            if not lag:
                s_next = s_next.at[4:].set(v)
            return s_next, s[jnp.array([0, 2])]
        return jax.lax.scan(step, s0, Vw)[1]
    return jax.vmap(window)(s0, V[idx]), idx


def nrmse_fit(z, run, H, dropped, lag):
    y_hat, idx = predict(z, run, H, dropped, lag)
    y_hat, y = np.asarray(y_hat).reshape(-1, 2), run.y[idx].reshape(-1, 2)
    return 100 * (1 - np.linalg.norm(y - y_hat, axis=0) / np.linalg.norm(y - y.mean(0), axis=0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", default="open_loop,nominal_pd")
    ap.add_argument("--validate", default="nominal_pid")
    ap.add_argument("--window", type=float, default=2.0, help="fit window [s]")
    ap.add_argument("--drop", default="", help=f"comma-separated terms: lag,{','.join(TERMS)}")
    ap.add_argument("--max-nfev", type=int, default=120)
    args = ap.parse_args(argv)
    root = aero_data.find()
    if root is None:
        print(f"aero_probe: {aero_data.where_to_get()}", file=sys.stderr)
        return 2
    drop = [d for d in args.drop.split(",") if d]
    unknown = [d for d in drop if d != "lag" and d not in TERMS]
    if unknown:
        ap.error(f"--drop: unknown term(s) {unknown}")
    lag = "lag" not in drop
    dropped = tuple(k for d in drop if d != "lag" for k in TERMS[d])
    names = args.train.split(",") + [args.validate]
    runs = {}
    for name in names:
        log = read_run(str(root / name), load_mapping(str(aero_data.MAPPINGS[name])))
        runs[name] = Run(name, log)
    train = [runs[n] for n in args.train.split(",")]
    scale = np.array([0.1, 1.0])   # rad: yaw moves about ten times as far as pitch

    def residuals(z):
        out = []
        for run in train:
            y_hat, idx = predict(z, run, args.window, dropped, lag)
            out.append(((y_hat - run.y[idx]) / scale).reshape(-1))
        return jnp.concatenate(out)
    f, J = jax.jit(residuals), jax.jit(jax.jacfwd(residuals))
    t0 = time.perf_counter()
    res = least_squares(lambda z: np.asarray(f(z)), to_internal(START),
                        jac=lambda z: np.asarray(J(z)), method="lm", x_scale="jac",
                        max_nfev=args.max_nfev)
    wall = time.perf_counter() - t0
    p = {k: float(v) for k, v in physical(res.x, dropped).items()}
    # SciPy's status says only that a step or cost tolerance was met, which a fit stuck
    # far from the data also meets: the cost and the fits below are the verdict.
    print(f"fit: {wall:.0f} s, {res.nfev} evaluations, stopped: {res.message} "
          f"(status {res.status}), cost {res.cost:.4g}; dropped: {drop or 'nothing'}")
    print("parameters:", ", ".join(f"{k} {v:.4g}" for k, v in p.items()))
    print("| log | role | " + " | ".join(f"fit θ / ψ at {h:g} s [%]" for h in HORIZONS) + " |")
    print("|---|---|" + "---|" * len(HORIZONS))
    for name, run in runs.items():
        role = "validation (held out)" if name == args.validate else "training"
        cells = [" / ".join(f"{v:.1f}" for v in nrmse_fit(res.x, run, h, dropped, lag))
                 for h in HORIZONS]
        print(f"| {name} | {role} | " + " | ".join(cells) + " |")
    if "open_loop" in runs:
        whole = nrmse_fit(res.x, runs["open_loop"], len(runs["open_loop"].y) * 0.002 - 0.004,
                          dropped, lag)
        print(f"whole open-loop run: θ {whole[0]:.1f} %, ψ {whole[1]:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
