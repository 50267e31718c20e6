"""The tuner race against the dimension: CMA-ES and Adam on a TSC whose T_i are scheduled over pitch.

    python -m experiments.race.dimension --out results/race/dimension
    python -m experiments.race.dimension --knots 1,4,16 --budget 45 --seeds 3

The tuned law is :class:`tuning.scheduled.ScheduledTSC`: ``K`` knots of
``log T`` (4 each) over the reference pitch range, plus the observer's
``log kappa`` and ``log l``: ``n = 4 K + 4`` parameters (``K = 1``: the race's
8). For each ``K`` of ``--knots`` and each method (``cmaes``: pycma, its
default population for ``n``; ``adam``: the race's Adam on the exact
reverse-mode gradient, a fresh batch per step) one worker process
(:mod:`experiments.race.dimension_worker`) compiles once and runs the seeds in
turn, each for ``--budget`` seconds of compute, on the race's cost, box,
training sampler, calibration and held-out set (computed once per case here,
:func:`experiments.race.study.calibrate`). The processes run in the order
``(K1, cmaes), (K1, adam), (K2, adam), (K2, cmaes), ...`` (the first method
alternates), so that on a shared machine neither method always runs first;
the load average is recorded before and after each process and each run.

Writes to ``--out`` (``results/race/dimension``): ``runs/K<K>_<method>.json``
as each process ends (``--resume`` reuses those made with the same settings,
so Ctrl-C loses no finished process), then ``dimension.json`` (every run's
trace and the tables), ``table.md`` and ``dimension.png``
(:mod:`experiments.race.dimension_report`).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from .dimension_worker import METHODS

BATCH = 16          # training samples per step (Adam) or per candidate (CMA-ES): the race's
SIGMA0 = 0.5        # CMA-ES's initial step in log space: the race's
CASES = ("tracking", "rig-tracking")


def build_parser() -> argparse.ArgumentParser:
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.race.dimension",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--case", default="tracking", help=f"one of {', '.join(CASES)}")
    p.add_argument("--knots", default="1,4,16",
                   help="comma-separated numbers of knots K (n = 4 K + 4 tuned parameters)")
    p.add_argument("--methods", default=",".join(METHODS),
                   help=f"comma-separated methods of {', '.join(METHODS)}")
    p.add_argument("--seeds", type=int, default=3, help="seeds per (K, method) (0 .. N-1)")
    p.add_argument("--budget", type=float, default=45.0,
                   help="compute budget of each run [s]: steps and held-out evaluations, "
                        "after its process's setup and compiles")
    p.add_argument("--eval-interval", type=float, default=None,
                   help="held-out evaluation of the candidate every this many seconds "
                        "(default: budget / 8)")
    p.add_argument("--heldout", type=int, default=None,
                   help="held-out samples (default: the tuner's, 64)")
    p.add_argument("--horizon", type=float, default=None,
                   help="training horizon [s] (default: the tuner's for the case)")
    p.add_argument("--eval-horizon", type=float, default=None,
                   help="held-out horizon [s] (default: the tuner's, 10)")
    p.add_argument("--out", default="results/race/dimension", help="output directory")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished processes in --out made with the same settings")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: rebuild dimension.json, table.md and dimension.png "
                        "from the finished runs in --out/runs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def _checked(a) -> tuple[list[int], list[str], tuple[float, float]]:
    """``(knots, methods, (lo, hi))``: the checked flags and the knots' pitch span."""
    from tuning.options import TuneOptions
    from tuning.scheduled import check_knots, pitch_span

    from .study import settings
    if a.case not in CASES:
        raise ValueError(f"unknown case {a.case!r}: choose from {', '.join(CASES)}")
    try:
        knots = [int(k) for k in a.knots.split(",") if k.strip()]
    except ValueError:
        raise ValueError(f"--knots must be comma-separated integers, got {a.knots!r}") from None
    for k in knots:
        check_knots(k)
    if not knots or len(set(knots)) != len(knots):
        raise ValueError(f"--knots must name distinct K >= 1, got {a.knots!r}")
    rig = "quanser_2dof" if a.case == "rig-tracking" else None
    horizon = TuneOptions.create(case=a.case, rig=rig, **settings(a)).horizon
    lo, hi = pitch_span(a.case, horizon)
    if max(knots) > 1 and not lo < hi:
        raise ValueError(f"case {a.case} has a constant reference pitch over the "
                         f"{horizon} s training window: only K = 1")
    methods = [m for m in a.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"unknown or missing method {', '.join(bad) or '(none)'}: methods "
                         f"are {', '.join(METHODS)}")
    if a.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {a.seeds}")
    if not a.budget > 0:
        raise ValueError(f"--budget must be > 0, got {a.budget}")
    if a.eval_interval is not None and not a.eval_interval > 0:
        raise ValueError(f"--eval-interval must be > 0, got {a.eval_interval}")
    return knots, methods, (lo, hi)


def order(knots: list[int], methods: list[str]) -> list[tuple[int, str]]:
    """The processes' order: per K every method, the first one alternating with K."""
    cells = []
    for i, k in enumerate(knots):
        ms = methods if i % 2 == 0 else methods[::-1]
        cells += [(k, m) for m in ms]
    return cells


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    a = build_parser().parse_args(argv)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir, write_json
    from .study import settings
    try:
        knots, methods, span = _checked(a)
        out = prepare_output_dir(a.out)
        from tuning.options import TuneOptions
        rig = "quanser_2dof" if a.case == "rig-tracking" else None
        TuneOptions.create(case=a.case, rig=rig, **settings(a))   # bad settings: one line
    except (ValueError, OutputError) as e:
        print(f"tuner_dimension: error: {one_line(e)}", file=sys.stderr)
        return 2
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    from tqdm.auto import tqdm
    from . import dimension_report
    from .dimension_worker import popsize
    from .study import calibrate
    (out / "runs").mkdir(exist_ok=True)
    interval = a.eval_interval if a.eval_interval is not None else a.budget / 8
    runs, interrupted = [], False
    cells = order(knots, methods)
    if a.report_only:
        runs = [r for p in sorted((out / "runs").glob("*.json"))
                if not p.name.endswith(".spec.json") for r in json.loads(p.read_text())["runs"]]
        runs = [r for r in runs if r["knots"] in knots and r["method"] in methods]
        cells = []
    bar = tqdm(total=len(cells) * a.seeds, desc="dimension", unit="run",
               disable=a.no_progress or a.report_only)
    try:
        base = calibrate(a.case, settings(a)) if cells else {}
        for k, method in cells:
            spec = {"case": a.case, "rig": rig, "method": method, "knots": k,
                    "seeds": list(range(a.seeds)), "budget_s": a.budget,
                    "eval_interval_s": interval, "batch": BATCH,
                    "popsize": popsize(k) if method == "cmaes" else None, "sigma0": SIGMA0,
                    "knot_span": list(span), "settings": settings(a), **base}
            bar.set_postfix(K=k, method=method)
            runs += _run(spec, out / "runs" / f"K{k}_{method}.json", a.resume)
            bar.update(a.seeds)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted (exit 130): the finished processes are kept in runs/; --resume "
              "continues, --report-only reports them", file=sys.stderr)
    finally:
        bar.close()
    if runs:
        runs.sort(key=lambda r: (r["knots"], methods.index(r["method"]), r["seed"]))
        command = "python -m experiments.race.dimension " + " ".join(
            sys.argv[1:] if argv is None else argv)
        if a.report_only and (out / "dimension.json").exists():   # the command that ran them
            command = json.loads((out / "dimension.json").read_text()).get("command", command)
        report = dimension_report.build(runs, {
            "case": a.case, "budget_s": a.budget, "seeds": len({r["seed"] for r in runs}),
            "seeds_requested": a.seeds, "eval_interval_s": interval, "batch": BATCH,
            "sigma0": SIGMA0, "settings": settings(a), "command": command})
        write_json(out / "dimension.json", report)
        dimension_report.write(out, report)
        print(dimension_report.summary(report))
    return 130 if interrupted else 0


def _run(spec: dict, path: Path, resume: bool) -> list[dict]:
    """One worker process, one (K, method) cell's seeds (or the saved ones with ``--resume``)."""
    from heli_jax.cli.io import to_jsonable, write_json
    if resume and path.exists():
        saved = json.loads(path.read_text())
        same = lambda x: json.dumps(to_jsonable(x), sort_keys=True)   # noqa: E731
        if same(saved.get("spec")) == same(spec):
            return saved["runs"]
    spec_path = path.with_suffix(".spec.json")
    write_json(spec_path, spec, staged=False)   # read by the worker, and resume state
    load_before = os.getloadavg()
    t = time.time()
    subprocess.run([sys.executable, "-m", "experiments.race.dimension_worker", str(spec_path),
                    str(path)], check=True)
    result = json.loads(path.read_text())
    for r in result["runs"]:
        r.update(load_before=load_before)
    result.update(process_s=time.time() - t, load_after=os.getloadavg(), spec=spec)
    write_json(path, result, staged=False)
    spec_path.unlink()
    return result["runs"]


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "experiments.race.dimension")
