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

The sensors are typed objects of the sampled loop
(:class:`heli_jax.sim.loop.Sampled`): :class:`Encoders` (``Encoders.from_counts(4096,
8192)``) and :class:`GaussianNoise`, each validated when it is built.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from ..model.params import show
from .disturbances import key_shape

__all__ = ["Encoders", "GaussianNoise", "quantise", "measure", "noise_draw", "noise_at"]


def check_pair(name: str, v: Any, *, zero_ok: bool) -> tuple:
    """``v`` as a pair ``(pitch, yaw)`` of finite floats, each > 0 (>= 0 with ``zero_ok``)."""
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
                         f"{bound} [rad], got {show(v)}")
    return v


@dataclasses.dataclass(frozen=True)
class Encoders:
    """Incremental encoders: the reading is ``round(angle / step) * step`` per axis.

    Attributes:
      step: the angle of one count ``(pitch, yaw)`` [rad], each > 0.
    """

    step: tuple

    def __post_init__(self) -> None:
        check_pair("SimConfig.encoder_step", self.step, zero_ok=False)

    @classmethod
    def from_counts(cls, pitch: int, yaw: int) -> "Encoders":
        """Encoders of ``pitch`` and ``yaw`` counts per revolution (``step = 2 pi / counts``)."""
        for name, n in (("pitch", pitch), ("yaw", yaw)):
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"Encoders.from_counts: {name} counts must be an integer "
                                 f">= 1, got {show(n)}")
        return cls((2.0 * math.pi / pitch, 2.0 * math.pi / yaw))

    def read(self, y: Any) -> jnp.ndarray:
        """The counts' angles of ``y`` (2, ...), straight-through in gradient (:func:`quantise`)."""
        return quantise(y, _column(self.step, y))


@dataclasses.dataclass(frozen=True)
class GaussianNoise:
    """Gaussian noise on each reading, before the encoders quantise it.

    Attributes:
      std: the standard deviation ``(pitch, yaw)`` [rad], each >= 0 (the draws
        need ``noise_key=`` in :func:`heli_jax.simulate`).
    """

    std: tuple

    def __post_init__(self) -> None:
        check_pair("SimConfig.noise_std", self.std, zero_ok=True)

    def add(self, y: Any, z: Any) -> jnp.ndarray:
        """``y + std * z`` for standard normal draws ``z`` shaped like ``y`` (2, ...)."""
        return y + _column(self.std, y) * z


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


def measure(y: Any, config: Any, noise: Any = None) -> jnp.ndarray:
    """The reading the law and the observer get of the true angles ``y`` (2, ...).

    The sensors are those of ``config.loop`` (a :class:`~heli_jax.sim.loop.Sampled`
    loop has them; the others read the angles exactly). ``noise`` is a standard
    normal draw shaped like ``y`` (or ``None``), which the loop's
    :class:`GaussianNoise` scales before its :class:`Encoders` quantise the sum.
    """
    loop = config.loop
    if getattr(loop, "noise", None) is not None and noise is not None:
        y = loop.noise.add(y, noise)
    if getattr(loop, "encoders", None) is not None:
        y = loop.encoders.read(y)
    return y
