"""Whole-process time of one command in two checkouts, cold and warm, measured in one run.

    python scripts/ab_time.py OLD_CHECKOUT NEW_CHECKOUT [--rounds 2] -- python -m tuning.optimize --case tracking

Each round runs, for each checkout in turn (the order alternates round by
round, since a shared machine's speed drifts): the command with an empty
compilation cache (cold), then again on the cache that run filled (warm).
Every run is a fresh process with its own output folder (``--out`` appended)
and its own cache folder (``JAX_COMPILATION_CACHE_DIR``), so nothing is shared
between checkouts or rounds. It prints each run's wall and CPU seconds (user +
system of the process and its children), the median of each, the ratios new /
old and warm / cold, and whether the outputs named by ``--same`` (files of the
output folder) are byte-identical between all runs.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(checkout: str, command: list, cache: Path, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(checkout),
               JAX_COMPILATION_CACHE_DIR=str(cache))
    env.pop("HELI_JAX_COMPILE_CACHE", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(command + ["--out", str(out)], cwd=checkout, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 3):      # 3: an identification that did not converge
        sys.exit(f"{checkout}: {' '.join(command)} exited {proc.returncode}:\n"
                 f"{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "cpu": cpu, "load": os.getloadavg()[0]}


def main(argv: list | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv:
        sys.exit("usage: ab_time.py OLD NEW [--rounds N] [--same FILE ...] -- COMMAND ...")
    cut = argv.index("--")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--same", nargs="*", default=[], help="output files that must not differ")
    args, command = p.parse_args(argv[:cut]), argv[cut + 1:]
    runs = {"old": {"cold": [], "warm": []}, "new": {"cold": [], "warm": []}}
    outputs: dict = {}
    with tempfile.TemporaryDirectory(prefix="ab_time_") as tmp:
        for r in range(args.rounds):
            order = ("old", "new") if r % 2 == 0 else ("new", "old")
            for which in order:
                cache = Path(tmp) / f"cache_{which}_{r}"
                for phase in ("cold", "warm"):
                    out = Path(tmp) / f"out_{which}_{r}_{phase}"
                    m = run_once(getattr(args, which), command, cache, out)
                    runs[which][phase].append(m)
                    print(f"round {r + 1} {which} {phase}: {m['wall']:.1f} s wall, "
                          f"{m['cpu']:.1f} CPU-s, load {m['load']:.1f}", flush=True)
                    for f in args.same:
                        outputs.setdefault(f, set()).add((out / f).read_bytes())
    med = {w: {ph: {k: statistics.median(m[k] for m in runs[w][ph]) for k in ("wall", "cpu")}
               for ph in ("cold", "warm")} for w in runs}
    summary = {"command": command, "rounds": args.rounds, "median": med,
               "new_over_old": {ph: {k: med["new"][ph][k] / med["old"][ph][k]
                                     for k in ("wall", "cpu")} for ph in ("cold", "warm")},
               "warm_over_cold": {w: {k: med[w]["warm"][k] / med[w]["cold"][k]
                                      for k in ("wall", "cpu")} for w in runs},
               "new_warm_over_old_cold": {k: med["new"]["warm"][k] / med["old"]["cold"][k]
                                          for k in ("wall", "cpu")},
               "identical": {f: len(v) == 1 for f, v in outputs.items()}}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
