"""The tuner race: every method, several seeds, the same wall-time budget, the same held-out set.

    python -m experiments.race                       # both cases, 3 seeds, 60 s a run
    python -m experiments.race --cases tracking --budget 120 --seeds 5

Methods: ``lm`` (the default tuner, :mod:`tuning.lm`), ``adam`` (the
reverse-mode tuner), ``cmaes`` (pycma) and ``random`` (uniform in the box),
on the same cost, log-gain box, training sampler and held-out set. The
normalisation constants and the paper gains' held-out figures are computed
once per case (:func:`experiments.race.driver.calibrate`) and handed to every
run. Each method runs in its own process (:mod:`experiments.race.worker`,
started by :mod:`experiments.race.driver`), which compiles once and then runs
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

from . import driver
from .driver import settings

METHODS = ("lm", "adam", "cmaes", "random")
CASES = driver.RIGS                        # case -> rig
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
    driver.add_flags(p, methods=METHODS, per="method", budget=60.0, interval_parts=12,
                     out="results/race", kept="runs",
                     rebuilds="race.json, table.md and the figures",
                     cache="cold-warm")
    return p


class Race:
    """The race as a :mod:`experiments.race.driver` study: one process per (case, method)."""

    name, desc, interval_parts, kept = "tuner_race", "race", 12, "runs"

    def __init__(self, a):
        cases = [c for c in a.cases.split(",") if c]
        methods = [m for m in a.methods.split(",") if m]
        bad = [c for c in cases if c not in CASES] + [m for m in methods if m not in METHODS]
        if bad or not cases or not methods:
            raise ValueError(f"unknown or missing case/method {', '.join(bad) or '(none)'}: "
                             f"cases are {', '.join(CASES)}, methods {', '.join(METHODS)}")
        driver.check_budget(a)
        self.a, self.cases, self.methods = a, cases, methods

    def cells(self) -> list[tuple[str, str]]:
        return [(case, method) for case in self.cases for method in self.methods]

    def label(self, cell) -> dict:
        return {"case": cell[0], "method": cell[1]}

    def file(self, cell) -> str:
        return f"{cell[0]}_{cell[1]}"

    def spec(self, cell, interval: float, calibration) -> dict:
        (case, method), a = cell, self.a
        return {"case": case, "rig": CASES[case], "method": method,
                "seeds": list(range(a.seeds)), "budget_s": a.budget,
                "eval_interval_s": interval, "batch": BATCH[method],
                "popsize": POPSIZE, "sigma0": SIGMA0, "settings": settings(a),
                **calibration(case)}

    def keeps(self, run: dict) -> bool:
        return run["case"] in self.cases and run["method"] in self.methods

    def sort_key(self, run: dict) -> tuple:
        return (self.cases.index(run["case"]), self.methods.index(run["method"]), run["seed"])

    def report(self, out, runs: list[dict], interval: float, command: str) -> None:
        from heli_jax.cli.io import write_json
        from . import report as race_report
        a = self.a
        report = race_report.build(runs, {"budget_s": a.budget,
                                          "seeds": len({r["seed"] for r in runs}),
                                          "seeds_requested": a.seeds,
                                          "eval_interval_s": interval, "settings": settings(a),
                                          "command": command})
        write_json(out / "race.json", report)
        race_report.write(out, report)
        race_report.print_tables(report)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    return driver.main(Race, build_parser(), argv)
