"""Fixed-step integrators: function transformations (trajax style) and their typed objects.

``rk4(vf, dt)`` and ``euler(vf, dt)`` take a vector field
``vf(t, z) -> (z_dot, aux)`` over any pytree ``z`` and return
``step(t, z) -> (z_next, aux)``, where ``aux`` is what the vector field reported
at the first stage, i.e. at ``(t, z)`` itself (voltages, macro variables...).

:class:`RK4` and :class:`Euler` are the same methods as objects, in the diffrax
style: ``SimConfig(integrator=RK4())`` (or its name, ``"rk4"``), and
``config.solver`` gives the object back, which the rollout calls
(``solver(vf, dt)``). Each knows its order and its amplification factor.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax

__all__ = ["rk4", "euler", "RK4", "Euler", "Solver", "get", "amplification"]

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


# Each method's stability polynomial R(z) on the test equation z' = lambda z,
# z = dt lambda: one step multiplies the solution by R(z); stable where |R(z)| <= 1.

@dataclasses.dataclass(frozen=True)
class RK4:
    """Classical 4th-order Runge-Kutta (:func:`rk4`), the default."""

    name = "rk4"
    order = 4

    def __call__(self, vf: VectorField, dt: float):
        return rk4(vf, dt)

    def amplification(self, z: Any) -> Any:
        """``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``."""
        return 1.0 + z * (1.0 + z / 2.0 * (1.0 + z / 3.0 * (1.0 + z / 4.0)))


@dataclasses.dataclass(frozen=True)
class Euler:
    """Explicit Euler (:func:`euler`): first order."""

    name = "euler"
    order = 1

    def __call__(self, vf: VectorField, dt: float):
        return euler(vf, dt)

    def amplification(self, z: Any) -> Any:
        """``R(z) = 1 + z``."""
        return 1.0 + z


Solver = RK4 | Euler
_SOLVERS = {"rk4": RK4(), "euler": Euler()}


def get(name: Any) -> Solver:
    """The integrator called ``name`` (or given as an object or as its transform)."""
    if isinstance(name, (RK4, Euler)):
        return name
    found = {rk4: "rk4", euler: "euler"}.get(name) if callable(name) else name
    try:
        return _SOLVERS[found]
    except (KeyError, TypeError):
        raise ValueError(f"unknown integrator {name!r}; choose from {sorted(_SOLVERS)}, "
                         f"RK4() or Euler()") from None


def amplification(name: Any, z: Any) -> Any:
    """The integrator's amplification factor ``R(z)`` for ``z = dt * lambda`` (complex)."""
    return get(name).amplification(z)
