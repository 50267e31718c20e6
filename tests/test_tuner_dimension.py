"""The scheduled TSC and the dimension study: the law, its gradient, the report, the CLI."""
from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from experiments.race import dimension_report, worker as race_worker, dimension as tuner_dimension
from tuning import scheduled as ts

X0 = [2.0, 2.0, 3.0, 3.0]


def test_interpolation_knots_linear_between_constant_outside():
    table = jnp.array([[0.0, 1.0], [2.0, -1.0], [3.0, 5.0]])         # K = 3 knots at -1, 0, 1
    at = lambda r: np.asarray(ts.interpolate(table, -1.0, 1.0, jnp.asarray(r)))
    for r, row in zip((-1.0, 0.0, 1.0), table):
        np.testing.assert_allclose(at(r), row, atol=1e-6)
    np.testing.assert_allclose(at(-0.25), 0.25 * table[0] + 0.75 * table[1], atol=1e-6)
    np.testing.assert_allclose(at(0.6), 0.4 * table[1] + 0.6 * table[2], atol=1e-6)
    np.testing.assert_allclose(at(-3.0), table[0])
    np.testing.assert_allclose(at(7.0), table[2])
    # Trailing batch axes ride along; K = 1 is the constant table.
    batched = jnp.stack([table, 2 * table], axis=-1)
    np.testing.assert_allclose(np.asarray(ts.interpolate(batched, -1.0, 1.0, 0.5))[..., 1],
                               2 * at(0.5), atol=1e-6)
    np.testing.assert_allclose(ts.interpolate(table[:1], -1.0, 1.0, 0.3), table[0])


def test_flat_vector_round_trip_and_box():
    problem = ts.tp.Problem()
    th = ts.initial(3, problem)
    v = ts.flatten(th)
    assert v.shape == (ts.dimension(3),) == (16,)
    back = ts.unflatten(v, 3)
    for a, b in zip(back, th):
        np.testing.assert_array_equal(a, b)
    lo, hi = ts.log_bounds(3, problem)
    box = problem.log_box
    assert lo.shape == (16,) and np.all(lo[:12] == box[0].T) and hi[12] == box[1].kappa
    # The range the training window reaches: sin t on [0, 4] s; a full period spans all.
    assert ts.pitch_span("tracking", 4.0) == pytest.approx((np.sin(4.0), 1.0), abs=1e-6)
    assert ts.pitch_span("tracking", 0.3) == pytest.approx((0.0, np.sin(0.3)), abs=1e-6)
    assert ts.pitch_span("rig-tracking", 7.0) == pytest.approx((-0.35, 0.35), abs=1e-6)


@pytest.mark.parametrize("args, message", [
    ((np.zeros((2, 3)), -1.0, 1.0), r"shape \(K, 4\)"),
    ((np.zeros((0, 4)), -1.0, 1.0), r"shape \(K, 4\)"),
    ((np.full((2, 4), np.nan), -1.0, 1.0), "must be finite"),
    ((np.zeros((2, 4)), 1.0, 1.0), "lo < hi"),
])
def test_constructor_errors(args, message):
    with pytest.raises(ValueError, match=message):
        ts.scheduled(*args)


@pytest.mark.parametrize("k", [0, -2, 1.5, True])
def test_bad_knots(k):
    with pytest.raises(ValueError, match="knots K must be an integer >= 1"):
        ts.dimension(k)


def test_one_knot_is_plain_simulate():
    cfg = hj.SimConfig(t_final=0.3)
    ref = hj.scenarios.reference("tracking")
    gains = hj.paper_gains()._replace(T=jnp.asarray([0.05, 0.1, 0.07, 0.2]))
    law = ts.scheduled(jnp.log(gains.T)[None], -1.0, 1.0)
    a = hj.simulate(gains, ref, X0, config=cfg)
    b = hj.simulate(gains._replace(T=jnp.ones(4)), ref, X0, config=cfg, controller=law)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(b.metrics.ise, a.metrics.ise, rtol=1e-5)


def test_law_gradient_wrt_the_table_matches_central_differences():
    """The law itself (one call, no time loop): d V / d table, float64."""
    with jax.enable_x64(True):
        cfg = hj.SimConfig()
        gains = hj.paper_gains()
        y, x_hat = jnp.asarray([0.2, 0.6]), jnp.asarray([0.25, 0.3, 0.5, -0.2])
        ref = hj.scenarios.reference("tracking")(jnp.asarray(0.4))     # r_theta = 0.39
        table = jnp.log(jnp.asarray(gains.T))[None] + jnp.array([[0.1], [-0.2], [0.3]])

        def v(tab):
            law = ts.ScheduledTSC(tab, jnp.asarray(-1.0), jnp.asarray(1.0))
            return jnp.sum(law(y, x_hat, ref, gains, hj.PlantParams(), cfg)[0])

        v = jax.jit(v)
        g = jax.jit(jax.grad(v))(table)
        assert np.all(np.asarray(g[0]) == 0) and np.count_nonzero(np.asarray(g)) >= 4
        h = 1e-6
        for idx in np.ndindex(table.shape):
            e = jnp.zeros_like(table).at[idx].set(h)
            fd = (v(table + e) - v(table - e)) / (2 * h)
            np.testing.assert_allclose(g[idx], fd, rtol=1e-6, atol=1e-8)


@pytest.mark.slow
def test_gradient_wrt_the_table_matches_central_differences():
    with jax.enable_x64(True):
        cfg = hj.SimConfig(t_final=0.2, save_every=200)
        ref = hj.scenarios.reference("tracking")
        gains = hj.paper_gains()
        x0 = jnp.asarray([0.3, 0.0, 0.5, 0.0])     # the pitch reference sweeps knots 1-2

        def ise(table):
            law = ts.ScheduledTSC(table, jnp.asarray(-1.0), jnp.asarray(1.0))
            return hj.simulate(gains, ref, x0, config=cfg, controller=law).metrics.ise

        table = jnp.log(jnp.asarray(gains.T))[None] + jnp.array([[0.1], [-0.2], [0.3]])
        g = jax.jit(jax.grad(ise))(table)
        assert np.count_nonzero(np.asarray(g)) > 0
        f = jax.jit(ise)
        h = 1e-5
        for idx in [(1, 0), (1, 1), (2, 2), (0, 3)]:
            e = jnp.zeros_like(table).at[idx].set(h)
            fd = (f(table + e) - f(table - e)) / (2 * h)
            np.testing.assert_allclose(g[idx], fd, rtol=1e-4, atol=1e-9)


def _run(method, n, seed, cost):
    return {"case": "tracking", "method": method, "knots": (n - 4) // 4, "n": n, "seed": seed,
            "budget_s": 10.0, "rollouts": 100, "iterations": 5, "compile_s": 1.0,
            "setup_s": 1.5, "eval_s": 0.5, "wall_s": 11.5, "heldout_fingerprint": "f",
            "paper_heldout": {"cost": 1.0, "ise": 2.0, "rms_voltage": 100.0},
            "load_start": [1.0, 1.0, 1.0], "load_end": [1.2, 1.0, 1.0],
            "trace": [{"t": 11.5, "t_compute": 10.0, "rollouts": 100, "compile_s": 1.0,
                       "cost": cost, "ise": cost, "rms_voltage": 90.0}]}


@pytest.mark.parametrize("adam, first", [((0.6, 0.45, 0.4), 12), ((0.6, 0.4, 0.6), None),
                                         ((0.4, 0.4, 0.4), 8)])
def test_report_crossover(adam, first):
    runs = [_run("cmaes", n, s, 0.5) for n in (8, 12, 20) for s in range(2)]
    runs += [_run("adam", n, s, c) for n, c in zip((8, 12, 20), adam) for s in range(2)]
    rep = dimension_report.build(runs, {"case": "tracking", "budget_s": 10.0, "seeds": 2,
                                        "command": "x"})
    assert rep["crossover"]["n"] == first
    assert rep["crossover"]["adam_ahead_at"] == [n for n, c in zip((8, 12, 20), adam) if c < 0.5]
    text = dimension_report.summary(rep)
    assert ("No crossover up to n = 20" in text) == (first is None)
    assert "| 12 (2) | adam |" in text


@pytest.mark.parametrize("argv, message", [
    (["--knots", "0"], "knots K must be an integer >= 1"),
    (["--knots", "a,b"], "--knots must be comma-separated integers"),
    (["--knots", "2,2"], "distinct"),
    (["--methods", "lm"], "unknown or missing method lm"),
    (["--case", "regulation"], "unknown case"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--budget", "0"], "--budget must be > 0"),
    (["--horizon", "0.0003"], "not a whole number of steps"),
])
def test_bad_flags_are_one_line_exit_2(argv, message, capsys, tmp_path):
    assert tuner_dimension.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_unusable_out_is_one_line_exit_2(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert tuner_dimension.main(["--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tuner_dimension: error:" in err


def test_both_methods_and_every_k_get_the_race_s_heldout_set():
    """The workers draw the held-out set as the race's do (the end-to-end test checks the runs)."""
    settings = {"heldout": 3}
    race = race_worker.fingerprint(race_worker.fixed_sets(
        {"case": "tracking", "rig": None, "method": "lm", "settings": settings})[2])
    for method in ("cmaes", "adam"):
        for k in (1, 16):
            spec = {"case": "tracking", "rig": None, "method": method, "knots": k,
                    "settings": settings}
            assert race_worker.fingerprint(race_worker.fixed_sets(spec)[2]) == race


def test_processes_alternate_which_method_runs_first():
    assert tuner_dimension.order([1, 4, 16], ["cmaes", "adam"]) == [
        (1, "cmaes"), (1, "adam"), (4, "adam"), (4, "cmaes"), (16, "cmaes"), (16, "adam")]


@pytest.mark.slow
def test_population_cost_of_one_knot_is_the_race_s():
    """K = 1 through the scheduled law scores a vector as the race's CMA-ES program does."""
    from tuning import gradient_free as gf, problem as tp
    problem = tp.Problem(horizon=0.3)
    refs = hj.cost.CostRefs(1.0, 100.0, 1.0)
    weights = hj.cost.CostWeights(*(jnp.asarray(w, jnp.float32) for w in hj.cost.CostWeights()))
    th = ts.initial(1, problem)
    vs = jnp.stack([ts.flatten(th), ts.flatten(th) + 0.1])
    key = jax.random.key(3)
    ours = ts.make_population_cost(problem, 1, 2, 3)(vs, key, refs, weights)
    race_vs = jnp.concatenate([vs, jnp.tile(jnp.log(hj.paper_gains().D), (2, 1))], axis=1)
    race = gf.make_population_cost(problem, 2, 3)(race_vs, key, refs, weights)
    np.testing.assert_allclose(ours, race, rtol=1e-5)


@pytest.mark.slow
def test_cli_end_to_end_tiny(tmp_path):
    out = tmp_path / "dim"
    argv = ["--knots", "1,2", "--seeds", "1", "--budget", "2", "--horizon", "0.3",
            "--eval-horizon", "0.3", "--heldout", "4", "--out", str(out), "--no-progress"]
    assert tuner_dimension.main(argv) == 0
    for name in ("dimension.json", "table.md", "dimension.png", "runs/K1_cmaes.json",
                 "runs/K2_adam.json"):
        assert (out / name).exists(), name
    rep = json.loads((out / "dimension.json").read_text())
    assert set(rep["dimensions"]) == {"8", "12"}
    runs = rep["runs"]
    assert {(r["n"], r["method"]) for r in runs} == {(8, "cmaes"), (8, "adam"), (12, "cmaes"),
                                                     (12, "adam")}
    _, _, held, _ = race_worker.fixed_sets({"case": "tracking", "rig": None,
                                            "settings": {"heldout": 4, "horizon": 0.3,
                                                         "eval_horizon": 0.3}})
    assert {r["heldout_fingerprint"] for r in runs} == {race_worker.fingerprint(held)}
    for r in runs:
        assert r["rollouts"] > 0 and r["trace"] and len(r["load_start"]) == 3
        assert all(math.isfinite(row["cost"]) for row in r["trace"])
    assert "n = 12" in (out / "table.md").read_text()
    # --report-only rebuilds the same tables from the saved runs, running nothing.
    (out / "table.md").unlink()
    assert tuner_dimension.main(argv + ["--report-only"]) == 0
    assert (out / "table.md").exists()
