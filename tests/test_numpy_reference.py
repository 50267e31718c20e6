"""heli_jax against the benchmark's NumPy re-implementation of the closed loop, as an oracle.

``experiments.benchmark.numpy_reference`` writes the paper's equations again in
NumPy (plant, TSC, NSO, RK4 with the law at every stage), sharing only Table 1
and the gains. On a short horizon of the tracking scenario, with its bounded
random disturbance, :func:`heli_jax.sim.rollout` (batch-last) and
:func:`heli_jax.simulate` (one trajectory) must follow the float64 NumPy
solution: to rounding in float64, to float32's accumulated rounding in float32.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from experiments.benchmark.numpy_reference import NumpyClosedLoop, numpy_loop
from experiments.benchmark.workload import workload

T_FINAL, SAVE_EVERY, BATCH = 0.2, 50, 3
# Against the float64 oracle: rounding of 200 RK4 steps in each precision.
TOL = {"float32": dict(rtol=1e-3, atol=1e-4), "float64": dict(rtol=1e-9, atol=1e-11)}


def _oracle(w):
    """The float64 NumPy solution from the workload's own initial states.

    Returns its states every SAVE_EVERY steps and its final metrics.
    """
    x0 = np.asarray(w["x0"], np.float64)
    return numpy_loop(w, np.float64).run(x0, np.zeros_like(x0), w["config"].n_steps,
                                         save_every=SAVE_EVERY)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_rollout_batch_last_follows_the_numpy_oracle(dtype):
    with jax.enable_x64(dtype == "float64"):
        w = workload(BATCH, dtype, T_FINAL, seed=1, save_every=SAVE_EVERY)
        traj = hj.rollout(w["gains"], w["reference"], w["x0"], w["x_hat0"],
                          w["disturbance"], w["params"], w["config"])
        assert traj.x.dtype == jnp.dtype(dtype)
        oracle = _oracle(w)
    tol = TOL[dtype]
    np.testing.assert_allclose(np.asarray(traj.x), oracle["xs"], **tol)
    np.testing.assert_allclose(np.asarray(traj.x_hat[-1]), oracle["x_hat"], **tol)
    np.testing.assert_allclose(np.asarray(traj.metrics.ise), oracle["ise"], **tol)
    np.testing.assert_allclose(np.asarray(traj.metrics.effort), oracle["effort"], **tol)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_simulate_one_trajectory_follows_the_numpy_oracle(dtype):
    i = 2
    with jax.enable_x64(dtype == "float64"):
        w = workload(BATCH, dtype, T_FINAL, seed=1, save_every=SAVE_EVERY)
        traj = hj.simulate(w["gains"], w["reference"], w["x0"][:, i],
                           disturbance=w["disturbance"], config=w["config"])
        oracle = _oracle(w)
    tol = TOL[dtype]
    np.testing.assert_allclose(np.asarray(traj.x), oracle["xs"][..., i], **tol)
    np.testing.assert_allclose(np.asarray(traj.x_hat[-1]), oracle["x_hat"][:, i], **tol)
    np.testing.assert_allclose(float(traj.metrics.ise), oracle["ise"][i], **tol)
    np.testing.assert_allclose(float(traj.metrics.effort), oracle["effort"][i], **tol)


def test_the_oracle_moves_and_tracks():
    """Not a trivial agreement: the states move by O(1) and the disturbance is on."""
    w = workload(BATCH, "float32", T_FINAL, seed=1)
    loop = numpy_loop(w, np.float64)
    assert np.ptp(loop.knots) > 0.5
    x0 = np.asarray(w["x0"], np.float64)
    out = loop.run(x0, np.zeros_like(x0), w["config"].n_steps)
    assert np.max(np.abs(out["x"] - x0)) > 0.1
    assert np.all(out["ise"] > 0) and np.all(out["effort"] > 0)


def test_the_oracle_refuses_other_configs():
    w = workload(1, "float32", T_FINAL)
    with pytest.raises(ValueError, match="default config only"):
        NumpyClosedLoop({}, w["params"], w["config"].replace(integrator="euler"), {},
                        np.zeros((1, 2)), 1)
