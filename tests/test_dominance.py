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
    assert np.all(dom.numbers({"failed": 1}) == np.inf)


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
    assert f == pytest.approx(run["f_test"]) and run["binding_test"] == dom.NAMES[j]
    assert "| paper |" in (tmp_path / "dominance.md").read_text()


def test_bad_input_is_one_line(tmp_path, capsys):
    assert dom.cli(["--factor", "0", "--out", str(tmp_path)]) == 2
    assert dom.cli(["--start", str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
