"""The rig's angle sensors: encoder quantisation and measurement noise.

A digital controller never sees the angles themselves. An incremental encoder
with ``N`` counts per revolution reports ``round(angle / step) * step`` with
``step = 2 pi / N`` (the Quanser 2-DOF Helicopter: 4096 counts on pitch, 8192
on yaw). Optional Gaussian noise, added before the quantiser, stands for
everything else between the shaft and the reading.

The quantiser is a staircase: its derivative is zero almost everywhere, which
would cut every gradient that flows through the measurement (the feedback path
of the law and of the observer). :func:`quantise` therefore passes the gradient
straight through (``d reading / d angle = 1``), the usual estimator for
rounding: the values are the encoder's, the gradient is that of the loop with
an ideal sensor, which the quantisation error perturbs by at most step/2.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from .config import SimConfig
from .disturbances import key_shape

__all__ = ["quantise", "measure", "noise_draw", "noise_at"]


def _column(values: tuple, like: Any) -> jnp.ndarray:
    """A (2,) pair as an array that broadcasts against ``like`` of shape (2, ...)."""
    v = jnp.asarray(values, jnp.result_type(like))
    return jnp.reshape(v, (2,) + (1,) * (jnp.ndim(like) - 1))


def quantise(y: Any, step: Any) -> jnp.ndarray:
    """``round(y / step) * step`` in value, the identity in gradient.

    Args:
      y: angles, shape (2, ...).
      step: the angle of one count, broadcastable to ``y``.
    """
    q = jnp.round(y / step) * step
    return y + jax.lax.stop_gradient(q - y)


def noise_draw(key: Any, index: Any, shape: tuple, dtype: Any) -> jnp.ndarray:
    """Standard normal draws of ``shape`` for control instant ``index`` of one key.

    Each instant has its own stream, ``fold_in(key, index)``, so a reading does
    not depend on how the horizon is split into blocks or on the batch size.
    Drawn in float32 and cast, so a key names the same noise in both precisions.
    """
    z = jax.random.normal(jax.random.fold_in(key, index), shape, jnp.float32)
    return z.astype(dtype)


def noise_at(key: Any, index: Any, batch: tuple, dtype: Any) -> jnp.ndarray:
    """:func:`noise_draw` of shape (2, *batch) from one key or from one key per sample."""
    shape = key_shape(key)
    if shape in (None, ()):
        return noise_draw(key, index, (2,) + batch, dtype)
    z = jax.vmap(lambda kk: noise_draw(kk, index, (2,), dtype))(
        jnp.reshape(key, (-1,) + key.shape[len(shape):]))
    return jnp.reshape(z.T, (2,) + batch)


def measure(y: Any, config: SimConfig, noise: Any = None) -> jnp.ndarray:
    """The reading the law and the observer get of the true angles ``y`` (2, ...).

    ``noise`` is a standard normal draw shaped like ``y`` (or ``None``); it is
    scaled by ``config.noise_std`` before the encoder quantises the sum.
    """
    if config.noise_std is not None and noise is not None:
        y = y + _column(config.noise_std, y) * noise
    if config.encoder_step is not None:
        y = quantise(y, _column(config.encoder_step, y))
    return y
