"""The benchmark (experiments/benchmark.py): a smoke run, and its NumPy baseline.

Nothing here is timed: the targets of issue 6 are printed by the benchmark,
never asserted. The NumPy re-implementation must agree with heli_jax, or the
speed comparison would not be apples to apples.
"""
from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest

import heli_jax as hj
from experiments import benchmark as bm
from heli_jax.runtime import cpu_env

TINY = dict(batches=(2,), t_final=0.01, repeats=1, numpy_steps=3, scipy_traj=1,
            scipy_t_final=0.01, profile_batch=2, dtypes=("float32",))


def _in_process(task, host_devices=1):
    assert host_devices == 1
    return bm.run_worker(task)


def test_benchmark_smoke_writes_valid_json(tmp_path):
    res = bm.run_benchmark(quick=True, host_devices=1, spawn_fn=_in_process,
                           sections=("forward", "numpy", "scipy", "profile"), sizes=TINY)
    out = tmp_path / "benchmark.json"
    bm.write_results(res, str(out))
    data = json.loads(out.read_text())
    assert data["device"]["platform"] == jax.devices()[0].platform
    pool = ({"jax-batch_last_pool", "jax-batch_last_procs"} if (os.cpu_count() or 1) > 1
            else set())
    v256 = {"jax-batch_last_v256"} if "XLA_FLAGS" in cpu_env({}) else set()
    assert {r["impl"] for r in data["forward"]} == {"jax-vmap", "jax-batch_last"} | pool | v256
    for r in data["forward"] + data["numpy"]:
        assert r["steps_per_s"] > 0 and r["batch"] == 2
    assert data["scipy"]["per_traj_s"] > 0
    prof = data["profile"][0]
    assert prof["transcendentals_per_traj_step"] > 0
    assert prof["elementwise_rates_per_s"]["exponential"] > 0
    assert isinstance(bm.markdown(data), str)


def test_cli_rejects_bad_input(capsys):
    assert bm.main(["--sections", "nope"]) == 2
    assert "unknown --sections" in capsys.readouterr().err
    assert bm.main(["--host-devices", "0"]) == 2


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


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_numpy_reference_agrees_with_heli_jax(dtype):
    """Same equations, same disturbance table: final states and metrics agree."""
    with jax.enable_x64(dtype == "float64"):
        w = bm.workload(3, dtype, 0.3, seed=1)
        traj = hj.rollout(w["gains"], w["reference"], w["x0"], w["x_hat0"],
                          w["disturbance"], w["params"], w["config"])
        loop = bm.numpy_loop(w, dtype)
        x0 = np.asarray(w["x0"])
        ref = loop.run(x0, np.zeros_like(x0), w["config"].n_steps)
    tol = dict(rtol=1e-3, atol=1e-3) if dtype == "float32" else dict(rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ref["x"], np.asarray(traj.x[-1]), **tol)
    np.testing.assert_allclose(ref["x_hat"], np.asarray(traj.x_hat[-1]), **tol)
    np.testing.assert_allclose(ref["ise"], np.asarray(traj.metrics.ise), **tol)
    np.testing.assert_allclose(ref["effort"], np.asarray(traj.metrics.effort), **tol)
