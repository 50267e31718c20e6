"""The log-gains as one flat vector, and the training cost of many gain vectors in one rollout.

The derivative-free and second-order tuners work on ``v``, the log-gains of
:class:`heli_jax.Gains` flattened in field order (``T_1..T_4``,
``kappa_1, kappa_2``, ``l_1, l_2``, ``D_2, D_4``: 10 numbers), of which the
tuned ones are :func:`tuned_index` (8, or 10 with ``--tune-D``).

:func:`population_costs` evaluates ``K`` such vectors on the same batch of
``B`` samples (common random numbers) in ONE batched rollout of ``K B``
samples (batch-last inside, the fast layout on CPU); shapes are fixed by ``(K, B)``, so new values
never recompile.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import heli_jax as hj
from heli_jax.evaluation import cost

from .samples import Batch, hold_rotors, plants, start_state

SIZES = (4, 2, 2, 2)   # T, kappa, l, D


def flatten(theta: hj.Gains) -> Any:
    """``(10,)`` vector of log-gains ``theta`` (field order)."""
    return jnp.concatenate([jnp.ravel(t) for t in theta])


def unflatten(v: Any, axis: int = -1) -> hj.Gains:
    """:class:`heli_jax.Gains` of log-gains from ``v``, split along ``axis`` (of size 10)."""
    return hj.Gains(*jnp.split(v, np.cumsum(SIZES)[:-1], axis=axis))


def tuned_index(problem: Any) -> np.ndarray:
    """Indices into the flat vector of the tuned gains (D only with ``tune_D``)."""
    # From the static flag, not problem.mask: this is called while tracing too.
    return np.arange(sum(SIZES) if problem.tune_D else sum(SIZES[:3]))


def log_bounds(problem: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` flat log-gain bounds of the problem's box."""
    lo, hi = problem.log_box
    flat = lambda g: np.concatenate([np.full(s, float(b)) for b, s in zip(g, SIZES)])
    return flat(lo), flat(hi)


def rollout_rows(theta_rows: hj.Gains, x0: Any, keys: Any, problem: Any, config: Any,
                 params: Any = None):
    """One batched rollout: sample ``j`` runs log-gains ``theta_rows[j]``.

    ``theta_rows`` leaves are ``(N, n_i)``, ``x0`` is ``(N, 4)`` and ``keys`` ``(N,)``;
    ``params`` the samples' plants (fields ``(N,)``, the model nominal) or ``None``.
    """
    dist = hj.disturbances.bounded_random(keys, problem.dist_bound)
    plant, model = plants(Batch(x0, keys, params), problem)
    return hj.rollout_batch(cost.from_log(theta_rows), hj.scenarios.reference(problem.case),
                            start_state(x0, plant, hold_rotors(problem)),
                            problem.scenario.observer_start(x0, config),
                            dist, plant, config, model_params=model)


def population_costs(vs: Any, batch: Any, refs: cost.CostRefs, weights: cost.CostWeights,
                     problem: Any) -> Any:
    """Mean training cost of each of ``K`` flat log-gain vectors ``vs`` ``(K, 10)`` on ``batch``.

    Every vector sees the same ``B`` samples; a vector with any non-finite
    sample cost scores ``inf`` (a failed run is never a good one). Returns ``(K,)``.
    """
    k, b = vs.shape[0], batch.x0.shape[0]
    rows = jnp.repeat(vs, b, axis=0)                                     # (K B, 10)
    x0 = jnp.tile(batch.x0, (k, 1))
    keys = jnp.tile(batch.keys, (k,))
    params = (None if batch.params is None else jax.tree_util.tree_map(
        lambda v: jnp.tile(v, (k,)) if jnp.ndim(v) else v, batch.params))
    config = problem.train_config
    tr = rollout_rows(unflatten(rows), x0, keys, problem, config, params)
    c = cost.sample_cost(tr.metrics, refs, weights, config.t_final, config.v_max,
                         config.metric_start).reshape(k, b)
    return jnp.where(jnp.all(jnp.isfinite(c), axis=1), jnp.mean(c, axis=1), jnp.inf)
