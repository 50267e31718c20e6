"""Validation of the closed loop's inputs at the API boundary (:func:`heli_jax.simulate`).

Each check raises a one-line ``ValueError`` naming the field. Concrete values
are checked in full; traced values for their type and shape only (whatever
``jax.eval_shape`` can tell), so ``simulate`` stays jit-, vmap- and
grad-transparent.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..laws.controller import control
from .disturbances import Disturbance, key_shape, zero
from ..laws.observer import NSO, integration_stable
from ..model.params import Gains, PlantParams, concrete, is_real_dtype, numeric, show
from ..model.protocol import Model, Plant, missing
from .config import SimConfig
from .references import as_pytree, check as check_reference, describe, traced_shapes

__all__ = ["as_law", "is_stateful", "validated", "check_state", "check_batch", "check_law_for",
           "check_noise_key", "check_stable", "check_model", "state_size"]


def is_stateful(law: Any) -> bool:
    """Whether ``law`` is a stateful control law (``init`` and ``step`` methods)."""
    return callable(getattr(law, "init", None)) and callable(getattr(law, "step", None))


def check_state(name: str, value: Any, shape: tuple = (4,)) -> None:
    """A real array of ``shape``, finite in the loop's float dtype (tracers: shape and dtype)."""
    if isinstance(value, jax.core.Tracer):
        if value.shape != shape or not is_real_dtype(value.dtype):
            raise ValueError(f"{name} must be a real array of shape {shape}, "
                             f"got {describe(value)}")
        return
    arr = numeric(name, value)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {show(arr)}")
    dtype = jnp.result_type(float)
    with np.errstate(over="ignore"):
        if not np.all(np.isfinite(arr.astype(dtype))):
            raise ValueError(f"{name} must be finite in {np.dtype(dtype).name}, "
                             f"got {show(arr)}")


def check_law(law: Any, gains: Any, model: Any, config: SimConfig, dtype: Any,
               batch: tuple = ()) -> None:
    """The control law must trace to ``(V, psi)`` of shapes (2, *batch) and (4, *batch).

    ``batch`` is the trailing batch shape the rollout calls it with; an axis of
    length 1 broadcasts.
    """
    y = jax.ShapeDtypeStruct((2,) + batch, dtype)
    x_hat = jax.ShapeDtypeStruct((4,) + batch, dtype)
    ref = (jax.ShapeDtypeStruct((2,), dtype),) * 3
    out = traced_shapes("controller", law, y, x_hat, ref, gains, model, static=(config,))

    def fits(o, k):
        return (isinstance(o, jax.ShapeDtypeStruct) and is_real_dtype(o.dtype)
                and len(o.shape) == 1 + len(batch) and o.shape[0] == k
                and all(n in (1, b) for n, b in zip(o.shape[1:], batch)))
    if not (isinstance(out, (tuple, list)) and len(out) == 2 and fits(out[0], 2)
            and fits(out[1], 4)):
        want = f"(V {(2,) + batch}, psi {(4,) + batch})"
        raise ValueError(f"controller must return {want}, real arrays, got {describe(out)}")


def check_stateful(law: Any, gains: Any, model: Any, config: SimConfig, dtype: Any,
                    batch: tuple = ()) -> None:
    """A stateful law: the sampled loop, and ``init``/``step`` that trace to the right shapes."""
    if config.control != "sampled":
        raise ValueError("a stateful controller (init/step) runs only in the sampled-data "
                         f"loop: SimConfig(control='sampled'), got control={config.control!r}")
    y = jax.ShapeDtypeStruct((2,) + batch, dtype)
    x_hat = jax.ShapeDtypeStruct((4,) + batch, dtype)
    ref = (jax.ShapeDtypeStruct((2,), dtype),) * 3
    state = traced_shapes("controller.init", lambda *a: law.init(*a), y, ref, model,
                          static=(config,))
    out = traced_shapes("controller.step", lambda *a: law.step(*a), state, y, x_hat, ref,
                        gains, model, static=(config,))
    ok = isinstance(out, (tuple, list)) and len(out) == 3
    if ok:
        V, psi, new = out
        same = (jax.tree_util.tree_structure(new) == jax.tree_util.tree_structure(state)
                and all(a.shape == b.shape for a, b in zip(jax.tree_util.tree_leaves(new),
                                                           jax.tree_util.tree_leaves(state))))
        ok = (same and getattr(V, "shape", None) in ((2,) + batch, (2,))
              and getattr(psi, "shape", None) in ((4,) + batch, (4,)))
    if not ok:
        raise ValueError(f"controller.step must return (V {(2,) + batch}, psi {(4,) + batch}, "
                         f"state like controller.init's), got {describe(out)}")


def check_noise_key(noise_key: Any, config: SimConfig, batch: tuple) -> None:
    """Noise needs a key (one, or one per sample); a key without noise is refused too."""
    if config.noise_std is None:
        if noise_key is not None:
            raise ValueError("noise_key is given but SimConfig.noise_std is None (no noise)")
        return
    if noise_key is None:
        raise ValueError("SimConfig.noise_std needs noise_key= (a jax.random key)")
    shape = key_shape(noise_key)
    if shape is None or shape not in ((), batch):
        want = "one jax.random key" + (f" or {batch[0]} keys" if batch else "")
        raise ValueError(f"noise_key must be {want}, got {describe(noise_key)}")


def check_law_for(law: Any, gains: Any, model: Any, config: SimConfig, dtype: Any,
                   batch: tuple = ()) -> None:
    """:func:`check_stateful` or :func:`check_law`, whichever ``law`` needs."""
    if is_stateful(law):
        check_stateful(law, gains, model, config, dtype, batch)
    else:
        check_law(law, gains, model, config, dtype, batch)


def check_stable(gains: Gains, config: SimConfig) -> None:
    """Refuse concrete gains whose observer error mode the integrator cannot follow."""
    kappa, l = concrete(gains.kappa), concrete(gains.l)
    if kappa is None or l is None:
        return                                  # traced: the rollout flags it instead
    with jax.ensure_compile_time_eval():        # concrete gains inside an outer jit
        ok = np.asarray(integration_stable(Gains(gains.T, kappa, l, gains.D), config))
    if not np.all(ok):
        a = np.max(kappa) / config.eps_o
        step = "dt" if config.control != "sampled" else "the control period"
        raise ValueError(
            f"Gains.kappa={np.asarray(kappa).tolist()}, Gains.l={np.asarray(l).tolist()}: the "
            f"observer's error mode (rate up to kappa/eps_o = {a:.4g} /s) is outside the "
            f"{config.integrator} stability region at {step}={config.control_period:g} s (RK4 "
            f"needs step*rate < 2.785 on the real axis); lower kappa or l, or the step")


def as_law(controller: Any) -> Any:
    """``controller`` as a pytree control law (``None`` is the TSC, :func:`heli_jax.control`).

    Raises:
      ValueError: if it is not callable.
    """
    if controller is None:
        return jax.tree_util.Partial(control)
    if is_stateful(controller):
        if jax.tree_util.tree_leaves(controller) == [controller]:
            raise ValueError("a stateful controller (init/step) must be a pytree, e.g. a "
                             f"NamedTuple of its arrays, got {type(controller).__name__}")
        return controller
    if not callable(controller):
        raise ValueError("controller must be None or a callable "
                         "law(y, x_hat, ref, gains, params, config) -> (V, psi), "
                         f"got {type(controller).__name__}")
    return as_pytree(controller)


def validated(gains, reference, disturbance, params, config, model_params, batch):
    """The inputs that :func:`simulate` and :func:`simulate_batch` share, validated.

    ``batch`` is ``()`` for one trajectory, ``(B,)`` for a batch of B.
    """
    config = SimConfig() if config is None else config
    if not isinstance(config, SimConfig):
        raise ValueError(f"config must be a SimConfig, got {type(config).__name__}")
    params = PlantParams() if params is None else params
    check_plant(params)
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a Gains, got {type(gains).__name__}")
    disturbance = zero() if disturbance is None else disturbance
    if not isinstance(disturbance, Disturbance):
        raise ValueError(f"disturbance must be a Disturbance, got {type(disturbance).__name__}")
    if callable(getattr(params, "validate", None)):
        params.validate(batch)
    if model_params is not None:
        if missing(model_params, Model):
            raise ValueError(f"model_params must be a PlantParams or a Model (methods "
                             f"{', '.join(missing(model_params, Model))} missing), "
                             f"got {type(model_params).__name__}")
        if callable(getattr(model_params, "validate", None)):
            try:
                model_params.validate(batch)
            except ValueError as err:
                raise ValueError(f"model_params: {err}") from None
    check_reference(reference)
    reference = as_pytree(reference)
    disturbance.validate(batch)
    if disturbance.kind == "array" and disturbance.values.shape[0] != config.n_steps:
        raise ValueError(f"disturbance array must have n_steps={config.n_steps} rows, "
                         f"got {disturbance.values.shape[0]}")
    return reference, disturbance, params, config


def check_plant(plant: Any) -> None:
    """``plant`` meets :class:`~heli_jax.model.protocol.Plant`: a pytree, ``n_state >= 4``."""
    if isinstance(plant, PlantParams):
        return
    lacks = missing(plant, Plant)
    if lacks:
        raise ValueError(f"params must be a PlantParams or a Plant (heli_jax.model.protocol): "
                         f"{type(plant).__name__} has no {', '.join(lacks)}")
    n = plant.n_state
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 4):
        raise ValueError(f"{type(plant).__name__}.n_state must be an int >= 4 (theta, "
                         f"theta_dot, alpha, alpha_dot first), got {show(n)}")
    if jax.tree_util.tree_leaves(plant) == [plant]:
        raise ValueError(f"a plant must be a pytree (a NamedTuple of its numbers, say), so "
                         f"that jit traces them; {type(plant).__name__} is not one")


def state_size(plant: Any) -> int:
    """The plant's state size: 4 for eq. (1), and for anything :func:`check_plant` refuses."""
    n = getattr(plant, "n_state", 4)
    return n if isinstance(n, int) and not isinstance(n, bool) and n >= 4 else 4


def check_model(params: Any, model_params: Any, controller: Any, observer: Any) -> None:
    """The TSC and the NSO run on a :class:`~heli_jax.model.protocol.Model`: a plant that is
    not one needs ``model_params=``."""
    if model_params is not None or not (controller is None or isinstance(observer, NSO)):
        return
    lacks = missing(params, Model)
    if lacks:
        user = "the TSC" if controller is None else "the NSO"
        raise ValueError(f"{user} needs the plant model's {', '.join(lacks)}, which "
                         f"{type(params).__name__} lacks: give model_params= (a PlantParams "
                         "or a Model of this plant)")


def check_batch(name: str, value: Any, shapes: list[tuple]) -> tuple:
    """A real array whose shape is one of ``shapes``, checked like :func:`check_state`."""
    shape = value.shape if isinstance(value, jax.core.Tracer) else numeric(name, value).shape
    if shape not in shapes:
        raise ValueError(f"{name} must have shape {' or '.join(map(str, shapes))}, got {shape}")
    check_state(name, value, shape)
    return shape
