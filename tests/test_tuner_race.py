"""The tuner race: tables from traces, the same held-out set for all, bad input, end to end."""
from __future__ import annotations

import json
import math
import types
from pathlib import Path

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
    assert c["lm_over_cmaes"]["shared"]["time_to_target_0.02"] == {
        "ratio": pytest.approx(0.5), "reached": [True, True]}
    assert c["warm_over_cold"] == {}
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


def test_cold_and_warm_passes_are_rows_of_their_own_against_one_target():
    runs = []
    for cache, t_lm, t_es in (("cold", 8.0, 4.0), ("warm", 2.0, 4.0)):
        for s in range(3):
            for method, t in (("lm", t_lm), ("cmaes", t_es)):
                r = _run(method, s, [(t, 10, 0.5 if cache == "warm" or method == "lm" else 0.6)])
                runs.append({**r, "cache": cache, "setup_s": t / 2,
                             "programs_read": 0 if cache == "cold" else 7})
    c = race_report.build(runs, {"budget_s": 10.0, "seeds": 3, "command": "x"})["cases"]["tracking"]
    assert list(c["fixed_budget"]) == ["lm, cold", "cmaes, cold", "lm, warm", "cmaes, warm"]
    assert c["best_heldout_cost"] == 0.5          # one target for both passes
    # Cold, CMA-ES's 0.6 never gets within 2 % of 0.5 (LM only), but within 10 %
    # (0.6 > 0.55: no, so LM only again); warm, LM is 2x faster.
    lm_only = {"ratio": None, "reached": [True, False]}
    assert c["lm_over_cmaes"]["cold"]["time_to_target_0.02"] == lm_only
    assert c["lm_over_cmaes"]["cold"]["time_to_target_0.1"] == lm_only
    assert c["lm_over_cmaes"]["warm"]["time_to_target_0.02"]["ratio"] == pytest.approx(0.5)
    quarter = {"ratio": pytest.approx(0.25), "reached": [True, True]}
    assert c["warm_over_cold"]["lm"] == {"time_to_target_0.02": quarter,
                                         "time_to_target_0.1": quarter,
                                         "setup": pytest.approx(0.25), "programs_read": [0, 7]}
    assert c["warm_over_cold"]["cmaes"]["time_to_target_0.02"] == lm_only   # warm only
    text = race_report.tables({"budget_s": 10.0, "seeds": 3, "command": "x",
                               "cases": {"tracking": c}})
    assert "| lm, warm |" in text
    assert "LM / CMA-ES (warm compilation cache), median whole-process time to within 2 % " \
           "of the best: 0.50" in text
    assert "LM / CMA-ES (cold compilation cache), median whole-process time to within 2 % " \
           "of the best: LM only (the median of CMA-ES is inf)" in text
    assert "lm, warm / cold: setup 0.25" in text and "cold / warm: 0 / 7" in text


def test_a_cold_pass_and_its_warm_pass_share_a_fresh_cache_folder(tmp_path, monkeypatch):
    """The driver runs a cell's passes in order, in one new folder, and reuses a pair only
    when both are saved (a warm pass alone would have lost its cache)."""
    from experiments.race import driver
    from heli_jax.cli.io import write_json
    monkeypatch.setenv("HELI_JAX_COMPILE_CACHE", "0")     # the user's setting: not the pass's
    calls = []

    def fake(spec, path, env=None):
        folder = Path(env["XDG_CACHE_HOME"])
        calls.append((spec["cache"], path.name, folder, sorted(folder.iterdir()),
                      env.get("HELI_JAX_COMPILE_CACHE")))
        (folder / spec["cache"]).touch()                    # what a pass leaves behind
        write_json(path, {"runs": [{"seed": 0, "cache": spec["cache"]}], "spec": spec},
                          staged=False)
        return [{"seed": 0, "cache": spec["cache"]}]

    class Study:
        desc, kept = "race", "runs"
        cells = lambda self: [("tracking", "lm")]
        label = lambda self, cell: {}
        file = lambda self, cell: "tracking_lm"
        spec = lambda self, cell, interval, calibration: {"method": "lm"}

    monkeypatch.setattr(driver, "run_process", fake)
    a = types.SimpleNamespace(cache="cold-warm", seeds=1, resume=True, no_progress=True)
    runs, interrupted = driver._run_cells(Study(), a, tmp_path, 1.0)
    assert not interrupted and [r["cache"] for r in runs] == ["cold", "warm"]
    (cold, f1, d1, seen1, off1), (warm, f2, d2, seen2, off2) = calls
    assert (cold, f1) == ("cold", "tracking_lm.cold.json")
    assert (warm, f2) == ("warm", "tracking_lm.warm.json")
    assert d1 == d2 and seen1 == [] and [p.name for p in seen2] == ["cold"]
    assert off1 is None and off2 is None and not d1.exists()   # on, and gone after the pair
    driver._run_cells(Study(), a, tmp_path, 1.0)                    # both saved: reused
    assert len(calls) == 2
    (tmp_path / "tracking_lm.cold.json").unlink()
    driver._run_cells(Study(), a, tmp_path, 1.0)                    # one lost: the pair again
    assert [c[0] for c in calls[2:]] == ["cold", "warm"]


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


def test_an_unknown_cache_setting_is_one_line_exit_2(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:           # argparse's own check, before any work
        tuner_race.main(["--cache", "hot", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1
    assert "argument --cache: invalid choice: 'hot'" in err and "Traceback" not in err


def _check_race(out, entries):
    rep = json.loads((out / "race.json").read_text())
    c = rep["cases"]["tracking"]
    assert len(c["heldout_fingerprints"]) == 1            # one held-out set for all runs
    assert set(c["fixed_budget"]) == set(entries)
    for r in c["runs"]:
        assert r["trace"] and r["compile_s"] > 0 and r["eval_s"] > 0
        assert r["wall_s"] >= r["setup_s"] >= r["compile_s"] and r["load_before"]
        assert all(b["cost"] <= a["cost"] for a, b in zip(r["trace"], r["trace"][1:]))
    assert (out / "table.md").stat().st_size > 0 and (out / "race_tracking.png").stat().st_size
    return rep


@pytest.mark.slow
def test_race_end_to_end_gradient_free(tmp_path):
    """The race's whole path on a tiny budget: calibration, a worker process, the report.

    One method (CMA-ES, two seeds), cold then warm: each further method is one
    more pair of worker processes of the same kind (about 10 s here). The
    report's tables across methods and every method's held-out set are tested
    above, and all the methods end to end in the slow test that follows.
    """
    out = tmp_path / "race"
    argv = TINY + ["--cases", "tracking", "--methods", "cmaes", "--out", str(out)]
    assert tuner_race.main(argv) == 0
    rep = _check_race(out, ["cmaes, cold", "cmaes, warm"])
    runs = {r["cache"]: r for r in rep["cases"]["tracking"]["runs"] if r["seed"] == 0}
    # The cold pass starts from an empty cache; the warm one reads what it wrote.
    assert runs["cold"]["programs_read"] == 0 and runs["cold"]["programs_compiled"] > 0
    assert runs["warm"]["programs_read"] > 0
    # --resume reuses the finished runs (no new process: the same bytes).
    before = {p: (out / "runs" / f"tracking_cmaes.{p}.json").read_bytes() for p in runs}
    assert tuner_race.main(argv + ["--resume"]) == 0
    assert {p: (out / "runs" / f"tracking_cmaes.{p}.json").read_bytes() for p in runs} == before


@pytest.mark.slow
def test_race_end_to_end_every_method(tmp_path):
    out = tmp_path / "race"
    assert tuner_race.main(TINY + ["--cases", "tracking", "--cache", "shared",
                                   "--out", str(out)]) == 0
    rep = _check_race(out, list(tuner_race.METHODS))
    assert np.isfinite(rep["cases"]["tracking"]["best_heldout_cost"])
