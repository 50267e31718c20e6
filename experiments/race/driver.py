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

The compilation cache (``--cache``, :data:`CACHE_MODES`) is part of what a
whole-process time means, so every process of a study runs under the same
setting. ``cold-warm`` (the race's default) runs each cell twice in a
compilation cache of its own: first empty (``cold``, ``runs/<file>.cold.json``),
then the same command again on what that pass compiled (``warm``,
``runs/<file>.warm.json``); the folder is deleted after the pair. ``cold`` runs
the first pass only; ``shared`` runs the process under the user's own cache
setting, as any command line (its times then depend on what that cache
already holds).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RIGS = {"tracking": None, "rig-tracking": "quanser_2dof"}   # case -> rig
# --cache: the passes each cell runs, in order (module docstring)
CACHE_MODES = {"cold-warm": ("cold", "warm"), "cold": ("cold",), "shared": ("shared",)}


def add_flags(p: argparse.ArgumentParser, *, methods: tuple, per: str, budget: float,
              interval_parts: int, out: str, kept: str, rebuilds: str,
              cache: str | None = None) -> None:
    """The flags both studies take, after their own (the help names ``per`` and ``kept``;
    ``cache``: the default of a ``--cache`` flag, None for a study without one, whose
    processes run ``shared``)."""
    if cache is not None:
        p.add_argument("--cache", choices=tuple(CACHE_MODES), default=cache,
                       help="compilation cache of each process: cold-warm (a cache of its own, "
                            "empty, then the same command again on it), cold (the empty pass "
                            "only) or shared (the user's, as any command)")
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
    passes = CACHE_MODES[getattr(a, "cache", "shared")]
    bar = tqdm(total=len(cells) * len(passes) * a.seeds, desc=study.desc, unit="run",
               disable=a.no_progress)
    runs = []
    try:
        for cell in cells:
            bar.set_postfix(**study.label(cell))
            specs = {p: {**study.spec(cell, interval, calibration),
                         **({} if p == "shared" else {"cache": p})} for p in passes}
            paths = {p: runs_dir / (f"{study.file(cell)}.json" if p == "shared"
                                    else f"{study.file(cell)}.{p}.json") for p in passes}
            saved = {p: _saved(paths[p], specs[p]) if a.resume else None for p in passes}
            if all(v is not None for v in saved.values()):
                runs += [r for p in passes for r in saved[p]]
                bar.update(len(passes) * a.seeds)
                continue
            # A warm pass needs its cold pass's cache, which lives only as long as the pair.
            with (contextlib.nullcontext(None) if passes == ("shared",) else
                  tempfile.TemporaryDirectory(prefix="heli-jax-race-cache-")) as cache:
                for p in passes:
                    runs += run_process(specs[p], paths[p], _environment(p, cache))
                    bar.update(a.seeds)
    except KeyboardInterrupt:
        print(f"interrupted (exit 130): the finished {study.kept} are kept in runs/; --resume "
              "continues, --report-only reports them", file=sys.stderr)
        return runs, True
    finally:
        bar.close()
    return runs, False


def _saved(path: Path, spec: dict) -> list[dict] | None:
    """The runs of ``path`` if it was made from ``spec`` (compared as the file stores it:
    strict JSON, a NaN saved as null), else None."""
    from heli_jax.cli.io import to_jsonable
    if not path.exists():
        return None
    saved = json.loads(path.read_text())
    same = lambda x: json.dumps(to_jsonable(x), sort_keys=True)   # noqa: E731
    return saved["runs"] if same(saved.get("spec")) == same(spec) else None


def _environment(cache_pass: str, folder: str | None) -> dict | None:
    """The worker's environment for a pass: the user's for ``shared``, else the cache on,
    in ``folder`` (as ``XDG_CACHE_HOME``: the commands' own layout inside it)."""
    if cache_pass == "shared":
        return None
    from heli_jax.cli import compile_cache
    env = {k: v for k, v in os.environ.items()
           if k not in (compile_cache.ENV_VAR, "JAX_COMPILATION_CACHE_DIR")}
    return {**env, "XDG_CACHE_HOME": folder}


def run_process(spec: dict, path: Path, env: dict | None = None) -> list[dict]:
    """One worker process, one cell's seeds, in ``env`` (None: this process's).

    The result file keeps the spec (what ``--resume`` compares), the process's
    wall time and the load average after it; each run gets the load average
    before it (``load_before``) and the cache pass it ran in (``cache``).
    """
    from heli_jax.cli.io import write_json
    spec_path = path.with_suffix(".spec.json")
    write_json(spec_path, spec, staged=False)   # read by the worker, and resume state
    load_before = os.getloadavg()
    t = time.time()
    subprocess.run([sys.executable, "-m", "experiments.race.worker", str(spec_path),
                    str(path)], check=True, env=env)
    result = json.loads(path.read_text())
    for r in result["runs"]:
        r.update(load_before=load_before, cache=spec.get("cache", "shared"))
    result.update(process_s=time.time() - t, load_after=os.getloadavg(), spec=spec)
    write_json(path, result, staged=False)
    spec_path.unlink()
    return result["runs"]
