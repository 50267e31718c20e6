"""The tuner on a rig: --rig / --rig-file, the rig's loop and defaults, the LQR+I column, bad rigs, the paper rig unchanged."""
from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import scenarios
from tuning import optimize, options, problem as tp, rig_report
from tuning.run import run

RIG_FILE = "rigs/quanser_2dof.toml"
# A rig run small enough for a test: short horizons, tiny batches (the compiles dominate).
TINY = ["--batch", "2", "--heldout", "2", "--test", "2", "--horizon", "1.2",
        "--metric-start", "1.0", "--eval-horizon", "2.5", "--iterations", "2",
        "--eval-every", "1", "--no-progress"]


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err


def test_rig_lists_match_the_library():
    assert options.RIGS == tuple(hj.RIGS)
    assert options.RIG_CASES == scenarios.RIG_CASES
    assert options.CASES == scenarios.CASES
    assert {"rig", "rig_file", "metric_start"} <= set(options.RESUME_KEYS)


def test_rig_flag_picks_the_case_the_defaults_and_the_folder():
    o = optimize.resolve_options(["--rig", "quanser_2dof"])
    assert o.rig_spec == hj.get_rig("quanser_2dof") and o.rig_name == "quanser_2dof"
    assert o.case == "rig-tracking"
    assert o.out_dir == "results/rig/quanser_2dof/rig-tracking"
    for k, v in options.RIG_DEFAULTS.items():
        assert getattr(o, k) == v, k
    # A flag the user gives wins over the rig default; the case too.
    o = optimize.resolve_options(["--rig", "quanser_2dof", "--case", "rig-regulation",
                                  "--iterations", "7"])
    assert (o.case, o.iterations) == ("rig-regulation", 7)
    assert o.out_dir == "results/rig/quanser_2dof/rig-regulation"
    assert o.horizon == options.RIG_DEFAULTS["horizon"]


def test_rig_file_gives_the_same_rig_and_problem():
    a = optimize.resolve_options(["--rig-file", RIG_FILE])
    b = optimize.resolve_options(["--rig", "quanser_2dof"])
    assert a.rig_spec == b.rig_spec and a.out_dir == b.out_dir
    assert tp.Problem.from_options(a) == tp.Problem.from_options(b)   # the same compiled code
    assert a.to_dict()["rig_file"] == RIG_FILE


def test_paper_rig_is_unchanged():
    default, paper = optimize.resolve_options([]), optimize.resolve_options(["--rig", "paper"])
    assert default.rig_spec == paper.rig_spec == hj.get_rig("paper")
    assert default.out_dir == paper.out_dir == "results/tuning/tracking"
    assert options.TuneOptions.create() == options.TuneOptions()
    for o in (default, paper):
        p = tp.Problem.from_options(o)
        assert p == tp.Problem() and p.rig is None and not p.on_rig
        # The configs of the paper rig, field for field as before there were rigs.
        assert p.train_config == hj.SimConfig(dt=1e-3, t_final=4.0, save_every=100, remat=True,
                                              adjoint="recompute")
        assert p.eval_config == hj.SimConfig(dt=1e-3, t_final=10.0, save_every=10)
        assert p.params == hj.PlantParams()
        assert tp.lab_controller(p) is None
    # The paper cases' samples: x(0) = paper x(0) + U(-s, s), bit for bit.
    key = jax.random.key(3)
    got = tp.sample_batch(key, 8, tp.Problem())
    _, k_ic, _ = scenarios.sample_keys(key, np.arange(8))
    lo = np.asarray(scenarios.PAPER_X0, np.float32) - 0.5
    want = scenarios.initial_states(k_ic, lo, lo + 2 * 0.5)
    np.testing.assert_array_equal(np.asarray(got.x0), np.asarray(want))


def test_rig_problem_runs_the_rigs_loop():
    o = optimize.resolve_options(["--rig", "quanser_2dof"])
    p = tp.Problem.from_options(o)
    rig = hj.get_rig("quanser_2dof")
    assert p.on_rig and p.params == rig.params
    for cfg, t_final in ((p.train_config, o.horizon), (p.eval_config, o.eval_horizon)):
        assert cfg.control == "sampled" and cfg.control_period == pytest.approx(1e-3)
        assert cfg.v_limits == (24.0, 15.0) and cfg.encoder_step == rig.encoder_step
        assert cfg.pitch_range == rig.pitch_range and cfg.t_final == t_final
        assert cfg.metric_start == o.metric_start
    assert isinstance(tp.lab_controller(p), hj.lqr_i.LQRI)
    assert not p.train_config.remat and p.train_config.adjoint == "recompute"
    # x(0) from the rig case's box, inside the stops.
    b = tp.sample_batch(jax.random.key(0), 64, p)
    lo, hi = np.array(scenarios.RIG_IC_BOX[0]), np.array(scenarios.RIG_IC_BOX[1])
    assert np.all((np.asarray(b.x0) >= lo) & (np.asarray(b.x0) <= hi))
    floor = tp.quantisation_floor(p)
    np.testing.assert_allclose(floor, np.array(rig.encoder_step) / math.sqrt(12))


@pytest.mark.parametrize("argv, message", [
    (["--rig-file", "/nonexistent/rig.toml"], "rig file not found"),
    (["--rig-file", "rigs/quanser_2dof.yaml"], "must end in .toml or .json"),
    (["--rig", "quanser_2dof", "--rig-file", RIG_FILE], "--rig and --rig-file are exclusive"),
    (["--rig", "quanser_2dof", "--case", "tracking"], "outside rig quanser_2dof's pitch range"),
    (["--rig", "quanser_2dof", "--v-max", "10"], "conflicts with rig quanser_2dof's own limits"),
    (["--case", "rig-tracking", "--ic-spread", "0.2"], "--ic-spread applies to the paper's"),
    (["--case", "rig-tracking", "--metric-start", "3", "--horizon", "3"],
     "--metric-start 3 must be below --horizon 3"),
])
def test_bad_rig_input_exits_2_with_one_line(argv, message, capsys, monkeypatch):
    for name in ("calibrate", "calibrate_with_step", "make_train_step", "make_evaluate"):
        monkeypatch.setattr(tp, name, lambda *a, **k: pytest.fail("simulated"))
    assert optimize.main(argv + ["--out", "/tmp/heli-jax-never-written"]) == 2
    _one_line_error(capsys, message)


def test_bad_rig_name_and_bad_rig_file_field(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:                   # argparse: one line, exit 2
        optimize.main(["--rig", "trms"])
    assert e.value.code == 2
    _one_line_error(capsys, "invalid choice: 'trms'")
    bad = tmp_path / "bad.toml"
    bad.write_text(open(RIG_FILE).read().replace("v_max = [24.0, 15.0]", "v_max = [24.0, -1]"))
    assert optimize.main(["--rig-file", str(bad), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "v_max must be a pair of numbers > 0")
    cfg = tmp_path / "c.toml"                              # through a config file too
    cfg.write_text('rig = "trms"\n')
    assert optimize.main(["--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "rig must be one of paper, quanser_2dof")


def _fake_set(scale: float) -> dict:
    return {"cost": 1.1 * scale, "ise": 0.01 * scale, "ise_whole": 0.27 * scale,
            "rms_error_2s": [1.4e-3 * scale, 1.5e-3 * scale], "ss_error_counts": 1.5 * scale,
            "ss_error_counts_worst": 2.0 * scale, "rms_voltage": 10.0,
            "rms_voltage_channels": [12.5, 6.2 * scale], "peak_voltage_channels": [24.0, 15.0],
            "rms_voltage_channels_2s": [12.4, 4.9],
            "sat_fraction": 0.05, "failures": 0, "chattering": [161.0 * scale, 278.0],
            "slew_rms": [900.0 * scale, 1200.0], "high_band_share": [0.004, 0.02 * scale]}


def test_rig_report_table_and_ratios(tmp_path):
    sets = {k: {"paper": _fake_set(1.0), "tuned": _fake_set(0.5), "lqr_i": _fake_set(2.0)}
            for k in ("heldout", "test")}
    for v in sets.values():
        v.update(rig_report.compare_rig(v["paper"], v["tuned"], v["lqr_i"]))
    t = sets["test"]
    assert t["ise_reduction_vs_lqr_i"] == pytest.approx(4.0)
    assert t["rms_error_2s_reduction"] == pytest.approx([2.0, 2.0])
    assert t["rms_voltage_channels_ratio"] == pytest.approx([1.0, 0.5])
    p = tp.Problem.from_options(optimize.resolve_options(["--rig", "quanser_2dof"]))
    s = {"case": "rig-tracking", "rig": hj.get_rig("quanser_2dof").to_dict(),
         "quantisation_floor": tp.quantisation_floor(p), "loop": rig_report.loop_settings(p),
         **sets}
    rig_report.write_table(tmp_path / "table.md", s)
    text = (tmp_path / "table.md").read_text()
    lines = text.splitlines()
    assert lines[2].count("|") == 8 and "held-out LQR+I (lab)" in lines[2]
    assert "| RMS error from 2 s, θ [mrad] | 1.4 | 0.7 | 2.8 | 1.4 | 0.7 | 2.8 |" in text
    assert "ISE 4.00x below LQR+I's" in text and "θ 0.443 mrad, α 0.221 mrad" in text
    assert "limits ±24/±15 V" in text
    assert "| chattering from 2 s (total variation), V_p [V/s] | 161 | 80.5 | 322 |" in text
    assert "| V_y power above 10 Hz from 2 s [%] | 2 | 1 | 4 | 2 | 1 | 4 |" in text


@pytest.mark.slow
def test_rig_smoke_run_writes_every_output(tmp_path):
    """The whole rig run at a tiny budget (its compiles take a minute or more on two cores)."""
    out = tmp_path / "rig"
    summary = run(optimize.resolve_options(["--rig", "quanser_2dof"] + TINY
                                           + ["--polish-generations", "1", "--polish-samples",
                                              "2", "--out", str(out)]))
    for name in ("gains.json", "history.csv", "summary.json", "table.md", "trajectories.png",
                 "cost.png", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0, name
    s = json.loads((out / "summary.json").read_text())
    assert s["rig"] == hj.get_rig("quanser_2dof").to_dict()
    assert s["loop"]["v_limits"] == [24.0, 15.0] and s["loop"]["control"] == "sampled"
    assert json.loads((out / "gains.json").read_text())["rig"] == "quanser_2dof"
    for k in ("heldout", "test"):
        for c in ("paper", "tuned", "lqr_i"):
            d = s[k][c]
            assert len(d["rms_error_2s"]) == len(d["rms_voltage_channels"]) == 2
            assert all(v <= lim + 1e-4 for v, lim in zip(d["peak_voltage_channels"], (24, 15)))
            assert d["failures"] == 0 and 0 <= d["sat_fraction"] <= 1
            assert d["ss_error_counts"] >= 0 and d["ise_whole"] >= d["ise"]
        assert s[k]["ise_reduction_vs_lqr_i"] > 0
    assert summary["heldout"]["tuned"]["cost"] <= summary["heldout"]["paper"]["cost"]
    # The chattering budget: by default the paper gains' level on the training batch.
    b = s["cost"]["chatter_budget"]
    assert b["source"].startswith("the paper gains' level") and b["budget"] == b["paper_train"]
    assert all(v > 0 for v in b["budget"]) and len(b["active"]) == len(b["tuned_train"]) == 2
    assert "chattering budget (RMS dV/dt, p / y)" in (out / "table.md").read_text()
    assert isinstance(json.loads((out / "gains.json").read_text())["at_bounds"], list)
    # The dominance polish ran (the rig default) and its verdict is in every output.
    assert s["polish"]["done"] and s["polish"]["generations"] == 1
    assert json.loads((out / "gains.json").read_text())["dominance"]["f_test"] == \
        s["polish"]["f_test"]
    assert "dominance over the paper gains" in (out / "table.md").read_text()
    assert len(s["heldout"]["paper"]["slew_rms"]) == 2 and s["heldout"]["paper"][
        "chattering_interval"] == pytest.approx(1e-3)                 # every control period
    # The calibration through the compiled step is calibrate()'s, to rounding.
    p = tp.Problem.from_options(optimize.resolve_options(["--rig", "quanser_2dof"] + TINY))
    root = jax.random.key(0)
    cal = tp.sample_batch(jax.random.fold_in(root, 3), 2, p)
    want = tp.calibrate(cal, p, p.train_config)
    got = s["cost"]["train_refs"]
    for k in ("ise", "msv", "obs_err"):
        assert got[k] == pytest.approx(getattr(want, k), rel=1e-3), k   # float32 sums
