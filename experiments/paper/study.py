"""Simulate the paper's Figures 2-11 and its claims against baselines, and write the results.

    python -m experiments.paper                  # everything, into results/paper/
    python -m experiments.paper --quick --out /tmp/p   # 3 s horizon, small batches

Writes under ``--out``:

* ``fig02_regulation_pitch.png`` ... ``fig11_tracking_voltages.png`` -- the
  paper's ten figures (TSC + NSO, Section 4's gains, x(0) = (2, 2, 3, 3),
  x_hat(0) = 0, bounded random disturbance |d| <= 2, one realisation);
* ``compare_regulation.png``, ``compare_tracking.png``, ``chattering.png``,
  ``theorem1.png``, ``saturation.png``, ``uncertainty.png`` -- baseline
  overlays and the studies beyond the paper (:mod:`experiments.paper.figures`);
* ``metrics.json`` -- every number, per case and controller
  (definitions in :mod:`heli_jax.evaluation.metrics`);
* ``comparison.md`` -- the tables and one sentence per claim, generated from
  the same numbers (:mod:`experiments.paper.report`).

The cases are :mod:`heli_jax.evaluation.scenarios`' ``"regulation"`` (the paper's Case 1)
and ``"tracking"`` (its Case 2); the setup is in :mod:`experiments.paper.setup`.

Design of the comparison. Four laws -- the TSC, conventional synergetic control
(:func:`heli_jax.synergetic_control`, same T), first-order SMC with sign and
an LQR (:mod:`heli_jax.laws.baselines`) -- each run with the same observer (eq. 25,
x_hat(0) = 0), initial state, plant and disturbance realisations. Per law, one
batch (laid out last, the layout :func:`heli_jax.sim.rollout` is fastest in) holds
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

The law is chosen by a traced index (:func:`heli_jax.laws.baselines.switch`), so
the four laws share one compile per configuration. The regulation set-point
(1, 2) is passed as a zero-amplitude :class:`~heli_jax.sim.references.Sinusoid`
with offset (1, 2) (:func:`experiments.paper.setup.reference`) -- the same
values ``r = (1, 2)``, ``r' = r'' = 0`` exactly (a test checks it) -- so that
both cases share the batch. Two smaller batches repeat
``dist_0`` and ``zero`` with actuator saturation ``SimConfig(v_max=--v-max)``
and with the law sampled and held at 1 kHz (``SimConfig(control="zoh")``),
for the chattering index.
"""
from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import heli_jax as hj
from heli_jax.laws import baselines
from heli_jax.evaluation import metrics
from heli_jax.cli.io import atomic_write_bytes, prepare_output_dir, write_json
from heli_jax.cli.runtime import configure

from .report import report
from .setup import (
    BAND, CASES, CONTROLLERS, D_BAR, DIST_HOLD, LQR_THETA, PARAM_SPREAD, PSI_TOLS, TITLES, X0,
    laws, reference, sample_params, windows)


def _stack(trees):
    """Stack pytrees of arrays along a new *last* axis (the batch-last layout of
    :func:`heli_jax.sim.rollout`), in NumPy."""
    return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a], axis=-1),
                                  *trees)


def disturbance_values(key: Any, bound: float, config) -> np.ndarray:
    """The per-step values (n_steps, 2) of ``bounded_random(key, bound)``.

    Read through the library's own ``Disturbance.table``/``at``, so a member
    sees exactly the realisation :func:`heli_jax.simulate` would draw.
    """
    spec = hj.disturbances.bounded_random(key, bound, hold=DIST_HOLD)
    knots, hold_steps = spec.table(config.n_steps, config.dt)
    return np.asarray(spec.at(knots, hold_steps, jnp.arange(config.n_steps)))


@functools.partial(jax.jit, static_argnames="config")
def _simulate_batch(index, gains, x0, refs, x_hat0, dist, params, laws_, *, config):
    """Law ``index`` (into :data:`CONTROLLERS`; traced, so one compile serves all four)
    on a batch laid out last, with the law and the observer built on Table 1."""
    ctl = baselines.switch(index, laws_)
    # Table 1 laid out like the batch's own ``params``, so that in the members whose
    # plant is Table 1 the observer computes exactly what the plant computes.
    model = hj.PlantParams(*(jnp.broadcast_to(jnp.asarray(v, jnp.result_type(p)), jnp.shape(p))
                             for v, p in zip(hj.PlantParams(), params)))
    return hj.rollout(gains, refs, x0, x_hat0, dist, params, config, ctl, model_params=model)


def _members(n_dist: int, n_params: int, keys, plants, x0, full: bool):
    """Names and inputs of the batch of one law (per case, see the module doc)."""
    nominal = hj.PlantParams()
    zero_x = np.zeros(4)
    rows = []  # (name, key, bound, x_hat0, params)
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


def _member(traj: hj.Trajectory, b: int) -> hj.Trajectory:
    """Member ``b`` of a batch-last NumPy trajectory."""
    f = {k: getattr(traj, k)[..., b] for k in ("x", "x_hat", "V", "ref", "psi", "d")}
    return hj.Trajectory(t=traj.t, metrics=hj.Metrics(*(m[b] for m in traj.metrics)),
                         diverged_at=traj.diverged_at[b], **f)


def simulate_all(gains, x0, keys, plants, config, n_dist, n_params, full=True, progress=None):
    """Every law on every member of both cases, as one batch per law.

    With ``full=False`` only the members ``dist_0`` and ``zero``. The
    disturbances enter as per-step arrays (:func:`disturbance_values`) with
    the batch last, the layout :func:`heli_jax.sim.rollout` is fastest in.

    Returns ``(trajs, mets)``: ``trajs[law][case][member]`` a NumPy
    :class:`~heli_jax.Trajectory`, ``mets[law][case][member]`` its metrics dict.
    """
    rows = [(case,) + row for case in CASES
            for row in _members(n_dist, n_params, keys, plants, x0, full)]
    refs = _stack([reference(r[0]) for r in rows])
    values = np.stack([disturbance_values(r[2], r[3], config) for r in rows], axis=-1)
    dist = hj.disturbances.Disturbance(bound=np.array([[r[3]] * 2 for r in rows]).T,
                                       values=values, kind="array")
    x_hat0 = np.stack([r[4] for r in rows], axis=-1).astype(np.float32)
    x0b = np.broadcast_to(np.asarray(x0, np.float32)[:, None], x_hat0.shape)
    params = _stack([r[5] for r in rows])
    laws_ = _stack([laws(r[0]) for r in rows])
    floor = np.stack([observer_floor(gains, config, r[3]) for r in rows], axis=-1)
    t_chatter, ss_window = windows(config.t_final)
    trajs, mets = {}, {}
    for i, name in enumerate(CONTROLLERS):
        traj = _simulate_batch(jnp.int32(i), gains, x0b, refs, x_hat0, dist, params, laws_,
                               config=config)
        traj = jax.tree_util.tree_map(np.asarray, traj)
        m = metrics.trajectory_metrics(traj, band=BAND, ss_window=ss_window,
                                       t_chatter=t_chatter, obs_floor=floor,
                                       f_band=metrics.HIGH_BAND_HZ)
        trajs[name], mets[name] = {c: {} for c in CASES}, {c: {} for c in CASES}
        for b, r in enumerate(rows):
            tr = _member(traj, b)
            mb = {k: v[..., b] for k, v in m.items()}
            mb["ss_error_max"] = float(np.max(mb["steady_state_error"]))
            mb["diverged"] = bool(tr.diverged_at >= 0)
            mb["v_cmd_peak"] = float(tr.metrics.v_peak)  # commanded, before saturation
            mb["rms_voltage"] = float(metrics.rms_voltage(tr.metrics.effort, config.t_final))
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


def settings(seed: int, gains, config, plants: list, n_disturbances: int,
             v_max: float) -> dict:
    """The ``settings`` block of ``metrics.json``: everything a rerun needs to know."""
    t_chatter, ss_window = windows(config.t_final)
    return dict(
        seed=seed, t_final=config.t_final, dt=config.dt, save_every=config.save_every,
        integrator=config.integrator, eps_c=config.eps_c, eps_o=config.eps_o,
        p=config.p, q=config.q, gains={k: np.asarray(v).tolist() for k, v in
                                       gains._asdict().items()},
        x0=list(X0), x_hat0=[0.0] * 4, disturbance=dict(kind="bounded_random", bound=D_BAR,
                                                        hold=DIST_HOLD),
        n_disturbances=n_disturbances, n_params=len(plants), param_spread=PARAM_SPREAD,
        v_max=v_max, band=BAND, ss_window=ss_window, t_chatter=t_chatter,
        high_band_hz=metrics.HIGH_BAND_HZ,
        smc={k: np.asarray(v).tolist() for k, v in laws(CASES[0])[2].args[0]._asdict().items()},
        lqr=dict(Q_diag=np.diag(baselines.BRYSON_Q).tolist(),
                 R_diag=np.diag(baselines.BRYSON_R).tolist(), theta_lin=LQR_THETA,
                 K={c: np.asarray(laws(c)[3].args[0].K).tolist() for c in CASES}),
        params=[p._asdict() for p in plants])


def main(out: str = "results/paper", seed: int = 0, t_final: float = 10.0,
         quick: bool = False, n_disturbances: int = 8, n_params: int = 8,
         v_max: float = 24.0, progress: bool = True) -> dict:
    """Run everything and write the files; returns the ``metrics.json`` dict."""
    from tqdm import tqdm

    from . import figures as paper_figures
    if quick:
        t_final, n_disturbances, n_params = min(t_final, 3.0), 2, 2
    out = prepare_output_dir(out)
    t_start = time.perf_counter()
    gains = hj.paper_gains()
    x0 = np.asarray(X0)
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
    res["settings"] = settings(seed, gains, config, plants, n_disturbances, v_max)
    t_sim = time.perf_counter() - t_start

    figs = paper_figures.make_all(out, trajs, sat_trajs, zoh_trajs, res, v_max=v_max,
                                  dpi=50 if quick else paper_figures.DPI)
    res["settings"]["figures"] = figs
    write_json(out / "metrics.json", res)
    atomic_write_bytes(out / "comparison.md", report(res).encode())
    if progress:
        print(f"simulated in {t_sim:.1f} s, total {time.perf_counter() - t_start:.1f} s; "
              f"wrote {len(figs)} figures, metrics.json, comparison.md to {out}")
    return res


# --------------------------------------------------------------------------- CLI

def _parser() -> argparse.ArgumentParser:
    p = hj.io.ArgumentParser(
        prog="python -m experiments.paper",
        description="Reproduce the paper's Figures 2-11, Theorem 1 and the baseline "
                    "comparison; writes PNGs, metrics.json and comparison.md.")
    p.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the disturbance realisations and parameter samples, an "
                        "integer in [0, 2^32) (default: %(default)s)")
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
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    try:
        hj.scenarios.check_seed(args.seed, "--seed")
        if args.n_disturbances < 1 or args.n_params < 1:
            raise ValueError("--n-disturbances and --n-params must be >= 1")
        if not (args.v_max > 0 and math.isfinite(args.v_max)):
            raise ValueError(f"--v-max must be a finite number > 0, got {args.v_max}")
        hj.SimConfig(t_final=args.t_final)  # validates the horizon
        prepare_output_dir(args.out)         # before any simulation
        main(out=args.out, seed=args.seed, t_final=args.t_final, quick=args.quick,
             n_disturbances=args.n_disturbances, n_params=args.n_params, v_max=args.v_max,
             progress=not args.no_progress)
    except (ValueError, OSError) as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    return 0

