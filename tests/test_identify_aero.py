"""The Aero identification's command line (tuning.identify_aero): its flags fail in one line
before any work, its standard errors against the least-squares formula, and, with the
published logs present (skipped otherwise, saying where they come from), files that let
anyone recompute the fit."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
import types

import jax
import numpy as np
import pytest

from heli_jax.identify import aero_data, aero_fit
from tuning import identify_aero

DATA = aero_data.find()


@pytest.mark.parametrize("argv, message", [
    (["--data", "open_loops"], "--data 'open_loops' is not a log"),
    (["--data", "open_loop", "--validate", "open_loop"], "also a training log"),
    (["--terms", "lag,wings"], "--terms: unknown ['wings']"),
    (["--terms", "reaction"], "reaction needs lag"),
    (["--hold", "tau_q"], "--hold: tau_p, tau_y or ''"),
    (["--max-nfev", "40"], "--max-nfev must be two integers"),
    (["--window", "0"], "--window must be > 0"),
    (["--start", "/nonexistent/plant.toml"], "/nonexistent/plant.toml"),
])
def test_bad_flags_are_one_line_before_any_work(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert identify_aero.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not out.exists()


def test_standard_errors_are_those_of_least_squares():
    """Linear least squares in the physical coordinates (names that are not mapped):
    s^2 (J^T J)^-1 with s^2 = |r|^2 / (m - n), computed here with lstsq's residuals."""
    rng = np.random.default_rng(0)
    J = rng.normal(size=(50, 3))
    y = J @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.normal(size=50)
    x, *_ = np.linalg.lstsq(J, y, rcond=None)
    r = J @ x - y
    res = types.SimpleNamespace(jac=J, fun=r, x=x)
    want = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * (r @ r) / 47)
    got = aero_fit._standard_errors(res, ("K_pp", "K_py", "o_p"))
    np.testing.assert_allclose([got[n] for n in ("K_pp", "K_py", "o_p")], want, rtol=1e-12)
    # A log-mapped quantity (D_p = exp z): the delta method, |dD/dz| = D, its slope from
    # jax.grad in float64, as the command computes it.
    with jax.enable_x64(True):
        got = aero_fit._standard_errors(res, ("D_p", "K_py", "o_p"))
    assert got["D_p"] == pytest.approx(np.exp(x[0]) * want[0], rel=1e-12)
    # A quantity the residuals do not move has no finite error; the others keep theirs.
    J0 = J.copy()
    J0[:, 1] = 0.0
    got = aero_fit._standard_errors(types.SimpleNamespace(jac=J0, fun=r, x=x),
                                    ("K_pp", "K_py", "o_p"))
    assert got["K_py"] == float("inf") and np.isfinite(got["K_pp"])


def test_help_runs_without_the_logs():
    out = subprocess.run([sys.executable, "-m", "tuning.identify_aero", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--validate LOG" in out.stdout


def _recomputed_fit(path):
    """NRMSE fit [%] of (theta, alpha) from a predictions CSV alone (its columns checked)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t", "theta", "alpha", "theta_hat", "alpha_hat"]
    a = np.array([[float(r[k]) for k in rows[0]] for r in rows])
    return 100 * (1 - np.linalg.norm(a[:, 1:3] - a[:, 3:5], axis=0)
                  / np.linalg.norm(a[:, 1:3] - a[:, 1:3].mean(0), axis=0))


def test_written_files_let_anyone_recompute_the_fit(tmp_path):
    """The report and the files of a plant on a synthetic log (no logs needed): the
    validation entries' format, and the 2-s entry recomputed from the CSV alone."""
    from test_aero_fit import TERMS, TRUE, _synthetic
    with jax.enable_x64(True):
        run = _synthetic(n=1001)
        start = {k: 1.1 * v for k, v in TRUE.items()}
        final = aero_fit.FitResult(aero_fit.plant_from(start, TERMS), start, 0.0, 0, 1, "",
                                   True, (), 0.0, {n: 0.1 for n in start})
        args = identify_aero.build_parser().parse_args([])
        report = identify_aero._report(args, final, [("fit", final)], {"syn": run}, ["syn"],
                                       TERMS, ("tau_p",), 1.0)
        identify_aero._write(tmp_path, report, final, {"syn": run}, aero_data)
    # A 2-s log holds no 5-s window: no entry, rather than a fit of nothing.
    assert report["converged"] and {r["horizon_s"] for r in report["validation"]} == {0.5, 2.0}
    entry = next(r for r in report["validation"] if r["horizon_s"] == 2.0)
    assert set(entry) == {"log", "horizon_s", "fit_theta", "fit_alpha", "role"}
    np.testing.assert_allclose(_recomputed_fit(tmp_path / "predictions" / "syn.csv"),
                               [entry["fit_theta"], entry["fit_alpha"]], atol=1e-5)
    assert (tmp_path / "predictions" / "syn.png").stat().st_size > 0
    assert json.loads(json.dumps(report))["quantities"]["K_pp"]["std"] == 0.1
    assert report["unphysical"] == []


def test_a_wrong_sign_is_flagged():
    assert aero_fit.unphysical({"K_pp": -0.05, "K_yy": 0.03, "K_py": -1.0}) == ["K_pp"]
    assert aero_fit.unphysical({"K_pp": 0.05, "K_yy": 0.0}) == ["K_yy"]


@pytest.mark.slow
@pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
def test_outputs_let_anyone_recompute_the_fit(tmp_path):
    """A short fit (one evaluation per stage) on the published logs: the files, the
    validation list, and the 2-s entry recomputed from predictions/<log>.csv alone."""
    out = tmp_path / "aero"
    code = identify_aero.main(["--max-nfev", "1,1", "--out", str(out)])
    assert code == identify_aero.EXIT_NOT_CONVERGED      # one evaluation cannot converge
    report = json.loads((out / "identify.json").read_text())
    assert not report["converged"]
    logs = {r["log"] for r in report["validation"]}
    assert logs == {"open_loop", "nominal_pd", "nominal_pid"}
    assert {r["role"] for r in report["validation"] if r["log"] == "nominal_pid"} == {"held out"}
    assert set(report["validation"][0]) == {"log", "horizon_s", "fit_theta", "fit_alpha", "role"}
    assert all(q["std"] is None or q["std"] >= 0 for q in report["quantities"].values())
    entry = next(r for r in report["validation"]
                 if r["log"] == "nominal_pid" and r["horizon_s"] == 2.0)
    np.testing.assert_allclose(_recomputed_fit(out / "predictions" / "nominal_pid.csv"),
                               [entry["fit_theta"], entry["fit_alpha"]], atol=1e-5)
    assert (out / "predictions" / "nominal_pid.png").stat().st_size > 0
    with jax.enable_x64(True):
        from heli_jax.model import aero
        plant = aero.load(out / "identified_plant.toml")
    assert "lag" in plant.terms and "tuning.identify_aero" in (
        out / "identified_plant.toml").read_text()


@pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
def test_a_window_longer_than_a_training_log_is_one_line(tmp_path, capsys):
    assert identify_aero.main(["--window", "100", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--window 100 s is longer than the training log open_loop" in err and "\n" not in err
