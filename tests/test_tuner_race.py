"""The tuner race: tables from traces, the same held-out set for all, bad input, end to end."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from experiments.race import report as race_report, worker as race_worker, study as tuner_race

TINY = ["--heldout", "2", "--horizon", "0.1", "--eval-horizon", "0.2", "--seeds", "2",
        "--budget", "0.5", "--no-progress"]


def _run(method, seed, trace, paper=1.0):
    return {"case": "tracking", "method": method, "seed": seed, "budget_s": 10.0,
            "rollouts": trace[-1][1] if trace else 0, "iterations": len(trace),
            "compile_s": 1.0, "setup_s": 1.5, "eval_s": 0.5, "wall_s": 10.0,
            "heldout_fingerprint": "f",
            "paper_heldout": {"cost": paper, "ise": 2.0, "rms_voltage": 100.0},
            "trace": [{"t": t, "t_compute": t - 1.5, "rollouts": r, "compile_s": 1.0, "cost": c,
                       "ise": c, "rms_voltage": 90.0} for t, r, c in trace]}


def test_incumbent_and_time_to_target():
    r = _run("lm", 0, [(2.0, 10, 0.8), (4.0, 20, 0.5), (6.0, 30, 0.5)])
    assert race_report.incumbent_at(r, 1.0) == 1.0           # the paper's before any evaluation
    assert race_report.incumbent_at(r, 4.0) == 0.5
    assert race_report.incumbent_at(r, 15, axis="rollouts") == 0.8
    assert race_report.reach(r, 0.6) == (4.0, 20, 3.0)
    assert race_report.reach(r, 0.1) == (math.inf, math.inf, math.inf)


def test_tables_fixed_budget_and_fixed_target():
    runs = [_run("lm", s, [(2.0, 10, 0.5 + 0.01 * s)]) for s in range(3)]
    runs += [_run("cmaes", s, [(4.0, 100, 0.5 + 0.005 * s), (8.0, 200, 0.5)]) for s in range(3)]
    rep = race_report.build(runs, {"budget_s": 10.0, "seeds": 3, "command": "x"})
    c = rep["cases"]["tracking"]
    assert c["best_heldout_cost"] == 0.5
    ft = c["fixed_target"]
    assert ft["lm"]["0.02"]["time_s"]["median"] == 2.0 and ft["lm"]["0.02"]["reached"] == 2
    assert ft["cmaes"]["0.02"]["time_s"]["median"] == 4.0
    assert c["lm_over_cmaes_time_to_target"] == pytest.approx(0.5)
    assert c["fixed_budget"]["cmaes"]["cost_at_1"]["max"] == 0.5
    assert c["fixed_budget"]["cmaes"]["cost_at_0.25"]["median"] == pytest.approx(0.505)
    text = race_report.tables(rep)
    assert "| lm |" in text and "time to within 2 %" in text
    # Runs without the chattering family (older traces) print a dash; with it, the medians.
    assert "| chattering p / y [V/s] | RMS dV/dt p / y [V/s] |" in text and "| – / – |" in text
    fam = {"chattering": [161.0, 278.0], "slew_rms": [222.0, 350.0],
           "high_band_share": [0.0005, 0.01]}
    for r in runs:
        r["paper_heldout"].update(fam)
        for row in r["trace"]:
            row.update(race_report.incumbent_fields({**row, **fam}))
    text = race_report.tables(race_report.build(runs, {"budget_s": 10.0, "seeds": 3,
                                                       "command": "x"}))
    assert "| 161 / 278 | 222 / 350 | 0.05 / 1 |" in text


def test_every_method_and_seed_gets_the_same_heldout_set():
    prints = set()
    for method in ("lm", "adam", "cmaes", "random"):
        for seed in (0, 1):
            spec = {"case": "tracking", "rig": None, "method": method, "seed": seed,
                    "settings": {"heldout": 3}}
            _, _, held, _ = race_worker.fixed_sets(spec)
            prints.add(race_worker.fingerprint(held))
    assert len(prints) == 1
    other = race_worker.fixed_sets({"case": "rig-tracking", "rig": "quanser_2dof",
                                    "settings": {"heldout": 3}})[2]
    assert race_worker.fingerprint(other) not in prints


@pytest.mark.parametrize("argv, message", [
    (["--methods", "bfgs"], "unknown or missing case/method bfgs"),
    (["--cases", "regulation"], "unknown or missing case/method regulation"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--budget", "-1"], "--budget must be > 0"),
    (["--horizon", "0.0003"], "not a whole number of steps"),
])
def test_bad_input_is_one_line_exit_2(argv, message, capsys, tmp_path):
    assert tuner_race.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def _check_race(out, methods):
    rep = json.loads((out / "race.json").read_text())
    c = rep["cases"]["tracking"]
    assert len(c["heldout_fingerprints"]) == 1            # one held-out set for all runs
    assert set(c["fixed_budget"]) == set(methods)
    for r in c["runs"]:
        assert r["trace"] and r["compile_s"] > 0 and r["eval_s"] > 0
        assert r["wall_s"] >= r["setup_s"] >= r["compile_s"] and r["load_before"]
        assert all(b["cost"] <= a["cost"] for a, b in zip(r["trace"], r["trace"][1:]))
    assert (out / "table.md").stat().st_size > 0 and (out / "race_tracking.png").stat().st_size
    return rep


@pytest.mark.slow
def test_race_end_to_end_gradient_free(tmp_path):
    """The race's whole path on a tiny budget: calibration, a worker process, the report.

    One method (CMA-ES, two seeds): each further method is one more worker process
    of the same kind (about 10 s here). The report's tables across methods and
    every method's held-out set are tested above, and all the methods end to end
    in the slow test that follows.
    """
    out = tmp_path / "race"
    argv = TINY + ["--cases", "tracking", "--methods", "cmaes", "--out", str(out)]
    assert tuner_race.main(argv) == 0
    _check_race(out, ["cmaes"])
    # --resume reuses the finished runs (no new process: the same bytes).
    before = (out / "runs" / "tracking_cmaes.json").read_bytes()
    assert tuner_race.main(argv + ["--resume"]) == 0
    assert (out / "runs" / "tracking_cmaes.json").read_bytes() == before


@pytest.mark.slow
def test_race_end_to_end_every_method(tmp_path):
    out = tmp_path / "race"
    assert tuner_race.main(TINY + ["--cases", "tracking", "--out", str(out)]) == 0
    rep = _check_race(out, list(tuner_race.METHODS))
    assert np.isfinite(rep["cases"]["tracking"]["best_heldout_cost"])
