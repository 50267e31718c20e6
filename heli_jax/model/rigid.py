"""A plant model with the vector field of its own rigid-body equations: what a linear design
linearises.

A model-based law reads a :class:`~heli_jax.model.protocol.Model` (``drift``,
``input_accel``, ``solve_voltages``); the LQR designs of :mod:`heli_jax.laws`
linearise a ``vector_field`` by ``jax.jacfwd`` at the model's own trim
(:func:`heli_jax.laws.baselines.linearize`). For eq. (1) the plant is both.
An Aero plant's model (:meth:`heli_jax.model.aero.AeroPlant.rigid_model`) has no
vector field: :func:`designable` gives it eq. (4)'s, on the 4-state,

    x_dot = (theta_dot, f2(x) + u2(V) + d_2, alpha_dot, f4(x) + u4(V) + d_4),

so that a design sees the drift (gravity and offsets included) and the thrust
inversion that the law itself uses, and nothing that the model leaves out
(friction, the rotor lag, the reaction torque).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["RigidVectorField", "designable"]


@dataclasses.dataclass(frozen=True)
class RigidVectorField:
    """``model`` (a :class:`~heli_jax.model.protocol.Model`) with eq. (4)'s vector field."""

    model: Any
    n_state = 4

    def drift(self, x: Any):
        return self.model.drift(x)

    def input_accel(self, V: Any, ctx: Any):
        return self.model.input_accel(V, ctx)

    def solve_voltages(self, u2: Any, u4: Any, ctx: Any) -> Any:
        return self.model.solve_voltages(u2, u4, ctx)

    def vector_field(self, x: Any, V: Any, d: Any) -> Any:
        """``x_dot`` (4, ...) of eq. (4) with the model's drift and input accelerations."""
        f2, f4, ctx = self.model.drift(x)
        u2, u4 = self.model.input_accel(V, ctx)
        return jnp.stack(jnp.broadcast_arrays(x[1], f2 + u2 + d[0], x[3], f4 + u4 + d[1]))


def designable(model: Any) -> Any:
    """``model`` itself if it has a vector field (eq. (1)'s ``PlantParams``), else wrapped."""
    return model if callable(getattr(model, "vector_field", None)) else RigidVectorField(model)


jax.tree_util.register_dataclass(RigidVectorField, data_fields=["model"], meta_fields=[])
