"""The rig study: the paper's, the tuned and the lab's controllers on a real rig's digital loop.

    python -m experiments.rig                            # quanser_2dof -> results/rig/quanser_2dof/
    python -m experiments.rig --rig-file my_rig.toml     # your rig -> results/rig/<its name>/
    python -m experiments.rig --benchmark                # results/rig/sampled_benchmark.json

For each rig case of :mod:`heli_jax.evaluation.scenarios` (``rig-tracking``,
``rig-regulation``) and each controller -- the paper's gains (TSC + NSO),
the tuned gains (``<tuned-dir>/<case>/gains.json``, written by
``python -m tuning.optimize --rig ...``; left out, with a note, when missing)
and the lab's LQR+I (:func:`heli_jax.laws.lqr_i.lqr_i` on the rig's parameters) --
on the rig's loop (:meth:`heli_jax.Rig.config`: voltage limits, pitch range,
the sampled loop at the rig's rate), with the encoders on and off, it
simulates one test set: ``--n-test`` samples of the scenario's sampler
(:func:`heli_jax.evaluation.scenarios.sample_keys` of ``key(--seed)``: x(0) in the case's
box, a bounded random disturbance; the observer starts from the first encoder
reading, :meth:`heli_jax.evaluation.scenarios.Scenario.observer_start`), the same samples
for every controller. It writes under ``--out`` (through :mod:`heli_jax.cli.io`,
atomically):

* ``report.md`` -- the tables, the ISE lower bound and the targets;
* ``results.json`` -- every number; ``table.csv`` (one row per case,
  controller and encoder setting), ``monte_carlo.csv``;
* ``trajectories_<case>.png`` -- theta, alpha against the reference and the
  delivered voltages against the limits, sample 0, encoders on.

The ISE lower bound of the voltage-limited start is :mod:`experiments.rig.bound`.
The Monte Carlo of the tuned gains and of LQR+I is the project's engine,
:func:`heli_jax.studies.monte_carlo.evaluate`, on the rig's loop: ``--mc-n`` samples
(sample ``i`` shares its x(0) and disturbance with test sample ``i``; every rig
parameter but g is scaled by ``1 + 0.1 u``), the controllers on the nominal
rig model. Definitions of every column are in
:mod:`experiments.rig.report`.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from tuning.options import RIG_DEFAULTS

CONTROLLERS = ("paper", "tuned", "lqr_i")
MC_CONTROLLERS = ("tuned", "lqr_i")
SETTLE_BAND = 0.02      # [rad] absolute band of the settling time (the tuner's)
MC_UNCERTAINTY = 10.0   # [%] on every rig parameter but g
# [s] the tuner's training window on a rig case: the RMS |V| over it is what
# ``--v-budget`` compares with (heli_jax.evaluation.cost).
BUDGET_WINDOW = RIG_DEFAULTS["horizon"]
BENCH_BATCH, BENCH_T = 256, 2.0


def tuned_path(tuned_dir: str | os.PathLike, case: str) -> Path:
    """Where ``python -m tuning.optimize --rig ... --case CASE`` writes its gains."""
    return Path(tuned_dir) / case / "gains.json"


def windows(t_final: float) -> tuple[float, float]:
    """``(t_start, ss_window)``: where the RMS error, the chattering index and the bound's
    window start/end, and the final window of the steady-state error [s]."""
    return min(2.0, 0.5 * t_final), min(2.0, 0.2 * t_final)


def test_set(case: str, n: int, seed: int, config):
    """``(x0 (n, 4), disturbance, x_hat0 (n, 4))`` of the test set of ``case`` (seed ``seed``)."""
    import jax
    import heli_jax as hj
    return hj.scenarios.sample_set(case, n, jax.random.key(seed), config)


def controllers(rig, tuned_dir, notes: list) -> dict:
    """``{name: (gains, law or None for the TSC, case -> gains)}``; tuned per case."""
    import heli_jax as hj
    from heli_jax.evaluation.scenarios import RIG_CASES
    out = {"paper": {c: (hj.paper_gains(), None) for c in RIG_CASES}}
    tuned = {}
    for c in RIG_CASES:
        p = tuned_path(tuned_dir, c)
        if p.is_file():
            tuned[c] = (hj.io.load_gains(p), None)
        else:
            notes.append(f"no tuned gains at {p}: the tuned column of {c} is left out "
                         f"(run python -m tuning.optimize --rig {rig.name} --case {c})")
    if tuned:
        out["tuned"] = tuned
    # The lab controller ignores the TSC gains; the paper's pass the loop's checks.
    law = hj.lqr_i.lqr_i(rig.params)
    out["lqr_i"] = {c: (hj.paper_gains(), law) for c in RIG_CASES}
    return out


def simulate(gains, law, case, x0, dist, x_hat0, rig, config):
    """One controller on the test set: a NumPy :class:`heli_jax.Trajectory` (leading batch)."""
    import jax
    import numpy as np
    import heli_jax as hj
    from ..paper.setup import reference
    tr = hj.simulate_batch(gains, reference(case), x0, x_hat0=x_hat0, disturbance=dist,
                           params=rig.params, config=config, controller=law)
    tr = jax.tree_util.tree_map(np.asarray, tr)
    return tr


def summarise(tr, rig, config, encoders: bool) -> dict:
    """The per-sample numbers of one run (NumPy arrays (B,) or (B, 2)) and their summary."""
    import numpy as np
    from heli_jax.evaluation import metrics as hm
    t_start, ss_win = windows(config.t_final)
    t = tr.t                                                      # (B, n): a batch
    e = hm.tracking_error(tr)                                     # (B, n, 2)
    e = np.where(np.isfinite(e), e, np.inf)
    V = tr.V
    m = tr.metrics
    step = np.asarray(rig.encoder_step if (encoders and rig.encoder_step) else (np.nan,) * 2)
    ise_after = hm.ise(t, e, t_start).sum(axis=-1)
    settle = np.max(hm.settling_time(t, e, band=SETTLE_BAND, scale=1.0), axis=-1)
    ss = hm.steady_state_error(t, e, ss_win)                      # (B, 2)
    rms_e = hm.rms(t, e, t_start)                                 # (B, 2)
    early = t[0] <= t_start + 1e-9
    per = dict(
        ise=np.asarray(m.ise), ise_transient=hm.ise(t, e).sum(axis=-1) - ise_after,
        rms_error=rms_e, settling_time=settle, ss_error=ss, ss_error_max=ss.max(axis=-1),
        ss_counts_max=np.max(ss / step, axis=-1) if encoders and rig.encoder_step else None,
        v_rms=hm.rms_abs(t, V), v_peak=hm.peak_abs(t, V),
        v_rms_after=hm.rms_abs(t, V, t_start), effort=np.asarray(m.effort),
        rms_voltage=hm.rms_voltage(np.asarray(m.effort), config.t_final),
        sat_fraction=np.asarray(m.sat_time) / config.t_final,
        **hm.chattering_family(t, V, t_start), failed=np.asarray(tr.failed),
        left_range=np.asarray(tr.left_range), diverged=np.asarray(tr.diverged),
        rate_max=np.stack([np.max(np.abs(tr.x[:, early, 1]), axis=1),
                           np.max(np.abs(tr.x[:, early, 3]), axis=1)], axis=-1))
    ok = ~per["failed"]
    pooled = lambda a: (np.sqrt(np.mean(a[ok] ** 2, axis=0)) if ok.any()
                        else np.full(a.shape[1:], np.nan))
    mean = lambda a: float(np.mean(a[ok])) if ok.any() else float("nan")
    finite_settle = settle[ok & np.isfinite(settle)]
    rms_pc = pooled(rms_e)
    s = dict(
        encoders=encoders, n=int(len(ok)), failed=int(per["failed"].sum()),
        left_range=int(per["left_range"].sum()), diverged=int(per["diverged"].sum()),
        ise=mean(per["ise"]), ise_median=float(np.median(per["ise"][ok])) if ok.any() else None,
        ise_transient=mean(per["ise_transient"]),
        rms_error=rms_pc.tolist(), rms_error_total=float(np.sqrt(np.sum(rms_pc ** 2))),
        quantisation_floor=(step / math.sqrt(12)).tolist() if encoders and rig.encoder_step
        else [0.0, 0.0],
        settling_time=float(np.mean(finite_settle)) if finite_settle.size else float("inf"),
        settled_fraction=float(np.mean(np.isfinite(settle) & ok)),
        ss_error=np.mean(ss[ok], axis=0).tolist() if ok.any() else None,
        ss_error_max=mean(per["ss_error_max"]),
        ss_error_worst=float(np.max(per["ss_error_max"][ok])) if ok.any() else None,
        v_rms=pooled(per["v_rms"]).tolist(),
        # The delivered voltage's split at the end of the window: int V_p^2 + V_y^2 dt
        # over [t_start, t_f] (from the saved grid) and over [0, t_start] (the rest of
        # the online effort) [V^2 s], means over the samples.
        v_rms_after=pooled(per["v_rms_after"]).tolist(),
        rms_voltage_budget_window=float(np.sqrt(np.mean(
            V[ok][:, t[0] < BUDGET_WINDOW - 1e-9] ** 2))) if ok.any() else None,
        energy_after=mean(np.sum(per["v_rms_after"] ** 2, axis=-1) * (config.t_final - t_start)),
        energy_transient=mean(per["effort"] - np.sum(per["v_rms_after"] ** 2, axis=-1)
                              * (config.t_final - t_start)),
        # The same split per channel (p, y), both parts from the saved grid [V^2 s].
        energy_transient_channels=(np.mean(per["v_rms"][ok] ** 2 * config.t_final
                                           - per["v_rms_after"][ok] ** 2
                                           * (config.t_final - t_start), axis=0).tolist()
                                   if ok.any() else None),
        energy_after_channels=(np.mean(per["v_rms_after"][ok] ** 2, axis=0)
                               * (config.t_final - t_start)).tolist() if ok.any() else None,
        rms_voltage=float(np.sqrt(np.mean(per["rms_voltage"][ok] ** 2))) if ok.any() else None,
        v_peak=np.max(per["v_peak"], axis=0).tolist(),
        sat_fraction=mean(per["sat_fraction"]),
        chattering=np.mean(per["chattering"][ok], axis=0).tolist() if ok.any() else None,
        slew_rms=pooled(per["slew_rms"]).tolist(),
        high_band_share=(np.mean(per["high_band_share"][ok], axis=0).tolist() if ok.any()
                         else None))
    if per["ss_counts_max"] is not None:
        s["ss_counts_max"] = mean(per["ss_counts_max"])
        s["ss_counts_worst"] = float(np.max(per["ss_counts_max"][ok])) if ok.any() else None
    return {"per_sample": per, "summary": s}


def add_bound(case_runs: dict, x0, case, rig, config) -> dict:
    """The ISE lower bound of ``case`` (one for every run of it) and each run's distance to it.

    With it, the voltage that exact tracking of the reference takes after the
    window (:func:`experiments.rig.bound.tracking_voltage`).
    """
    import numpy as np
    from ..paper.setup import reference
    from .bound import ise_lower_bound, tracking_voltage
    import heli_jax as hj
    t_start, _ = windows(config.t_final)
    rates = np.max([r["per_sample"]["rate_max"].max(axis=0) for r in case_runs.values()],
                   axis=0) * 1.01
    sc = hj.scenarios.get(case)
    b = ise_lower_bound(np.asarray(x0), reference(case), rig.params, rig.v_max, sc.dist_bound,
                        rig.pitch_range, W=float(rates[0]), Omega=float(rates[1]),
                        window=t_start)
    for run in case_runs.values():
        per, s = run["per_sample"], run["summary"]
        ok = ~per["failed"]
        s["bound_ratio"] = (float(np.mean(per["ise_transient"][ok]) / np.mean(b["total"][ok]))
                            if ok.any() else None)
        s["bound_holds"] = bool(np.all(per["ise_transient"][ok] >= b["total"][ok]))
    tracking = tracking_voltage(reference(case), rig.params, t_start, config.t_final, config.dt)
    return {"window_s": t_start, "W": float(rates[0]), "Omega": float(rates[1]),
            "tracking_voltage": tracking,
            "mean": float(np.mean(b["total"])), "mean_per_channel":
            np.mean(b["per_channel"], axis=0).tolist(), "push": b["push"]}


def monte_carlo(case, name, gains, law, n, seed, rig, config) -> dict:
    """``n`` samples of the +-10 % study of one controller, by the Monte Carlo engine.

    The engine's sampler and statistics (:mod:`heli_jax.studies.mc_spec`): the rig's
    plant as the nominal one (``MCSpec.plant``), the controllers on that
    nominal model, the scenario's observer start, pitch-range exits failures.
    """
    import numpy as np
    from heli_jax.studies import monte_carlo as mc
    spec = mc.MCSpec(n=n, seed=seed, case=case, param_uncertainty=MC_UNCERTAINTY,
                     plant=tuple(rig.params))
    st = mc.evaluate(gains, spec, config, chunk=min(n, 512), controller=law)
    s = st.stats
    failed = np.asarray(s.diverged) | np.asarray(s.left_range)
    ok = ~failed
    q = lambda a, p: float(np.percentile(np.asarray(a)[ok], p)) if ok.any() else None
    mean = lambda a: float(np.mean(np.asarray(a)[ok])) if ok.any() else None
    return dict(controller=name, case=case, n=n, failed=int(failed.sum()),
                ise_mean=mean(s.ise), ise_median=q(s.ise, 50), ise_p95=q(s.ise, 95),
                ise_worst=q(s.ise, 100), ss_error_mean=mean(s.ss_error),
                ss_error_p95=q(s.ss_error, 95),
                rms_voltage=float(np.sqrt(np.mean(np.asarray(s.v_rms)[ok] ** 2)))
                if ok.any() else None,
                wall_s=st.wall_s, first_chunk_s=st.chunk_s[0],
                param_uncertainty=MC_UNCERTAINTY)


def benchmark(rig, seed: int = 0, repeats: int = 3) -> dict:
    """Forward throughput of the rig's sampled loop against the continuous loop, same batch.

    Both: :data:`BENCH_BATCH` samples of ``rig-tracking``'s test set, ``BENCH_T``
    seconds, dt = 1 ms, the paper's gains, the rig's plant and voltage limits,
    endpoints saved only. Continuous: ``control="continuous"`` (the law at every
    RK4 stage). Sampled: :meth:`heli_jax.Rig.config` (the law once per control
    period, encoders, pitch range). Timed by :mod:`experiments.benchmark.timing`
    (compile apart, best of ``repeats``).
    """
    import jax.numpy as jnp
    import heli_jax as hj
    from ..benchmark.timing import best_time, compile_fn
    from ..paper.setup import reference
    n = int(round(BENCH_T / hj.SimConfig().dt))
    base = hj.SimConfig(t_final=BENCH_T, save_every=n)
    configs = {"continuous": base.replace(v_max=rig.v_max), "sampled": rig.config(base)}
    rows = {}
    for name, cfg in configs.items():
        x0, dist, xh0 = test_set("rig-tracking", BENCH_BATCH, seed, cfg)
        args = (hj.paper_gains(), reference("rig-tracking"), x0, jnp.asarray(xh0), dist,
                rig.params)
        fn = lambda g, r, x, xh, d, p, cfg=cfg: hj.rollout_batch(g, r, x, xh, d, p, cfg).metrics
        compiled, c_s = compile_fn(fn, *args)
        wall = best_time(compiled, *args, repeats=repeats)
        rows[name] = dict(config=repr(cfg), compile_s=c_s, wall_s=wall,
                          steps_per_s=BENCH_BATCH * cfg.n_steps / wall)
    ratio = rows["sampled"]["steps_per_s"] / rows["continuous"]["steps_per_s"]
    return dict(rig=rig.name, batch=BENCH_BATCH, t_final=BENCH_T, dt=base.dt,
                load_average=os.getloadavg(),
                definition="forward rollout, metrics only; continuous = the law at every RK4 "
                           "stage (the default loop), sampled = the rig's loop",
                control_rate_hz=rig.control_rate, repeats=repeats, rows=rows,
                throughput_ratio_sampled_over_continuous=ratio,
                slowdown_percent=100.0 * (1.0 / ratio - 1.0))


def main(rig=None, out=None, n_test: int = 128, seed: int = 0, mc_n: int = 500,
         t_final: float | None = None, tuned_dir=None, plots: bool = True,
         progress: bool = True) -> dict:
    """Run the study and write every file; returns the ``results.json`` dict."""
    from tqdm import tqdm
    import heli_jax as hj
    from heli_jax.cli.io import atomic_write_bytes, prepare_output_dir, write_csv, write_json
    from heli_jax.evaluation.scenarios import RIG_CASES
    from . import report as rep
    rig = hj.get_rig("quanser_2dof") if rig is None else rig
    out = prepare_output_dir(Path("results") / "rig" / rig.name if out is None else out)
    tuned_dir = Path("results") / "rig" / rig.name if tuned_dir is None else tuned_dir
    t_final = 10.0 if t_final is None else t_final      # the rig cases' horizon
    base = hj.SimConfig(t_final=t_final, save_every=1)  # every step: the chattering index
    configs = {True: rig.config(base, encoders=True), False: rig.config(base, encoders=False)}
    notes: list = []
    laws = controllers(rig, tuned_dir, notes)
    for line in notes:
        print(f"note: {line}", file=sys.stderr)
    t0 = time.perf_counter()
    n_runs = sum(len(v) for v in laws.values()) * 2
    n_mc = sum(len(laws[c]) for c in MC_CONTROLLERS if c in laws) if mc_n else 0
    bar = tqdm(total=n_runs + n_mc, desc="rig study", disable=not progress, file=sys.stderr)
    res: dict = {"cases": {}}
    trajs: dict = {}
    for case in RIG_CASES:
        runs, trajs[case] = {}, {}
        x0 = None
        for name, per_case in laws.items():
            if case not in per_case:
                continue
            gains, law = per_case[case]
            for enc, cfg in configs.items():
                x0, dist, xh0 = test_set(case, n_test, seed, cfg)
                bar.set_postfix_str(f"{case} {name} enc={'on' if enc else 'off'}")
                tr = simulate(gains, law, case, x0, dist, xh0, rig, cfg)
                runs[(name, enc)] = summarise(tr, rig, cfg, enc)
                if enc:
                    trajs[case][name] = tr
                bar.update()
        bound = add_bound(runs, x0, case, rig, configs[True])
        res["cases"][case] = {
            "title": hj.scenarios.get(case).title, "bound": bound,
            "controllers": {name: {("encoders_on" if enc else "encoders_off"): r["summary"]
                                   for (n2, enc), r in runs.items() if n2 == name}
                            for name in laws if case in laws[name]}}
    t_sim = time.perf_counter() - t0
    mc_rows = []
    if mc_n:
        for name in MC_CONTROLLERS:
            for case, (gains, law) in laws.get(name, {}).items():
                bar.set_postfix_str(f"Monte Carlo {case} {name}")
                mc_rows.append(monte_carlo(case, name, gains, law, mc_n, seed, rig,
                                           configs[True]))
                bar.update()
    bar.close()
    res["monte_carlo"] = mc_rows
    res["targets"] = rep.targets(res)
    res["settings"] = dict(
        rig=rig.to_dict(), n_test=n_test, seed=seed, mc_n=mc_n, t_final=t_final, dt=base.dt,
        configs={("encoders_on" if k else "encoders_off"): repr(v) for k, v in configs.items()},
        settle_band=SETTLE_BAND, windows=dict(zip(("t_start", "ss_window"), windows(t_final))),
        tuned_gains={c: str(tuned_path(tuned_dir, c)) for c in RIG_CASES},
        lqr_i={k: getattr(laws["lqr_i"][RIG_CASES[0]][1], k).tolist()
               for k in ("K", "K_i", "omega", "zeta", "i_limit")},
        notes=notes, simulate_s=t_sim, total_s=time.perf_counter() - t0,
        command=" ".join(["python -m experiments.rig", *sys.argv[1:]]))
    if plots:
        res["settings"]["figures"] = rep.plots(out, trajs, rig, dpi=50 if n_test < 8 else 110)
    write_json(out / "results.json", res)
    write_csv(out / "table.csv", rep.table_rows(res), rep.TABLE_FIELDS)
    write_csv(out / "monte_carlo.csv", mc_rows, rep.MC_FIELDS)
    atomic_write_bytes(out / "report.md", rep.report(res).encode())
    if progress:
        print(f"wrote report.md, results.json, table.csv, monte_carlo.csv"
              f"{', figures' if plots else ''} to {out} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
    return res


def _parser():
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.rig",
                       description="The paper's gains, the tuned gains and the lab's LQR+I on "
                                   "a rig's loop (limits, encoders, control rate): tables, "
                                   "an ISE lower bound, plots and a +-10 % Monte Carlo.")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rig", default=None, help="a rig preset (default quanser_2dof)")
    g.add_argument("--rig-file", default=None, metavar="F",
                   help="a rig file (.toml or .json, the format of docs/rigs.md)")
    p.add_argument("--out", default=None,
                   help="output folder (default results/rig/<rig name>; with --benchmark "
                        "results/rig)")
    p.add_argument("--tuned-dir", default=None,
                   help="where the tuner's <case>/gains.json are (default results/rig/<rig>)")
    p.add_argument("--n-test", type=int, default=128,
                   help="test-set samples per case (default %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the test set and the Monte Carlo, in [0, 2^32) "
                        "(default %(default)s)")
    p.add_argument("--mc-n", type=int, default=500,
                   help="Monte Carlo samples per case and controller, 0 skips it "
                        "(default %(default)s)")
    p.add_argument("--t-final", type=float, default=None,
                   help="horizon [s] (default the rig cases' 10 s; shorter for tests)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--benchmark", action="store_true",
                   help="only time the sampled loop against the continuous one (batch 256, "
                        "2 s) and write sampled_benchmark.json")
    return p


OUTPUTS = ("results.json", "table.csv", "monte_carlo.csv", "report.md", "sampled_benchmark.json")


def cli(argv=None) -> int:
    args = _parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    import heli_jax as hj
    try:
        rig = hj.load_rig(args.rig_file) if args.rig_file else hj.get_rig(args.rig or
                                                                           "quanser_2dof")
        hj.scenarios.check_seed(args.seed, "--seed")
        if args.n_test < 1 or args.mc_n < 0:
            raise ValueError(f"--n-test must be >= 1 and --mc-n >= 0, got {args.n_test}, "
                             f"{args.mc_n}")
        if rig.terms:       # the study simulates rig.params, eq. (1)
            raise ValueError(f"rig {rig.name} has Aero plant terms that this study leaves "
                             "out; its comparison is python -m experiments.rig.aero")
        if rig.v_max is None or rig.pitch_range is None:
            raise ValueError(f"rig {rig.name} has no voltage limits or pitch range: the rig "
                             "study needs both")
        if args.t_final is not None:
            hj.SimConfig(t_final=args.t_final)          # validates the horizon
        rig.config(hj.SimConfig())                      # the rate fits dt
        default_out = Path("results") / "rig" / ("" if args.benchmark else rig.name)
        out = hj.io.prepare_output_dir(default_out if args.out is None else args.out,
                                       writes=OUTPUTS, reads=(args.rig_file,))
    except (ValueError, OSError) as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    try:
        if args.benchmark:
            b = benchmark(rig, args.seed)
            hj.io.write_json(out / "sampled_benchmark.json", b)
            ratio = b["throughput_ratio_sampled_over_continuous"]
            print(f"sampled / continuous throughput: {ratio:.3f}"
                  f" ({b['rows']['sampled']['steps_per_s']:.3g} vs "
                  f"{b['rows']['continuous']['steps_per_s']:.3g} steps/s); wrote "
                  f"{out / 'sampled_benchmark.json'}")
            return 0
        main(rig=rig, out=out, n_test=args.n_test, seed=args.seed, mc_n=args.mc_n,
             t_final=args.t_final, tuned_dir=args.tuned_dir, plots=not args.no_plots,
             progress=not args.no_progress)
    except ValueError as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (exit 130): the output folder keeps its previous results; rerun "
              "the same command", file=sys.stderr)
        return 130
    return 0

