"""The rig's amplifiers: each channel's voltage clipped to its limit.

:class:`Saturation` is the typed object (``SimConfig(v_max=Saturation((24.0, 24.0)))``,
or the limits themselves: one number for both channels, or a pair); the config
stores the limits, and ``config.saturation`` gives the object back, or ``None``
for an ideal amplifier, which the loop dispatches on.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp

from ..model.params import show

__all__ = ["Saturation", "saturate", "excess"]


def _positive(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v) and v > 0
    except OverflowError:
        return False


@dataclasses.dataclass(frozen=True)
class Saturation:
    """Per-channel voltage limits ``(v_p, v_y)`` [V]: the amplifier delivers ``clip(V, -v, v)``.

    Attributes:
      limits: one finite number > 0 for both channels, or a pair of them
        (stored as the pair of floats).
    """

    limits: Any

    def __post_init__(self) -> None:
        v = self.limits
        pair = (v, v) if _positive(v) else v
        if not (isinstance(pair, tuple) and len(pair) == 2 and all(map(_positive, pair))):
            raise ValueError(f"SimConfig.v_max must be None, a finite number > 0 or a pair "
                             f"(v_p, v_y) of them, got {show(v)}")
        object.__setattr__(self, "limits", tuple(float(x) for x in pair))

    def column(self, like: Any) -> Any:
        """The limits as a (2, 1, ...) column that broadcasts against ``like``."""
        v = jnp.asarray(self.limits, jnp.result_type(like))
        return jnp.reshape(v, (2,) + (1,) * (jnp.ndim(like) - 1))

    def apply(self, V: Any) -> Any:
        """The voltages the amplifiers deliver: ``V`` (2, ...) clipped to each channel's limit."""
        lim = self.column(V)
        return jnp.clip(V, -lim, lim)

    def excess(self, V_cmd: Any):
        """``(sum relu(|V_cmd| - v_max)^2, any channel beyond its limit)`` per sample."""
        over = jnp.abs(V_cmd) - self.column(V_cmd)
        return (jnp.sum(jnp.maximum(over, 0.0) ** 2, axis=0),
                jnp.any(over > 0, axis=0).astype(V_cmd.dtype))


def saturate(V: Any, config: Any) -> Any:
    """The voltages the amplifiers of ``config`` deliver (``V`` itself without a saturation)."""
    sat = config.saturation
    return V if sat is None else sat.apply(V)


def excess(V_cmd: Any, config: Any):
    """:meth:`Saturation.excess` of the config's saturation; ``(0, 0)`` without one."""
    sat = config.saturation
    return (0.0, 0.0) if sat is None else sat.excess(V_cmd)
