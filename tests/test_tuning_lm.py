"""The default tuner, Levenberg-Marquardt: run, Ctrl-C and resume, determinism, no recompile."""
from __future__ import annotations

import csv
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from tuning import lm as tlm, methods, optimize, options, population as tpop, problem as tp
from tuning.run import run

# The Problem of tests/test_tuning.py's SMALL runs (shared compiled evaluation).
SMALL_LM = ["--batch", "3", "--heldout", "4", "--test", "4", "--horizon", "0.3",
            "--eval-horizon", "0.5", "--eval-every", "2", "--checkpoint-every", "2",
            "--no-progress"]


def _opts(out, *extra):
    return optimize.resolve_options(SMALL_LM + ["--out", str(out)] + list(extra))


@pytest.fixture(scope="module")
def lm_run(tmp_path_factory):
    """An uninterrupted 4-step LM run (the default method)."""
    out = tmp_path_factory.mktemp("lm")
    return out, run(_opts(out, "--iterations", "4"))


def test_default_method_is_lm_and_adam_keeps_its_defaults():
    o = optimize.resolve_options([])
    assert o.method == "lm" and options.METHODS == tuple(methods.METHODS)
    assert (o.iterations, o.eval_every, o.fd_check) == (20, 5, "none")
    a = optimize.resolve_options(["--method", "adam"])
    assert (a.iterations, a.eval_every, a.fd_check) == (120, 10, "start")
    assert "method" in options.RESUME_KEYS


def test_lm_run_writes_outputs_and_lowers_cost(lm_run):
    out, summary = lm_run
    for name in ("gains.json", "history.csv", "summary.json", "trajectories.png", "cost.png",
                 "checkpoint.npz"):
        assert (out / name).stat().st_size > 0, name
    assert summary["method"] == "lm" and summary["settings"]["method"] == "lm"
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(5))
    # One fixed batch: the training cost never rises (a rejected step keeps the gains).
    train = [float(r["train_cost"]) for r in rows[1:]]
    assert all(b <= a + 1e-6 for a, b in zip(train, train[1:])), train
    assert summary["heldout"]["tuned"]["cost"] <= summary["heldout"]["paper"]["cost"]


def test_lm_ctrl_c_then_resume_reproduces(lm_run, tmp_path, monkeypatch):
    real, calls = tlm.make_step, []

    def factory(*a, **kw):
        fn = real(*a, **kw)

        def wrapped(*args):
            calls.append(1)
            if len(calls) == 6:    # 3 calibration calls, then Ctrl-C during step 3
                raise KeyboardInterrupt
            return fn(*args)
        return wrapped

    monkeypatch.setattr(tlm, "make_step", factory)
    s = run(_opts(tmp_path, "--iterations", "4"))
    assert s["interrupted"] and s["iterations_done"] == 2
    monkeypatch.undo()
    assert optimize.main(SMALL_LM + ["--out", str(tmp_path), "--iterations", "4",
                                     "--resume"]) == 0
    a = json.loads((lm_run[0] / "gains.json").read_text())
    b = json.loads((tmp_path / "gains.json").read_text())
    for k in ("T", "kappa", "l"):
        np.testing.assert_array_equal(a[k], b[k])   # deterministic: the same bits


def test_a_second_run_in_one_process_compiles_nothing(lm_run, tmp_path, count_compiles):
    """The step, the evaluations and every eager op come from JAX's in-memory caches
    (a program read from the persistent cache would count here too)."""
    with count_compiles() as compiled:
        s = run(_opts(tmp_path, "--iterations", "4"))
    assert compiled == [] and s["iterations_done"] == 4


def test_lm_resume_refuses_another_method(lm_run, tmp_path, capsys):
    import shutil
    shutil.copy(lm_run[0] / "checkpoint.npz", tmp_path / "checkpoint.npz")
    assert optimize.main(SMALL_LM + ["--out", str(tmp_path), "--iterations", "4", "--resume",
                                     "--method", "adam"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--method 'lm', not 'adam'" in err


def test_lm_step_does_not_recompile_and_is_deterministic(lm_run):
    prob = tp.Problem.from_options(_opts(lm_run[0]))
    step = tlm.make_step(prob, 3)
    assert step is tlm.make_step(prob, 3)
    theta = cost.to_log(hj.paper_gains(), prob.box)
    f = lambda v: jnp.asarray(v, jnp.float32)
    key = jax.random.key(5)
    outs, sizes = [], []
    for rho in (0.1, 0.3, 0.1):
        refs = cost.CostRefs(f(1.0), f(2.0), f(1.0))
        w = cost.CostWeights(f(rho), f(1.0), f(0.0), f(np.inf))   # arrays: no weak types
        outs.append(step(theta, tlm.init_state(), key, refs, w))
        sizes.append(step._cache_size())
    for a, b in zip(jax.tree_util.tree_leaves(outs[0]), jax.tree_util.tree_leaves(outs[2])):
        np.testing.assert_array_equal(a, b)
    new_theta, state, out = outs[0]
    assert math.isfinite(float(out.cost)) and int(out.n_finite) == 3
    # Every sample fails: the step changes nothing and grows the damping.
    zero = cost.CostRefs(f(0.0), f(0.0), f(0.0))
    th2, st2, o2 = step(theta, tlm.init_state(), key, zero, w)
    assert bool(o2.skipped)
    for a, b in zip(th2, theta):
        np.testing.assert_array_equal(a, b)
    assert float(st2.lam) == pytest.approx(tlm.DAMPING.initial * tlm.DAMPING.grow)
    # New values (weights, normalisations, gains, damping) reuse the compiled step.
    th3, st3, _ = step(new_theta, state, jax.random.key(6), refs, w)
    step(th3, st3, key, refs, w)
    assert step._cache_size() == sizes[0]


def test_damped_solve_on_a_quadratic_and_the_box():
    # On f = 1/2 x^T H x + g^T x the undamped step is Newton's; a coordinate at its
    # bound whose gradient points out of the box is held.
    H = jnp.array([[2.0, 0.5], [0.5, 1.0]])
    g = jnp.array([1.0, -2.0])
    d = tlm._solve(H, g, 0.0, jnp.array([True, True]))
    np.testing.assert_allclose(d, -np.linalg.solve(np.asarray(H), np.asarray(g)), rtol=1e-5)
    d = tlm._solve(H, g, 0.0, jnp.array([True, False]))
    assert float(d[1]) == 0.0 and float(d[0]) == pytest.approx(-0.5)
    big = tlm._solve(H, g, 1e6, jnp.array([True, True]))
    assert float(jnp.linalg.norm(big)) < 1e-5     # heavy damping: a tiny gradient step


def test_flat_vector_round_trip_and_tuned_index():
    theta = cost.to_log(hj.paper_gains(), tp.Problem().box)
    v = tpop.flatten(theta)
    assert v.shape == (10,)
    for a, b in zip(tpop.unflatten(v), theta):
        np.testing.assert_array_equal(a, b)
    assert tpop.tuned_index(tp.Problem()).tolist() == list(range(8))
    assert tpop.tuned_index(tp.Problem(tune_D=True)).tolist() == list(range(10))
    lo, hi = tpop.log_bounds(tp.Problem())
    assert np.all(lo < hi) and lo.shape == (10,)


def test_gauss_newton_matrix_holds_the_budget_residual(monkeypatch):
    # gauss_newton on stand-in residuals (no rollout, no compile to speak of): linear
    # tracking residuals r = A s and a budget residual rb = sqrt(W) relu(|s|^2 - b^2).
    # H must be 2 (A^T A + grad(rb) grad(rb)^T); without a budget, 2 A^T A exactly.
    a = (np.arange(64.0).reshape(8, 8) % 7 + 1) / 10
    A = jnp.asarray(a.reshape(2, 4, 1, 8), jnp.float32)      # (saved, channel, sample, gain)

    def fake(s, v, idx, batch, refs, weights, problem):
        r = jnp.einsum("abcn,n->abc", A, s)
        rb = np.sqrt(cost.W_BUDGET) * jnp.maximum(s @ s - weights.v_budget ** 2, 0.0)
        rb = rb[None, None]                                  # (residuals, samples)
        return jnp.sum(r ** 2, axis=(0, 1)) + rb[0] ** 2, r, rb, jnp.zeros((2, 1))

    monkeypatch.setattr(tlm, "costs_and_residuals", fake)
    s = jnp.linspace(0.5, 1.2, 8)
    gn = jax.jit(lambda b: tlm.gauss_newton(s, s, np.arange(8), None, None,
                                            cost.CostWeights(v_budget=b), None))
    off, on = gn(jnp.float32(np.inf)), gn(jnp.float32(1.0))
    np.testing.assert_array_equal(off.rb, 0.0)
    np.testing.assert_allclose(off.H, 2 * a.T @ a, rtol=1e-6)
    jb = np.sqrt(cost.W_BUDGET) * 2 * np.asarray(s)
    np.testing.assert_allclose(on.H, 2 * (a.T @ a + np.outer(jb, jb)), rtol=1e-5)
    np.testing.assert_allclose(on.g - off.g, 2 * float(on.rb[0, 0]) * jb, rtol=1e-5)


@pytest.mark.slow
def test_voltage_budget_is_a_residual_that_the_curvature_sees(lm_run):
    # The same on the closed loop (a forward-mode compile: slow). One sample: the budget term W excess^2 is rb^2 and its share of the gradient is
    # 2 rb grad(rb), so the Gauss-Newton matrix must grow by 2 grad(rb) grad(rb)^T,
    # i.e. by dg dg^T / (2 rb^2); without a budget rb is exactly 0 and H unchanged.
    prob = tp.Problem.from_options(_opts(lm_run[0]))
    idx = tpop.tuned_index(prob)
    batch = tp.sample_batch(jax.random.key(5), 1, prob)
    v = tpop.flatten(cost.to_log(hj.paper_gains(), prob.box))
    gn = jax.jit(lambda w: tlm.gauss_newton(v[idx], v, idx, batch, refs, w, prob))
    f = lambda x: jnp.asarray(x, jnp.float32)
    refs = cost.CostRefs(f(1.0), f(100.0), f(1.0))
    off = gn(cost.CostWeights(f(0.1), f(1.0), f(0.0), f(np.inf)))
    on = gn(cost.CostWeights(f(0.1), f(1.0), f(0.0), f(1.0)))   # far below the paper's RMS
    assert float(off.rb[0, 0]) == 0.0 and float(on.rb[0, 0]) > 0.1
    np.testing.assert_allclose(on.c - off.c, on.rb[0] ** 2, rtol=1e-4)
    dg, dH = np.asarray(on.g - off.g, np.float64), np.asarray(on.H - off.H, np.float64)
    np.testing.assert_allclose(dH, np.outer(dg, dg) / (2 * float(on.rb[0, 0]) ** 2),
                               rtol=2e-3, atol=2e-3 * np.abs(dH).max())
    assert np.trace(dH) > 1e-3 * np.trace(np.asarray(off.H))   # not a negligible share


def test_a_tune_compiles_one_step_and_one_evaluation_and_a_second_tune_nothing(tmp_path):
    # A horizon of its own: a Problem no other test compiled in this process. A program
    # read from the persistent cache counts as compiled here (both are a program made).
    from heli_jax.cli import compile_profile as cp
    argv = ("--iterations", "2", "--horizon", "0.35")
    prof = cp.CompileProfile().listen()

    def made():
        return {k: v[0] + v[1] for k, v in prof.programs.items() if v[0] + v[1]}
    run(_opts(tmp_path / "first", *argv))
    first = made()
    assert first.get("jit(step)") == 1, first
    assert first.get("jit(evaluate)") == 1, first          # held-out and test sets share it
    run(_opts(tmp_path / "second", *argv))
    assert made() == first, "a second tune in the same process compiled something"
