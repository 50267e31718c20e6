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
  read through the encoders and the noise, the law runs, its voltages are held,
  and the observer takes one step of the control period.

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
import math
from typing import Any

__all__ = ["Continuous", "ZeroOrderHold", "Sampled", "Loop", "from_name", "NAMES"]


def _show(v: Any) -> str:
    return repr(v) if len(repr(v)) <= 60 else repr(v)[:57] + "..."


def _pair(name: str, v: Any, *, zero_ok: bool) -> None:
    ok = (isinstance(v, tuple) and len(v) == 2
          and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
    if ok:
        try:
            ok = all(math.isfinite(x) and (x >= 0 if zero_ok else x > 0) for x in v)
        except OverflowError:
            ok = False
    if not ok:
        bound = ">= 0" if zero_ok else "> 0"
        raise ValueError(f"{name} must be None or a pair (pitch, yaw) of finite numbers "
                         f"{bound} [rad], got {_show(v)}")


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
      encoder_step: ``None`` or the angle of one encoder count ``(pitch, yaw)``
        [rad]: the law and the observer see ``round(angle / step) * step``.
      noise_std: ``None`` or the standard deviation of Gaussian noise added to
        each reading before quantisation ``(pitch, yaw)`` [rad] (the draws need
        ``noise_key=`` in :func:`heli_jax.simulate`).
    """

    every: int = 1
    encoder_step: tuple | None = None
    noise_std: tuple | None = None
    name = "sampled"

    def __post_init__(self) -> None:
        if not (isinstance(self.every, int) and not isinstance(self.every, bool)
                and self.every >= 1):
            raise ValueError(f"SimConfig.control_every must be an integer >= 1, "
                             f"got {_show(self.every)}")
        if self.encoder_step is not None:
            _pair("SimConfig.encoder_step", self.encoder_step, zero_ok=False)
        if self.noise_std is not None:
            _pair("SimConfig.noise_std", self.noise_std, zero_ok=True)


Loop = Continuous | ZeroOrderHold | Sampled
NAMES = ("continuous", "zoh", "sampled")


def from_name(name: str, every: int = 1, encoder_step: Any = None, noise_std: Any = None) -> Loop:
    """The loop called ``name``, with the sampled loop's settings (refused elsewhere)."""
    if name == "sampled":
        return Sampled(every, encoder_step, noise_std)
    used = {"control_every": every != 1, "encoder_step": encoder_step is not None,
            "noise_std": noise_std is not None}
    for field, on in used.items():
        if on:
            raise ValueError(f"SimConfig.{field} needs control='sampled', got control={name!r}")
    return Continuous() if name == "continuous" else ZeroOrderHold()
