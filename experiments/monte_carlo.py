"""Monte Carlo robustness study: ``python -m experiments.monte_carlo --help``.

A thin tool over :mod:`heli_jax.monte_carlo`: it parses flags, resolves gain
sets, runs the chunked study on every device (on CPU, one host device per core
by default), and writes JSON/CSV/NPZ and PNG figures
under ``--out`` (default ``results/monte_carlo``):

* ``summary.json``: spec, config, statistics per gain set, worst samples,
  sensitivities, and the run's measurements (wall time, peak RSS, throughput);
* ``summary.csv`` (one row per gain set and metric), ``worst.csv``,
  ``sensitivity.csv``;
* ``samples_<gains>.npz``: the per-sample scalars (N each) for later analysis;
* ``envelope.png``, ``histograms.png``, ``comparison.png``.

``--replay INDEX`` re-simulates one sample alone (same flags) and writes
``replay_<INDEX>.json`` / ``.png``.

JAX is imported only after the flags are parsed, so that ``--host-devices``
can set ``XLA_FLAGS`` first.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import resource
import sys
import time

CASES = ("tracking", "regulation")
DEFAULT_IC = ("1.5:2.5", "1.5:2.5", "2.5:3.5", "2.5:3.5")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"range must be LO:HI, got {text!r}") from None
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m experiments.monte_carlo",
                description="Monte Carlo robustness of the TSC + NSO loop over disturbance "
                            "seeds, initial conditions and plant-parameter uncertainty, "
                            "chunked and spread over all JAX devices.")
    a = p.add_argument
    a("--n", type=int, default=4096, help="number of samples N (default 4096)")
    a("--chunk", type=int, default=4096,
      help="samples per chunk, rounded up to a multiple of 32 x the device count (padding is "
           "masked); bounds memory, not the numbers (default 4096)")
    a("--seed", type=int, default=0,
      help="base seed; sample i uses fold_in(key(seed), i) (default 0)")
    a("--case", choices=CASES, default="tracking",
      help="tracking: reference (sin t, cos t) (paper Case 2); regulation: set-point (1, 2) "
           "(Case 1) (default tracking)")
    a("--param-uncertainty", type=float, default=10.0, metavar="X",
      help="uniform +-X %% on each Table 1 parameter except g, 0 <= X < 100 (default 10)")
    a("--model", choices=("nominal", "true"), default="nominal",
      help="plant model of the controller and observer: nominal Table 1 (model error, default) "
           "or the sample's true parameters (matched model)")
    a("--ic", nargs=4, type=_range, default=[_range(s) for s in DEFAULT_IC], metavar="LO:HI",
      help="ranges of x(0) = (theta, theta_dot, alpha, alpha_dot) [rad, rad/s], uniform; "
           "default the paper's (2, 2, 3, 3) +- 0.5: " + " ".join(DEFAULT_IC))
    a("--gains", action="append", default=None, metavar="paper|tuned|PATH.json",
      help="gain set to evaluate, repeatable (default: paper and tuned). 'tuned' reads "
           "results/tuning/<case>/gains.json (<case>_vmax<V> with --v-max), as written by "
           "python -m tuning.optimize, and is skipped with a message if it is missing; "
           "a PATH is a JSON with keys T, kappa, l, D")
    a("--t-final", type=float, default=10.0, help="horizon [s] (default 10)")
    a("--dt", type=float, default=1e-3, help="integration step [s] (default 1e-3)")
    a("--integrator", choices=("rk4", "euler"), default="rk4",
      help="fixed-step integrator (default rk4)")
    a("--v-max", type=float, default=None,
      help="actuator saturation |V| <= V_MAX [V] (default: none, as in the paper)")
    a("--disturbance-bound", type=float, default=2.0,
      help="bound of the bounded-random disturbance [rad/s^2] (default 2)")
    a("--band", type=float, default=0.05,
      help="settling band on max(|theta-theta_r|, |alpha-alpha_r|) [rad] (default 0.05)")
    a("--success-by", type=float, default=None,
      help="a sample succeeds if it is finite and settled into the band by this time [s] "
           "(default: half the horizon)")
    a("--sens-n", type=int, default=256,
      help="samples for the jax.grad sensitivity of mean ISE to PlantParams; 0 skips it "
           "(default 256)")
    a("--sens-groups", type=int, default=4,
      help="the sensitivity sub-batch is split into this many groups for a standard error "
           "(default 4)")
    a("--plots-n", type=int, default=20,
      help="trajectories kept (re-simulated) for the envelope plot (default 20)")
    a("--worst-k", type=int, default=5, help="worst samples listed per gain set (default 5)")
    a("--out", default=os.path.join("results", "monte_carlo"),
      help="output folder (default results/monte_carlo)")
    a("--no-plots", action="store_true", help="skip the PNG figures")
    a("--no-progress", action="store_true", help="no progress bar")
    a("--replay", type=int, default=None, metavar="INDEX",
      help="re-simulate sample INDEX alone with the same flags, print its metrics, write "
           "replay_INDEX.json/.png, and exit")
    a("--host-devices", type=int, default=None, metavar="K",
      help="K host CPU devices (sets XLA_FLAGS=--xla_force_host_platform_device_count=K "
           "before JAX is imported); default: one per CPU core, except with --distributed "
           "or when XLA_FLAGS already sets the count")
    a("--distributed", action="store_true",
      help="call jax.distributed.initialize() first (multi-host: run the same command on "
           "every host; process 0 writes the outputs). Without the three flags below JAX "
           "auto-detects the cluster (SLURM, Open MPI, ...); CPU hosts use gloo collectives")
    a("--coordinator", default=None, metavar="HOST:PORT",
      help="with --distributed: address of process 0 (else auto-detected)")
    a("--num-processes", type=int, default=None, help="with --distributed: process count")
    a("--process-id", type=int, default=None, help="with --distributed: this process's id")
    return p


def tuned_gains_path(case: str, v_max: float | None = None) -> str:
    """Where ``python -m tuning.optimize`` writes its gains for ``case`` (and ``v_max``)."""
    suffix = "" if v_max is None else f"_vmax{v_max:g}"
    return os.path.join("results", "tuning", f"{case}{suffix}", "gains.json")


def _resolve_gains(names, case, v_max, mc, out_lines):
    """[(name, Gains)] from the --gains entries; 'tuned' is skipped if missing."""
    import heli_jax as hj
    result, seen = [], set()
    for entry in names:
        if entry == "paper":
            name, gains = "paper", hj.paper_gains()
        elif entry == "tuned":
            path = tuned_gains_path(case, v_max)
            if not os.path.exists(path):
                out_lines.append(f"note: no tuned gains at {path}; skipping 'tuned' "
                                 f"(run the tuner for case {case!r} first)")
                continue
            name, gains = "tuned", hj.io.load_gains(path)
        else:
            name = os.path.splitext(os.path.basename(entry))[0]
            gains = hj.io.load_gains(entry)
        if name in seen:
            continue
        seen.add(name)
        result.append((name, gains))
    return result


def _jsonable(obj):
    """Strict JSON: non-finite floats become null (as in tuning.io; counts say why)."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "dtype") and getattr(obj, "shape", None) == ():  # NumPy scalars
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _write_csv(path, rows, fields):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in fields})


def _plots(out, studies, spec, config, mc, hj, plots_n):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ref = mc.reference_for(spec.case)
    names = list(studies)
    colours = dict(zip(names, ["C0", "C3", "C2", "C1", "C4", "C5"]))

    # Envelopes: median and 5-95 % of theta(t), alpha(t), with the reference.
    fig, axes = plt.subplots(2, len(names), figsize=(5.5 * len(names), 6), squeeze=False,
                             sharex=True)
    for col, name in enumerate(names):
        st, gains = studies[name]
        q = mc.envelope_quantiles(st, spec)
        t = st.env_t
        r = np.stack([np.asarray(ref(tt)[0]) for tt in t])
        trajs = mc.trajectories(gains, spec, range(min(plots_n, spec.n)), config) \
            if plots_n > 0 else None
        for row, (ch, label) in enumerate(((0, r"$\theta$"), (1, r"$\alpha$"))):
            ax = axes[row, col]
            if trajs is not None:
                ax.plot(trajs.t, trajs.x[:, 2 * ch], color="0.6", lw=0.4, alpha=0.6)
            ax.fill_between(t, q[0, :, ch], q[2, :, ch], color=colours[name], alpha=0.3,
                            label="5-95 %")
            ax.plot(t, q[1, :, ch], color=colours[name], label="median")
            ax.plot(t, r[:, ch], "k--", lw=1, label="reference")
            if t[-1] > 3.0:  # zoom on the transient, where the band is wide
                zoom = ax.inset_axes([0.42, 0.08, 0.33, 0.38])
                keep = t <= 2.0
                if trajs is not None:
                    kt = trajs.t <= 2.0
                    zoom.plot(trajs.t[kt], trajs.x[kt, 2 * ch], color="0.6", lw=0.4, alpha=0.6)
                zoom.fill_between(t[keep], q[0, keep, ch], q[2, keep, ch], color=colours[name],
                                  alpha=0.3)
                zoom.plot(t[keep], q[1, keep, ch], color=colours[name])
                zoom.plot(t[keep], r[keep, ch], "k--", lw=1)
                zoom.set_title("first 2 s", fontsize=7)
                zoom.tick_params(labelsize=6)
            ax.set_ylabel(label + " [rad]")
            if row == 0:
                ax.set_title(f"{name} gains, N={spec.n}")
            if row == 1:
                ax.set_xlabel("t [s]")
            ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "envelope.png"), dpi=120)
    plt.close(fig)

    # Histograms, gain sets overlaid (the paper-vs-tuned comparison of distributions).
    fields = ("ise", "settling_time", "ss_error", "v_peak", "v_rms", "obs_err")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for ax, f in zip(axes.flat, fields):
        vals = {n: getattr(studies[n][0].stats, f) for n in names}
        fin = np.concatenate([v[np.isfinite(v)] for v in vals.values()])
        if fin.size == 0:
            ax.set_title(f"{f}: no finite values")
            continue
        logx = f in ("ise", "v_peak", "v_rms", "obs_err", "ss_error") and fin.min() > 0
        if f == "settling_time":  # saved every 0.01 s: align the bins to that grid
            width = 0.01 * max(1, math.ceil((fin.max() - fin.min()) / 0.6))
            bins = np.arange(fin.min() - width / 2, fin.max() + width, width)
        elif logx and fin.max() > fin.min():
            bins = np.geomspace(fin.min(), fin.max() * 1.0001, 60)
        else:
            bins = 60
        for n, v in vals.items():
            v = v[np.isfinite(v)]
            ax.hist(v, bins=bins, histtype="step", color=colours[n], label=f"{n} "
                    f"({np.mean(np.isfinite(getattr(studies[n][0].stats, f))):.0%} finite)")
        if logx:
            ax.set_xscale("log")
        ax.set_title(f"{f} [{mc.STAT_UNITS[f]}]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "histograms.png"), dpi=120)
    plt.close(fig)

    # Comparison: median and P95 of each metric, and success rate, per gain set.
    fig, axes = plt.subplots(1, len(fields) + 1, figsize=(2.2 * (len(fields) + 1), 3.4))
    for ax, f in zip(axes, fields):
        for k, n in enumerate(names):
            row = mc.summarize(studies[n][0].stats)[f]
            for dx, key, alpha in ((-0.2, "median", 1.0), (0.2, "p95", 0.45)):
                v = row[key]
                ax.bar(k + dx, v if math.isfinite(v) else 0.0, 0.4, color=colours[n],
                       alpha=alpha, label=("median" if key == "median" else "P95")
                       if k == 0 else None)
                if not math.isfinite(v):  # e.g. never settled: say so, draw nothing
                    ax.text(k + dx, 0, "inf", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(names)), names)
        ax.set_title(f, fontsize=9)
    for k, n in enumerate(names):
        axes[-1].bar(k, mc.summarize(studies[n][0].stats)["success_rate"], color=colours[n])
    axes[-1].set_xticks(range(len(names)), names)
    axes[-1].set_ylim(0, 1)
    axes[-1].set_title("success rate", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "comparison.png"), dpi=120)
    plt.close(fig)


def _replay(args, spec, config, gain_sets, mc, hj):
    import numpy as np
    index = args.replay
    d, x0, params = mc.sample_one(spec, index)
    report = {"index": index, "seed": spec.seed, "case": spec.case,
              "x0": np.asarray(x0).tolist(),
              "params": {f: float(v) for f, v in zip(hj.PlantParams._fields, params)},
              "gains": {}}
    traces = {}
    for name, gains in gain_sets:
        traj = mc.replay(gains, spec, index, config)
        m = traj.metrics
        report["gains"][name] = {f: float(v) for f, v in zip(m._fields, m)}
        report["gains"][name]["diverged_at"] = int(traj.diverged_at)
        traces[name] = traj
        print(f"replay {index} [{name}]: " + ", ".join(f"{k}={v:.6g}" for k, v in
                                                       report["gains"][name].items()))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"replay_{index}.json"), "w") as fh:
        json.dump(_jsonable(report), fh, indent=2, allow_nan=False)
    if not args.no_plots:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        for name, tr in traces.items():
            t, x, r, V = map(np.asarray, (tr.t, tr.x, tr.ref, tr.V))
            axes[0].plot(t, x[:, 0], label=f"theta {name}")
            axes[1].plot(t, x[:, 2], label=f"alpha {name}")
            axes[2].plot(t, V[:, 0], lw=0.7, label=f"V_p {name}")
            axes[2].plot(t, V[:, 1], lw=0.7, label=f"V_y {name}")
        axes[0].plot(t, r[:, 0], "k--", lw=1, label="reference")
        axes[1].plot(t, r[:, 1], "k--", lw=1, label="reference")
        for ax, lab in zip(axes, ("theta [rad]", "alpha [rad]", "V [V]")):
            ax.set_ylabel(lab)
            ax.legend(fontsize=7)
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(f"replay of sample {index} (seed {spec.seed}, {spec.case})")
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, f"replay_{index}.png"), dpi=120)
        plt.close(fig)
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.host_devices is None and not args.distributed
            and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", "")
            and "jax" not in sys.modules):
        # one device per core: each runs its own slice of a chunk, in parallel
        args.host_devices = os.cpu_count() or 1
    if args.host_devices is not None:
        if args.host_devices < 1:
            parser.error(f"--host-devices must be >= 1, got {args.host_devices}")
        if "jax" in sys.modules:
            parser.error("--host-devices must be given before JAX is imported")
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = (flags + " --xla_force_host_platform_device_count="
                                   f"{args.host_devices}").strip()
    for name in ("chunk", "sens_groups"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("sens_n", "plots_n", "worst_k"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")

    from heli_jax.runtime import configure_cpu
    configure_cpu()  # before JAX starts: faster loops on CPU (see heli_jax/runtime.py)
    import jax
    if args.distributed:
        # Cross-process collectives on CPU need gloo; GPU/TPU backends ignore this.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes,
                                   process_id=args.process_id)
    import numpy as np
    import heli_jax as hj
    from heli_jax import monte_carlo as mc

    ic = args.ic
    try:
        spec = mc.MCSpec(n=args.n, seed=args.seed, case=args.case,
                         param_uncertainty=args.param_uncertainty,
                         ic_low=tuple(lo for lo, _ in ic), ic_high=tuple(hi for _, hi in ic),
                         disturbance_bound=args.disturbance_bound, band=args.band,
                         success_by=args.success_by, model=args.model)
        config = hj.SimConfig(t_final=args.t_final, dt=args.dt, v_max=args.v_max,
                              integrator=args.integrator)
        if args.replay is not None and not 0 <= args.replay < spec.n:
            raise ValueError(f"--replay index must lie in [0, N={spec.n}), got {args.replay}")
        notes = []
        gain_sets = _resolve_gains(args.gains or ["paper", "tuned"], args.case, args.v_max,
                                   mc, notes)
    except (ValueError, OSError) as err:
        parser.error(str(err))
    lead = jax.process_index() == 0
    for line in notes:
        if lead:
            print(line, file=sys.stderr)
    if not gain_sets:
        parser.error("no gain set to evaluate")
    if args.replay is not None:
        return _replay(args, spec, config, gain_sets, mc, hj)

    from tqdm import tqdm
    mesh = mc.make_mesh()
    # The sensitivity's few samples run on one device per process: each device
    # compiles the gradient program for itself, which costs more than it saves.
    sens_mesh = mc.make_mesh([next(d for d in jax.devices() if d.process_index == p)
                              for p in range(jax.process_count())])
    devices = [str(d) for d in jax.devices()]
    if lead:
        print(f"{spec.n} samples x {len(gain_sets)} gain set(s), horizon {config.t_final} s, "
              f"{len(devices)} device(s): {jax.devices()[0].platform}", file=sys.stderr)
    t_start = time.perf_counter()
    studies, summary, worst_rows, sens_rows, run = {}, {}, [], [], {}
    for name, gains in gain_sets:
        cpu0 = time.process_time()
        bar = tqdm(total=spec.n, desc=f"{name}", unit="sample", disable=args.no_progress
                   or not lead, file=sys.stderr)
        st = mc.evaluate(gains, spec, config, chunk=args.chunk, mesh=mesh, progress=bar.update)
        bar.close()
        cpu_s = time.process_time() - cpu0
        studies[name] = (st, gains)
        s = mc.summarize(st.stats)
        s["worst_samples"] = mc.worst_samples(st.stats, spec, args.worst_k)
        for row in s["worst_samples"]:
            worst_rows.append({"gains": name, **row,
                               "replay": f"--replay {row['index']} --seed {spec.seed}"})
        steady = st.chunk_s[1:]
        n_steady = spec.n - min(st.chunk, spec.n)
        run[name] = {
            "wall_s": st.wall_s, "cpu_s": cpu_s, "first_chunk_s": st.chunk_s[0],
            "n_chunks": len(st.chunk_s),
            "chunk": st.chunk, "samples_per_s": spec.n / st.wall_s,
            "steps_per_s": spec.n * config.n_steps / st.wall_s,
            "steady_steps_per_s": (n_steady * config.n_steps / sum(steady)) if steady
            else None}
        if args.sens_n > 0:
            t0 = time.perf_counter()
            sens = mc.sensitivity(gains, spec, config, n=args.sens_n, groups=args.sens_groups,
                                  mesh=sens_mesh)
            sens["wall_s"] = time.perf_counter() - t0
            s["sensitivity"] = sens
            for f in hj.PlantParams._fields:
                sens_rows.append({"gains": name, "param": f, **{k: sens[f][k] for k in
                                                                ("grad", "stderr",
                                                                 "elasticity")},
                                  "mean_ise": sens["mean_ise"], "n": sens["n"]})
        s["gains"] = gains.to_dict()
        summary[name] = s
        if lead:
            print(f"[{name}] ISE mean {s['ise']['mean']:.4g} median {s['ise']['median']:.4g} "
                  f"P95 {s['ise']['p95']:.4g} worst {s['ise']['worst']:.4g}; success "
                  f"{s['success_rate']:.1%}; diverged {s['n_diverged']}; "
                  f"{run[name]['wall_s']:.1f} s", file=sys.stderr)
    total = time.perf_counter() - t_start
    if not lead:
        return 0

    out = args.out
    os.makedirs(out, exist_ok=True)
    rows = []
    for name, s in summary.items():
        for f in mc.STAT_FIELDS:
            rows.append({"gains": name, "metric": f, "unit": mc.STAT_UNITS[f], **s[f]})
        rows.append({"gains": name, "metric": "success_rate", "mean": s["success_rate"]})
    _write_csv(os.path.join(out, "summary.csv"), rows,
               ["gains", "metric", "unit", "mean", "median", "p95", "worst", "worst_index",
                "n_nonfinite"])
    wf = ["gains", "index", "seed", *mc.STAT_FIELDS, "diverged", "success", "replay"]
    _write_csv(os.path.join(out, "worst.csv"), worst_rows, wf)
    if sens_rows:
        _write_csv(os.path.join(out, "sensitivity.csv"), sens_rows,
                   ["gains", "param", "grad", "stderr", "elasticity", "mean_ise", "n"])
    for name, (st, _) in studies.items():
        np.savez_compressed(os.path.join(out, f"samples_{name}.npz"), **st.stats._asdict())
    if not args.no_plots:
        _plots(out, studies, spec, config, mc, hj, args.plots_n)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    measurements = {
        "total_wall_s": total, "peak_rss_mb": peak_mb, "devices": devices,
        "n_devices": len(devices), "process_count": jax.process_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "per_gains": run,
        "command": " ".join(sys.argv)}
    doc = {"spec": spec.to_dict(), "success_time_s": spec.success_time(config),
           "config": {"t_final": config.t_final, "dt": config.dt, "v_max": config.v_max,
                      "integrator": config.integrator,
                      "n_steps": config.n_steps},
           "definitions": {
               "ise": "online int (theta-theta_r)^2 + (alpha-alpha_r)^2 dt over the horizon",
               "settling_time": "first saved time (every 0.01 s) after which |e_theta| and "
                                "|e_alpha| <= band to the end; inf if never "
                                "(heli_jax.metrics.settling_time, scale=1)",
               "ss_error": "mean |e| over the final 20 % of the horizon, worse channel "
                           "(heli_jax.metrics.steady_state_error)",
               "v_peak": "peak commanded max(|V_p|, |V_y|)",
               "v_rms": "heli_jax.metrics.rms_voltage: sqrt(int |V|^2 dt / (2 t_final)), RMS per channel [V]",
               "obs_err": "int |x - x_hat|^2 dt",
               "success": "finite and settled by success_time_s",
               "mean": "over finite values; median/p95/worst count non-finite as +inf",
               "null": "a non-finite value (inf: never settled, or diverged); see "
                       "n_nonfinite"},
           "results": summary, "run": measurements}
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(_jsonable(doc), fh, indent=2, allow_nan=False)
    with open(os.path.join(out, "run.json"), "w") as fh:
        json.dump(_jsonable(measurements), fh, indent=2, allow_nan=False)
    print(f"wrote {out}/ (summary.json, summary.csv, worst.csv"
          f"{', sensitivity.csv' if sens_rows else ''}, samples_*.npz"
          f"{', envelope.png, histograms.png, comparison.png' if not args.no_plots else ''}); "
          f"{total:.1f} s, peak RSS {peak_mb:.0f} MB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
