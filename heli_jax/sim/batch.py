"""Batches of closed-loop runs, the batch axis first: the one door to the batch-last loop.

The time loop (:func:`heli_jax.sim.rollout.rollout`) lays a batch *last*,
states ``(n_state, B)`` and gains ``T`` ``(4, B)``, so that every operation of
the step is a plain elementwise loop over the batch, the layout XLA:CPU runs
fastest (``docs/performance.md``). Everything outside writes a batch *first*,
as ``jax.vmap`` does; the two functions here turn one layout into the other,
so no caller transposes:

* :func:`simulate_batch` -- validated, for users;
* :func:`rollout_batch` -- its unvalidated core, for the tuner, the studies and
  the benchmarks, which build their inputs themselves.

A law or an observer that holds per-sample arrays of its own (a pytree law)
holds them as it reads them inside the loop: batch last.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from .config import SimConfig
from .disturbances import BatchedDisturbance, Disturbance, key_shape
from .loop_inputs import (as_law, check_batch, check_law_for, check_model, check_noise_key,
                          check_stable, check_state, state_size, validated)
from .rollout import rollout
from .trajectory import Trajectory
from ..laws.observer import NSO, as_observer
from ..model.params import Gains, concrete, numeric

__all__ = ["simulate_batch", "rollout_batch"]


def _columns(gains: Gains) -> Gains:
    """Gains as the loop reads them: per-sample leaves (B, k) as (k, B), shared ones (k, 1)."""
    g = Gains(*(jnp.asarray(v) for v in gains))
    return Gains(*(jnp.swapaxes(v, 0, 1) if v.ndim == 2 else v[:, None] for v in g))


def rollout_batch(gains: Gains, reference: Any, x0: Any, x_hat0: Any,
                  disturbance: Disturbance, params: Any, config: SimConfig,
                  controller: Any = None, model_params: Any = None, noise_key: Any = None,
                  observer: Any = None) -> Trajectory:
    """Unvalidated batch of rollouts, batch first in and out; see :func:`simulate_batch`.

    ``gains`` leaves are shared (``T`` (4,)) or per sample (``T`` (B, 4));
    ``x0`` is (B, n_state) and ``x_hat0`` (B, 4); a disturbance whose key has
    shape (B,) gives each sample its own realisation; ``params`` fields are
    scalars or (B,). The loop inside is :func:`~heli_jax.sim.rollout.rollout`, jitted
    with the config static; a jit around this call fuses the layout changes with it.
    """
    n = jnp.shape(x0)[0]
    if (not isinstance(disturbance, BatchedDisturbance) and disturbance.key is not None
            and key_shape(disturbance.key) == (n,)):
        disturbance = BatchedDisturbance(disturbance)
    tr = rollout(_columns(gains), reference, jnp.swapaxes(x0, 0, 1), jnp.swapaxes(x_hat0, 0, 1),
                 disturbance, params, config, controller, model_params, noise_key, observer)
    lead = lambda a: jnp.moveaxis(a, -1, 0)            # (n, c, B) -> (B, n, c)
    return Trajectory(t=jnp.broadcast_to(tr.t, (n,) + tr.t.shape), x=lead(tr.x),
                      x_hat=lead(tr.x_hat), V=lead(tr.V), ref=lead(tr.ref), psi=lead(tr.psi),
                      d=lead(tr.d), metrics=tr.metrics, diverged_at=tr.diverged_at)


def simulate_batch(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
                   disturbance: Disturbance | None = None, params: Any = None,
                   config: SimConfig | None = None, controller: Any = None,
                   model_params: Any = None, noise_key: Any = None,
                   observer: Any = None) -> Trajectory:
    """A batch of closed-loop trajectories, leading batch axis in and out.

    The same numbers as ``jax.vmap(simulate)`` (up to rounding), from one
    batch-last :func:`rollout`, which XLA:CPU runs faster. Jit, grad and vmap
    it like :func:`simulate`.

    Args:
      gains: :class:`Gains` shared by the batch (``T`` (4,)...) or one set per
        sample (``T`` (B, 4), ``kappa`` (B, 2)...).
      reference: one reference for the whole batch.
      x0: initial plant states, shape (B, n_state).
      x_hat0: initial observer states, (B, 4) or (4,); zeros by default.
      disturbance: one disturbance for the whole batch, or a random one with
        one key per sample (``bounded_random(jax.random.split(key, B))``).
      params: :class:`PlantParams` with scalar fields or fields of shape (B,).
      config, controller, model_params, observer: as :func:`simulate`.
      noise_key: one key (shared) or B keys (one per sample, reproducible
        sample by sample) for the measurement noise; as :func:`simulate`.

    Returns:
      A :class:`Trajectory` with leading batch axis: ``t`` (B, n), ``x`` (B, n, 4),
      ``V`` (B, n, 2)..., ``metrics`` fields (B,), ``diverged_at`` (B,).
    """
    shape = x0.shape if isinstance(x0, jax.core.Tracer) else numeric("x0", x0).shape
    size = state_size(params)
    if len(shape) != 2 or shape[1] != size or shape[0] < 1:
        raise ValueError(f"x0 must have shape (B, {size}) with B >= 1, got {shape}")
    n = shape[0]
    reference, disturbance, params, config = validated(gains, reference, disturbance, params,
                                                        config, model_params, batch=(n,))
    law, obs = as_law(controller), as_observer(observer)
    check_model(params, model_params, controller, obs)
    check_state("x0", x0, shape)
    x0 = jnp.asarray(x0, jnp.result_type(float)) if concrete(x0) is not None else x0
    if x_hat0 is None:
        x_hat0 = jnp.zeros((n, 4), jnp.result_type(x0))
    else:
        check_batch("x_hat0", x_hat0, [(4,), (n, 4)])
        x_hat0 = jnp.broadcast_to(x_hat0, (n, 4))
    gains.validate(batch=n)
    if isinstance(obs, NSO):
        check_stable(gains, config)
    check_law_for(law, _columns(gains), params if model_params is None else model_params,
                  config, jnp.result_type(x0, x_hat0, float), batch=(n,))
    check_noise_key(noise_key, config, (n,))
    return rollout_batch(gains, reference, x0, x_hat0, disturbance, params, config, law,
                         model_params, noise_key, obs)
