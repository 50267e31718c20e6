"""The tuner race: every method, several seeds, the same wall-time budget, the same held-out set.

    python -m experiments.race                       # both cases, 3 seeds, 60 s a run
    python -m experiments.race --cases tracking --budget 120 --seeds 5

Methods: ``lm`` (the default tuner, :mod:`tuning.lm`), ``adam`` (the
reverse-mode tuner), ``cmaes`` (pycma) and ``random`` (uniform in the box),
on the same cost, log-gain box, training sampler and held-out set. The
normalisation constants and the paper gains' held-out figures are computed
once per case here and handed to every run. Each method runs in its own
process (:mod:`experiments.race.worker`), which compiles once and then runs
the seeds in turn, each for ``--budget`` seconds of compute; a run's times are
whole-process times (the setup and compiles of its process, then its own
steps and held-out evaluations), and the tables give them with and without
the compiles. The load average is recorded before and after every process.

Writes to ``--out`` (``results/race``): ``runs/<case>_<method>.json``
as each method's process ends (``--resume`` reuses those made with the same settings, so
Ctrl-C loses no finished run), then ``race.json`` (traces, fixed-budget and
fixed-target tables), ``table.md`` and ``race_<case>.png`` (median and range
over seeds against wall time and rollouts), see :mod:`experiments.race.report`.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

METHODS = ("lm", "adam", "cmaes", "random")
CASES = {"tracking": None, "rig-tracking": "quanser_2dof"}   # case -> rig
# Per-method settings: training samples per step (LM: its fixed batch), the
# population of the gradient-free methods and CMA-ES's initial step (log space).
BATCH = {"lm": 16, "adam": 16, "cmaes": 16, "random": 16}
POPSIZE, SIGMA0 = 8, 0.5


def build_parser() -> argparse.ArgumentParser:
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.race",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--cases", default="tracking,rig-tracking",
                   help=f"comma-separated cases of {', '.join(CASES)} (rig-tracking runs on "
                        f"--rig quanser_2dof)")
    p.add_argument("--methods", default=",".join(METHODS),
                   help=f"comma-separated methods of {', '.join(METHODS)}")
    p.add_argument("--seeds", type=int, default=3, help="seeds per method (0 .. N-1)")
    p.add_argument("--budget", type=float, default=60.0,
                   help="compute budget of each run [s]: steps and held-out evaluations, "
                        "after its process's setup and compiles")
    p.add_argument("--eval-interval", type=float, default=None,
                   help="held-out evaluation of the candidate every this many seconds "
                        "(default: budget / 12)")
    p.add_argument("--heldout", type=int, default=None,
                   help="held-out samples (default: the tuner's, 64)")
    p.add_argument("--horizon", type=float, default=None,
                   help="training horizon [s] (default: the tuner's for the case)")
    p.add_argument("--eval-horizon", type=float, default=None,
                   help="held-out horizon [s] (default: the tuner's, 10)")
    p.add_argument("--out", default="results/race", help="output directory")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished runs in --out made with the same settings")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: rebuild race.json, table.md and the figures from the "
                        "finished runs in --out/runs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def _checked(a) -> tuple[list[str], list[str]]:
    cases = [c for c in a.cases.split(",") if c]
    methods = [m for m in a.methods.split(",") if m]
    bad = [c for c in cases if c not in CASES] + [m for m in methods if m not in METHODS]
    if bad or not cases or not methods:
        raise ValueError(f"unknown or missing case/method {', '.join(bad) or '(none)'}: cases "
                         f"are {', '.join(CASES)}, methods {', '.join(METHODS)}")
    if a.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {a.seeds}")
    if not a.budget > 0:
        raise ValueError(f"--budget must be > 0, got {a.budget}")
    if a.eval_interval is not None and not a.eval_interval > 0:
        raise ValueError(f"--eval-interval must be > 0, got {a.eval_interval}")
    return cases, methods


def settings(a) -> dict:
    """The tuner settings the race overrides (the rest are the tuner's defaults)."""
    return {k: v for k, v in (("heldout", a.heldout), ("horizon", a.horizon),
                              ("eval_horizon", a.eval_horizon)) if v is not None}


def calibrate(case: str, extra: dict) -> dict:
    """Normalisation and the paper gains' held-out figures, once per case, for every run."""
    import heli_jax as hj
    from experiments.race.worker import fixed_sets
    from tuning import problem as tp
    spec = {"case": case, "rig": CASES[case], "settings": extra}
    problem, opts, held, k_cal = fixed_sets(spec)
    cal = tp.sample_batch(k_cal, opts.batch, problem)
    refs = tp.calibrate(cal, problem, problem.train_config)
    evaluate = tp.make_evaluate(problem)
    traj = evaluate(hj.paper_gains(), held)
    held_refs = tp.refs_from_metrics(traj.metrics, problem.eval_config)
    paper = tp.summarize(traj, held_refs, tp.cost_weights(opts), problem)
    return {"train_refs": list(refs), "heldout_refs": list(held_refs), "paper_heldout": paper}


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    a = build_parser().parse_args(argv)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir, write_json
    try:
        cases, methods = _checked(a)
        out = prepare_output_dir(a.out)
        from tuning.options import TuneOptions, UsageError
        for c in cases:   # bad settings (a horizon off the dt grid): one line, before any work
            TuneOptions.create(case=c, rig=CASES[c], **settings(a))
    except (ValueError, OutputError) as e:
        print(f"tuner_race: error: {one_line(e)}", file=sys.stderr)
        return 2
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    from tqdm.auto import tqdm
    from . import report as race_report
    (out / "runs").mkdir(exist_ok=True)
    interval = a.eval_interval if a.eval_interval is not None else a.budget / 12
    runs, interrupted = [], False
    if a.report_only:
        runs = [r for p in sorted((out / "runs").glob("*.json"))
                if not p.name.endswith(".spec.json") for r in json.loads(p.read_text())["runs"]]
        runs = [r for r in runs if r["case"] in cases and r["method"] in methods]
        runs.sort(key=lambda r: (cases.index(r["case"]), methods.index(r["method"]), r["seed"]))
        cases = []   # nothing to run
    bar = tqdm(total=len(cases) * len(methods) * a.seeds, desc="race", unit="run",
               disable=a.no_progress or a.report_only)
    try:
        for case in cases:
            base = calibrate(case, settings(a))
            for method in methods:
                spec = {"case": case, "rig": CASES[case], "method": method,
                        "seeds": list(range(a.seeds)), "budget_s": a.budget,
                        "eval_interval_s": interval, "batch": BATCH[method],
                        "popsize": POPSIZE, "sigma0": SIGMA0, "settings": settings(a), **base}
                runs += _run(spec, out / "runs" / f"{case}_{method}.json", a.resume)
                bar.update(a.seeds)
                bar.set_postfix(case=case, method=method)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted (exit 130): the finished runs are kept in runs/; --resume continues, "
              "--report-only reports them", file=sys.stderr)
    finally:
        bar.close()
    if runs:
        report = race_report.build(runs, {"budget_s": a.budget,
                                          "seeds": len({r["seed"] for r in runs}),
                                          "seeds_requested": a.seeds,
                                          "eval_interval_s": interval, "settings": settings(a),
                                          "command": "python -m experiments.race "
                                          + " ".join(sys.argv[1:] if argv is None else argv)})
        write_json(out / "race.json", report)
        race_report.write(out, report)
        race_report.print_tables(report)
    return 130 if interrupted else 0


def _run(spec: dict, path: Path, resume: bool) -> list[dict]:
    """One worker process, one method's seeds (or the saved ones with ``--resume``)."""
    if resume and path.exists():
        from heli_jax.cli.io import to_jsonable
        saved = json.loads(path.read_text())
        # Compared as the file stores them (strict JSON: a NaN is saved as null).
        same = lambda x: json.dumps(to_jsonable(x), sort_keys=True)   # noqa: E731
        if same(saved.get("spec")) == same(spec):
            return saved["runs"]
    from heli_jax.cli.io import write_json
    spec_path = path.with_suffix(".spec.json")
    write_json(spec_path, spec, staged=False)   # read by the worker, and resume state
    load_before = os.getloadavg()
    t = time.time()
    subprocess.run([sys.executable, "-m", "experiments.race.worker", str(spec_path),
                    str(path)], check=True)
    result = json.loads(path.read_text())
    for r in result["runs"]:
        r.update(load_before=load_before)
    result.update(process_s=time.time() - t, spec=spec)
    write_json(path, result, staged=False)
    spec_path.unlink()
    return result["runs"]

