"""Reproduce the paper's Figures 2-11 and test its claims against baselines (issue 3).

    python -m experiments.paper                  # everything, into results/paper/
    python -m experiments.paper --quick --out /tmp/p   # 3 s horizon, small batches

Writes under ``--out``:

* ``fig02_case1_pitch.png`` ... ``fig11_case2_voltages.png`` -- the paper's ten
  figures (TSC + NSO, Section 4's gains, x(0) = (2, 2, 3, 3), x_hat(0) = 0,
  bounded random disturbance |d| <= 2, one realisation);
* ``compare_case1.png``, ``compare_case2.png``, ``chattering.png``,
  ``theorem1.png``, ``saturation.png``, ``uncertainty.png`` -- baseline
  overlays and the studies beyond the paper;
* ``metrics.json`` -- every number, per case and controller
  (definitions in :mod:`heli_jax.metrics`);
* ``comparison.md`` -- the tables and one sentence per claim, generated from
  the same numbers.

Design of the comparison. Four laws -- the TSC, conventional synergetic control
(:func:`heli_jax.synergetic_control`, same T), first-order SMC with sign and
an LQR (:mod:`heli_jax.baselines`) -- each run with the same observer (eq. 25,
x_hat(0) = 0), initial state, plant and disturbance realisations. Per law, one
batch (laid out last, the layout :func:`heli_jax.rollout` is fastest in) holds
for each case

* ``dist_i``: ``n_disturbances`` bounded random realisations (realisation 0 is
  the one plotted; the keys depend only on ``--seed`` and ``i``);
* ``zero``: no disturbance, with the observer;
* ``full``: no disturbance and ``x_hat(0) = x(0)``. The observer (eq. 25) is
  then an exact copy of the undisturbed plant driven by the same V, with a
  zero correction term, so ``x_hat(t) = x(t)`` for all t (the run reports
  ``max |x - x_hat|``; it is 0 to the last bit): full-state feedback,
  realised without touching the closed loop;
* ``param_j``: realisation 0 on a plant whose Table 1 entries (all but g) are
  each scaled by a factor uniform in [0.8, 1.2], with the control law and the
  observer still built on Table 1 (``model_params``).

The law is chosen by a traced index (:func:`heli_jax.baselines.switch`), so
the four laws share one compile per configuration. Case 1's set-point (1, 2) is
passed as a zero-amplitude :class:`~heli_jax.references.Sinusoid` with offset
(1, 2) -- the same values ``r = (1, 2)``, ``r' = r'' = 0`` exactly (a test
checks it) -- so that both cases share the batch. Two smaller batches repeat
``dist_0`` and ``zero`` with actuator saturation ``SimConfig(v_max=--v-max)``
and with the law sampled and held at 1 kHz (``SimConfig(control="zoh")``),
for the chattering index.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import heli_jax as hj
from heli_jax import baselines, metrics
from heli_jax.runtime import configure_cpu

CONTROLLERS = ("tsc", "synergetic", "smc", "lqr")
LABELS = {"tsc": "TSC + NSO (paper)", "synergetic": "conventional synergetic",
          "smc": "first-order SMC (sign)", "lqr": "LQR + feedforward"}
CASES = ("case1", "case2")
TITLES = {"case1": "Case 1: regulation to (θ, α) = (1, 2) rad",
          "case2": "Case 2: tracking (sin t, cos t)"}
# LQR linearisation point per case: the set-point, and the mean of sin t.
LQR_THETA = {"case1": 1.0, "case2": 0.0}
D_BAR = 2.0          # disturbance bound of Section 4 [rad/s^2]
BAND = 0.02          # settling band (2 % of the initial error)
# Thresholds on max_i |psi_i| for Theorem 1. Smaller ones are not reachable in float32:
# W(psi_1) turns the rounding of theta (~1e-7) into psi_2 ~ 1e-5.
PSI_TOLS = (1e-1, 1e-2, 1e-3, 1e-4)
PARAM_SPREAD = 0.2   # +-20 % on Table 1


def reference(case: str):
    """The reference of ``case`` as a :class:`~heli_jax.references.Sinusoid` (see module doc)."""
    if case == "case1":
        return hj.references.sinusoid(amplitude=0.0, omega=1.0, phase=0.0, offset=(1.0, 2.0))
    return hj.references.sinusoid()


def sample_params(key: Any, n: int, spread: float = PARAM_SPREAD) -> list[hj.PlantParams]:
    """``n`` plants with every Table 1 entry but ``g`` scaled by ``U[1 - spread, 1 + spread]``."""
    nominal = hj.PlantParams()
    fields = [f for f in hj.PlantParams._fields if f != "g"]
    u = np.asarray(jax.random.uniform(key, (n, len(fields)), minval=1.0 - spread,
                                      maxval=1.0 + spread), np.float64)
    return [hj.PlantParams.create(**{f: float(getattr(nominal, f) * u[j, i])
                                     for i, f in enumerate(fields)}) for j in range(n)]


@functools.lru_cache(maxsize=None)
def laws(case: str) -> tuple:
    """The four control laws, in :data:`CONTROLLERS` order, for ``case`` (Table 1 model)."""
    return (jax.tree_util.Partial(hj.control), jax.tree_util.Partial(hj.synergetic_control),
            baselines.sliding_mode(), baselines.lqr(hj.PlantParams(), theta=LQR_THETA[case]))


def _stack(trees):
    """Stack pytrees of arrays along a new *last* axis (the batch-last layout of
    :func:`heli_jax.rollout`), in NumPy."""
    return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a], axis=-1),
                                  *trees)


def disturbance_values(key: Any, bound: float, config) -> np.ndarray:
    """The per-step values (n_steps, 2) of ``bounded_random(key, bound)``.

    Read through the library's own ``Disturbance.table``/``at``, so a member
    sees exactly the realisation :func:`heli_jax.simulate` would draw.
    """
    spec = hj.disturbances.bounded_random(key, bound)
    knots, hold_steps = spec.table(config.n_steps, config.dt)
    return np.asarray(spec.at(knots, hold_steps, jnp.arange(config.n_steps)))


@functools.partial(jax.jit, static_argnames="config")
def _simulate_batch(index, gains, x0, refs, xhat0, dist, params, laws_, *, config):
    """Law ``index`` (into :data:`CONTROLLERS`; traced, so one compile serves all four)
    on a batch laid out last, with the law and the observer built on Table 1."""
    ctl = baselines.switch(index, laws_)
    # Table 1 laid out like the batch's own ``params``, so that in the members whose
    # plant is Table 1 the observer computes exactly what the plant computes.
    model = hj.PlantParams(*(jnp.broadcast_to(jnp.asarray(v, jnp.result_type(p)), jnp.shape(p))
                             for v, p in zip(hj.PlantParams(), params)))
    return hj.rollout(gains, refs, x0, xhat0, dist, params, config, ctl, model_params=model)


def _members(n_dist: int, n_params: int, keys, plants, x0, full: bool):
    """Names and inputs of the batch of one law (per case, see the module doc)."""
    nominal = hj.PlantParams()
    zero_x = np.zeros(4)
    rows = []  # (name, key, bound, xhat0, params)
    rows += [(f"dist_{i}", keys[i], D_BAR, zero_x, nominal)
             for i in range(n_dist if full else 1)]
    rows += [("zero", keys[0], 0.0, zero_x, nominal)]
    if full:
        rows += [("full", keys[0], 0.0, np.asarray(x0), nominal)]
        rows += [(f"param_{j}", keys[0], D_BAR, zero_x, plants[j]) for j in range(n_params)]
    return rows


def observer_floor(gains, config, bound: float) -> np.ndarray:
    """Estimation error that a disturbance ``|d| <= bound`` sustains in eq. (25).

    In the observer's linear region (``|e| < eps_o``) a constant d gives
    ``e_angle = d eps_o / (l kappa)`` and ``e_rate = d / l``; the observer
    convergence time is measured against the 2 % band plus this floor.
    """
    k, l = np.asarray(gains.kappa), np.asarray(gains.l)
    return bound * np.array([config.eps_o / (l[0] * k[0]), 1 / l[0],
                             config.eps_o / (l[1] * k[1]), 1 / l[1]])


def windows(t_final: float) -> tuple[float, float]:
    """``(t_chatter, ss_window)``: start of the chattering window, steady-state window [s]."""
    return min(2.0, 0.5 * t_final), 0.2 * t_final


def _member(traj: hj.Trajectory, b: int) -> hj.Trajectory:
    """Member ``b`` of a batch-last NumPy trajectory."""
    f = {k: getattr(traj, k)[..., b] for k in ("x", "x_hat", "V", "ref", "psi", "d")}
    return hj.Trajectory(t=traj.t, metrics=hj.Metrics(*(m[b] for m in traj.metrics)),
                         diverged_at=traj.diverged_at[b], **f)


def simulate_all(gains, x0, keys, plants, config, n_dist, n_params, full=True, progress=None):
    """Every law on every member of both cases, as one batch per law.

    With ``full=False`` only the members ``dist_0`` and ``zero``. The
    disturbances enter as per-step arrays (:func:`disturbance_values`) with
    the batch last, the layout :func:`heli_jax.rollout` is fastest in.

    Returns ``(trajs, mets)``: ``trajs[law][case][member]`` a NumPy
    :class:`~heli_jax.Trajectory`, ``mets[law][case][member]`` its metrics dict.
    """
    rows = [(case,) + row for case in CASES
            for row in _members(n_dist, n_params, keys, plants, x0, full)]
    refs = _stack([reference(r[0]) for r in rows])
    values = np.stack([disturbance_values(r[2], r[3], config) for r in rows], axis=-1)
    dist = hj.disturbances.Disturbance(bound=np.array([[r[3]] * 2 for r in rows]).T,
                                       values=values, kind="array")
    xhat0 = np.stack([r[4] for r in rows], axis=-1).astype(np.float32)
    x0b = np.broadcast_to(np.asarray(x0, np.float32)[:, None], xhat0.shape)
    params = _stack([r[5] for r in rows])
    laws_ = _stack([laws(r[0]) for r in rows])
    floor = np.stack([observer_floor(gains, config, r[3]) for r in rows], axis=-1)
    t_chatter, ss_window = windows(config.t_final)
    trajs, mets = {}, {}
    for i, name in enumerate(CONTROLLERS):
        traj = _simulate_batch(jnp.int32(i), gains, x0b, refs, xhat0, dist, params, laws_,
                               config=config)
        traj = jax.tree_util.tree_map(np.asarray, traj)
        m = metrics.trajectory_metrics(traj, band=BAND, ss_window=ss_window,
                                       t_chatter=t_chatter, obs_floor=floor)
        trajs[name], mets[name] = {c: {} for c in CASES}, {c: {} for c in CASES}
        for b, r in enumerate(rows):
            tr = _member(traj, b)
            mb = {k: v[..., b] for k, v in m.items()}
            mb["ss_error_max"] = float(np.max(mb["steady_state_error"]))
            mb["diverged"] = bool(tr.diverged_at >= 0)
            mb["v_cmd_peak"] = float(tr.metrics.v_peak)  # commanded, before saturation
            if config.v_max is not None:
                mb["saturated_fraction"] = float(np.mean(np.abs(tr.V) >= config.v_max
                                                         * (1 - 1e-6)))
            trajs[name][r[0]][r[1]], mets[name][r[0]][r[1]] = tr, mb
        if progress is not None:
            progress.update()
    return trajs, mets


def psi_times(traj, tols=PSI_TOLS) -> list:
    """Times after which ``max_i |psi_i|`` stays below each tolerance [s]."""
    peak = np.max(np.abs(traj.psi), axis=1)
    return [float(metrics.settling_time(traj.t, peak, band=0.0, atol=tol)) for tol in tols]


def theorem1(traj_full, traj_obs, gains, config) -> dict:
    """Eq. (14) next to the simulated times, for one law's ``full`` and ``zero`` members."""
    eta = (config.p + config.q) / (2 * config.p)
    T = np.asarray(gains.T)
    # The paper prints beta = 2^eta min(1/T_i); the library implements the
    # derivation's 2^eta min (1/T_i)^(q/p); the printed bound is the ratio away.
    printed_over_derivation = float(np.min((1 / T) ** config.r) / np.min(1 / T))
    out = {"eta": eta}
    for label, traj in (("full_state", traj_full), ("observer", traj_obs)):
        psi0 = traj.psi[0]
        bound = float(hj.settling_time_bound(psi0, gains, config))
        out[label] = dict(
            psi0=psi0.tolist(), V0=float(0.5 * np.sum(psi0 ** 2)),
            bound=bound, bound_paper_beta=bound * printed_over_derivation,
            psi_tols=list(PSI_TOLS), t_psi_below=psi_times(traj),
            settling_time_2pct=float(np.max(metrics.settling_time(
                traj.t, metrics.tracking_error(traj), band=BAND))),
            max_estimation_error=float(np.max(np.abs(traj.x - traj.x_hat))))
    return out


def _stats(values) -> dict:
    v = np.asarray(values, float)
    return dict(mean=float(np.mean(v)), min=float(np.min(v)), max=float(np.max(v)))


def summarise(trajs, mets, sat_mets, zoh_mets, gains, config, n_dist, n_params) -> dict:
    """All numbers of ``metrics.json`` from the simulated trajectories and their metrics."""
    res: dict = {}
    for case in CASES:
        cres: dict = {"title": TITLES[case], "controllers": {}}
        for name in CONTROLLERS:
            m = mets[name][case]
            dist = [m[f"dist_{i}"] for i in range(n_dist)]
            par = [m[f"param_{j}"] for j in range(n_params)]
            cres["controllers"][name] = dict(
                realisation0=dist[0], zero_disturbance=m["zero"], full_state=m["full"],
                disturbance_stats={k: _stats([d[k] for d in dist]) for k in (
                    "settling_time_max", "ss_error_max", "ise_total", "chattering_total")},
                uncertainty_stats={
                    **{k: _stats([d[k] for d in par]) for k in (
                        "settling_time_max", "ss_error_max", "ise_total")},
                    "n_diverged": int(sum(d["diverged"] for d in par)),
                    "n_settled": int(sum(bool(np.isfinite(d["settling_time_max"]))
                                         for d in par))},
                saturation=dict(realisation0=sat_mets[name][case]["dist_0"],
                                zero_disturbance=sat_mets[name][case]["zero"]),
                sampled=dict(realisation0=zoh_mets[name][case]["dist_0"],
                             zero_disturbance=zoh_mets[name][case]["zero"]),
                psi_times_full_state=psi_times(trajs[name][case]["full"]))
        cres["theorem1"] = theorem1(trajs["tsc"][case]["full"], trajs["tsc"][case]["zero"],
                                    gains, config)
        cres["tsc"] = cres["controllers"]["tsc"]["realisation0"]
        res[case] = cres
    return res


def main(out: str = "results/paper", seed: int = 0, t_final: float = 10.0,
         quick: bool = False, n_disturbances: int = 8, n_params: int = 8,
         v_max: float = 24.0, progress: bool = True) -> dict:
    """Run everything and write the files; returns the ``metrics.json`` dict."""
    from tqdm import tqdm

    from . import paper_figures  # matplotlib only when figures are made
    if quick:
        t_final, n_disturbances, n_params = min(t_final, 3.0), 2, 2
    t_start = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    gains = hj.paper_gains()
    x0 = np.asarray(hj.PAPER_X0)
    config = hj.SimConfig(t_final=t_final, save_every=1)
    sat_config = config.replace(v_max=v_max)
    # Sampled-data control (zero-order hold at 1/dt = 1 kHz) for the chattering index: in
    # the continuous mode the law is re-evaluated at every RK4 stage, and the saved V (the
    # first stage's) hides a sign() that flips between stages within a step.
    zoh_config = config.replace(control="zoh")
    k_dist, k_params = jax.random.split(jax.random.key(seed))
    keys = [jax.random.fold_in(k_dist, i) for i in range(n_disturbances)]
    plants = sample_params(k_params, n_params)

    bar = tqdm(total=3 * len(CONTROLLERS), desc="simulating", disable=not progress)
    trajs, mets = simulate_all(gains, x0, keys, plants, config, n_disturbances, n_params,
                               progress=bar)
    sat_trajs, sat_mets = simulate_all(gains, x0, keys, plants, sat_config, n_disturbances,
                                       n_params, full=False, progress=bar)
    zoh_trajs, zoh_mets = simulate_all(gains, x0, keys, plants, zoh_config, n_disturbances,
                                       n_params, full=False, progress=bar)
    bar.close()

    res = summarise(trajs, mets, sat_mets, zoh_mets, gains, config, n_disturbances, n_params)
    t_chatter, ss_window = windows(t_final)
    res["settings"] = dict(
        seed=seed, t_final=t_final, dt=config.dt, save_every=config.save_every,
        integrator=config.integrator, eps_c=config.eps_c, eps_o=config.eps_o,
        p=config.p, q=config.q, gains={k: np.asarray(v).tolist() for k, v in
                                       gains._asdict().items()},
        x0=x0.tolist(), xhat0=[0.0] * 4, disturbance=dict(kind="bounded_random", bound=D_BAR,
                                                           hold=0.05),
        n_disturbances=n_disturbances, n_params=n_params, param_spread=PARAM_SPREAD,
        v_max=v_max, band=BAND, ss_window=ss_window, t_chatter=t_chatter,
        smc={k: np.asarray(v).tolist() for k, v in laws("case1")[2].args[0]._asdict().items()},
        lqr=dict(Q_diag=np.diag(baselines.BRYSON_Q).tolist(),
                 R_diag=np.diag(baselines.BRYSON_R).tolist(), theta_lin=LQR_THETA,
                 K={c: np.asarray(laws(c)[3].args[0].K).tolist() for c in CASES}),
        params=[p._asdict() for p in plants])
    t_sim = time.perf_counter() - t_start

    figs = paper_figures.make_all(out, trajs, sat_trajs, zoh_trajs, res, v_max=v_max,
                                  dpi=50 if quick else paper_figures.DPI)
    res["settings"]["figures"] = figs
    with open(os.path.join(out, "metrics.json"), "w") as f:
        json.dump(hj.io.to_jsonable(res), f, indent=1)
    with open(os.path.join(out, "comparison.md"), "w") as f:
        f.write(report(res))
    if progress:
        print(f"simulated in {t_sim:.1f} s, total {time.perf_counter() - t_start:.1f} s; "
              f"wrote {len(figs)} figures, metrics.json, comparison.md to {out}")
    return res


# --------------------------------------------------------------------------- report

def _f(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "n/a"
    v = float(v)
    if math.isinf(v):
        return "never"
    if math.isnan(v):
        return "nan"
    return format(v, fmt)


def _span(values, fmt: str = ".2g") -> str:
    """``a–b`` for the range of ``values``, or ``a`` when both ends print the same."""
    lo, hi = _f(min(values), fmt), _f(max(values), fmt)
    return lo if lo == hi else f"{lo}–{hi}"


def _table(res: dict, case: str) -> str:
    c = res[case]["controllers"]
    n = res["settings"]["n_disturbances"]
    hdr = ("| controller | settling time [s] | steady-state error [rad] | ISE [rad² s] | "
           "observer convergence [s] | "
           "peak \\|V\\| [V] | RMS \\|V\\| [V] | chattering, sampled [V/s] | "
           "chattering, sampled, d = 0 [V/s] | chattering, continuous [V/s] | "
           f"ISE, {n} realisations: mean (max) | ss error, {n} realisations: max [rad] |\n"
           "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for name in CONTROLLERS:
        m, zs, ds = (c[name]["realisation0"], c[name]["sampled"],
                     c[name]["disturbance_stats"])
        rows.append(
            f"| {LABELS[name]} | {_f(m['settling_time_max'])} | {_f(m['ss_error_max'])} | "
            f"{_f(m['ise_total'])} | {_f(m['observer_time_max'])} | "
            f"{_f(np.max(m['v_peak']), '.4g')} | "
            f"{_f(np.sqrt(np.sum(np.square(m['v_rms']))), '.4g')} | "
            f"{_f(zs['realisation0']['chattering_total'], '.4g')} | "
            f"{_f(zs['zero_disturbance']['chattering_total'], '.4g')} | "
            f"{_f(m['chattering_total'], '.4g')} | "
            f"{_f(ds['ise_total']['mean'])} ({_f(ds['ise_total']['max'])}) | "
            f"{_f(ds['ss_error_max']['max'])} |")
    return hdr + "\n".join(rows) + "\n"


def _sat_table(res: dict) -> str:
    v = res["settings"]["v_max"]
    hdr = (f"| case | controller | settling time [s] | steady-state error [rad] | ISE [rad² s] |"
           f" commanded peak \\|V\\| [V] | time at ±{v:g} V [%] | diverged |\n"
           "|---|---|---|---|---|---|---|---|\n")
    rows = []
    for case in CASES:
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["saturation"]["realisation0"]
            rows.append(f"| {case} | {LABELS[name]} | {_f(m['settling_time_max'])} | "
                        f"{_f(m['ss_error_max'])} | {_f(m['ise_total'])} | "
                        f"{_f(m['v_cmd_peak'], '.4g')} | "
                        f"{_f(100 * m['saturated_fraction'], '.3g')} | {m['diverged']} |")
    return hdr + "\n".join(rows) + "\n"


def _unc_table(res: dict) -> str:
    n = res["settings"]["n_params"]
    hdr = (f"| case | controller | settled (of {n}) | settling time, max [s] | "
           "steady-state error, max [rad] | ISE, mean (max) [rad² s] |\n"
           "|---|---|---|---|---|---|\n")
    rows = []
    for case in CASES:
        for name in CONTROLLERS:
            u = res[case]["controllers"][name]["uncertainty_stats"]
            rows.append(f"| {case} | {LABELS[name]} | {u['n_settled']} | "
                        f"{_f(u['settling_time_max']['max'])} | {_f(u['ss_error_max']['max'])} |"
                        f" {_f(u['ise_total']['mean'])} ({_f(u['ise_total']['max'])}) |")
    return hdr + "\n".join(rows) + "\n"


def _theorem_table(res: dict) -> str:
    tols = PSI_TOLS
    hdr = ("| case | feedback | V(0) | bound eq. (14), derived β [s] | bound, printed β [s] | "
           + " | ".join(f"max\\|ψ\\| < {t:g} from [s]" for t in tols)
           + " | 2 % settling [s] | max \\|x − x̂\\| |\n|" + "---|" * (7 + len(tols)) + "\n")
    rows = []
    for case in CASES:
        th = res[case]["theorem1"]
        for label, txt in (("full_state", "full state (x̂(0) = x(0))"),
                           ("observer", "observer (x̂(0) = 0)")):
            r = th[label]
            rows.append(f"| {case} | {txt} | {_f(r['V0'])} | {_f(r['bound'])} | "
                        f"{_f(r['bound_paper_beta'])} | "
                        + " | ".join(_f(t) for t in r["t_psi_below"])
                        + f" | {_f(r['settling_time_2pct'])} | {_f(r['max_estimation_error'])} |")
    syn = ("| case | law (full state, d = 0) | "
           + " | ".join(f"max\\|ψ\\| < {t:g} from [s]" for t in tols)
           + " |\n|" + "---|" * (2 + len(tols)) + "\n")
    for case in CASES:
        for name in ("tsc", "synergetic"):
            syn += (f"| {case} | {LABELS[name]} | " + " | ".join(
                _f(t) for t in res[case]["controllers"][name]["psi_times_full_state"]) + " |\n")
    return hdr + "\n".join(rows) + "\n\n" + syn


def _crossover(pa: list, pb: list) -> str:
    """Where law a's times to max|psi| < tol overtake law b's, in words."""
    ahead = [ta < tb for ta, tb in zip(pa, pb)]
    if all(ahead):
        return "the TSC is ahead at every threshold"
    if not any(ahead):
        return "the synergetic law is ahead at every threshold"
    k = ahead.index(True)
    return (f"the synergetic law is ahead down to max|ψ| < {PSI_TOLS[k - 1]:g} and the TSC "
            f"only below {PSI_TOLS[k]:g}" if k > 0 and all(ahead[k:]) else
            "the lead changes between thresholds")


def claims(res: dict) -> list[str]:
    """One sentence (or a few) per claim of the paper, worded from the numbers."""
    s = res["settings"]
    n = s["n_disturbances"]
    out = []

    # 1. Faster convergence than (conventional) synergetic control.
    parts, faster_ts, lower_ise = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        a, b = c["tsc"]["disturbance_stats"], c["synergetic"]["disturbance_stats"]
        ta, tb = a["settling_time_max"]["mean"], b["settling_time_max"]["mean"]
        ia, ib = a["ise_total"]["mean"], b["ise_total"]["mean"]
        pa, pb = c["tsc"]["psi_times_full_state"], c["synergetic"]["psi_times_full_state"]
        faster_ts.append(ta < tb)
        lower_ise.append(ia < ib)
        parts.append(
            f"{case}: 2 % settling {_f(ta)} s (TSC) vs {_f(tb)} s (synergetic) and ISE "
            f"{_f(ia)} vs {_f(ib)} rad² s (means over {n} realisations); with full state and "
            f"d = 0, {_crossover(pa, pb)} (max|ψ| < {PSI_TOLS[-1]:g} from {_f(pa[-1])} s vs "
            f"{_f(pb[-1])} s)")
    if all(faster_ts) and all(lower_ise):
        verdict = "holds, on both settling time and ISE"
    elif all(faster_ts):
        verdict = ("holds only for the final approach: the TSC enters the 2 % band earlier, "
                   "but its ISE is " + ("higher in every case" if not any(lower_ise)
                                                 else "not lower in every case")
                   + ". The terminal law |ψ/T|^(15/17) is *slower* than the linear |ψ/T| "
                   "wherever |ψ| > T = 0.08, i.e. in the large-error part of the transient, "
                   "and faster only near the manifold")
    else:
        verdict = "does not hold on these numbers"
    out.append(f"**Faster convergence than synergetic control (same T = 0.08)**: {verdict}. "
               + "; ".join(parts) + ".")

    # 2. No chattering, unlike SMC (sampled-data runs: what a digital controller applies).
    parts, ratios, ratios0 = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        a, b = (c[k]["sampled"]["realisation0"]["chattering_total"] for k in ("tsc", "smc"))
        za, zb = (c[k]["sampled"]["zero_disturbance"]["chattering_total"] for k in ("tsc", "smc"))
        ca, cb = (c[k]["realisation0"]["chattering_total"] for k in ("tsc", "smc"))
        ratios.append(b / a)
        ratios0.append(zb / max(za, 1e-30))
        parts.append(f"{case}: {_f(a, '.3g')} V/s (TSC) vs {_f(b, '.3g')} V/s (SMC) with "
                     f"|d| ≤ {s['disturbance']['bound']:g} and {_f(za, '.2g')} vs "
                     f"{_f(zb, '.3g')} V/s with d = 0 (law sampled at 1 kHz); {_f(ca, '.3g')} "
                     f"vs {_f(cb, '.3g')} V/s with |d| ≤ {s['disturbance']['bound']:g} in "
                     "continuous time")
    lo = min(ratios + ratios0)
    verdict = ("holds" if lo > 3 else "holds only partly" if max(ratios + ratios0) > 3
               else "is not supported")
    za_max = max(res[c_]["controllers"]["tsc"]["sampled"]["zero_disturbance"][
        "chattering_total"] / res[c_]["controllers"]["tsc"]["sampled"]["realisation0"][
        "chattering_total"] for c_ in CASES)
    out.append(f"**No chattering, unlike SMC**: {verdict}: after t = {s['t_chatter']:g} s the "
               f"total variation of V per second of sign-SMC (same gain levels) is "
               f"{_span(ratios)}× the TSC's under the "
               f"disturbance and at least {_f(min(ratios0), '.2g')}× without it; "
               + "; ".join(parts) + "."
               + (" Without disturbance the TSC's index is at most "
                  f"{_f(100 * za_max, '.2g')} % of its value with it, so what remains under "
                  "disturbance is the response to the jumps of the piecewise-constant d (a new "
                  "value every 0.05 s), not switching." if za_max < 0.1 else "")
               + " In continuous time (the law re-evaluated at each RK4 stage) the saved V "
               "of the SMC understates its switching; the sampled-data numbers are the "
               "relevant ones.")

    # 3. Robustness to bounded disturbances.
    parts, all_settle, tsc_ratio, bests = [], True, [], set()
    for case in CASES:
        c = res[case]["controllers"]
        ss = {k: c[k]["disturbance_stats"]["ss_error_max"]["max"] for k in CONTROLLERS}
        ss0 = c["tsc"]["zero_disturbance"]["ss_error_max"]
        unc = {k: c[k]["uncertainty_stats"] for k in CONTROLLERS}
        all_settle &= bool(np.isfinite(c["tsc"]["disturbance_stats"]["settling_time_max"]["max"]))
        all_settle &= unc["tsc"]["n_settled"] == s["n_params"]
        best = min((k for k in CONTROLLERS if k != "tsc"), key=ss.get)
        bests.add(best)
        tsc_ratio.append(ss["tsc"] / ss[best])
        parts.append(
            f"{case}: worst steady-state error over {n} realisations {_f(ss['tsc'])} rad for "
            f"the TSC (d = 0: {_f(ss0)} rad) against "
            + ", ".join(f"{k} {_f(ss[k])}" for k in CONTROLLERS if k != "tsc")
            + f"; with ±{100 * s['param_spread']:g} % plant parameters "
            + ", ".join(f"{unc[k]['n_settled']}/{s['n_params']} {k}" for k in CONTROLLERS)
            + " runs settle, worst TSC steady-state error "
            f"{_f(unc['tsc']['ss_error_max']['max'])} rad")
    if all_settle:
        verdict = ("holds: every disturbed and every perturbed TSC run settles into the 2 % "
                   "band and stays there")
    else:
        verdict = "does not hold in every run: some TSC runs never settle into the 2 % band"
    if max(tsc_ratio) > 1:
        verdict += (", but it is not an advantage of the TSC: the best baseline ("
                    + ", ".join(sorted(bests)) + f") has {_span([1 / r for r in tsc_ratio])}× "
                    "its worst steady-state error")
    else:
        verdict += ", with a smaller worst steady-state error than every baseline"
    out.append(f"**Robustness to bounded disturbances**: {verdict}; " + "; ".join(parts) + ".")

    # 4. Bounded and smooth control.
    parts, over, vs_lqr = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        m, fs = c["tsc"]["realisation0"], c["tsc"]["full_state"]
        vs_lqr.append(c["tsc"]["sampled"]["realisation0"]["chattering_total"]
                      / c["lqr"]["sampled"]["realisation0"]["chattering_total"])
        over.append(float(np.max(m["v_peak"])) / s["v_max"])
        parts.append(
            f"{case}: peak |V| {_f(np.max(m['v_peak']), '.4g')} V with the observer, "
            f"{_f(np.max(fs['v_peak']), '.4g')} V with full state, RMS "
            f"{_f(np.sqrt(np.sum(np.square(m['v_rms']))), '.3g')} V over {s['t_final']:g} s")
    ch = [res[c_]["controllers"]["tsc"]["sampled"]["realisation0"]["chattering_total"]
          / res[c_]["controllers"]["smc"]["sampled"]["realisation0"]["chattering_total"]
          for c_ in CASES]
    verdict = ("bounded, yes" + (f", but the transient peaks at {_span(over)}× the "
                                 f"±{s['v_max']:g} V of a "
                                 "Quanser-class rig" if min(over) > 1 else "")
               + ("; smooth compared with SMC after the transient" if max(ch) < 1 / 3
                  else "; not clearly smoother than SMC")
               + (f", though {_span(vs_lqr)}× rougher than "
                  "the LQR's under the same disturbance" if min(vs_lqr) > 1 else ""))
    out.append(f"**Bounded and smooth control**: {verdict}; " + "; ".join(parts)
               + ". See the saturation study below for what these voltages mean on a rig.")
    return out


def theorem_sentences(res: dict) -> list[str]:
    out = []
    for case in CASES:
        th = res[case]["theorem1"]
        fs, ob = th["full_state"], th["observer"]
        t_fs, t_ob = fs["t_psi_below"][2], ob["t_psi_below"][2]
        out.append(
            f"{case}: with full state the bound {'holds' if t_fs <= fs['bound'] else 'fails'}"
            f" — max|ψ| < {PSI_TOLS[2]:g} from {_f(t_fs)} s against {_f(fs['bound'])} s "
            f"(derived β; {_f(fs['bound_paper_beta'])} s with the printed β, which "
            f"{'also holds' if t_fs <= fs['bound_paper_beta'] else 'fails'}); with the "
            f"observer, the bound evaluated at ψ(0) from x̂(0) = 0 is {_f(ob['bound'])} s and "
            f"the simulation reaches max|ψ| < {PSI_TOLS[2]:g} at {_f(t_ob)} s, so it "
            + ("holds" if t_ob <= ob["bound"] else "is exceeded: Theorem 1 assumes exact states"
               ", and the observer's transient is not covered by it") + ".")
    return out


def saturation_sentence(res: dict) -> str:
    s = res["settings"]
    near, far, settled = [], [], []
    for case in CASES:
        e0 = np.abs(np.asarray(s["x0"])[[0, 2]] - (np.array([1.0, 2.0]) if case == "case1"
                                                  else np.array([0.0, 1.0])))
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["saturation"]["realisation0"]
            label = (f"{name} ({case}: {_f(m['ss_error_max'])} rad, commanded peak "
                     f"{_f(m['v_cmd_peak'], '.4g')} V, {_f(100 * m['saturated_fraction'], '.2g')}"
                     " % of the time at the limit)")
            (near if m["ss_error_max"] < BAND * float(np.min(e0)) else far).append(label)
            if m["settling_time_max"] is not None and np.isfinite(m["settling_time_max"]):
                settled.append(f"{name} ({case})")
    return (f"With |V| ≤ {s['v_max']:g} V and the paper's gains, the runs that settle in the "
            f"2 % sense within {s['t_final']:g} s: " + (", ".join(settled) or "none")
            + f". Mean error over the last {s['ss_window']:g} s inside the 2 % band: "
            + (", ".join(near) or "none") + "; outside: " + (", ".join(far) or "none")
            + ". None of the laws knows the limit; the saturation table and figure show the "
            "result.")


def report(res: dict) -> str:
    s = res["settings"]
    lines = [
        "# The paper's claims against baselines",
        "",
        f"Generated by `python -m experiments.paper` (seed {s['seed']}, horizon "
        f"{s['t_final']:g} s, dt = {s['dt']:g} s, RK4, every step saved). Same plant (Table 1), "
        f"x(0) = {tuple(s['x0'])}, x̂(0) = 0, Section 4's gains, the same observer (eq. 25) and "
        f"the same {s['n_disturbances']} bounded random disturbance realisations "
        f"(|d| ≤ {s['disturbance']['bound']:g}, held {s['disturbance']['hold']:g} s) for every "
        "law; single-realisation columns use realisation 0 (the one in the figures). "
        "Definitions: `heli_jax/metrics.py`. Settling: 2 % of each channel's initial error, "
        "worst channel. Observer convergence: |x − x̂| inside 2 % of its initial value plus "
        "the floor D̄/l (rates), D̄ε_o/(lκ) (angles) that a bounded disturbance sustains in "
        "eq. (25), worst component. Steady-state error: mean |e| over the last "
        f"{s['ss_window']:g} s, worst channel. Chattering: total variation of (V_p, V_y) per "
        f"second after t = {s['t_chatter']:g} s, summed over the channels; *sampled*: "
        "the same loop with the law sampled and held at 1 kHz (`SimConfig(control=\"zoh\")`), "
        "what a digital controller applies; *continuous*: the law evaluated at every RK4 "
        "stage (the default), whose saved V is the first stage's.",
        "",
        "Baselines (`heli_jax/baselines.py`): conventional synergetic control "
        "(linear manifold, T = 0.08); first-order SMC s = ė + λe, "
        f"u = −f + r̈ − λė − k s − K sign(s), λ = k = {s['smc']['lam'][0]:g} 1/s, "
        f"K = {s['smc']['K'][0]:g} rad/s² (= D); LQR on the linearisation at rest at θ = "
        f"{s['lqr']['theta_lin']['case1']:g} (case 1) / {s['lqr']['theta_lin']['case2']:g} "
        "(case 2) plus the reference feedforward, Bryson weights Q = diag"
        f"({', '.join(_f(q) for q in s['lqr']['Q_diag'])}), R = diag"
        f"({', '.join(_f(r) for r in s['lqr']['R_diag'])}).",
        "",
    ]
    for case in CASES:
        lines += [f"## {TITLES[case]}", "", _table(res, case),
                  f"![{case}](compare_{case}.png)", ""]
    lines += ["## Claims", ""] + [f"- {c}" for c in claims(res)] + [""]
    lines += ["## Theorem 1 (eq. 14) against the simulation (TSC, d = 0)", "",
              "Bound with the derivation's β = 2^η min (1/T_i)^(q/p) (implemented) and with the "
              "printed β = 2^η min 1/T_i; simulated: the time after which max_i |ψ_i| stays "
              "below each threshold, and the 2 % settling time of the angles. With the observer, "
              "ψ uses the estimated rates, so ψ(0) (and the bound) differ.", "",
              _theorem_table(res)] + [f"- {t}" for t in theorem_sentences(res)] + [
              "", "![theorem 1](theorem1.png)", ""]
    lines += [f"## Beyond the paper: actuator saturation ±{s['v_max']:g} V (paper's gains)", "",
              _sat_table(res), saturation_sentence(res), "", "![saturation](saturation.png)", ""]
    lines += [f"## Beyond the paper: ±{100 * s['param_spread']:g} % plant parameters "
              f"({s['n_params']} samples, realisation 0)", "",
              "Every Table 1 entry but g is scaled by an independent factor in "
              f"[{1 - s['param_spread']:g}, {1 + s['param_spread']:g}]; the control laws and the "
              "observer keep Table 1 (`model_params`).", "",
              _unc_table(res), "![uncertainty](uncertainty.png)", ""]
    lines += ["![chattering](chattering.png)", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.paper",
        description="Reproduce the paper's Figures 2-11, Theorem 1 and the baseline "
                    "comparison; writes PNGs, metrics.json and comparison.md.")
    p.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the disturbance realisations and parameter samples "
                        "(default: %(default)s)")
    p.add_argument("--t-final", type=float, default=10.0,
                   help="horizon [s], a whole number of 1 ms steps (default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="short run for tests: horizon min(t-final, 3 s), 2 disturbance "
                        "realisations, 2 parameter samples, figures at 50 dpi")
    p.add_argument("--n-disturbances", type=int, default=8,
                   help="bounded random disturbance realisations per law and case "
                        "(default: %(default)s)")
    p.add_argument("--n-params", type=int, default=8,
                   help="plants sampled at +-20 %% of Table 1 (default: %(default)s)")
    p.add_argument("--v-max", type=float, default=24.0,
                   help="actuator saturation of the saturation study [V] (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or summary line")
    return p


def cli(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_cpu()  # before JAX starts: faster loops on CPU (see heli_jax/runtime.py)
    try:
        if args.n_disturbances < 1 or args.n_params < 1:
            raise ValueError("--n-disturbances and --n-params must be >= 1")
        if not (args.v_max > 0 and math.isfinite(args.v_max)):
            raise ValueError(f"--v-max must be a finite number > 0, got {args.v_max}")
        hj.SimConfig(t_final=args.t_final)  # validates the horizon
        main(out=args.out, seed=args.seed, t_final=args.t_final, quick=args.quick,
             n_disturbances=args.n_disturbances, n_params=args.n_params, v_max=args.v_max,
             progress=not args.no_progress)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
