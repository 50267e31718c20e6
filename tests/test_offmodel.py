"""Gains in plants with what eq. (1) leaves out (experiments.rig.offmodel): the plants, the
rotors' start, the summaries."""
from __future__ import annotations

import json

import numpy as np
import pytest

import heli_jax as hj
from experiments.rig import offmodel
from tuning import samples


def test_offmodel_plants_and_summaries():
    rig = hj.get_rig("quanser_2dof")
    ps = offmodel.plants(rig, (0.05,))
    assert list(ps) == ["nominal", "lag 0.05 s + Coulomb"]
    lagged = ps["lag 0.05 s + Coulomb"]
    assert lagged.terms == frozenset({"lag", "coulomb"}) and lagged.base == rig.params
    assert (lagged.coeffs.c_p, lagged.coeffs.c_y) == pytest.approx(samples.aero_coulomb(
        rig.params))
    laws = {"paper": (hj.paper_gains(), None)}
    res = offmodel.evaluate(laws, "rig-tracking", rig, n_test=2, t_final=2.5, lags=(0.05,))
    nom, lag = res["nominal"]["paper"], res["lag 0.05 s + Coulomb"]["paper"]
    assert nom["failed"] == lag["failed"] == 0        # the rotors start holding the beam
    assert lag["ise"] != pytest.approx(nom["ise"])    # the lag changes the closed loop
    lines = offmodel.table(res, {"paper": "paper gains"})
    assert len(lines) == 2 + 2 and lines[2].startswith("| nominal | paper gains |")


def test_cli_writes_its_files_and_refuses_bad_input(tmp_path, capsys):
    assert offmodel.cli(["--n-test", "2", "--t-final", "2.5", "--lags", "0.05", "--mc-n", "0",
                         "--tuned-dir", str(tmp_path / "none"), "--out", str(tmp_path)]) == 0
    md = (tmp_path / "offmodel.md").read_text()
    assert "| lag 0.05 s + Coulomb | paper gains (TSC + NSO) |" in md
    assert "no tuned gains at" in md                      # the missing tuned column is said
    assert (tmp_path / "offmodel.json").is_file()
    capsys.readouterr()
    badfilter = tmp_path / "badfilter.json"
    badfilter.write_text(json.dumps(dict(hj.paper_gains().to_dict(),
                                         lag_compensation={"tau": -1.0, "tau_f": 0.01})))
    for bad in (["--lags", "0,0.1"], ["--gains", "nopath"], ["--mc-n", "-1"],
                ["--gains", f"f={badfilter}"]):
        assert offmodel.cli(bad + ["--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and err.count("\n") == 1


def test_a_gains_files_voltage_filter_is_its_law(tmp_path, monkeypatch):
    """``--gains NAME=PATH`` runs a file's ``lag_compensation`` (experiments.rig.dominance
    --filter) as the law of those gains, and a file without one as the TSC."""
    from heli_jax.laws.lag import LagCompensated
    seen = {}

    class Stop(Exception):
        pass

    def evaluate(laws, *a, **k):
        seen.update(laws)
        raise Stop
    monkeypatch.setattr(offmodel, "evaluate", evaluate)
    g = hj.paper_gains().to_dict()
    (tmp_path / "f.json").write_text(json.dumps(dict(g, lag_compensation={
        "tau": [0.001, 0.002], "tau_f": [0.01, 0.02]})))
    (tmp_path / "p.json").write_text(json.dumps(g))
    with pytest.raises(Stop):
        offmodel.cli(["--gains", f"f={tmp_path / 'f.json'}", "--gains", f"p={tmp_path / 'p.json'}",
                      "--tuned-dir", str(tmp_path / "none"), "--out", str(tmp_path)])
    law = seen["f"][1]
    assert isinstance(law, LagCompensated) and seen["p"][1] is None
    np.testing.assert_allclose(law.tau, [0.001, 0.002])
    np.testing.assert_allclose(law.tau_f, [0.01, 0.02])


def test_monte_carlo_rows_in_mrad():
    row = dict(controller="paper", n=8, failed=0, ise_mean=0.27, ise_p95=0.4,
               ss_error_mean=0.0102, ss_error_p95=0.0347, rms_voltage=9.96)
    lines = offmodel.mc_table([row], {"paper": "paper gains"})
    assert lines[2] == "| paper gains | 8 | 0 | 0.2700 | 0.4000 | 10.20 | 34.70 | 9.96 |"
