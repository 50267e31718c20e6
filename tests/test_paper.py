"""The paper experiment: its setup, one quick run's files and numbers, and its command line.

Default suite: the experiment's batch (every law, every member of both cases)
on a 0.5 s horizon with saturation on, one compile, checked against plain
:func:`heli_jax.simulate` and rendered into the report and two figures.

Slow (``-m slow``, about a minute on two cores: three compiles and sixteen
figures): the whole experiment on its ``--quick`` horizon (3 s, two
disturbance realisations, two perturbed plants) into a temporary folder; the
tests of the baseline claims read their numbers from that run, so they measure
the same simulations the report is generated from. The laws themselves are
tested in test_baselines.py and test_controller.py, the metrics in
test_metrics.py.
"""
from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import metrics
from experiments.paper import (
    study as paper, figures as paper_figures, report as paper_report, setup as paper_setup)
from experiments.paper.setup import CASES, CONTROLLERS, X0


# --------------------------------------------------------------------------- setup

def test_cases_are_the_scenarios_in_the_papers_order():
    assert CASES == ("regulation", "tracking")
    assert paper_setup.PAPER_CASE == {"regulation": 1, "tracking": 2}
    assert paper_setup.FIRST_FIG == {"regulation": 2, "tracking": 7}
    for case in CASES:
        sc = hj.scenarios.get(case)
        assert paper_setup.TITLES[case] == sc.title
        assert paper_setup.X0 == sc.x0 == hj.PAPER_X0
        assert (paper_setup.D_BAR, paper_setup.DIST_HOLD) == (sc.dist_bound, sc.dist_hold)
    # LQR linearised at the set-point and at the mean of sin t.
    assert paper_setup.LQR_THETA == {"regulation": 1.0, "tracking": 0.0}
    assert len(paper_setup.laws("regulation")) == len(CONTROLLERS)


def test_regulation_reference_is_the_setpoint():
    """The set-point travels as a zero-amplitude sinusoid: the same values, bit for bit."""
    a, b = paper_setup.reference("regulation"), hj.scenarios.reference("regulation")
    assert isinstance(a, hj.references.Sinusoid) and isinstance(b, hj.references.Setpoint)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(
        paper_setup.reference("tracking"))
    for t in (0.0, 0.37, 5.0, 9.3):
        for u, v in zip(a(t), b(t)):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    for u, v in zip(paper_setup.reference("tracking")(0.7), hj.scenarios.reference("tracking")(0.7)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def test_initial_error_and_parameter_samples():
    np.testing.assert_allclose(paper_setup.initial_error("regulation"), [1.0, 1.0])
    np.testing.assert_allclose(paper_setup.initial_error("tracking"), [2.0, 2.0])  # r(0) = (0, 1)
    plants = paper_setup.sample_params(jax.random.key(0), 5)
    nominal = hj.PlantParams()
    for p in plants:
        ratio = np.array([getattr(p, f) / getattr(nominal, f) for f in p._fields])
        assert p.g == nominal.g
        assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and np.ptp(ratio) > 0.05


# --------------------------------------------------------------------------- short batch

SHORT = hj.SimConfig(t_final=0.5, save_every=1, v_max=24.0)
N_DIST, N_PARAMS = 2, 1


@pytest.fixture(scope="module")
def short_run():
    """The experiment's batch on SHORT (one compile serves the four laws)."""
    k_dist, k_params = jax.random.split(jax.random.key(0))
    keys = [jax.random.fold_in(k_dist, i) for i in range(N_DIST)]
    plants = paper_setup.sample_params(k_params, N_PARAMS)
    gains = hj.paper_gains()
    trajs, mets = paper.simulate_all(gains, np.asarray(X0), keys, plants, SHORT, N_DIST, N_PARAMS)
    # The same batch stands in for the saturated and the sampled-data runs.
    res = paper.summarise(trajs, mets, mets, mets, gains, SHORT, N_DIST, N_PARAMS)
    res["settings"] = paper.settings(0, gains, SHORT, plants, N_DIST, SHORT.v_max)
    return keys, trajs, res


def test_batch_member_is_the_plain_simulation(short_run):
    """A member of the batch-last, law-switched batch is what simulate computes."""
    keys, trajs, res = short_run
    traj = hj.simulate(hj.paper_gains(), hj.scenarios.reference("tracking"), hj.PAPER_X0,
                       config=SHORT,
                       disturbance=hj.disturbances.bounded_random(keys[0], paper_setup.D_BAR))
    member = trajs["tsc"]["tracking"]["dist_0"]
    np.testing.assert_allclose(member.x, np.asarray(traj.x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(member.V, np.asarray(traj.V), rtol=1e-4, atol=1e-3)
    got = res["tracking"]["controllers"]["tsc"]["realisation0"]
    np.testing.assert_allclose(got["rms_voltage"],
                               float(metrics.rms_voltage(traj.metrics.effort, SHORT.t_final)),
                               rtol=1e-5)
    assert got["saturated_fraction"] > 0 and np.max(got["v_peak"]) <= SHORT.v_max


def test_short_batch_members(short_run):
    _, trajs, res = short_run
    for case in CASES:
        for name in CONTROLLERS:
            members = trajs[name][case]
            assert set(members) == {"dist_0", "dist_1", "zero", "full", "param_0"}
            # x_hat(0) = x(0) without disturbance: the observer copies the plant exactly.
            assert np.max(np.abs(members["full"].x - members["full"].x_hat)) == 0.0
            assert np.all(members["zero"].d == 0) and np.max(np.abs(members["dist_1"].d)) <= 2.0
        zero = trajs["tsc"][case]["zero"]
        want = jax.vmap(paper_setup.reference(case))(jnp.asarray(zero.t))[0]
        np.testing.assert_allclose(zero.ref, np.asarray(want), rtol=0, atol=1e-6)


def test_report_and_figures_from_the_short_batch(short_run, tmp_path):
    _, trajs, res = short_run
    # Saturated for the whole 0.5 s, some laws have no chattering at all: ratios 0/0.
    with np.errstate(invalid="ignore", divide="ignore"):
        md = paper_report.report(res)
    for case in CASES:
        assert f"## {paper_setup.TITLES[case]}" in md and f"![{case}](compare_{case}.png)" in md
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["realisation0"]
            assert f"| {paper_report._f(m['rms_voltage'], '.4g')} |" in md
    # Per case a comparison table and a chattering table (the other tables start with the
    # case's name).
    assert sum(line.startswith("| TSC + NSO (paper) |") for line in md.splitlines()) == 4
    assert md.count("| controller | total variation V_p / V_y [V/s] | RMS dV/dt V_p / V_y "
                    "[V/s] | power above 10 Hz V_p / V_y [%] |") == 2
    m = res["tracking"]["controllers"]["smc"]["sampled"]["realisation0"]
    assert np.shape(m["slew_rms"]) == np.shape(m["high_band_share"]) == (2,)
    assert "**Bounded and smooth control**" in md
    sink = paper_figures._Sink(tmp_path, 30, [])
    paper_figures.compare_figure(trajs, "tracking", sink)
    paper_figures.theorem_figure(trajs, res, sink)
    assert sink.files == ["compare_tracking.png", "theorem1.png"]
    assert all((tmp_path / f).stat().st_size > 1000 for f in sink.files)


# --------------------------------------------------------------------------- experiment (slow)

@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("paper"))
    res = paper.main(out=out, quick=True, progress=False)
    return out, res


@pytest.mark.slow
def test_quick_run_writes_everything(quick_run):
    out, res = quick_run
    names = set(os.listdir(out))
    figs = [f"fig{n:02d}_{c}_{w}.png" for c, n0 in (("regulation", 2), ("tracking", 7))
            for n, w in zip(range(n0, n0 + 5), ("pitch", "yaw", "pitch_estimation",
                                                "yaw_estimation", "voltages"))]
    extra = ["compare_regulation.png", "compare_tracking.png", "chattering.png", "theorem1.png",
             "saturation.png", "uncertainty.png"]
    for f in figs + extra + ["metrics.json", "comparison.md"]:
        assert f in names, f
        assert os.path.getsize(os.path.join(out, f)) > 1000, f
    # Strict JSON: no NaN or Infinity tokens (never-settled times are null).
    with open(os.path.join(out, "metrics.json")) as fh:
        js = json.load(fh, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    mask = os.umask(0)
    os.umask(mask)
    for f in ("metrics.json", "comparison.md", "fig02_regulation_pitch.png"):
        assert os.stat(os.path.join(out, f)).st_mode & 0o777 == 0o666 & ~mask, f
    assert set(js) == {"settings", *CASES}
    assert js["settings"]["t_final"] == 3.0 and js["settings"]["figures"] == figs + extra
    md = open(os.path.join(out, "comparison.md")).read()
    assert md.count("| TSC + NSO (paper) |") >= 4
    assert "**No chattering, unlike SMC**" in md and "**Faster convergence" in md


@pytest.mark.slow
def test_quick_run_metrics_are_sane(quick_run):
    _, res = quick_run
    for case in CASES:
        c = res[case]["controllers"]
        for name in CONTROLLERS:
            m = c[name]["realisation0"]
            assert not m["diverged"]
            assert np.all(np.isfinite(m["ise"])) and np.all(m["ise"] > 0)
            assert np.all(m["v_peak"] >= m["v_rms"])
        tsc = c["tsc"]["realisation0"]
        assert 0.3 < tsc["settling_time_max"] < 2.0
        assert tsc["ss_error_max"] < 0.01
        assert 0.0 < tsc["observer_time_max"] < 2.0
        th = res[case]["theorem1"]
        assert th["full_state"]["max_estimation_error"] == 0.0   # full state, honestly
        # Eq. (14) holds with full state: max|psi| < 1e-3 before the bound.
        assert th["full_state"]["t_psi_below"][2] < th["full_state"]["bound"]
        sat = c["tsc"]["saturation"]["realisation0"]
        assert np.max(sat["v_peak"]) <= 24.0 < sat["v_cmd_peak"]    # applied vs commanded
        assert sat["saturated_fraction"] > 0.0


@pytest.mark.slow
def test_smc_chatters_much_more_than_tsc(quick_run):
    _, res = quick_run
    for case in CASES:
        c = res[case]["controllers"]
        for member in ("realisation0", "zero_disturbance"):
            tsc = c["tsc"]["sampled"][member]["chattering_total"]
            smc = c["smc"]["sampled"][member]["chattering_total"]
            assert smc > 10 * tsc, (case, member, smc, tsc)
        # Continuous-time runs with the disturbance show it too.
        assert (c["smc"]["realisation0"]["chattering_total"]
                > 5 * c["tsc"]["realisation0"]["chattering_total"])


@pytest.mark.slow
def test_lqr_stabilises_regulation(quick_run):
    _, res = quick_run
    for member in ("realisation0", "zero_disturbance", "full_state"):
        m = res["regulation"]["controllers"]["lqr"][member]
        assert not m["diverged"]
        assert m["ss_error_max"] < 0.02
        assert np.isfinite(m["settling_time_max"])


@pytest.mark.slow
def test_tables_print_the_one_rms_voltage(quick_run):
    """RMS |V| in comparison.md is metrics.rms_voltage: per channel, not the vector norm."""
    out, res = quick_run
    md = open(os.path.join(out, "comparison.md")).read()
    for case in CASES:
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["realisation0"]
            # The online effort against the saved V's per-channel RMS (both channels'
            # quadratic mean); they differ by the rectangle vs trapezoid rule only.
            np.testing.assert_allclose(m["rms_voltage"], np.sqrt(np.mean(np.square(m["v_rms"]))),
                                       rtol=1e-2)
            assert f"| {paper_report._f(m['rms_voltage'], '.4g')} |" in md


def test_cli_help_and_bad_input(capsys):
    helptext = paper._parser().format_help()
    for flag in ("--out", "--seed", "--t-final", "--quick", "--n-disturbances", "--n-params",
                 "--v-max", "--no-progress"):
        assert flag in helptext
    assert paper.cli(["--n-disturbances", "0"]) == 2
    assert paper.cli(["--t-final", "0.0005"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 2 and "Traceback" not in err


def test_cli_refuses_bad_output_paths_before_simulating(tmp_path, monkeypatch, capsys):
    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated before checking --out")
    monkeypatch.setattr(paper, "simulate_all", no_simulation)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, message in (("", "--out must be a directory path"),
                         (str(a_file), "exists and is not a directory"),
                         (str(a_file / "sub"), "is not writable")):
        assert paper.cli(["--out", out, "--quick", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err, err
