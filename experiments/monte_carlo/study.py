"""Monte Carlo robustness study on the command line: ``python -m experiments.monte_carlo --help``.

A thin tool over :mod:`heli_jax.studies.monte_carlo`: it parses and checks the flags,
resolves the gain sets, runs the chunked study on every device (on CPU, one
host device per core by default), and writes under ``--out`` (default
``results/monte_carlo``), through :mod:`heli_jax.cli.io`:

* ``summary.json``: spec, config, statistics per gain set, worst samples,
  sensitivities, and the run's measurements (wall time, peak RSS, throughput);
* ``run.json``: the measurements alone;
* ``summary.csv`` (one row per gain set and metric), ``worst.csv`` (with the
  command that replays each sample), ``sensitivity.csv``;
* ``samples_<gains>.npz``: the per-sample scalars (N each) for later analysis;
* ``resume/``: the resumable state, rewritten after every chunk and removed once
  the outputs are written (:mod:`heli_jax.studies.mc_checkpoint`). After an interrupt
  (Ctrl-C: exit status 130) the same command with ``--resume`` continues from
  the last completed chunk, with the same results as an uninterrupted run;
* ``envelope.png``, ``histograms.png``, ``comparison.png``
  (:mod:`experiments.monte_carlo.report`).

``--replay INDEX`` re-simulates one sample alone (same flags) and writes
``replay_<INDEX>.json`` / ``.png``.

Every flag is checked, and ``--out`` made writable, before anything runs: bad
input is one line on stderr and exit status 2. JAX's backend starts only after
the flags are parsed, so that ``--host-devices`` can set ``XLA_FLAGS`` first.
"""
from __future__ import annotations

import argparse
import io
import os
import resource
import shlex
import sys
import time

from heli_jax.cli.io import ArgumentParser  # free of JAX: --help stays instant


def _range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"range must be LO:HI, got {text!r}") from None
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m experiments.monte_carlo",
                description="Monte Carlo robustness of the TSC + NSO loop over disturbance "
                            "seeds, initial conditions and plant-parameter uncertainty, "
                            "chunked and spread over all JAX devices.")
    a = p.add_argument
    a("--n", type=int, default=4096, help="number of samples N (default 4096)")
    a("--chunk", type=int, default=4096,
      help="samples per chunk, rounded up to a multiple of 32 x the device count (padding is "
           "masked); bounds memory, not the numbers (default 4096)")
    a("--seed", type=int, default=0,
      help="base seed in [0, 2^32); sample i uses fold_in(key(seed), i) (default 0)")
    a("--case", default="tracking",
      help="scenario of heli_jax.evaluation.scenarios: tracking (reference (sin t, cos t), the paper's "
           "Case 2) or regulation (set-point (1, 2), Case 1) (default tracking)")
    a("--param-uncertainty", type=float, default=10.0, metavar="X",
      help="uniform +-X %% on each Table 1 parameter except g, 0 <= X < 100 (default 10)")
    a("--model", choices=("nominal", "true"), default="nominal",
      help="plant model of the controller and observer: nominal Table 1 (model error, default) "
           "or the sample's true parameters (matched model)")
    a("--ic", nargs=4, type=_range, default=None, metavar="LO:HI",
      help="ranges of x(0) = (theta, theta_dot, alpha, alpha_dot) [rad, rad/s], uniform; "
           "default the case's box, the paper's (2, 2, 3, 3) +- 0.5")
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
    a("--disturbance-bound", type=float, default=None,
      help="bound of the bounded-random disturbance [rad/s^2] (default: the case's, 2)")
    a("--band", type=float, default=0.05,
      help="settling band on max(|theta-theta_r|, |alpha-alpha_r|) [rad] (default 0.05)")
    a("--success-by", type=float, default=None,
      help="a sample succeeds if it is finite and settled into the band by this time [s] "
           "(default: half the horizon)")
    a("--sens-n", type=int, default=256,
      help="samples for the jax.grad sensitivity of mean ISE to PlantParams, at most N (a "
           "larger value uses all N, with a note); 0 skips it (default 256)")
    a("--sens-groups", type=int, default=4,
      help="the sensitivity samples are split into this many groups for a standard error "
           "(at most the sensitivity's sample count) (default 4)")
    a("--plots-n", type=int, default=20,
      help="trajectories kept (re-simulated) for the envelope plot (default 20)")
    a("--worst-k", type=int, default=5, help="worst samples listed per gain set (default 5)")
    a("--out", default=os.path.join("results", "monte_carlo"),
      help="output folder, created if needed (default results/monte_carlo)")
    a("--no-plots", action="store_true", help="skip the PNG figures")
    a("--no-progress", action="store_true", help="no progress bar")
    a("--resume", action="store_true",
      help="continue an interrupted study from the state in OUT/resume/ (saved after every "
           "chunk; Ctrl-C exits with status 130) instead of starting over; every flag that "
           "changes the numbers, and --chunk, must be the same (else exit 2)")
    a("--replay", type=int, default=None, metavar="INDEX",
      help="re-simulate sample INDEX alone with the same flags, print its metrics, write "
           "replay_INDEX.json/.png, and exit (worst.csv gives the full command)")
    a("--host-devices", type=int, default=None, metavar="K",
      help="K host CPU devices (sets XLA_FLAGS=--xla_force_host_platform_device_count=K "
           "before JAX starts); default: one per CPU core, except with --distributed "
           "or when XLA_FLAGS already sets the count")
    a("--distributed", action="store_true",
      help="call jax.distributed.initialize() first (multi-host: run the same command on "
           "every host; process 0 writes the outputs). Without the three flags below JAX "
           "auto-detects the cluster (SLURM, Open MPI, ...); CPU hosts use gloo collectives")
    a("--coordinator", default=None, metavar="HOST:PORT",
      help="with --distributed: address of process 0 (give all three flags or none)")
    a("--num-processes", type=int, default=None, help="with --distributed: process count")
    a("--process-id", type=int, default=None,
      help="with --distributed: this process's id, in [0, num-processes)")
    a("--init-timeout", type=float, default=120.0, metavar="S",
      help="with --distributed: give up, with a one-line message and exit status 1, if not "
           "every process has met the coordinator within S seconds (default 120)")
    return p


def tuned_gains_path(case: str, v_max: float | None = None) -> str:
    """Where ``python -m tuning.optimize`` writes its gains for ``case`` (and ``v_max``)."""
    suffix = "" if v_max is None else f"_vmax{v_max:g}"
    return os.path.join("results", "tuning", f"{case}{suffix}", "gains.json")


def _resolve_gains(entries, case, v_max, notes):
    """[(name, entry, Gains)] from the --gains entries; 'tuned' is skipped if missing."""
    import heli_jax as hj
    result, seen = [], set()
    for entry in entries:
        if entry == "paper":
            name, gains = "paper", hj.paper_gains()
        elif entry == "tuned":
            path = tuned_gains_path(case, v_max)
            if not os.path.exists(path):
                notes.append(f"note: no tuned gains at {path}; skipping 'tuned' "
                             f"(run the tuner for case {case!r} first)")
                continue
            name, gains = "tuned", hj.io.load_gains(path)
        else:
            name = os.path.splitext(os.path.basename(entry))[0]
            gains = hj.io.load_gains(entry)
        if name in seen:
            continue
        seen.add(name)
        result.append((name, entry, gains))
    return result


def replay_command(spec, config, index: int, gains_entry: str) -> str:
    """The command that re-simulates sample ``index`` of this study alone.

    It names every flag that changes the sample (N, seed, case, parameter
    uncertainty, model, x(0) box, disturbance bound) or the loop (horizon,
    step, integrator, saturation), and the gain set, with the values in full
    precision, so that it replays the same sample whatever the defaults.
    """
    flags = ["--replay", index, "--gains", gains_entry, "--n", spec.n, "--seed", spec.seed,
             "--case", spec.case, "--param-uncertainty", repr(spec.param_uncertainty),
             "--model", spec.model, "--ic",
             *(f"{lo!r}:{hi!r}" for lo, hi in zip(spec.ic_low, spec.ic_high)),
             "--disturbance-bound", repr(spec.disturbance_bound),
             "--t-final", repr(config.t_final), "--dt", repr(config.dt),
             "--integrator", config.integrator]
    if config.v_max is not None:
        flags += ["--v-max", repr(float(config.v_max))]
    return "python -m experiments.monte_carlo " + " ".join(shlex.quote(str(f)) for f in flags)


def spec_and_config(args):
    """The :class:`~heli_jax.studies.monte_carlo.MCSpec` and :class:`~heli_jax.SimConfig` the flags name.

    Raises:
      ValueError: from their validation, naming the field.
    """
    import heli_jax as hj
    from heli_jax.studies import monte_carlo as mc
    scenario = hj.scenarios.get(args.case)
    ic = args.ic or list(zip(scenario.ic_low, scenario.ic_high))
    spec = mc.MCSpec(n=args.n, seed=args.seed, case=args.case,
                     param_uncertainty=args.param_uncertainty,
                     ic_low=tuple(lo for lo, _ in ic), ic_high=tuple(hi for _, hi in ic),
                     disturbance_bound=args.disturbance_bound, band=args.band,
                     success_by=args.success_by, model=args.model)
    config = hj.SimConfig(t_final=args.t_final, dt=args.dt, v_max=args.v_max,
                          integrator=args.integrator)
    return spec, config


def _check_flags(parser, args) -> None:
    """Every check that needs no JAX; a one-line error and exit 2 on the first failure."""
    for name in ("chunk", "sens_groups"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("sens_n", "plots_n", "worst_k"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not 0 < args.init_timeout < 1e6:   # nan fails too
        parser.error(f"--init-timeout must be a number of seconds in (0, 1e6), "
                     f"got {args.init_timeout}")
    if args.host_devices is not None and args.host_devices < 1:
        parser.error(f"--host-devices must be >= 1, got {args.host_devices}")
    given = [f for f in ("coordinator", "num_processes", "process_id")
             if getattr(args, f) is not None]
    if given and not args.distributed:
        parser.error(f"--{given[0].replace('_', '-')} needs --distributed")


def _write_npz(path, arrays) -> None:
    import numpy as np
    from heli_jax.cli import io as hio
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    hio.atomic_write_bytes(path, buf.getvalue())


def _remove_if_empty(path) -> None:
    try:
        path.rmdir()
    except OSError:  # absent, or holds other files
        pass


def _replay(args, spec, config, gain_sets, out) -> int:
    import numpy as np
    import heli_jax as hj
    from heli_jax.studies import monte_carlo as mc
    from experiments.monte_carlo import report as rep
    index = args.replay
    d, x0, params = mc.sample_one(spec, index)
    report = {"index": index, "seed": spec.seed, "case": spec.case, "spec": spec.to_dict(),
              "x0": np.asarray(x0).tolist(),
              "params": {f: float(v) for f, v in zip(hj.PlantParams._fields, params)},
              "gains": {}}
    traces = {}
    for name, _, gains in gain_sets:
        traj = mc.replay(gains, spec, index, config)
        m = traj.metrics
        row = {f: float(v) for f, v in zip(m._fields, m)}
        row["v_rms"] = float(hj.metrics.rms_voltage(m.effort, config.t_final))  # per channel
        row["diverged_at"] = int(traj.diverged_at)
        report["gains"][name] = row
        traces[name] = traj
        print(f"replay {index} [{name}]: " + ", ".join(f"{k}={v:.6g}" for k, v in row.items()))
    hj.io.write_json(os.path.join(out, f"replay_{index}.json"), report)
    if not args.no_plots:
        rep.replay_plot(os.path.join(out, f"replay_{index}.png"), traces,
                        f"replay of sample {index} (seed {spec.seed}, {spec.case})")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_flags(parser, args)
    if (args.host_devices is None and not args.distributed
            and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", "")
            and "jax" not in sys.modules):
        # one device per core: each runs its own slice of a chunk, in parallel
        args.host_devices = os.cpu_count() or 1
    if args.host_devices is not None:
        if "jax" in sys.modules:
            parser.error("--host-devices must be given before JAX is imported")
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = (flags + " --xla_force_host_platform_device_count="
                                   f"{args.host_devices}").strip()

    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    # Importing heli_jax starts no backend: that happens at the first computation.
    import heli_jax as hj
    from heli_jax.studies import dispatch

    try:
        hj.scenarios.check_seed(args.seed, "--seed")  # the one seed policy
        if args.distributed:
            dispatch.check_distributed(args.coordinator, args.num_processes, args.process_id,
                                       args.init_timeout)
        # The processes of one distributed run share the folder: each locks its own part.
        part = (args.process_id if args.process_id is not None else os.getpid())
        out = hj.io.prepare_output_dir(args.out, part=part if args.distributed else None)
        spec, config = spec_and_config(args)
        if args.replay is not None and not 0 <= args.replay < spec.n:
            raise ValueError(f"--replay index must lie in [0, N={spec.n}), got {args.replay}")
    except (ValueError, OSError) as err:
        parser.error(str(err))
    if args.distributed:
        dispatch.initialize(args.coordinator, args.num_processes, args.process_id,
                            args.init_timeout)
    import jax
    notes = []
    try:
        gain_sets = _resolve_gains(args.gains or ["paper", "tuned"], args.case, args.v_max,
                                   notes)
    except (ValueError, OSError) as err:
        parser.error(str(err))
    lead = jax.process_index() == 0
    sens_n = min(args.sens_n, spec.n)
    sens_groups = min(args.sens_groups, max(sens_n, 1))
    if sens_n < args.sens_n:
        notes.append(f"note: --sens-n {args.sens_n} > N={spec.n}: the sensitivity uses all "
                     f"{sens_n} samples" + (f" in {sens_groups} groups"
                                            if sens_groups < args.sens_groups else ""))
    for line in notes:
        if lead:
            print(line, file=sys.stderr)
    if not gain_sets:
        parser.error("no gain set to evaluate")
    if args.replay is not None:
        return _replay(args, spec, config, gain_sets, out)
    try:
        return _study(parser, args, spec, config, gain_sets, out, sens_n, sens_groups, lead)
    except KeyboardInterrupt:
        sys.stderr.write(f"interrupted: the state after the last completed chunk is in "
                         f"{out / 'resume'}; rerun the same command with --resume\n")
        return 130


def _study(parser, args, spec, config, gain_sets, out, sens_n, sens_groups, lead) -> int:
    import jax
    from heli_jax.studies import dispatch
    from heli_jax.studies import mc_checkpoint

    mesh = dispatch.make_mesh()
    # The sensitivity's few samples run on one device per process: each device
    # compiles the gradient program for itself, which costs more than it saves.
    sens_mesh = dispatch.make_mesh([next(d for d in jax.devices() if d.process_index == p)
                                    for p in range(jax.process_count())])
    devices = [str(d) for d in jax.devices()]
    if lead:
        print(f"{spec.n} samples x {len(gain_sets)} gain set(s), horizon {config.t_final} s, "
              f"{len(devices)} device(s): {jax.devices()[0].platform}", file=sys.stderr)
    t_start = time.perf_counter()
    studies, summary, worst_rows, sens_rows, run, checkpoints = {}, {}, [], [], {}, []
    # every process keeps its own state (each holds all the gathered results), so a
    # distributed run resumes without a shared file system
    suffix = f".p{jax.process_index()}" if jax.process_count() > 1 else ""
    for name, entry, gains in gain_sets:
        ckpt = mc_checkpoint.Checkpoint(out / "resume", name + suffix, resume=args.resume)
        checkpoints.append(ckpt)
        st, s, run[name], worst = _evaluate_gain_set(parser, args, spec, config, out, name,
                                                     entry, gains, mesh, ckpt, lead)
        studies[name] = (st, gains)
        worst_rows += worst
        if sens_n > 0:
            sens_rows += _sensitivity(args, spec, config, name, gains, sens_mesh, sens_n,
                                      sens_groups, s)
        s["gains"] = gains.to_dict()
        summary[name] = s
        if lead:
            print(f"[{name}] ISE mean {s['ise']['mean']:.4g} median {s['ise']['median']:.4g} "
                  f"P95 {s['ise']['p95']:.4g} worst {s['ise']['worst']:.4g}; success "
                  f"{s['success_rate']:.1%}; diverged {s['n_diverged']}; "
                  f"{run[name]['wall_s']:.1f} s", file=sys.stderr)
    total = time.perf_counter() - t_start
    if lead:
        _write_outputs(out, args, spec, config, studies, summary, worst_rows, sens_rows, run,
                       devices, total)
    for ckpt in checkpoints:  # the outputs now hold everything the state did
        ckpt.remove()
    _remove_if_empty(out / "resume")
    return 0


def _evaluate_gain_set(parser, args, spec, config, out, name, entry, gains, mesh, ckpt, lead):
    """One gain set's study: ``(Study, its summary, its run measurements, its worst rows)``."""
    from tqdm import tqdm
    from heli_jax.studies import mc_checkpoint
    from heli_jax.studies import monte_carlo as mc
    from experiments.monte_carlo import report as rep

    cpu0 = time.process_time()
    bar = tqdm(total=spec.n, desc=f"{name}", unit="sample", disable=args.no_progress
               or not lead, file=sys.stderr)
    try:
        st = mc.evaluate(gains, spec, config, chunk=args.chunk, mesh=mesh,
                         progress=bar.update, checkpoint=ckpt)
    except mc_checkpoint.ResumeMismatch as err:
        bar.close()
        parser.error(f"--resume: {err}; rerun without --resume to start over")
    bar.close()
    if args.resume and lead and ckpt.resumed_from is None:
        print(f"note: [{name}] no saved state in {out / 'resume'}; started from the first "
              "chunk", file=sys.stderr)
    cpu_s = time.process_time() - cpu0
    s = rep.summarize(st.stats)
    s["worst_samples"] = rep.worst_samples(st.stats, args.worst_k)
    worst_rows = []
    for row in s["worst_samples"]:
        row["replay"] = replay_command(spec, config, row["index"], entry)
        worst_rows.append({"gains": name, "seed": spec.seed, **row})
    steady = st.chunk_s[1:]
    n_steady = spec.n - min(st.chunk, spec.n)
    run = {
        "wall_s": st.wall_s, "cpu_s": cpu_s, "first_chunk_s": st.chunk_s[0],
        "n_chunks": len(st.chunk_s), "resumed_at_chunk": st.first_chunk,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "chunk": st.chunk, "samples_per_s": spec.n / st.wall_s,
        "steps_per_s": spec.n * config.n_steps / st.wall_s,
        "steady_steps_per_s": (n_steady * config.n_steps / sum(steady)) if steady
        else None}
    return st, s, run, worst_rows


def _sensitivity(args, spec, config, name, gains, sens_mesh, sens_n, sens_groups, s):
    """The gain set's sensitivity, into its summary ``s``; returns its ``sensitivity.csv`` rows."""
    import heli_jax as hj
    from heli_jax.studies import monte_carlo as mc
    t0 = time.perf_counter()
    sens = mc.sensitivity(gains, spec, config, n=sens_n, groups=sens_groups, mesh=sens_mesh)
    sens["wall_s"] = time.perf_counter() - t0
    sens["n_requested"] = args.sens_n
    s["sensitivity"] = sens
    return [{"gains": name, "param": f, **{k: sens[f][k] for k in ("grad", "stderr",
                                                                    "elasticity")},
             "mean_ise": sens["mean_ise"], "n": sens["n"], "groups": sens["groups"]}
            for f in hj.PlantParams._fields]


def _write_outputs(out, args, spec, config, studies, summary, worst_rows, sens_rows, run,
                   devices, total) -> None:
    """The lead process's files: the summaries, the tables, the samples and the plots."""
    import jax
    import heli_jax as hj
    from experiments.monte_carlo import report as rep
    hj.io.write_csv(out / "summary.csv", rep.summary_rows(summary), rep.SUMMARY_FIELDS)
    hj.io.write_csv(out / "worst.csv", worst_rows,
                    ["gains", "index", "seed", *rep.TABLE_FIELDS, "diverged", "left_range",
                     "success", "replay"])
    if sens_rows:
        hj.io.write_csv(out / "sensitivity.csv", sens_rows,
                        ["gains", "param", "grad", "stderr", "elasticity", "mean_ise", "n",
                         "groups"])
    for name, (st, _) in studies.items():
        _write_npz(out / f"samples_{name}.npz", st.stats._asdict())
    if not args.no_plots:
        rep.envelope_plot(out / "envelope.png", studies, spec, config, args.plots_n)
        rep.histogram_plot(out / "histograms.png", studies)
        rep.comparison_plot(out / "comparison.png", summary)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    measurements = {
        "total_wall_s": total, "peak_rss_mb": peak_mb, "devices": devices,
        "n_devices": len(devices), "process_count": jax.process_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "per_gains": run,
        "command": " ".join(sys.argv)}
    doc = {"spec": spec.to_dict(), "success_time_s": spec.success_time(config),
           "config": {"t_final": config.t_final, "dt": config.dt, "v_max": config.v_max,
                      "integrator": config.integrator, "n_steps": config.n_steps},
           "labels": rep.LABELS, "units": rep.UNITS, "definitions": rep.DEFINITIONS,
           "results": summary, "run": measurements}
    hj.io.write_json(out / "summary.json", doc)
    hj.io.write_json(out / "run.json", measurements)
    print(f"wrote {out}/ (summary.json, run.json, summary.csv, worst.csv"
          f"{', sensitivity.csv' if sens_rows else ''}, samples_*.npz"
          f"{', envelope.png, histograms.png, comparison.png' if not args.no_plots else ''}); "
          f"{total:.1f} s, peak RSS {peak_mb:.0f} MB", file=sys.stderr)
