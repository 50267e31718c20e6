"""The benchmark (experiments/benchmark/): smoke runs, its command line, and its HLO counter.

Nothing here is timed: the benchmark prints its targets, it never asserts
them. The NumPy baseline is checked against heli_jax in test_numpy_reference.py.
"""
from __future__ import annotations

import json
import os

import jax
import pytest

from experiments import benchmark as bm
from experiments.benchmark import workers
from heli_jax.cli.runtime import cpu_env

TINY = dict(batches=(2,), t_final=0.01, repeats=1, numpy_steps=3, scipy_traj=1,
            scipy_t_final=0.01, profile_batch=2, dtypes=("float32",), grad_batch=2,
            grad_t_final=0.01, grad_save_every=5, tuner_batch=2, mem_batch=2,
            mem_steps=(10,), mem_save_every=5)


def _in_process(task, host_devices=1):
    assert host_devices == 1
    assert workers.task_error(task) is None
    return bm.run_worker(task)


@pytest.mark.slow
def test_quick_smoke_writes_valid_json(tmp_path):
    """Every section of a --quick run, in this process, at tiny sizes (minutes: compiles).

    test_quick_cli_end_to_end is the fast version in the default suite."""
    res = bm.run_benchmark(quick=True, host_devices=1, spawn_fn=_in_process, sizes=TINY)
    out = tmp_path / "benchmark.json"
    bm.write_results(res, str(out))
    data = json.loads(out.read_text())
    assert data["device"]["platform"] == jax.devices()[0].platform
    assert data["host"]["jax"] == jax.__version__ and data["host"]["jaxlib"]
    assert data["host"]["cpu"] and data["plan"]["dt"] == 1e-3
    pool = ({"jax-batch_last_pool", "jax-batch_last_procs"} if (os.cpu_count() or 1) > 1
            else set())
    v256 = {"jax-batch_last_v256"} if "XLA_FLAGS" in cpu_env({}) else set()
    assert {r["impl"] for r in data["forward"]} == {"jax-vmap", "jax-batch_last"} | pool | v256
    for r in data["forward"] + data["numpy"]:
        assert r["steps_per_s"] > 0 and r["batch"] == 2 and r["n_steps"] > 0
    assert data["scipy"]["per_traj_s"] > 0
    # JAX's own remat (jax.checkpoint) stays beside the hand-written adjoint
    grads = {(g["remat"], g["adjoint"]): g for g in data["gradient"]}
    assert set(grads) == {(True, "autodiff"), (True, "recompute")}
    assert "jax.checkpoint" in grads[True, "autodiff"]["label"]
    assert all(g["grad_finite"] and g["ratio"] > 0 and g["arith_ratio"] > 1
               for g in grads.values())
    assert "recompute_adjoint_speedup_over_jax_checkpoint" in data["targets"]
    assert data["memory"][0]["run_peak_mb"] > 0
    prof = data["profile"][0]
    assert prof["transcendentals_per_traj_step"] > 0
    assert prof["cost_analysis"]["flops"] > 0
    assert prof["elementwise_rates_per_s"]["exponential"] > 0
    text = bm.markdown(data)
    assert "jax.checkpoint" in text and f"jax {jax.__version__}" in text


def test_quick_cli_end_to_end(tmp_path, capsys):
    """``--quick`` through the command line (the sections that start no worker)."""
    out = tmp_path / "sub" / "benchmark.json"
    assert bm.main(["--quick", "--sections", "numpy", "--host-devices", "1",
                    "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["quick"] and data["sections"] == ["numpy"]
    assert {r["batch"] for r in data["numpy"]} == set(bm.plan(True)["batches"])
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--sections", ""], "--sections is empty"),
    (["--sections", " , "], "--sections is empty"),
    (["--sections", "nope"], "unknown --sections nope"),
    (["--host-devices", "0"], "--host-devices must be >= 1"),
    (["--worker", "{"], "--worker is not valid JSON"),
    (["--worker", "[1]"], "--worker must be a JSON object"),
    (["--worker", '{"kind": "x"}'], "--worker kind must be one of"),
    (["--worker", '{"kind": "profile"}'], "lacks dtype, batch, t_final"),
    (["--worker", '{"kind": "profile", "dtype": "float16", "batch": 2, "t_final": 0.01}'],
     "--worker dtype must be"),
    (["--worker", '{"kind": "memory", "n_steps": 0, "batch": 2, "remat": true, '
      '"save_every": 1}'], "--worker n_steps must be an integer >= 1"),
])
def test_cli_rejects_bad_input_in_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / "benchmark.json"
    out.write_text("previous results")
    assert bm.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert out.read_text() == "previous results"  # nothing overwritten


def test_cli_rejects_bad_output_path(tmp_path, capsys):
    assert bm.main(["--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert bm.main(["--out", ""]) == 2
    assert "empty" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert bm.main(["--out", str(blocker / "benchmark.json")]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_run_benchmark_refuses_empty_sections():
    with pytest.raises(ValueError, match="--sections is empty"):
        bm.run_benchmark(sections=())


def test_step_op_counts_counts_concatenated_pieces():
    """A fused stack re-evaluates shared producers once per piece."""
    hlo = """
%fused (p0: f32[8]) -> f32[2,8] {
  %p0 = f32[8]{0} parameter(0)
  %e = f32[8]{0} exponential(%p0)
  %a = f32[1,8]{1,0} bitcast(%e)
  %m = f32[8]{0} multiply(%e, %e)
  %b = f32[1,8]{1,0} bitcast(%m)
  ROOT %c = f32[2,8]{1,0} concatenate(%a, %b), dimensions={0}
}

%body (s: (s32[], f32[8])) -> (s32[], f32[8]) {
  %f = f32[2,8]{1,0} fusion(%x), kind=kLoop, calls=%fused
}

ENTRY %main () -> f32[8] {
  %w = (s32[], f32[8]) while(%t), condition=%cond, body=%body
}
"""
    assert bm.step_op_counts(hlo, 8) == {"exponential": 2, "multiply": 1}
    assert bm.step_op_counts(hlo, 8, per_piece=False) == {"exponential": 1, "multiply": 1}
    assert bm.loop_arith(hlo, 8) == [dict(fusions=1, arith_ops=1, transcendental_ops=1)]


def test_cost_analysis_agrees_with_the_hlo_count():
    """The two op counts of op_profile agree on the forward loop, to 5 % at B = 64.

    The parser counts the ops of batch shape in the innermost loop, per
    trajectory; the cost analysis every op of the program (loop bodies once),
    so also the per-step scalar work (the reference's sin and cos of t) and the
    code around the loop, which per trajectory shrink as 1/B.
    """
    import jax.numpy as jnp

    import heli_jax as hj
    from experiments.benchmark import op_profile
    from experiments.benchmark.workload import workload

    batch = 64
    w = workload(batch, "float32", 0.005)
    cfg = w["config"].replace(save_every=5)
    fn = jax.jit(lambda g, x0, p: hj.rollout(g, w["reference"], x0, jnp.zeros_like(x0),
                                             w["disturbance"], p, cfg).metrics)
    compiled = fn.lower(w["gains"], w["x0"], w["params"]).compile()
    counts = op_profile.step_op_counts(compiled.as_text(), batch, per_piece=False)
    ca = op_profile.cost_counts(compiled, batch)
    transc = counts.get("exponential", 0) + counts.get("log", 0)
    assert transc == 32  # one log and one exp per power law, 4 laws, 4 RK4 stages
    assert ca["flops"] == pytest.approx(sum(counts.values()) - transc, rel=0.05)
    assert ca["transcendentals"] == pytest.approx(transc, rel=0.05)
