"""Honest identification: marginal uncertainties, the fit's status, and no rig file of guesses.

Pure NumPy on hand-made Hessians, and the command line with the fit replaced
by a stub (no compile): an incomplete fit exits 3, says why, and writes no
``rig.toml``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.identify import identification as idf
from heli_jax.identify import rig_identify as ri
from heli_jax.identify.logs import write_log
from tuning import identify as cli

QUANSER = hj.get_rig("quanser_2dof")


def _hessian(rho):
    """Unit-diagonal Hessian with coordinates 0 and 1 tied by ``rho`` (others independent)."""
    S = np.eye(9)
    S[0, 1] = S[1, 0] = rho
    return S


def test_uncertainty_is_the_marginal_not_the_conditional():
    S = _hessian(0.999)
    std, evals, _, seen = ri.marginal_std(S, 1.0, np.ones(9))
    conditional = 1.0 / np.sqrt(S[0, 0])              # coordinate 1 held as if known
    marginal = np.sqrt(np.linalg.inv(S)[0, 0])
    assert std[0] == pytest.approx(marginal, rel=1e-9) and std[0] > 20 * conditional
    assert std[2] == pytest.approx(1.0) and seen.all() and evals.size == 9


def test_a_combination_nothing_moves_is_unseen_and_leaves_the_others_theirs():
    S = _hessian(0.5)
    S[8, :] = S[:, 8] = 0.0                            # a motor never driven
    std, evals, _, seen = ri.marginal_std(S, 1.0, np.ones(9))
    assert np.isinf(std[8]) and not seen[8] and evals.size == 8
    assert std[0] == pytest.approx(np.sqrt(np.linalg.inv(S[:8, :8])[0, 0]))
    status = ri.fit_status(True, evals, seen, std < 0.1)
    assert status["rank_deficient"] and not status["complete"]
    assert any("do not move the residuals" in p for p in status["problems"])


@pytest.mark.parametrize("converged, rho, complete", [
    (True, 0.5, True), (False, 0.5, False), (True, 1.0 - 1e-15, False)])
def test_fit_status_flags_no_convergence_and_a_singular_jacobian(converged, rho, complete):
    std, evals, _, seen = ri.marginal_std(_hessian(rho), 1.0, np.ones(9))
    status = ri.fit_status(converged, evals, seen, np.ones(9, bool))
    assert status["complete"] is complete
    assert status["converged"] is converged
    assert status["rank_deficient"] is (rho > 0.9)


def test_parameters_that_carry_an_unidentified_combination():
    ok = np.ones(9, bool)
    assert ri.from_initial_guess(ok) == []
    ok[idf.NAMES.index("b_yy")] = False
    assert ri.from_initial_guess(ok) == ["K_yy"]
    ok[idf.NAMES.index("c_p")] = False                 # c_p sets the inertia: every parameter
    assert set(ri.from_initial_guess(ok)) == set(ri.PARAM_SOURCES)


def _stub_result(log, rig, options, progress):
    identified = np.ones(9, bool)
    identified[idf.NAMES.index("b_yy")] = False
    status = ri.fit_status(False, np.zeros(0), np.zeros(9, bool), identified)
    status["params_from_initial_guess"] = ri.from_initial_guess(identified)
    c0 = idf.combinations(rig.params)
    report = {
        "combinations": {n: {"initial": float(c0[i]), "value": float(c0[i]),
                             "identified": bool(identified[i]),
                             "rel_std": 0.01 if identified[i] else None}
                         for i, n in enumerate(idf.NAMES)},
        "residuals": {"heldout_rms_rad": [1e-3, 1e-3], "heldout_rms_initial_rad": [2e-3, 2e-3]},
        "conditioning": {"cond": None}, "wall_time_s": 0.0, "warnings": [], "status": status}
    t = np.arange(10) * 1e-3
    y = np.zeros((10, 2))
    return ri.Identified(rig=rig, report=report, heldout=[(t, y, y, y)])


def test_an_incomplete_fit_exits_3_and_writes_no_rig_file(tmp_path, monkeypatch, capsys):
    n = 3000
    t = np.arange(n) * 1e-3
    V = np.stack([2.0 + np.sin(5 * t), 3.0 * np.sin(3 * t)], axis=1)
    y = np.stack([0.1 * np.sin(2 * t), 0.2 * np.sin(t)], axis=1)
    write_log(tmp_path / "log.csv", t, V, y)
    monkeypatch.setattr(ri, "identify", _stub_result)
    out = tmp_path / "out"
    code = cli.main(["--data", str(tmp_path / "log.csv"), "--out", str(out), "--window", "1",
                     "--no-progress"])
    printed = capsys.readouterr().out
    assert code == cli.EXIT_INCOMPLETE == 3
    assert not (out / "rig.toml").exists()
    rep = json.loads((out / "identify.json").read_text())
    assert rep["rig_file"] is None and not rep["status"]["complete"]
    assert rep["status"]["params_from_initial_guess"] == ["K_yy"]
    assert "did not converge" in printed and "rig.toml not written" in printed
    assert "condition number undefined" in printed          # a None cond is not a traceback


def test_identify_refuses_an_out_that_holds_its_rig_file(tmp_path, capsys):
    hj.save_rig(QUANSER, tmp_path / "rig.toml")
    before = (tmp_path / "rig.toml").read_text()
    n = 3000
    t = np.arange(n) * 1e-3
    write_log(tmp_path / "log.csv", t, np.stack([2.0 + np.sin(5 * t), np.sin(3 * t)], 1),
              np.stack([0.1 * np.sin(2 * t), 0.2 * np.sin(t)], 1))
    code = cli.main(["--data", str(tmp_path / "log.csv"), "--rig-file",
                     str(tmp_path / "rig.toml"), "--out", str(tmp_path), "--window", "1",
                     "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "refusing to overwrite the input file" in err and "\n" not in err
    assert (tmp_path / "rig.toml").read_text() == before
