"""The chattering front of the rig (experiments.rig.pareto): files, columns, dominance."""
from __future__ import annotations

import json

import numpy as np
import pytest

import heli_jax as hj
from experiments.rig import pareto


def _row(name, ise, e, chat):
    return {"name": name, "summary": {"ise": ise, "rms_error": e, "chattering": chat}}


def test_dominance_needs_no_worse_everywhere_and_better_somewhere():
    rows = [_row("a", 1.0, [1, 1], [100, 100]), _row("b", 1.0, [1, 1], [90, 100]),
            _row("c", 0.9, [2, 1], [50, 50]), _row("d", 1.0, [1, 1], [90, 100])]
    assert pareto.dominated(rows) == [["b", "d"], [], [], []]


def _fake_tune(rig_name, case, scale, iterations, heldout, out, extra):
    """A tuner run's summary record, with the paper's gains: the front's bookkeeping alone."""
    return {"gains": {"tuned": hj.paper_gains().to_dict()}, "pareto_wall_s": 0.0,
            "cost": {"chatter_budget": {"budget": [scale * 200, scale * 350], "active":
                                        [scale < 1, False], "scale": scale}},
            "at_bounds": [{"gain": "l_2"}] if scale > 1 else [], "heldout": {"tuned": {
                "cost": 1.0}}, "iterations_done": iterations, "best_iteration": 0}


def test_front_writes_its_files_and_columns(tmp_path, monkeypatch):
    monkeypatch.setattr(pareto, "tune", _fake_tune)
    res = pareto.main(scales=(0.5, 2.0), iterations=1, heldout=2, n_test=2, t_final=2.5,
                      out=tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"pareto.md", "pareto.json", "pareto.png"}
    names = [r["name"] for r in res["points"]]
    assert names == ["paper gains", "lab LQR+I", "tuned 0.5×", "tuned 2×"]
    saved = json.loads((tmp_path / "pareto.json").read_text())
    assert [r["name"] for r in saved["points"]] == names
    for r in saved["points"]:
        s = r["summary"]
        assert len(s["rms_error"]) == len(s["chattering"]) == len(s["slew_rms"]) == 2
        assert np.isfinite(s["ise"]) and s["failed"] == 0
    # the stand-in tuner returned the paper's gains: the same numbers as the paper row
    assert saved["points"][2]["summary"]["ise"] == pytest.approx(saved["points"][0]["summary"]
                                                                 ["ise"])
    md = (tmp_path / "pareto.md").read_text()
    assert "| point | budget K × paper | budget p / y [V/s] | active p / y | ISE [rad²s] |" in md
    assert "| tuned 0.5× | 0.5 | 100 / 175 | yes / no |" in md
    assert "| tuned 2× | 2 | 400 / 700 | no / no |" in md and "| l_2 |" in md
    assert "![front](pareto.png)" in md


def test_cli_refuses_bad_scales(capsys, tmp_path):
    assert pareto.cli(["--scales", "1,-2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--scales" in err and err.count("\n") == 1


@pytest.mark.slow
def test_front_with_the_real_tuner(tmp_path):
    """One point of the front through the real tuner: its ``Kx`` budget is K times the paper's."""
    assert pareto.cli(["--scales", "0.5", "--iterations", "1", "--heldout", "2", "--n-test", "2",
                       "--t-final", "2.5", "--horizon", "1.5", "--batch", "2",
                       "--out", str(tmp_path), "--no-plots"]) == 0
    r = json.loads((tmp_path / "pareto.json").read_text())["points"][2]
    b = r["budget"]
    assert b["budget"] == pytest.approx([0.5 * v for v in b["paper_train"]])
    assert b["source"].startswith("0.5x the paper gains' level")
