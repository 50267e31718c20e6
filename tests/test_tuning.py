"""The gain tuner: runs, resume, checkpoints, Ctrl-C, bad input, the optimiser, no recompiles."""
from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from heli_jax.cli import io as hio
from tuning import optimize, options, problem as tp, search
from tuning import run as tr
from tuning.run import run

SMALL = ["--batch", "3", "--heldout", "4", "--test", "4", "--horizon", "0.3",
         "--eval-horizon", "0.5", "--eval-every", "2", "--checkpoint-every", "2",
         "--schedule", "constant", "--lr", "0.1", "--fd-check", "none", "--no-progress",
         "--method", "adam"]


def _problem():
    """The Problem the SMALL runs use, so the tests share their compiled functions."""
    return tp.Problem(horizon=0.3, eval_horizon=0.5)


def _opts(tmp_path, *extra):
    return optimize.resolve_options(SMALL + ["--out", str(tmp_path)] + list(extra))


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err
    return err


def _interrupt_on_call(monkeypatch, factory_name, n):
    """Make the function built by ``tp.<factory_name>`` raise KeyboardInterrupt on call ``n``."""
    real = getattr(tp, factory_name)

    def factory(*args, **kw):
        fn, calls = real(*args, **kw), []

        def wrapped(*a):
            calls.append(1)
            if len(calls) == n:
                raise KeyboardInterrupt
            return fn(*a)
        return wrapped

    monkeypatch.setattr(tp, factory_name, factory)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """An uninterrupted 6-iteration run."""
    out = tmp_path_factory.mktemp("straight")
    summary = run(optimize.resolve_options(SMALL + ["--out", str(out), "--iterations", "6"]))
    return out, summary


def test_smoke_run_writes_outputs_and_lowers_cost(straight):
    out, summary = straight
    for name in ("gains.json", "history.csv", "summary.json", "trajectories.png", "cost.png",
                 "checkpoint.npz"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(7))
    # The learning rate logged is the one the optimiser state held.
    assert all(float(r["lr"]) == pytest.approx(0.1) for r in rows[1:])
    gains = json.loads((out / "gains.json").read_text())
    assert all(math.isfinite(v) for k in ("T", "kappa", "l", "D") for v in gains[k])
    # The tuned gains lower the training cost on a fixed batch of training-distribution samples.
    o = summary["settings"]
    prob = _problem()
    batch = tp.sample_batch(jax.random.key(123), o["batch"], prob)
    refs = tp.calibrate(batch, prob, prob.train_config)
    w = cost.CostWeights()
    tuned = hj.Gains.from_dict(gains)

    def mean_cost(g):
        m = tp.batch_metrics(g, batch, prob, prob.train_config)
        return float(jnp.mean(cost.sample_cost(m, refs, w, o["horizon"])))

    assert mean_cost(tuned) < mean_cost(hj.paper_gains())
    assert summary["heldout"]["tuned"]["cost"] <= summary["heldout"]["paper"]["cost"]
    assert summary["gradient"]["skipped_steps"] == 0
    assert summary["gradient"]["steps_without_finite_cost"] == 0
    assert summary["settings"]["out"] == str(out)


def test_ctrl_c_in_loop_then_resume_reproduces(straight, tmp_path, monkeypatch, capsys):
    out, _ = straight
    _interrupt_on_call(monkeypatch, "make_train_step", 4)     # Ctrl-C during step 4
    summary = run(_opts(tmp_path, "--iterations", "6"))
    assert summary["interrupted"] and summary["iterations_done"] == 3
    gains = json.loads((tmp_path / "gains.json").read_text())
    assert all(math.isfinite(v) for v in gains["T"]) and gains["iteration"] == 2
    monkeypatch.undo()
    assert optimize.main(SMALL + ["--out", str(tmp_path), "--iterations", "6", "--resume"]) == 0
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(7))
    # Same seed, same settings: identical gains whether or not the run was resumed.
    a = json.loads((out / "gains.json").read_text())
    b = json.loads((tmp_path / "gains.json").read_text())
    for k in ("T", "kappa", "l"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-6)


@pytest.fixture
def copied(straight, tmp_path):
    """A copy of the straight run's checkpoint in a fresh output directory."""
    shutil.copy(straight[0] / "checkpoint.npz", tmp_path / "checkpoint.npz")
    return tmp_path


@pytest.mark.parametrize("extra, message", [
    (["--iterations", "6", "--rho", "0.5"], "--rho 0.1, not 0.5"),
    (["--iterations", "8"], "iterations is a resume key"),
])
def test_resume_refuses_changed_settings(copied, extra, message, capsys):
    with pytest.raises(tr.CheckpointError, match=message):
        run(_opts(copied, "--resume", *extra))
    assert optimize.main(SMALL + ["--out", str(copied), "--resume", *extra]) == 2
    _one_line_error(capsys, message)


def _rewrite_checkpoint(path, rename):
    with np.load(path) as z:
        arrays = {rename(k): z[k] for k in z.files}
    np.savez(path, **arrays)


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.write_bytes(b""), "cannot read checkpoint"),
    (lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), "cannot read checkpoint"),
    (lambda p: p.write_bytes(b"not a checkpoint at all" * 10), "cannot read checkpoint"),
    # A state layout that changed (as an optax upgrade might): names, not order, decide.
    (lambda p: _rewrite_checkpoint(p, lambda k: k.replace(".mu.", ".m.")),
     "does not match this tuner's state"),
    # The old format, arrays keyed by flatten order.
    (lambda p: _rewrite_checkpoint(p, lambda k, n=itertools.count(): k if k == "meta"
                                   else f"leaf{next(n)}"),
     "does not match this tuner's state"),
])
def test_bad_checkpoint_is_one_line_exit_2(copied, damage, message, capsys):
    damage(copied / "checkpoint.npz")
    assert optimize.main(SMALL + ["--out", str(copied), "--iterations", "6", "--resume"]) == 2
    _one_line_error(capsys, message)


def test_checkpoint_round_trips_by_name(straight, tmp_path):
    opts = _opts(tmp_path, "--iterations", "6")
    theta0 = cost.to_log(hj.paper_gains(), _problem().box)
    template = tr.State(theta=theta0, opt_state=tp.init_opt_state(theta0, 0.1), best_theta=theta0)
    state = tr.load_checkpoint(straight[0] / "checkpoint.npz", template, opts)
    assert state.iteration == 6 and len(state.history) == 7
    tr.save_checkpoint(tmp_path / "c.npz", state, opts)
    again = tr.load_checkpoint(tmp_path / "c.npz", template, opts)
    for a, b in zip(jax.tree_util.tree_leaves(tr._arrays(state)),
                    jax.tree_util.tree_leaves(tr._arrays(again))):
        np.testing.assert_array_equal(a, b)


def test_ctrl_c_during_start_saves_paper_gains(tmp_path, monkeypatch, capsys):
    # Ctrl-C while the held-out evaluation compiles, before any step: the best
    # gains so far are the paper's, and they are saved.
    _interrupt_on_call(monkeypatch, "make_evaluate", 1)
    assert optimize.main(SMALL + ["--out", str(tmp_path), "--iterations", "4"]) == 130
    gains = hio.load_gains(tmp_path / "gains.json")
    for a, b in zip(gains, hj.paper_gains()):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    assert (tmp_path / "checkpoint.npz").exists() and not (tmp_path / "summary.json").exists()


def test_ctrl_c_during_final_evaluation_keeps_best_gains(tmp_path, monkeypatch, capsys):
    # Calls of the evaluation: the paper gains' held-out and test sets (queued at the
    # start), the held-out one at iteration 2, then the report's test set (its held-out
    # tuned gains are iteration 2's, already evaluated): Ctrl-C lands in the report.
    _interrupt_on_call(monkeypatch, "make_evaluate", 4)
    assert optimize.main(SMALL + ["--out", str(tmp_path), "--iterations", "2"]) == 130
    assert "interrupted during the final evaluation" in capsys.readouterr().out
    gains = json.loads((tmp_path / "gains.json").read_text())
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert gains["heldout_cost"] == min(float(r["heldout_cost"]) for r in rows
                                        if r["heldout_cost"])
    assert not (tmp_path / "summary.json").exists()


def test_all_samples_failing_logs_nan_cost(tmp_path, monkeypatch, capsys):
    # Zero normalisation constants make every sample's cost infinite.
    monkeypatch.setattr(tp, "calibrate", lambda *a: cost.CostRefs(0.0, 0.0, 0.0))
    summary = run(_opts(tmp_path, "--iterations", "2"))
    rows = [r for r in csv.DictReader((tmp_path / "history.csv").open()) if r["train_cost"]]
    assert len(rows) == 2 and all(math.isnan(float(r["train_cost"])) for r in rows)
    assert all(r["skipped"] == "1" for r in rows)
    assert summary["gradient"]["steps_without_finite_cost"] == 2
    assert "no training sample has a finite cost" in capsys.readouterr().out
    gains = hio.load_gains(tmp_path / "gains.json")   # nothing accepted: the paper's
    np.testing.assert_allclose(gains.T, hj.paper_gains().T, rtol=1e-6)


def test_train_step_does_not_recompile_and_skips_failed_batches(straight):
    prob = _problem()
    step = tp.make_train_step(prob, 3)
    assert step is tp.make_train_step(prob, 3)   # cached per (problem, batch size)
    theta = cost.to_log(hj.paper_gains(), prob.box)
    state = tp.init_opt_state(theta, 0.1)
    f = lambda v: jnp.asarray(v, jnp.float32)
    refs = cost.CostRefs(f(1.0), f(2.0), f(1.0))
    w = cost.CostWeights(f(1.0), f(1.0), f(0.0), f(np.inf), f([np.inf, np.inf]))
    for i in range(3):
        state = tp.set_learning_rate(state, 0.05 / (i + 1))
        theta, state, out = step(theta, state, jax.random.key(i), refs, w)
        assert tp.learning_rate(state) == pytest.approx(0.05 / (i + 1))
        assert not bool(out.skipped) and math.isfinite(float(out.cost))
    w2 = cost.CostWeights(f(0.3), f(2.0), f(0.1), f(np.inf), f([50.0, 80.0]))   # a budget
    theta, state, _ = step(theta, state, jax.random.key(9), refs, w2)
    # Every sample fails: the cost is NaN (not 0), and the step changes nothing.
    zero = cost.CostRefs(f(0.0), f(0.0), f(0.0))
    theta2, state2, out = step(theta, state, jax.random.key(10), zero, w2)
    assert bool(out.skipped) and int(out.n_finite) == 0 and math.isnan(float(out.cost))
    for a, b in zip(jax.tree_util.tree_leaves((theta, state.inner_state)),
                    jax.tree_util.tree_leaves((theta2, state2.inner_state))):
        np.testing.assert_array_equal(a, b)
    assert int(state2.total_notfinite) == int(state.total_notfinite) + 1
    assert step._cache_size() == 1   # the smoke run's compile, reused for all new values


def test_optimizer_is_adam_then_box_projection():
    """optax's chain (injected learning rate, apply_if_finite, projection_box) takes the
    same steps as Adam's moments with a hand-written update and clip, float32."""
    prob = tp.Problem()
    lo, hi = prob.log_box
    keys = jax.random.split(jax.random.key(0), 6)
    theta = cost.to_log(hj.paper_gains(), prob.box)
    ref_theta, ref_state = theta, optax.scale_by_adam().init(theta)
    state = tp.init_opt_state(theta, 0.0)

    @jax.jit   # both updates jitted: eagerly each optax operation is its own compile
    def ours(g, state, theta, lr):
        u, state = tp.OPTIMIZER.update(g, tp.set_learning_rate(state, lr), theta)
        return tp.project(optax.apply_updates(theta, u), prob), state

    @jax.jit
    def reference(g, ref_state, ref_theta, lr):
        ru, ref_state = optax.scale_by_adam().update(g, ref_state)
        return hj.Gains(*(jnp.clip(t - lr * v, a, b)
                          for t, v, a, b in zip(ref_theta, ru, lo, hi))), ref_state

    for i, k in enumerate(keys):
        lr = 2.0 / (i + 1)
        g = jax.tree_util.tree_map(lambda t, kk=k: 5 * jax.random.normal(kk, t.shape), theta)
        if i == 2:   # a non-finite gradient is skipped by both
            g = g._replace(T=g.T.at[0].set(jnp.nan))
        theta, state = ours(g, state, theta, lr)
        if i != 2:
            ref_theta, ref_state = reference(g, ref_state, ref_theta, lr)
        for a, b in zip(theta, ref_theta):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert int(state.total_notfinite) == 1
    assert any(np.any(np.asarray(t) == h) for t, h in zip(theta, hi))   # the box was hit


def test_options_are_one_typed_dataclass():
    fields = {f.name for f in dataclasses.fields(options.TuneOptions)}
    assert options.CASES == hj.scenarios.CASES
    assert set(options.RESUME_KEYS) <= fields and "iterations" in options.RESUME_KEYS
    flags = ({a.dest for a in optimize.build_parser()._actions}
             - {"help", "config", argparse.SUPPRESS})   # SUPPRESS: --no-compile-cache
    assert flags == fields
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.TuneOptions().lr = 1.0


@pytest.mark.parametrize("argv, message", [
    (["--batch", "0"], "--batch must be >= 1"),
    (["--lr", "-1"], "--lr must be > 0"),
    (["--horizon", "0.0005"], "not a whole number of steps"),
    (["--v-max", "0"], "--v-max must be > 0"),
    (["--config", "/nonexistent.toml"], "config file not found"),
    (["--dt", "0.1"], "above the limit 0.05 s"),
    (["--out", ""], "--out must be a directory path"),
    (["--out", "/proc/heli-jax-no-such-dir"], "is not writable"),
])
def test_bad_flags_exit_2_before_any_simulation(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(tp, "calibrate", lambda *a: pytest.fail("simulated"))
    assert optimize.main(argv) == 2
    _one_line_error(capsys, message)


def test_output_path_that_is_a_file_or_read_only(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tp, "calibrate", lambda *a: pytest.fail("simulated"))
    f = tmp_path / "file"
    f.write_text("x")
    assert optimize.main(SMALL + ["--out", str(f)]) == 2
    _one_line_error(capsys, "exists and is not a directory")
    with pytest.raises(hio.OutputError):
        run(_opts(f))
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    if not os.access(ro, os.W_OK):   # root may write anywhere
        assert optimize.main(SMALL + ["--out", str(ro)]) == 2
        _one_line_error(capsys, "is not writable")


def test_bad_choice_and_unknown_flag_exit_2(capsys):
    for argv in (["--case", "hover"], ["--no-such-flag"]):
        with pytest.raises(SystemExit) as e:
            optimize.main(argv)
        assert e.value.code == 2


def test_config_file_and_flag_precedence(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('rho = 0.25\nbatch = 5\ncase = "regulation"\nlr = 1\n')
    o = optimize.resolve_options(["--config", str(cfg), "--batch", "7"])
    assert (o.rho, o.batch, o.case, o.lr) == (0.25, 7, "regulation", 1.0)
    assert isinstance(o.lr, float) and o.out_dir == "results/tuning/regulation"


@pytest.mark.parametrize("name, text, message", [
    ("bad.json", '{"rhoo": 1}', "unknown setting(s) in config file"),
    ("bool.json", '{"batch": true}', "batch must be an integer, got True"),
    ("float.toml", "iterations = 3.0", "iterations must be an integer, got 3.0"),
    ("str.json", '{"lr": "0.1"}', "lr must be a number, got '0.1'"),
    ("flag.toml", "tune_D = 1", "tune_D must be true or false, got 1"),
    ("both.toml", 'eval-every = 2\neval_every = 3', "gives 'eval_every' twice"),
    ("both.json", '{"eval_every": 2, "eval-every": 3}', "gives 'eval_every' twice"),
])
def test_config_values_are_not_coerced(tmp_path, name, text, message, capsys):
    (tmp_path / name).write_text(text)
    assert optimize.main(["--config", str(tmp_path / name)]) == 2
    _one_line_error(capsys, message)


@pytest.mark.parametrize("text, message", [
    ("{", "cannot parse"),
    ("[]", "must hold a JSON object"),
    ('{"rollouts": 12}', "'test.ise_reduction' must be a number"),
    ('{"rollouts": 12, "test": {"ise_reduction": 2.0}}', "settings must hold a table"),
    ('{"rollouts": 12, "test": {"ise_reduction": 2.0}, "settings": {"batch": "3"}}',
     "batch must be an integer"),
    ('{"rollouts": "many"}', "'rollouts' must be a positive integer"),
])
def test_search_rejects_malformed_summary(tmp_path, text, message, capsys):
    (tmp_path / "summary.json").write_text(text)
    assert search.main(["--run", str(tmp_path), "--no-progress"]) == 2
    _one_line_error(capsys, message)
    assert search.main(["--run", str(tmp_path / "missing")]) == 2
    _one_line_error(capsys, "no summary.json")


def test_search_reads_a_finished_run(straight):
    summary, opts = search.read_run(str(straight[0]))
    assert opts == optimize.resolve_options(SMALL + ["--out", str(straight[0]),
                                                     "--iterations", "6"])
    assert summary["rollouts"] == 6 * 3


def test_robust_mean_clips_heavy_tail_and_drops_nan():
    g = hj.Gains(T=jnp.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [1e10, 0, 0, 0],
                              [jnp.nan, 0, 0, 0]]),
                 kappa=jnp.zeros((4, 2)), l=jnp.zeros((4, 2)), D=jnp.zeros((4, 2)))
    mean, norms, n = cost.robust_mean(g, clip_factor=3.0)
    assert int(n) == 3
    # median finite norm is 1, so the 1e10 sample is scaled to norm 3: (1 + 1 + 3) / 3
    np.testing.assert_allclose(mean.T[0], 5.0 / 3.0, rtol=1e-6)
    assert np.isnan(norms[3])


def test_log_parameterisation_round_trip_and_bounds():
    prob = tp.Problem()
    box = prob.box
    assert box.kappa[1] == pytest.approx(cost.KAPPA_STIFF * 0.01 / 1e-3)
    g = hj.paper_gains()
    back = cost.from_log(cost.to_log(g, box))
    for a, b in zip(g, back):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    huge = cost.from_log(tp.project(cost.to_log(hj.make_gains(100.0, 1e4, 1e5, 1.0)), prob))
    assert float(jnp.max(huge.T)) <= box.T[1] * (1 + 1e-6)
    assert float(jnp.max(huge.kappa)) <= box.kappa[1] * (1 + 1e-6)
    # At the dt limit the kappa cap meets the floor: the box is a single point in kappa.
    limit, _ = options.dt_limit()
    edge = cost.bounds(hj.SimConfig(dt=limit, t_final=10 * limit))
    assert edge.kappa[1] == pytest.approx(edge.kappa[0])


@pytest.mark.slow  # over 40 s of compiles on 2 cores; run with -m slow
def test_float64_run_in_a_subprocess(tmp_path):
    # x64 is process-wide, so the float64 run gets its own interpreter.
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "tuning.optimize", *SMALL, "--iterations", "2",
                        "--precision", "float64", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["settings"]["precision"] == "float64" and s["iterations_done"] == 2
    assert math.isfinite(s["heldout"]["tuned"]["cost"])


@pytest.mark.slow  # over 40 s of compiles on 2 cores; run with -m slow
def test_per_sample_grads_equal_vmapped_autodiff():
    """The tuner's per-sample gradients (one batch-last rollout, per-sample copies of
    the gains, the recomputing adjoint) equal vmap(grad) of each sample's own
    rollout under JAX's autodiff (float32, 0.3 s)."""
    prob = _problem()
    theta = cost.to_log(hj.paper_gains())
    refs, weights = cost.CostRefs(ise=1.0, msv=1e4, obs_err=1.0), cost.CostWeights()
    key = jax.random.key(11)
    got = tp.per_sample_grads(theta, key, refs, weights, prob, 3)
    batch = tp.sample_batch(key, 3, prob)
    cfg = prob.train_config.replace(adjoint="autodiff")

    def one(th, x0, k):
        m = tp._rollout(cost.from_log(th), x0, k, None, prob, cfg).metrics
        return cost.sample_cost(m, refs, weights, cfg.t_final, cfg.v_max)

    want = jax.vmap(jax.grad(one), in_axes=(None, 0, 0))(theta, batch.x0, batch.keys)
    for name in ("T", "kappa", "l"):
        g, w = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        assert g.shape == (3, w.shape[1]) and np.all(np.isfinite(g)) and np.any(g != 0)
        np.testing.assert_allclose(g, w, rtol=2e-3, atol=1e-5 * np.max(np.abs(w)), err_msg=name)
    np.testing.assert_array_equal(np.asarray(got.D), 0.0)   # D is not tuned by default
