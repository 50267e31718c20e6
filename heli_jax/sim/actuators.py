"""The rig's amplifiers: each channel's voltage clipped to its limit (``SimConfig.v_max``)."""
from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .config import SimConfig

__all__ = ["limits", "saturate", "excess"]


def limits(config: SimConfig, like: Any) -> Any:
    """The per-channel limits as a (2, 1, ...) column that broadcasts against ``like``."""
    v = jnp.asarray(config.v_limits, jnp.result_type(like))
    return jnp.reshape(v, (2,) + (1,) * (jnp.ndim(like) - 1))


def saturate(V: Any, config: SimConfig) -> Any:
    """The voltages the amplifiers deliver: ``V`` clipped to each channel's limit."""
    if config.v_max is None:
        return V
    lim = limits(config, V)
    return jnp.clip(V, -lim, lim)


def excess(V_cmd: Any, config: SimConfig):
    """``(sum relu(|V_cmd| - v_max)^2, any channel beyond its limit)`` per sample."""
    if config.v_max is None:
        return 0.0, 0.0
    over = jnp.abs(V_cmd) - limits(config, V_cmd)
    return (jnp.sum(jnp.maximum(over, 0.0) ** 2, axis=0),
            jnp.any(over > 0, axis=0).astype(V_cmd.dtype))
