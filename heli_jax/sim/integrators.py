"""Fixed-step integrators as function transformations (trajax style).

``rk4(vf, dt)`` and ``euler(vf, dt)`` take a vector field
``vf(t, z) -> (z_dot, aux)`` over any pytree ``z`` and return
``step(t, z) -> (z_next, aux)``, where ``aux`` is what the vector field reported
at the first stage, i.e. at ``(t, z)`` itself (voltages, macro variables...).
"""
from __future__ import annotations

from typing import Any, Callable

import jax

__all__ = ["rk4", "euler", "get", "amplification"]

VectorField = Callable[[Any, Any], tuple[Any, Any]]


def _axpy(a: float, x: Any, y: Any) -> Any:
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def euler(vf: VectorField, dt: float):
    """Explicit Euler: first order."""
    def step(t, z):
        k1, aux = vf(t, z)
        return _axpy(dt, k1, z), aux
    return step


def rk4(vf: VectorField, dt: float):
    """Classical 4th-order Runge-Kutta."""
    def step(t, z):
        k1, aux = vf(t, z)
        k2, _ = vf(t + 0.5 * dt, _axpy(0.5 * dt, k1, z))
        k3, _ = vf(t + 0.5 * dt, _axpy(0.5 * dt, k2, z))
        k4, _ = vf(t + dt, _axpy(dt, k3, z))
        z_next = jax.tree_util.tree_map(
            lambda zi, a, b, c, d: zi + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d), z, k1, k2, k3, k4)
        return z_next, aux
    return step


_INTEGRATORS = {"rk4": rk4, "euler": euler}

# Stability polynomials R(z) on the test equation z' = lambda z, z = dt lambda:
# one step multiplies the solution by R(z); the method is stable where |R(z)| <= 1.
_AMPLIFICATION = {
    "euler": lambda z: 1.0 + z,
    "rk4": lambda z: 1.0 + z * (1.0 + z / 2.0 * (1.0 + z / 3.0 * (1.0 + z / 4.0))),
}


def amplification(name: str, z: Any) -> Any:
    """The integrator's amplification factor ``R(z)`` for ``z = dt * lambda`` (complex)."""
    get(name)
    return _AMPLIFICATION[name](z)


def get(name: str):
    """The integrator transform called ``name``."""
    try:
        return _INTEGRATORS[name]
    except KeyError:
        raise ValueError(f"unknown integrator {name!r}; choose from {sorted(_INTEGRATORS)}") from None
