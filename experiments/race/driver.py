"""What the race and the dimension study share: their flags, worker processes, resume and report glue.

A study is a class with this call signature (:class:`experiments.race.study.Race`,
:class:`experiments.race.dimension.Dimension`):

* ``Study(args)``: checks the parsed flags (``ValueError`` names the flag);
  ``name`` prefixes its error lines, ``desc`` labels the progress bar,
  ``interval_parts`` sets the default held-out interval
  (``budget / interval_parts``), ``kept`` names what a Ctrl-C keeps;
* ``cases``: the cases it runs, checked against the tuner's options before any work;
* ``cells()``: one worker process each, in the order they run; ``label(cell)``
  is its progress-bar postfix, ``file(cell)`` its ``runs/`` file name;
* ``spec(cell, interval, calibration)``: what its worker reads;
  ``calibration(case)`` is :func:`calibrate`, computed once per case;
* ``keeps(run)``, ``sort_key(run)``: which saved runs ``--report-only``
  reports, and the order of the runs in the report;
* ``report(out, runs, interval, command)``: writes the tables and figures.

Each cell runs in its own process (:mod:`experiments.race.worker`), whose
spec and result are ``runs/<file>.spec.json`` and ``runs/<file>.json``; the
load average is recorded before and after each process.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RIGS = {"tracking": None, "rig-tracking": "quanser_2dof"}   # case -> rig


def add_flags(p: argparse.ArgumentParser, *, methods: tuple, per: str, budget: float,
              interval_parts: int, out: str, kept: str, rebuilds: str) -> None:
    """The flags both studies take, after their own (the help names ``per`` and ``kept``)."""
    p.add_argument("--methods", default=",".join(methods),
                   help=f"comma-separated methods of {', '.join(methods)}")
    p.add_argument("--seeds", type=int, default=3, help=f"seeds per {per} (0 .. N-1)")
    p.add_argument("--budget", type=float, default=budget,
                   help="compute budget of each run [s]: steps and held-out evaluations, "
                        "after its process's setup and compiles")
    p.add_argument("--eval-interval", type=float, default=None,
                   help="held-out evaluation of the candidate every this many seconds "
                        f"(default: budget / {interval_parts})")
    p.add_argument("--heldout", type=int, default=None,
                   help="held-out samples (default: the tuner's, 64)")
    p.add_argument("--horizon", type=float, default=None,
                   help="training horizon [s] (default: the tuner's for the case)")
    p.add_argument("--eval-horizon", type=float, default=None,
                   help="held-out horizon [s] (default: the tuner's, 10)")
    p.add_argument("--out", default=out, help="output directory")
    p.add_argument("--resume", action="store_true",
                   help=f"reuse the finished {kept} in --out made with the same settings")
    p.add_argument("--report-only", action="store_true",
                   help=f"run nothing: rebuild {rebuilds} from the finished runs in --out/runs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def check_budget(a) -> None:
    """The checks of ``--seeds``, ``--budget`` and ``--eval-interval``."""
    if a.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {a.seeds}")
    if not a.budget > 0:
        raise ValueError(f"--budget must be > 0, got {a.budget}")
    if a.eval_interval is not None and not a.eval_interval > 0:
        raise ValueError(f"--eval-interval must be > 0, got {a.eval_interval}")


def settings(a) -> dict:
    """The tuner settings the race overrides (the rest are the tuner's defaults)."""
    return {k: v for k, v in (("heldout", a.heldout), ("horizon", a.horizon),
                              ("eval_horizon", a.eval_horizon)) if v is not None}


def calibrate(case: str, extra: dict) -> dict:
    """Normalisation and the paper gains' held-out figures, once per case, for every run."""
    import heli_jax as hj
    from experiments.race.worker import fixed_sets
    from tuning import problem as tp
    spec = {"case": case, "rig": RIGS[case], "settings": extra}
    problem, opts, held, k_cal = fixed_sets(spec)
    cal = tp.sample_batch(k_cal, opts.batch, problem)
    refs = tp.calibrate(cal, problem, problem.train_config)
    evaluate = tp.make_evaluate(problem)
    traj = evaluate(hj.paper_gains(), held)
    held_refs = tp.refs_from_metrics(traj.metrics, problem.eval_config)
    paper = tp.summarize(traj, held_refs, tp.cost_weights(opts), problem)
    return {"train_refs": list(refs), "heldout_refs": list(held_refs), "paper_heldout": paper}


def main(study_class, parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """A study's command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    a = parser.parse_args(argv)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir
    try:
        study = study_class(a)
        out = prepare_output_dir(a.out)
        from tuning.options import TuneOptions
        for c in study.cases:   # bad settings (a horizon off the dt grid): one line, first
            TuneOptions.create(case=c, rig=RIGS[c], **settings(a))
    except (ValueError, OutputError) as e:
        print(f"{study_class.name}: error: {one_line(e)}", file=sys.stderr)
        return 2
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    (out / "runs").mkdir(exist_ok=True)
    interval = a.eval_interval if a.eval_interval is not None else a.budget / study.interval_parts
    if a.report_only:
        runs, interrupted = [r for r in saved_runs(out / "runs") if study.keeps(r)], False
    else:
        runs, interrupted = _run_cells(study, a, out / "runs", interval)
    if runs:
        runs.sort(key=study.sort_key)
        study.report(out, runs, interval, f"{parser.prog} " + " ".join(
            sys.argv[1:] if argv is None else argv))
    return 130 if interrupted else 0


def saved_runs(runs_dir: Path) -> list[dict]:
    """Every run in the finished processes' files of ``runs_dir``."""
    return [r for p in sorted(runs_dir.glob("*.json")) if not p.name.endswith(".spec.json")
            for r in json.loads(p.read_text())["runs"]]


def _run_cells(study, a, runs_dir: Path, interval: float) -> tuple[list[dict], bool]:
    """Every cell's worker process in turn: ``(runs, interrupted)``; Ctrl-C keeps the finished."""
    from tqdm.auto import tqdm
    cells = study.cells()
    calibration = functools.cache(lambda case: calibrate(case, settings(a)))
    bar = tqdm(total=len(cells) * a.seeds, desc=study.desc, unit="run", disable=a.no_progress)
    runs = []
    try:
        for cell in cells:
            bar.set_postfix(**study.label(cell))
            runs += run_process(study.spec(cell, interval, calibration),
                                runs_dir / f"{study.file(cell)}.json", a.resume)
            bar.update(a.seeds)
    except KeyboardInterrupt:
        print(f"interrupted (exit 130): the finished {study.kept} are kept in runs/; --resume "
              "continues, --report-only reports them", file=sys.stderr)
        return runs, True
    finally:
        bar.close()
    return runs, False


def run_process(spec: dict, path: Path, resume: bool) -> list[dict]:
    """One worker process, one cell's seeds (or the saved ones with ``--resume``).

    The result file keeps the spec (``--resume`` compares it as the file stores
    it: strict JSON, a NaN saved as null), the process's wall time and the load
    average after it; each run gets the load average before it (``load_before``).
    """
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
    subprocess.run([sys.executable, "-m", "experiments.race.worker", str(spec_path),
                    str(path)], check=True)
    result = json.loads(path.read_text())
    for r in result["runs"]:
        r.update(load_before=load_before)
    result.update(process_s=time.time() - t, load_after=os.getloadavg(), spec=spec)
    write_json(path, result, staged=False)
    spec_path.unlink()
    return result["runs"]
