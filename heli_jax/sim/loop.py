"""The control loop as a typed object: continuous, held every step, or a rig's sampled loop.

:class:`heli_jax.SimConfig` takes ``control=`` as one of these objects or as its
name (``"continuous"``, ``"zoh"``, ``"sampled"`` with the flat fields
``control_every``, ``encoder_step`` and ``noise_std``), and ``config.loop``
gives it back as an object, which the rollout dispatches on
(:mod:`heli_jax.sim.rollout`):

* :class:`Continuous` -- the paper's loop: the law is evaluated at every
  integrator stage, with the exact angles.
* :class:`ZeroOrderHold` -- the law once per integration step ``dt``, held over it.
* :class:`Sampled` -- a rig's digital loop: every ``every`` steps the angles are
  read through its sensors (:class:`~heli_jax.sim.sensors.Encoders`,
  :class:`~heli_jax.sim.sensors.GaussianNoise`), the law runs, its voltages are
  held, and the observer takes one step of the control period.

With ``every=1`` the sampled loop is the held one for a law that does not read
the observer, step for step; with the TSC the two differ only in the observer's
input, held over the step in the sampled loop and the exact angles inside the
RK4 stages in the held one: a difference of first order in ``dt``
(``tests/test_sampled.py``).

Each constructor validates its fields; a sensor setting outside the sampled
loop cannot be written (it has no field there).
"""
from __future__ import annotations

import dataclasses
import numbers
from typing import Any

from ..model.params import show
from .sensors import Encoders, GaussianNoise

__all__ = ["Continuous", "ZeroOrderHold", "Sampled", "Loop", "from_name", "NAMES"]


@dataclasses.dataclass(frozen=True)
class Continuous:
    """The law at every integrator stage, on the exact angles (the paper's loop)."""

    name = "continuous"


@dataclasses.dataclass(frozen=True)
class ZeroOrderHold:
    """The law once per integration step ``dt`` on the exact angles, held over the step."""

    name = "zoh"


@dataclasses.dataclass(frozen=True)
class Sampled:
    """A rig's digital loop (the sampled-data loop of :mod:`heli_jax.sim.rollout`).

    Attributes:
      every: the control period in integration steps (an int >= 1).
      encoders: ``None`` or :class:`~heli_jax.sim.sensors.Encoders`: the law and
        the observer see ``round(angle / step) * step``.
      noise: ``None`` or :class:`~heli_jax.sim.sensors.GaussianNoise` added to each
        reading before quantisation (the draws need ``noise_key=`` in
        :func:`heli_jax.simulate`).
    """

    every: int = 1
    encoders: Encoders | None = None
    noise: GaussianNoise | None = None
    name = "sampled"

    def __post_init__(self) -> None:
        if not (isinstance(self.every, numbers.Integral) and not isinstance(self.every, bool)
                and self.every >= 1):
            raise ValueError(f"SimConfig.control_every must be an integer >= 1, "
                             f"got {show(self.every)}")
        for field, kind in (("encoders", Encoders), ("noise", GaussianNoise)):
            v = getattr(self, field)
            if v is not None and not isinstance(v, kind):
                raise ValueError(f"Sampled.{field} must be None or a heli_jax.sim.sensors."
                                 f"{kind.__name__}, got {show(v)}")

    @property
    def encoder_step(self) -> tuple | None:
        """The encoders' step ``(pitch, yaw)`` [rad], or ``None``."""
        return None if self.encoders is None else self.encoders.step

    @property
    def noise_std(self) -> tuple | None:
        """The noise's standard deviation ``(pitch, yaw)`` [rad], or ``None``."""
        return None if self.noise is None else self.noise.std


Loop = Continuous | ZeroOrderHold | Sampled
NAMES = ("continuous", "zoh", "sampled")


def from_name(name: str, every: int = 1, encoder_step: Any = None, noise_std: Any = None) -> Loop:
    """The loop called ``name``, with the sampled loop's settings (refused elsewhere)."""
    if name == "sampled":
        return Sampled(every, None if encoder_step is None else Encoders(encoder_step),
                       None if noise_std is None else GaussianNoise(noise_std))
    used = {"control_every": every != 1, "encoder_step": encoder_step is not None,
            "noise_std": noise_std is not None}
    for field, on in used.items():
        if on:
            raise ValueError(f"SimConfig.{field} needs control='sampled', got control={name!r}")
    return Continuous() if name == "continuous" else ZeroOrderHold()
