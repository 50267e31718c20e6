"""Reports that survive failure: every run failed, and a horizon shorter than a metric's window.

No simulation: the study's per-run summariser gets a hand-made batch of
failed trajectories, the tuner's table gets set summaries whose runs all
failed. Each report must show the failures as failures, print no improvement
ratio, and end without an exception.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import heli_jax as hj
from experiments.rig import study
from experiments.rig import report as srep
from tuning import reporting, rig_report
from tuning.run import _compare

RIG = hj.get_rig("quanser_2dof")


def _failed_batch(b=3, n=301, t_final=3.0):
    """A batch whose every run left the pitch range (NaN states after it did)."""
    t = np.tile(np.linspace(0.0, t_final, n), (b, 1))
    x = np.full((b, n, 4), np.nan)
    x[:, :10] = 0.1
    return SimpleNamespace(
        t=t, x=x, x_hat=x, ref=np.zeros((b, n, 2)), V=np.zeros((b, n, 2)),
        metrics=SimpleNamespace(ise=np.full(b, np.inf), effort=np.zeros(b),
                                sat_time=np.zeros(b)),
        failed=np.ones(b, bool), left_range=np.ones(b, bool), diverged=np.zeros(b, bool))


def test_ratio_is_undefined_over_failed_runs_and_shown_as_undefined():
    ok, bad = {"failures": 0}, {"failures": 2, "n": 4}
    assert reporting.ratio(2.0, 1.0, ok, ok) == 2.0
    assert reporting.ratio(2.0, 1.0, ok, bad) is None
    assert reporting.ratio(float("nan"), 1.0) is None
    assert reporting.fmt(None) == reporting.fmt(float("nan")) == "undefined"
    assert reporting.fmt(0.0) == "0"          # a zero stays a zero
    assert reporting.failed_note([("tuned", bad), ("paper", ok)]) == "tuned 2/4 runs failed"


def test_the_rig_study_reports_a_set_where_every_run_failed():
    cfg = RIG.config(hj.SimConfig(t_final=3.0, save_every=1))
    with np.errstate(invalid="ignore"):   # the failed runs' NaN states
        s = study.summarise(_failed_batch(), RIG, cfg, encoders=True)["summary"]
    assert s["failed"] == s["n"] == 3 and s["chattering"] is None
    cases = {"rig-tracking": {
        "title": "t", "bound": {"window_s": 1.5, "W": 1.0, "Omega": 1.0, "mean": 0.1,
                                "mean_per_channel": [0.05, 0.05], "tracking_voltage": None},
        "controllers": {name: {"encoders_on": dict(s, bound_ratio=None)}
                        for name in ("paper", "tuned", "lqr_i")}}}
    res = {"cases": cases, "monte_carlo": []}
    res["targets"] = srep.targets(res)
    t = res["targets"]["rig-tracking"]
    assert t["ise_lqr_i_over_tuned"] is None and t["ise_met_2x"] is None
    res["settings"] = dict(rig=RIG.to_dict(), n_test=3, seed=0, t_final=3.0, dt=1e-3,
                           simulate_s=0.0, total_s=0.0, notes=[], command="test")
    rows = srep.table_rows(res)
    assert rows[0]["chattering_p"] is None and rows[0]["failed"] == 3
    text = srep.report(res)
    assert "3/3" in text and "undefined (failed runs)" in text
    assert "× (target ≥ 2×: met" not in text


def _set(failures, n=4, ise=1.0):
    return dict(cost=1.0, ise=ise, ise_whole=ise, rms_voltage=2.0, n=n, failures=failures,
                rms_voltage_channels=[1.0, 1.0], rms_error_2s=[0.1, 0.1],
                rms_voltage_channels_2s=[1.0, 1.0], peak_voltage_channels=[5.0, 5.0],
                ss_error_counts=None, ss_error_counts_worst=None, sat_fraction=0.0,
                chattering=[1.0, 1.0], slew_rms=[1.0, 1.0], high_band_share=[0.1, 0.1])


@pytest.mark.parametrize("failed", [4, 1])   # every run, one run
def test_the_tuners_table_prints_no_ratio_over_failed_runs(failed):
    paper, tuned, lab = _set(failed), _set(failed, ise=0.1), _set(failed, ise=0.9)
    cmp = _compare(paper, tuned, lab)
    assert cmp["ise_reduction"] is None and cmp["ise_reduction_vs_lqr_i"] is None
    assert cmp["rms_error_2s_reduction"] == [None, None]
    loop = dict(dt=1e-3, control="sampled", control_period=1e-3, v_limits=None,
                encoder_step=None, pitch_range=None, eval_horizon=3.0, train_horizon=1.0,
                cost_metric_start=0.0)
    s = {"rig": {"name": "r"}, "case": "rig-tracking", "quantisation_floor": None,
         "loop": loop, "heldout": cmp, "test": cmp}
    text = "\n".join(rig_report.table_lines(s))
    assert "below LQR+I" not in text and f"{failed}/4 runs failed" in text
    assert "undefined" in text


def test_a_clean_set_keeps_its_ratios():
    cmp = _compare(_set(0), _set(0, ise=0.5), _set(0, ise=2.0))
    assert cmp["ise_reduction"] == 2.0 and cmp["ise_reduction_vs_lqr_i"] == 4.0
    assert math.isfinite(cmp["rms_voltage_ratio"])


def test_a_horizon_shorter_than_a_window_reports_the_metric_as_undefined():
    from tuning import problem as tp
    from tuning.options import TuneOptions
    opts = TuneOptions.create(rig="quanser_2dof", eval_horizon=1.5, horizon=1.0,
                              metric_start=0.5)
    problem = tp.Problem.from_options(opts)
    b, n = 2, 151
    t = np.linspace(0.0, 1.5, n)
    err = np.full((n, 2, b), 0.01)                    # (n, 2, B), as summarize builds it
    V = np.ones((b, n, 2))
    traj = SimpleNamespace(metrics=SimpleNamespace(sat_time=np.zeros(b)),
                           failed=np.zeros(b, bool), left_range=np.zeros(b, bool))
    f = tp._rig_figures(traj, t, err, V, problem)      # 1.5 s < the 2 s windows
    assert all(math.isnan(v) for v in f["rms_error_2s"] + f["rms_voltage_channels_2s"])
    assert math.isnan(f["ss_error_counts"]) and f["ise_whole"] > 0
    assert reporting.fmt(f["rms_error_2s"][0]) == "undefined"
