"""``experiments.rig.dominance``: the minimax ratio, and a tiny search end to end."""
import json

import numpy as np
import pytest

from experiments.rig import dominance as dom


def test_worst_ratio_names_the_binding_number():
    paper = np.array([0.27, 160.0, 280.0, 9.9, 1.4e-3, 1.5e-3])
    f, j = dom.worst_ratio(paper.copy(), paper, 1.5)
    assert f == pytest.approx(1.5) and dom.NAMES[j] == "error θ from 2 s"
    better = paper * np.array([0.9, 0.8, 0.99, 0.95, 0.5, 0.6])
    f, j = dom.worst_ratio(better, paper, 1.5)
    assert f == pytest.approx(0.99) and dom.NAMES[j] == "chattering y"
    assert dom.worst_ratio(np.full(6, np.inf), paper, 1.5)[0] == np.inf
    assert np.all(dom.numbers({"nominal": {"failed": 1}}) == np.inf)


def test_off_model_plants_add_their_chattering_and_errors():
    s = {"failed": 0, "ise": 0.3, "chattering": [100.0, 200.0], "rms_voltage": 9.0,
         "rms_error": [1e-3, 2e-3]}
    lag = dict(s, chattering=[50.0, 60.0], rms_error=[4e-3, 5e-3])
    nums = dom.numbers({"nominal": s, "lag 0.1 s + Coulomb": lag})
    np.testing.assert_allclose(nums, [0.3, 100, 200, 9, 1e-3, 2e-3, 50, 60, 4e-3, 5e-3])
    names = dom.labels(["nominal", "lag 0.1 s + Coulomb"])
    assert len(names) == 10 and names[-1] == "lag 0.1 s + Coulomb: error α from 2 s"
    worse = nums.copy()
    worse[8] *= 0.7                                        # the lag plant's θ error: 0.7 x 1.5
    f, j = dom.worst_ratio(worse, nums, 1.5, n_plants=2)
    assert f == pytest.approx(1.5) and j in (4, 5, 9)
    halved_errors = nums.copy()
    halved_errors[[4, 5, 8, 9]] *= 0.5                     # 1.5 x 0.5 = 0.75 < 1: only ties bind
    f, j = dom.worst_ratio(halved_errors, nums, 1.5, n_plants=2)
    assert f == pytest.approx(1.0) and j not in (4, 5, 8, 9)

def test_a_tiny_search_improves_on_its_start_and_reports_the_test_set(tmp_path, capsys):
    import heli_jax as hj
    start = tmp_path / "start.json"
    start.write_text(json.dumps(hj.paper_gains()._replace(l=(30.0, 30.0)).to_dict()))
    assert dom.cli(["--generations", "1", "--popsize", "3", "--search-n", "3", "--test-n", "3",
                    "--t-final", "2.5", "--start", str(start), "--out", str(tmp_path),
                    "--no-progress"]) == 0
    res = json.loads((tmp_path / "dominance.json").read_text())
    run, other = res["runs"]
    assert res["settings"]["start"] == [str(start)] and other["start"] == str(start)
    # the paper's gains score exactly the factor against themselves (the errors bind)
    assert run["trace"][0] == pytest.approx(1.5) and run["f_search"] <= 1.5
    f, j = dom.worst_ratio(dom.numbers(run["test"]), dom.numbers(res["paper_test"]), 1.5)
    assert f == pytest.approx(run["f_test"]) and run["binding_test"] == f"nominal: {dom.NAMES[j]}"
    best = json.loads((tmp_path / "dominance_gains.json").read_text())
    assert best["f_search"] == min(r["f_search"] for r in res["runs"])
    hj.io.load_gains(tmp_path / "dominance_gains.json")
    assert "| paper |" in (tmp_path / "dominance.md").read_text()


def test_bad_input_is_one_line(tmp_path, capsys):
    assert dom.cli(["--factor", "0", "--out", str(tmp_path)]) == 2
    assert dom.cli(["--start", str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
