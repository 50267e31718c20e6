"""Acceleration disturbances ``d = (d_2, d_4)`` of eq. (4) [rad/s^2].

A :class:`Disturbance` is a pytree *specification*; :func:`heli_jax.simulate`
turns it into a table of knots once the horizon is known (so random values are
drawn once per trajectory, outside the time loop) and reads it at each step.
Within a step the disturbance is held constant.

* :func:`zero` -- no disturbance.
* :func:`bounded_random` -- piecewise-constant, uniform in ``[-bound, bound]``,
  held for ``hold`` seconds (the paper's "bounded random", bound 2; default).
* :func:`smooth_random` -- band-limited: uniform random knots every ``hold``
  seconds joined by raised-cosine (C^1) interpolation. Each value is a convex
  combination of two knots, so ``|d| <= bound`` still holds; the spectrum sits
  below about ``1/(2 hold)`` Hz.
* :func:`from_array` -- a user array of shape (n_steps, 2), one row per step.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..model.params import _require, concrete, numeric, show

__all__ = ["Disturbance", "BatchedDisturbance", "zero", "bounded_random", "smooth_random",
           "from_array"]

KINDS = ("zero", "hold", "smooth", "array")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Disturbance:
    """Disturbance specification (build it with the factories below)."""

    bound: Any                 # (2,) bound D_bar per channel [rad/s^2]
    key: Any = None            # PRNG key for the random kinds
    values: Any = None         # (n_steps, 2) user values for kind "array"
    kind: str = dataclasses.field(default="zero", metadata=dict(static=True))
    hold: float = dataclasses.field(default=0.05, metadata=dict(static=True))  # [s]

    def validate(self, batch: tuple[int, ...] | None = None) -> "Disturbance":
        """Raise ``ValueError`` if a field is invalid (a Disturbance built by hand).

        Traced fields are checked for what tracing knows: type and shape.

        Args:
          batch: the key batch shapes allowed: ``None`` any; ``()`` one key (one
            trajectory); ``(B,)`` one key or one per sample.
        """
        if not (isinstance(self.kind, str) and self.kind in KINDS):
            raise ValueError(f"disturbance kind must be one of {KINDS}, got {show(self.kind)}")
        _require("disturbance bound", self.bound, shape=(2,), nonneg=True)
        if self.kind in ("hold", "smooth"):
            keys = key_shape(_key(self.key))
            if batch is not None and keys not in ((), batch):
                want = (f"one key or one per sample {batch}" if batch else
                        "one key in simulate (one per sample goes to simulate_batch)")
                raise ValueError(f"disturbance key must be {want}, got shape {np.shape(self.key)}")
            _hold(self.hold)
        if self.kind == "array":
            _values(self.values)
        return self

    def table(self, n_steps: int, dt: float):
        """Knot values and their spacing in steps, for a horizon of ``n_steps``.

        Returns:
          ``(knots, hold_steps)``: knots of shape (n_knots, 2), and a Python int.

        Raises:
          ValueError: if a user array does not have one row per step.
        """
        dtype = jnp.result_type(float)
        if self.kind == "zero":
            return jnp.zeros((1, 2), dtype), n_steps + 1
        if self.kind == "array":
            if self.values.shape[0] != n_steps:
                raise ValueError(f"disturbance array must have n_steps={n_steps} rows, "
                                 f"got {self.values.shape[0]}")
            return jnp.asarray(self.values, dtype), 1
        hold_steps = max(1, int(round(self.hold / dt)))
        n_knots = -(-n_steps // hold_steps) + (1 if self.kind == "smooth" else 0)
        # Drawn in float32 whatever the precision, so a key names one realisation.
        u = jax.random.uniform(self.key, (n_knots, 2), jnp.float32, minval=-1.0, maxval=1.0)
        return u.astype(dtype) * jnp.asarray(self.bound, dtype), hold_steps

    def at(self, knots: Any, hold_steps: int, k: Any) -> Any:
        """Disturbance held over step ``k`` (an integer array), shape (2,)."""
        i = jnp.minimum(k // hold_steps, knots.shape[0] - 1)
        if self.kind != "smooth":
            return knots[i]
        j = jnp.minimum(i + 1, knots.shape[0] - 1)
        frac = (k % hold_steps).astype(knots.dtype) / hold_steps
        w = 0.5 - 0.5 * jnp.cos(jnp.pi * frac)
        return (1.0 - w) * knots[i] + w * knots[j]


def _bound(bound: Any) -> jnp.ndarray:
    numeric("disturbance bound", bound)         # refuses strings, None, bools, complex...
    b = jnp.asarray(bound, dtype=jnp.result_type(float))
    b = jnp.broadcast_to(b, (2,)) if b.ndim == 0 else b
    c = concrete(b)
    if c is not None and (c.shape != (2,) or not np.all(np.isfinite(c)) or np.any(c < 0)):
        raise ValueError(f"disturbance bound must be finite, >= 0 and scalar or shape (2,), "
                         f"got {c.tolist()}")
    return b


def key_shape(key: Any) -> tuple[int, ...] | None:
    """The batch shape of a PRNG key array (``()`` for one key), ``None`` if not a key.

    A typed key (``jax.random.key``) has its own shape; a raw ``uint32`` key
    (``jax.random.PRNGKey``) has one more trailing axis for its key data.
    """
    if not isinstance(key, (jax.Array, np.ndarray)):
        return None
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return tuple(key.shape)
    raw = jax.eval_shape(lambda: jax.random.PRNGKey(0)).shape
    if key.dtype == jnp.uint32 and tuple(key.shape[-len(raw):]) == raw:
        return tuple(key.shape[:-len(raw)])
    return None


def _key(key: Any) -> Any:
    if key_shape(key) is None:
        raise ValueError("disturbance key must be a JAX PRNG key, e.g. jax.random.key(0), "
                         f"got {show(key)}")
    return key


def _hold(hold: float) -> float:
    ok = isinstance(hold, (int, float)) and not isinstance(hold, bool)
    try:
        ok = ok and math.isfinite(hold) and hold > 0
    except OverflowError:                       # an int beyond the float range
        ok = False
    if not ok:
        raise ValueError(f"disturbance hold must be a finite number > 0 [s], got {show(hold)}")
    return float(hold)


def _values(v: Any) -> None:
    """Check a user disturbance array: (n_steps >= 1, 2), real, finite."""
    c = numeric("disturbance array", v)
    if np.ndim(v) != 2 or np.shape(v)[1] != 2:
        raise ValueError(f"disturbance array must have shape (n_steps, 2), got {np.shape(v)}")
    if np.shape(v)[0] == 0:
        raise ValueError("disturbance array must have at least one row")
    if c is not None and not np.all(np.isfinite(c)):
        raise ValueError("disturbance array must be finite")


def zero() -> Disturbance:
    """No disturbance."""
    return Disturbance(bound=jnp.zeros(2), kind="zero")


def bounded_random(key: Any, bound: Any = 2.0, hold: float = 0.05) -> Disturbance:
    """Piecewise-constant uniform noise in ``[-bound, bound]``, new value every ``hold`` s."""
    return Disturbance(bound=_bound(bound), key=_key(key), kind="hold", hold=_hold(hold))


def smooth_random(key: Any, bound: Any = 2.0, hold: float = 0.2) -> Disturbance:
    """Band-limited noise: random knots every ``hold`` s, raised-cosine interpolated."""
    return Disturbance(bound=_bound(bound), key=_key(key), kind="smooth", hold=_hold(hold))


def from_array(values: Any, bound: Any = None) -> Disturbance:
    """A user disturbance, one row ``(d_2, d_4)`` per integration step.

    Args:
      values: shape (n_steps, 2) [rad/s^2].
      bound: optional bound; a value above it raises ``ValueError``.
    """
    _values(values)
    v = jnp.asarray(values, dtype=jnp.result_type(float))
    c = concrete(v)
    if c is not None and not np.all(np.isfinite(c)):
        raise ValueError(f"disturbance array must be finite in {v.dtype.name}")
    if bound is None:
        b = jnp.max(jnp.abs(v), axis=0)
    else:
        b = _bound(bound)
        cb = concrete(b)
        if c is not None and cb is not None and np.any(np.abs(c) > cb):
            raise ValueError(f"disturbance array exceeds its bound {cb.tolist()}: "
                             f"max |d| = {np.abs(c).max(axis=0).tolist()}")
    return Disturbance(bound=b, values=v, kind="array")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BatchedDisturbance:
    """A :class:`Disturbance` whose key has a batch shape (B,): one realisation per sample.

    ``Disturbance.table`` draws from one key; this adapter draws each sample's
    knots from its own key and lays the batch last, ``(n_knots, 2, B)``, which
    is what the batch-last :func:`heli_jax.sim.rollout` indexes. Per-sample knots
    equal those of ``bounded_random(key_i)`` exactly, so a replay with
    :func:`heli_jax.simulate` sees the same disturbance.
    """

    base: Any  # Disturbance with key of shape (B,)

    def table(self, n_steps: int, dt: float):
        def one(k):
            return dataclasses.replace(self.base, key=k).table(n_steps, dt)[0]
        hold_steps = max(1, int(round(self.base.hold / dt)))
        knots = jax.vmap(one)(self.base.key)
        return jnp.moveaxis(knots, 0, -1), hold_steps

    def at(self, knots: Any, hold_steps: int, k: Any) -> Any:
        return self.base.at(knots, hold_steps, k)
