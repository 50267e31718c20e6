"""The benchmark's closed loop: its inputs, and the tuner's cost over a batch.

The workload is the full closed loop of the library (plant eq. 4, TSC eqs.
5-13/32, NSO eq. 25), RK4 at the default :class:`heli_jax.SimConfig` step, the
paper's gains, the ``"tracking"`` scenario (paper Case 2: reference
(sin t, cos t), bounded random disturbance, one table shared by the batch) and
initial states drawn by :mod:`heli_jax.evaluation.scenarios` in its box around
Section 4's x(0).
"""
from __future__ import annotations

from typing import Any

import numpy as np

SCENARIO = "tracking"


def default_dt() -> float:
    """The integration step of every benchmark run: :class:`heli_jax.SimConfig`'s default [s]."""
    import heli_jax as hj
    return hj.SimConfig().dt


def workload(batch: int, dtype: str, t_final: float, seed: int = 0, **config: Any) -> dict:
    """The benchmark's closed loop as heli_jax inputs.

    Args:
      batch: number of trajectories B.
      dtype: ``"float32"`` or ``"float64"`` (float64 needs ``jax_enable_x64``).
      t_final: horizon [s].
      seed: the one seed; the initial states are samples ``0..B-1`` of it.
      **config: further :class:`heli_jax.SimConfig` fields.

    Returns:
      dict with ``gains``, ``reference``, ``x0`` (4, B), ``x_hat0`` (zeros),
      ``disturbance``, ``params``, ``config`` (a :class:`heli_jax.SimConfig`).
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj
    from heli_jax.evaluation import scenarios

    dt = jnp.dtype(dtype)
    sc = scenarios.get(SCENARIO)
    key_dist, key_x0 = jax.random.split(jax.random.key(seed))
    _, ic_keys, _ = scenarios.sample_keys(key_x0, jnp.arange(batch))
    x0 = scenarios.initial_states(ic_keys, sc.ic_low, sc.ic_high, dt).T
    return dict(gains=hj.paper_gains(dtype=dt), reference=sc.reference(),
                x0=x0, x_hat0=jnp.zeros_like(x0),
                disturbance=hj.disturbances.bounded_random(key_dist, sc.dist_bound,
                                                           sc.dist_hold),
                params=hj.PlantParams(), config=hj.SimConfig(t_final=t_final, **config))


def disturbance_table(w: dict) -> tuple[np.ndarray, int]:
    """The knots of the workload's disturbance and their spacing in steps (shared input data)."""
    knots, hold = w["disturbance"].table(w["config"].n_steps, w["config"].dt)
    return np.asarray(knots, dtype=float), hold


def tracking_cost(batch: int, dtype: str, t_final: float, seed: int = 0, **config: Any):
    """``(cost_fn(gains), gains, name)``: the tuner's cost over a batch of the workload.

    The mean over the batch of :func:`heli_jax.evaluation.cost.sample_cost` (ISE and mean
    squared voltage, each normalised by the paper gains' batch means on this
    batch, default ``CostWeights``).
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj
    from heli_jax.evaluation import cost as hj_cost

    w = workload(batch, dtype, t_final, seed, **config)

    def metrics(gains):
        return hj.rollout(gains, w["reference"], w["x0"], w["x_hat0"], w["disturbance"],
                          w["params"], w["config"]).metrics

    m0 = jax.jit(metrics)(w["gains"])  # calibration: the paper gains on this batch
    refs = hj_cost.CostRefs(ise=jnp.mean(m0.ise), msv=jnp.mean(m0.effort) / t_final,
                            obs_err=jnp.mean(m0.obs_err))
    weights = hj_cost.CostWeights()

    def cost(gains):
        return jnp.mean(hj_cost.sample_cost(metrics(gains), refs, weights, t_final))
    return cost, w["gains"], (f"mean of heli_jax.evaluation.cost.sample_cost (rho={weights.rho}, "
                              "refs = paper gains' batch means)")
