"""The tuner race against the dimension: CMA-ES and Adam on a TSC whose T_i are scheduled over pitch.

    python -m experiments.race.dimension --out results/race/dimension
    python -m experiments.race.dimension --knots 1,4,16 --budget 45 --seeds 3

The tuned law is :class:`tuning.scheduled.ScheduledTSC`: ``K`` knots of
``log T`` (4 each) over the reference pitch range, plus the observer's
``log kappa`` and ``log l``: ``n = 4 K + 4`` parameters (``K = 1``: the race's 8). For each
``K`` of ``--knots`` and each method (``cmaes``: pycma, its default population
for ``n``; ``adam``: the race's Adam on the exact reverse-mode gradient, a
fresh batch per step) one worker process (the race's,
:mod:`experiments.race.worker`, on the scheduled law where its spec names
``knots``) compiles once and runs the seeds in turn, each for ``--budget``
seconds of compute, on the race's cost, box, training sampler, calibration and
held-out set (computed once per case,
:func:`experiments.race.driver.calibrate`). The processes run in the order
``(K1, cmaes), (K1, adam), (K2, adam), (K2, cmaes), ...`` (the first method
alternates), so that on a shared machine neither method always runs first; the
load average is recorded before and after each process and each run.

Writes to ``--out`` (``results/race/dimension``): ``runs/K<K>_<method>.json``
as each process ends (``--resume`` reuses those made with the same settings,
so Ctrl-C loses no finished process), then ``dimension.json`` (every run's
trace and the tables), ``table.md`` and ``dimension.png``
(:mod:`experiments.race.dimension_report`).
"""
from __future__ import annotations

import argparse
import json

from . import driver
from .driver import settings

METHODS = ("cmaes", "adam")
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
    driver.add_flags(p, methods=METHODS, per="(K, method)", budget=45.0, interval_parts=8,
                     out="results/race/dimension", kept="processes",
                     rebuilds="dimension.json, table.md and dimension.png")
    return p


def _knots(a) -> list[int]:
    """The checked ``--knots``."""
    from tuning.scheduled import check_knots
    try:
        knots = [int(k) for k in a.knots.split(",") if k.strip()]
    except ValueError:
        raise ValueError(f"--knots must be comma-separated integers, got {a.knots!r}") from None
    for k in knots:
        check_knots(k)
    if not knots or len(set(knots)) != len(knots):
        raise ValueError(f"--knots must name distinct K >= 1, got {a.knots!r}")
    return knots


def order(knots: list[int], methods: list[str]) -> list[tuple[int, str]]:
    """The processes' order: per K every method, the first one alternating with K."""
    cells = []
    for i, k in enumerate(knots):
        ms = methods if i % 2 == 0 else methods[::-1]
        cells += [(k, m) for m in ms]
    return cells


def popsize(knots: int) -> int:
    """pycma's default population for ``n = 4 K + 4`` (``4 + floor(3 ln n)``)."""
    import cma
    from tuning import scheduled as ts
    return int(cma.CMAOptions().eval("popsize", loc={"N": ts.dimension(knots)}))


class Dimension:
    """The dimension study for :mod:`experiments.race.driver`: one process per (K, method)."""

    name, desc, interval_parts, kept = "tuner_dimension", "dimension", 8, "processes"

    def __init__(self, a):
        from tuning.options import TuneOptions
        from tuning.scheduled import pitch_span
        if a.case not in CASES:
            raise ValueError(f"unknown case {a.case!r}: choose from {', '.join(CASES)}")
        knots = _knots(a)
        horizon = TuneOptions.create(case=a.case, rig=driver.RIGS[a.case],
                                     **settings(a)).horizon
        lo, hi = pitch_span(a.case, horizon)
        if max(knots) > 1 and not lo < hi:
            raise ValueError(f"case {a.case} has a constant reference pitch over the "
                             f"{horizon} s training window: only K = 1")
        methods = [m for m in a.methods.split(",") if m]
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise ValueError(f"unknown or missing method {', '.join(bad) or '(none)'}: methods "
                             f"are {', '.join(METHODS)}")
        driver.check_budget(a)
        self.a, self.cases, self.knots, self.methods = a, [a.case], knots, methods
        self.span = (lo, hi)

    def cells(self) -> list[tuple[int, str]]:
        return order(self.knots, self.methods)

    def label(self, cell) -> dict:
        return {"K": cell[0], "method": cell[1]}

    def file(self, cell) -> str:
        return f"K{cell[0]}_{cell[1]}"

    def spec(self, cell, interval: float, calibration) -> dict:
        (k, method), a = cell, self.a
        return {"case": a.case, "rig": driver.RIGS[a.case], "method": method, "knots": k,
                "seeds": list(range(a.seeds)), "budget_s": a.budget,
                "eval_interval_s": interval, "batch": BATCH,
                "popsize": popsize(k) if method == "cmaes" else None, "sigma0": SIGMA0,
                "knot_span": list(self.span), "settings": settings(a),
                **calibration(a.case)}

    def keeps(self, run: dict) -> bool:
        return run["knots"] in self.knots and run["method"] in self.methods

    def sort_key(self, run: dict) -> tuple:
        return (run["knots"], self.methods.index(run["method"]), run["seed"])

    def report(self, out, runs: list[dict], interval: float, command: str) -> None:
        from heli_jax.cli.io import write_json
        from . import dimension_report
        a = self.a
        if a.report_only and (out / "dimension.json").exists():   # the command that ran them
            command = json.loads((out / "dimension.json").read_text()).get("command", command)
        report = dimension_report.build(runs, {
            "case": a.case, "budget_s": a.budget, "seeds": len({r["seed"] for r in runs}),
            "seeds_requested": a.seeds, "eval_interval_s": interval, "batch": BATCH,
            "sigma0": SIGMA0, "settings": settings(a), "command": command})
        write_json(out / "dimension.json", report)
        dimension_report.write(out, report)
        print(dimension_report.summary(report))


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    return driver.main(Dimension, build_parser(), argv)


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "experiments.race.dimension")
