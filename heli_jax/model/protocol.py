"""What the closed loop needs from a plant, and what a model-based law needs from a model.

Two protocols, both met by :class:`heli_jax.PlantParams` (eq. 1 with Table 1):

* :class:`Plant` -- the simulated system: its state size and its vector field.
  :func:`heli_jax.simulate` integrates it (``params=``).
* :class:`Model` -- eq. (4) split into what a law that inverts the dynamics and
  the observer of eq. (25) use: the drift accelerations, the accelerations of
  the voltages and their inversion. The TSC (eq. 13, 32), the NSO (eq. 25) and
  the model-based baselines run on it (``model_params=``, the simulated plant
  by default when it is a model too).

A plant's state is component-first: ``x`` has shape ``(n_state, ...)`` with
trailing batch axes, and its first four components are the mechanical state
``(theta, theta_dot, alpha, alpha_dot)`` [rad, rad/s]: the encoders read
``x[0]`` and ``x[2]``, the tracking cost and the observer error use
``x[:4]``. Further components are the plant's own (rotor speeds, motor lag...).
A model's state is always that mechanical 4-vector (the observer's estimate).

Plants and models are pytrees (a ``NamedTuple`` of arrays is one), so that
jit traces their numbers: a new value does not recompile, and ``jax.grad``
differentiates with respect to them. Every method takes the component axis first
and broadcasts over trailing batch axes.
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Plant", "Model", "missing"]


@runtime_checkable
class Plant(Protocol):
    """A simulated plant. ``n_state`` is a class attribute (an int >= 4)."""

    n_state: int

    def vector_field(self, x: Any, V: Any, d: Any) -> Any:
        """``x_dot``, shape ``(n_state, ...)``, for the state ``x`` ``(n_state, ...)``,
        the applied voltages ``V`` (2, ...) and the acceleration disturbances
        ``d = (d_2, d_4)`` (2, ...) of eq. (4) [rad/s^2]."""


@runtime_checkable
class Model(Protocol):
    """The plant model inside a model-based law and the observer, on the 4-state."""

    def drift(self, x: Any) -> tuple:
        """``(f2, f4, ctx)``: the pitch and yaw accelerations at ``V = 0`` for the
        mechanical state ``x``, and whatever ``ctx`` the two methods below need
        (eq. 1: the yaw inertia ``b1(theta)``). ``x`` is indexed ``x[0]``...``x[3]``:
        an array (4, ...) or a tuple of the four components, as a law passes its
        readings and estimates (stacked, they would cost the loop a copy)."""

    def input_accel(self, V: Any, ctx: Any) -> tuple:
        """``(u2, u4)``: the accelerations that the voltages ``V`` (2, ...) add."""

    def solve_voltages(self, u2: Any, u4: Any, ctx: Any) -> Any:
        """The voltages (2, ...) that add the accelerations ``(u2, u4)``: the
        inverse of :meth:`input_accel` (eq. 23/32 for eq. 1)."""


def missing(obj: Any, protocol: type) -> list[str]:
    """The attributes of ``protocol`` that ``obj`` lacks (callables must be callable)."""
    names = {Plant: ("n_state", "vector_field"),
             Model: ("drift", "input_accel", "solve_voltages")}[protocol]
    out = []
    for name in names:
        v = getattr(obj, name, None)
        if v is None or (name != "n_state" and not callable(v)):
            out.append(name)
    return out

