"""The tuner's samples: a :class:`Batch` of initial states, disturbance keys and plants.

Samples are drawn from explicit keys: sample ``j`` of a batch uses
``fold_in(batch_key, j)`` (:func:`heli_jax.evaluation.scenarios.sample_keys`, the Monte
Carlo engine's sampler), so a batch is the same whatever its size around it.
With a parameter spread (:attr:`tuning.problem.Problem.param_spread`, robust
training) each sample also draws its own plant from its third subkey, the
Monte Carlo study's ``p (1 + s U(-1, 1))`` (:func:`heli_jax.studies.mc_spec.perturbed_params`),
while the law and the observer keep the nominal model: the training, held-out
and test sets, drawn from separate keys, hold separately drawn plants.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import heli_jax as hj
from heli_jax.studies.mc_spec import perturbed_params


class Batch(NamedTuple):
    """A batch of closed-loop samples around the paper's setup."""

    x0: Any     # (B, 4) initial mechanical states (start_state extends them to the plant's)
    keys: Any   # (B,) disturbance keys
    params: Any = None  # PlantParams with (B,) fields with a parameter spread; None: nominal


def nominal(problem: Any) -> tuple:
    """``(plant, model)`` of the problem's rig (:meth:`heli_jax.Rig.plant`, an Aero's lag
    states included; :meth:`heli_jax.Rig.model`, ``None`` for eq. (1): its own model)."""
    rig = problem.rig_spec
    return rig.plant(), (rig.model() if rig.terms else None)


def start_state(x0: Any, plant: Any) -> Any:
    """``x0`` (..., 4) extended to ``plant``'s state (``n_state``; eq. (1): ``x0`` itself):
    the plant's own states start at rest (an Aero's rotors at 0 V, the rig switched on)."""
    n = getattr(plant, "n_state", 4)
    if n == 4:
        return x0
    return jnp.concatenate([x0, jnp.zeros(x0.shape[:-1] + (n - 4,), x0.dtype)], axis=-1)


def plants(batch: Batch, problem: Any) -> tuple:
    """``(params, model_params)`` of a batch's rollout: its own plants with the problem's
    nominal model in the law and the observer, or the nominal plant (with its model,
    ``None`` for eq. (1), whose plant is its own model)."""
    if batch.params is None:
        return nominal(problem)
    return batch.params, problem.params


def sample_batch(key: Any, n: int, problem: Any) -> Batch:
    """``n`` samples: perturbed initial states, disturbance keys and (with a spread) plants.

    Drawn by :mod:`heli_jax.evaluation.scenarios` (sample ``j`` from ``fold_in(key, j)``),
    the same sampler the Monte Carlo engine uses; x(0) is the case's nominal
    state ``+ U(-ic_spread, ic_spread)`` per component, or uniform in the
    case's own box (the rig cases); the plants as the module docstring says.
    """
    sc = hj.scenarios.get(problem.case)
    k_dist, k_ic, k_par = hj.scenarios.sample_keys(key, jnp.arange(n))
    params = (None if not problem.param_spread else
              perturbed_params(k_par, problem.params, problem.param_spread))
    if sc.ic_box is not None:
        return Batch(x0=hj.scenarios.initial_states(k_ic, sc.ic_low, sc.ic_high), keys=k_dist,
                     params=params)
    lo = jnp.asarray(sc.x0) - problem.ic_spread
    x0 = hj.scenarios.initial_states(k_ic, lo, lo + 2 * problem.ic_spread)
    return Batch(x0=x0, keys=k_dist, params=params)


def run_keys(seed: int) -> dict:
    """The keys of a run of ``--seed``: ``train``, ``heldout``, ``test``, ``calibration``."""
    root = jax.random.key(seed)
    return dict(zip(("train", "heldout", "test", "calibration"),
                    (jax.random.fold_in(root, i) for i in range(4))))
