"""Dominance over the paper gains: the minimax ratio ``f`` (``tuning.dominance``), its batched
numbers against the rig study's summary, the CMA-ES polish, and ``experiments.rig.dominance``."""
import json

import jax
import numpy as np
import pytest

from experiments.rig import dominance as dom
from tuning import dominance as dm


def test_worst_ratio_names_the_binding_number():
    paper = np.array([0.27, 160.0, 280.0, 220.0, 350.0, 9.9, 1.4e-3, 1.5e-3])
    f, j = dm.worst_ratio(paper.copy(), paper, 1.5)
    assert f == pytest.approx(1.5) and dm.NAMES[j] == "error θ from 2 s"
    better = paper * np.array([0.9, 0.8, 0.99, 0.9, 0.9, 0.95, 0.5, 0.6])
    f, j = dm.worst_ratio(better, paper, 1.5)
    assert f == pytest.approx(0.99) and dm.NAMES[j] == "chattering y"
    steppy = better * np.array([1, 1, 1, 1, 1.2, 1, 1, 1])     # smaller variation, bigger steps
    f, j = dm.worst_ratio(steppy, paper, 1.5)
    assert f == pytest.approx(1.08) and dm.NAMES[j] == "RMS dV/dt y"
    assert dm.worst_ratio(np.full(8, np.inf), paper, 1.5)[0] == np.inf
    assert np.all(dm.numbers_of_summaries({"nominal": {"failed": 1}}) == np.inf)


def test_off_model_plants_add_their_chattering_and_errors():
    s = {"failed": 0, "ise": 0.3, "chattering": [100.0, 200.0], "slew_rms": [150.0, 250.0],
         "rms_voltage": 9.0, "rms_error": [1e-3, 2e-3]}
    lag = dict(s, chattering=[50.0, 60.0], slew_rms=[70.0, 80.0], rms_error=[4e-3, 5e-3])
    nums = dm.numbers_of_summaries({"nominal": s, "lag 0.1 s + Coulomb": lag})
    np.testing.assert_allclose(nums, [0.3, 100, 200, 150, 250, 9, 1e-3, 2e-3,
                                      50, 60, 70, 80, 4e-3, 5e-3])
    names = dm.labels(["nominal", "lag 0.1 s + Coulomb"])
    assert len(names) == 14 and names[-1] == "lag 0.1 s + Coulomb: error α from 2 s"
    assert names[10] == "lag 0.1 s + Coulomb: RMS dV/dt p"
    worse = nums.copy()
    worse[12] *= 0.7                                       # the lag plant's θ error: 0.7 x 1.5
    f, j = dm.worst_ratio(worse, nums, 1.5, n_plants=2)
    assert f == pytest.approx(1.5) and j in (6, 7, 13)
    halved_errors = nums.copy()
    halved_errors[[6, 7, 12, 13]] *= 0.5                   # 1.5 x 0.5 = 0.75 < 1: only ties bind
    f, j = dm.worst_ratio(halved_errors, nums, 1.5, n_plants=2)
    assert f == pytest.approx(1.0) and j not in (6, 7, 12, 13)
    assert np.all(dm.numbers_of_summaries({"nominal": s, "lag": {"failed": 2}})[8:] == np.inf)


def test_a_tiny_search_improves_on_its_start_and_reports_the_test_set(tmp_path):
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
    f, j = dm.worst_ratio(dm.numbers_of_summaries(run["test"]), dm.numbers_of_summaries(res["paper_test"]), 1.5)
    assert f == pytest.approx(run["f_test"]) and run["binding_test"] == f"nominal: {dm.NAMES[j]}"
    best = json.loads((tmp_path / "dominance_gains.json").read_text())
    assert best["f_search"] == min(r["f_search"] for r in res["runs"])
    hj.io.load_gains(tmp_path / "dominance_gains.json")
    assert "| paper |" in (tmp_path / "dominance.md").read_text()


@pytest.mark.slow
def test_a_filtered_search_keeps_its_filter_in_the_gains_file(tmp_path):
    import heli_jax as hj
    from heli_jax.laws import lag
    assert dom.cli(["--filter", "--offmodel", "0.1", "--generations", "1", "--popsize", "3",
                    "--search-n", "2", "--test-n", "2", "--t-final", "2.5", "--out", str(tmp_path),
                    "--no-progress"]) == 0
    doc = json.loads((tmp_path / "dominance_gains.json").read_text())
    law = lag.from_record(doc)
    assert law is not None and np.all(np.asarray(law.tau_f) > 0)
    hj.io.load_gains(tmp_path / "dominance_gains.json")
    md = (tmp_path / "dominance.md").read_text()
    assert "filter τ, τ_f p / y [ms]" in md and "| paper |  |  | none |" in md
    run = json.loads((tmp_path / "dominance.json").read_text())["runs"][0]
    assert run[lag.RECORD_KEY] == doc[lag.RECORD_KEY]


def test_bad_input_is_one_line(tmp_path, capsys):
    import heli_jax as hj
    assert dom.cli(["--factor", "0", "--out", str(tmp_path)]) == 2
    assert dom.cli(["--start", str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2
    filtered = tmp_path / "filtered.json"
    filtered.write_text(json.dumps(dict(hj.paper_gains().to_dict(),
                                        lag_compensation={"tau": 0.001, "tau_f": 0.01})))
    assert dom.cli(["--start", str(filtered), "--out", str(tmp_path)]) == 2     # no --filter
    filtered.write_text(json.dumps(dict(hj.paper_gains().to_dict(), lag_compensation=[1])))
    assert dom.cli(["--filter", "--start", str(filtered), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("error: ") for line in err)
    assert "--filter" in err[2] and "lag_compensation must be" in err[3]


def test_batched_numbers_are_the_rig_studys_on_the_same_samples():
    """Candidates x samples in one program give the rig study's summary numbers (float32
    reductions), chunks average exactly, and the paper gains score the factor against themselves."""
    import heli_jax as hj
    from experiments.rig.offmodel import summarise_in
    rig = hj.get_rig("quanser_2dof")
    cfg = rig.config(hj.SimConfig(t_final=2.5, save_every=1), encoders=True)
    numbers = dm.Numbers(rig, "rig-tracking", cfg)
    from experiments.rig.study import windows
    assert numbers.t_start == windows(cfg.t_final)[0] and dm.T_START == windows(10.0)[0]
    chunk = numbers.sample_set(3, jax.random.key(5))
    paper = hj.paper_gains()
    other = paper._replace(l=np.array([60.0, 30.0], np.float32),
                           kappa=np.array([1.0, 3.0], np.float32))
    from heli_jax.evaluation import cost
    from tuning import population as tpop
    vs = np.stack([np.asarray(tpop.flatten(cost.to_log(g)), float) for g in (paper, other)])
    got = numbers.on(vs, [chunk])
    for row, g in zip(got, (paper, other)):
        want = dm.numbers_of_summaries(
            {"nominal": summarise_in(rig.params, g, None, "rig-tracking", *chunk, rig, cfg)})
        np.testing.assert_allclose(row, want, rtol=2e-4)
    np.testing.assert_array_equal(numbers.on(vs, [chunk, chunk]), got)
    f, _ = dm.worst_ratio(got[0], got[0])
    assert f == pytest.approx(dm.FACTOR)
    assert dm.worst_ratio(got[1], got[0])[0] != pytest.approx(dm.FACTOR)


def test_filtered_numbers_in_off_model_plants_keep_the_plants_order():
    """With a lagged, frictional plant beside the nominal one (whose label sorts after it),
    each plant's numbers are the rig study's, in the order of ``labels``; the search's
    voltage filter is :mod:`heli_jax.laws.lag`'s law, and ``NO_FILTER`` is the TSC alone."""
    import heli_jax as hj
    from experiments.rig.offmodel import plants, summarise_in
    rig = hj.get_rig("quanser_2dof")
    cfg = rig.config(hj.SimConfig(t_final=2.5, save_every=1), encoders=True)
    pl = plants(rig, (0.1,))
    assert sorted(pl) != list(pl)                          # "lag ..." sorts before "nominal"
    numbers = dm.Numbers(rig, "rig-tracking", cfg, pl, filtered=True)
    chunk = numbers.sample_set(2, jax.random.key(3))
    from heli_jax.evaluation import cost
    from tuning import population as tpop
    v = np.asarray(tpop.flatten(cost.to_log(hj.paper_gains())), float)
    lead = dm.filter_coords((0.02, 0.005), (0.01, 0.02))   # a lead in pitch, a low-pass in yaw
    got = numbers.on(np.stack([np.r_[v, dm.NO_FILTER], np.r_[v, lead]]), [chunk])
    for row, law in zip(got, (None, dm.filter_law(lead))):
        want = dm.numbers_of_summaries({lab: summarise_in(p, hj.paper_gains(), law, "rig-tracking",
                                                          *chunk, rig, cfg)
                                        for lab, p in pl.items()})
        np.testing.assert_allclose(row, want, rtol=2e-4)
    assert len(got[0]) == len(dm.labels(pl)) == 14
    assert not np.allclose(got[0], got[1], rtol=1e-2)      # the filter changes every plant's
    lo, hi = numbers.bounds(_problem())
    assert lo.shape == hi.shape == (14,) and np.all(lo[10:] < lead) and np.all(lead < hi[10:])


def test_filter_coordinates_and_the_gains_files_record():
    from heli_jax.laws import lag
    c = dm.filter_coords((0.02, 0.005), (0.01, 0.02))
    np.testing.assert_allclose(c, np.log([2.0, 0.25, 0.01, 0.02]))
    law = dm.filter_law(c)
    np.testing.assert_allclose(law.tau, [0.02, 0.005], rtol=1e-6)
    np.testing.assert_allclose(law.tau_f, [0.01, 0.02], rtol=1e-6)
    off = dm.filter_law(dm.NO_FILTER)
    assert np.all(np.asarray(off.tau) == 0) and np.all(np.asarray(off.tau_f) == 0)
    rec = lag.to_record(law)
    back = lag.from_record({"T": [1.0] * 4, lag.RECORD_KEY: rec})
    np.testing.assert_allclose(back.tau, law.tau)
    np.testing.assert_allclose(back.tau_f, law.tau_f)
    assert lag.from_record({"T": [1.0] * 4}) is None
    with pytest.raises(ValueError, match="lag_compensation must be"):
        lag.from_record({lag.RECORD_KEY: {"tau": 0.1}})
    with pytest.raises(ValueError, match=">= 0"):
        lag.from_record({lag.RECORD_KEY: {"tau": -0.1, "tau_f": 0.01}})


def test_cma_es_steps_each_coordinate_by_its_own_scale():
    from tuning.gradient_free import CMAES
    v0 = np.zeros(4)
    box = (np.full(4, -50.0), np.full(4, 50.0))
    es = CMAES(v0, None, popsize=200, sigma0=0.1, seed=3, bounds=box, stds=[1.0, 1.0, 6.0, 6.0])
    spread = es.ask().std(axis=0)
    np.testing.assert_allclose(spread, [0.1, 0.1, 0.6, 0.6], rtol=0.2)


class _Quadratic:
    """A stand-in for :class:`tuning.dominance.Numbers`: the six numbers of a smooth bowl whose
    minimum (the paper gains' log-gains + 0.3) beats the paper gains' on every one."""

    plants = {"nominal": None}
    filtered = False

    def __init__(self, interrupt_at=None):
        self.calls, self.interrupt_at = 0, interrupt_at

    def on(self, vs, chunks):
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        d = np.sum((np.asarray(vs) - (_V_PAPER + 0.3)) ** 2, axis=1, keepdims=True)
        return np.hstack([0.5 + d] * 6 + [(0.5 + d) / 1.5] * 2)


def _v_paper():
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from tuning import population as tpop
    return np.asarray(tpop.flatten(cost.to_log(hj.paper_gains())), float)


_V_PAPER = _v_paper()


def _problem():
    from tuning import optimize
    from tuning.problem import Problem
    return Problem.from_options(optimize.resolve_options(
        ["--rig", "quanser_2dof", "--tune-D"]))


def test_polish_keeps_the_best_it_saw_and_reports_each_improvement():
    paper = _Quadratic().on(_V_PAPER[None], None)[0]                  # f(paper) = 1.5
    seen = []
    res = dm.polish(_Quadratic(), None, _V_PAPER, paper, _problem(), generations=30,
                    popsize=6, sigma0=0.3, on_best=lambda v, f: seen.append(f))
    assert res["trace"][0] == pytest.approx(1.5) and res["f"] < 1.0
    assert res["trace"] == sorted(res["trace"], reverse=True) and seen[-1] == res["f"]
    assert res["generations"] == 30 and not res["interrupted"]
    assert res["binding"].startswith("nominal: ")


def test_polish_ctrl_c_returns_the_best_so_far():
    paper = _Quadratic().on(_V_PAPER[None], None)[0]
    res = dm.polish(_Quadratic(interrupt_at=4), None, _V_PAPER, paper, _problem(),
                    generations=50, popsize=6, sigma0=0.1)
    assert res["interrupted"] and res["generations"] == 2 and len(res["trace"]) == 3
    assert res["f"] == min(res["trace"])


def test_polish_is_a_rig_option_only():
    from tuning import optimize, options
    assert optimize.resolve_options(["--rig", "quanser_2dof"]).polish == "dominance"
    assert optimize.resolve_options([]).polish == "none"
    assert optimize.resolve_options(["--rig", "quanser_aero"]).polish == "none"
    with pytest.raises(options.UsageError, match="--polish dominance compares"):
        optimize.resolve_options(["--polish", "dominance"])
    with pytest.raises(options.UsageError, match="--polish-samples"):
        optimize.resolve_options(["--rig", "quanser_2dof", "--polish-samples", "0"])
    a = jax.random.key_data(dm.polish_key(0, "search"))
    b = jax.random.key_data(dm.polish_key(0, "test"))
    assert not np.array_equal(a, b) and not np.array_equal(a, jax.random.key_data(jax.random.key(0)))


def test_polish_starts_from_a_point_an_ulp_outside_the_box():
    """A start on the box's edge (a gain at its bound), rounded through float32, is clipped."""
    from tuning import population as tpop
    lo, _ = tpop.log_bounds(_problem())
    v0 = _V_PAPER.copy()
    v0[4] = lo[4] - 1e-7                                   # kappa_1 just below its floor
    paper = _Quadratic().on(_V_PAPER[None], None)[0]
    res = dm.polish(_Quadratic(), None, v0, paper, _problem(), generations=1, popsize=6)
    assert res["generations"] == 1 and np.all(np.asarray(res["v"]) >= lo)


def test_the_tuners_polish_keeps_what_beats_its_start_and_records_the_verdict(tmp_path):
    """``tuning.dominance.polish_stage`` on a tiny budget: from the paper gains (the better start when the
    gradient steps' gains are the paper's), the verdict on its own test samples."""
    from tuning import optimize
    from tuning.dominance import polish_stage as polish
    from tuning.run import setup
    opts = optimize.resolve_options(["--rig", "quanser_2dof", "--eval-horizon", "2.5",
                                     "--polish-generations", "2", "--polish-samples", "2",
                                     "--out", str(tmp_path), "--no-progress"])
    ctx, state = setup(opts)
    ctx.heldout = lambda theta: ({"cost": 0.5}, None)      # the held-out set is not drawn here
    polish(ctx, state)
    p = state.polish
    assert p["done"] and not p["interrupted"] and p["generations"] == 2
    assert p["start"] == "paper gains" and p["f_gradient"] == pytest.approx(dm.FACTOR)
    assert p["f_search"] <= dm.FACTOR and len(p["trace"]) == 3
    assert p["kept"] == ("polish" if p["f_search"] < dm.FACTOR else "start")
    assert len(p["numbers"]["names"]) == len(p["numbers"]["tuned_test"]) == len(dm.NAMES)
    f, _ = dm.worst_ratio(p["numbers"]["tuned_test"], p["numbers"]["paper_test"])
    assert f == pytest.approx(p["f_test"]) and p["dominates_test"] == (f <= 1.0)
    assert state.best_heldout == 0.5
    before = state.best_theta
    polish(ctx, state)                                     # done: a resumed run does not redo it
    assert state.best_theta is before
    from tuning.rig_report import polish_line
    assert polish_line(p).startswith("dominance over the paper gains")
