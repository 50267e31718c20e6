"""The gain tuner: smoke run, resume, determinism, Ctrl-C, bad input, no recompiles."""
from __future__ import annotations

import csv
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax import cost
from tuning import optimize, problem as tp
from tuning.run import run

SMALL = ["--batch", "3", "--heldout", "4", "--test", "4", "--horizon", "0.3",
         "--eval-horizon", "0.5", "--eval-every", "2", "--checkpoint-every", "2",
         "--schedule", "constant", "--lr", "0.1", "--fd-check", "none", "--no-progress"]


def _problem():
    """The Problem the SMALL runs use, so the tests share their compiled functions."""
    return tp.Problem(horizon=0.3, eval_horizon=0.5)


def _opts(tmp_path, *extra):
    return optimize.resolve_options(SMALL + ["--out", str(tmp_path)] + list(extra))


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
    gains = json.loads((out / "gains.json").read_text())
    assert all(math.isfinite(v) for k in ("T", "kappa", "l", "D") for v in gains[k])
    # The tuned gains lower the training cost on a fixed batch of training-distribution samples.
    o = summary["settings"]
    prob = _problem()
    batch = tp.sample_batch(jax.random.key(123), o["batch"], prob)
    refs = tp.calibrate(batch, prob, prob.train_config)
    w = cost.CostWeights()
    tuned = hj.make_gains(gains["T"], gains["kappa"], gains["l"], gains["D"])

    def mean_cost(g):
        m = tp.batch_metrics(g, batch, prob, prob.train_config)
        return float(jnp.mean(cost.sample_cost(m, refs, w, o["horizon"])))

    assert mean_cost(tuned) < mean_cost(hj.paper_gains())
    assert summary["heldout"]["tuned"]["cost"] <= summary["heldout"]["paper"]["cost"]
    assert summary["gradient"]["skipped_steps"] == 0


def test_resume_continues_and_reproduces(straight, tmp_path):
    out, summary = straight
    run(_opts(tmp_path, "--iterations", "3"))
    resumed = run(_opts(tmp_path, "--iterations", "6", "--resume"))
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(7))
    assert resumed["iterations_done"] == 6
    # Same seed, same settings: identical gains whether or not the run was resumed.
    a = json.loads((out / "gains.json").read_text())
    b = json.loads((tmp_path / "gains.json").read_text())
    for k in ("T", "kappa", "l"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-6)


def test_resume_refuses_changed_settings(straight, tmp_path):
    run(_opts(tmp_path, "--iterations", "2"))
    with pytest.raises(SystemExit, match="checkpoint settings differ"):
        run(_opts(tmp_path, "--iterations", "4", "--resume", "--rho", "0.5"))


def test_ctrl_c_saves_best_gains(tmp_path, monkeypatch):
    real = tp.make_train_step

    def interrupting(*args, **kw):
        step, calls = real(*args, **kw), []

        def wrapped(*a):
            calls.append(1)
            if len(calls) == 3:
                raise KeyboardInterrupt
            return step(*a)
        return wrapped

    monkeypatch.setattr(tp, "make_train_step", interrupting)
    summary = run(_opts(tmp_path, "--iterations", "10"))
    assert summary["interrupted"] and summary["iterations_done"] == 2
    gains = json.loads((tmp_path / "gains.json").read_text())
    assert all(math.isfinite(v) for v in gains["T"])
    assert optimize.main(SMALL + ["--out", str(tmp_path), "--iterations", "3", "--resume"]) == 0


def test_train_step_does_not_recompile(straight):
    prob = _problem()
    step = tp.make_train_step(prob, 3)
    assert step is tp.make_train_step(prob, 3)   # cached per (problem, batch size)
    theta = cost.to_log(hj.paper_gains(), prob.box)
    state = tp.OPTIMIZER.init(theta)
    f = lambda v: jnp.asarray(v, jnp.float32)
    refs = cost.CostRefs(f(1.0), f(2.0), f(1.0))
    w = cost.CostWeights(f(1.0), f(1.0), f(0.0))
    for i in range(3):
        theta, state, _ = step(theta, state, jax.random.key(i), refs, w, f(0.05 / (i + 1)))
    w2 = cost.CostWeights(f(0.3), f(2.0), f(0.1))
    theta, state, _ = step(theta, state, jax.random.key(9), refs, w2, f(0.01))
    assert step._cache_size() == 1   # the smoke run's compile, reused for all new values


@pytest.mark.parametrize("argv, message", [
    (["--batch", "0"], "--batch must be >= 1"),
    (["--lr", "-1"], "--lr must be > 0"),
    (["--horizon", "0.0005"], "not a whole number of steps"),
    (["--v-max", "0"], "--v-max must be > 0"),
    (["--config", "/nonexistent.toml"], "config file not found"),
])
def test_bad_flags_exit_2(argv, message, capsys):
    assert optimize.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_choice_and_unknown_flag_exit_2(capsys):
    for argv in (["--case", "hover"], ["--no-such-flag"]):
        with pytest.raises(SystemExit) as e:
            optimize.main(argv)
        assert e.value.code == 2


def test_config_file_and_flag_precedence(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('rho = 0.25\nbatch = 5\ncase = "regulation"\n')
    o = optimize.resolve_options(["--config", str(cfg), "--batch", "7"])
    assert (o["rho"], o["batch"], o["case"]) == (0.25, 7, "regulation")
    assert o["out"] == "results/tuning/regulation"
    bad = tmp_path / "bad.json"
    bad.write_text('{"rhoo": 1}')
    assert optimize.main(["--config", str(bad)]) == 2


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
    huge = cost.from_log(cost.project(cost.to_log(hj.make_gains(100.0, 1e4, 1e5, 1.0)), box))
    assert float(jnp.max(huge.T)) <= box.T[1] * (1 + 1e-6)
    assert float(jnp.max(huge.kappa)) <= box.kappa[1] * (1 + 1e-6)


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
        m = tp._rollout(cost.from_log(th), x0, k, prob, cfg).metrics
        return cost.sample_cost(m, refs, weights, cfg.t_final, cfg.v_max)

    want = jax.vmap(jax.grad(one), in_axes=(None, 0, 0))(theta, batch.x0, batch.keys)
    for name in ("T", "kappa", "l"):
        g, w = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        assert g.shape == (3, w.shape[1]) and np.all(np.isfinite(g)) and np.any(g != 0)
        np.testing.assert_allclose(g, w, rtol=2e-3, atol=1e-5 * np.max(np.abs(w)), err_msg=name)
    np.testing.assert_array_equal(np.asarray(got.D), 0.0)   # D is not tuned by default
