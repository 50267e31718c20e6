"""Reference trajectories ``t -> (r, r_dot, r_ddot)``, each of shape (2,) = (theta_r, alpha_r).

* :func:`setpoint` -- constant angles (the paper's Case 1).
* :func:`sinusoid` -- ``offset + amplitude sin(omega t + phase)``; the default is
  the paper's Case 2, ``(sin t, cos t)``.
* :func:`from_function` -- any JAX function ``t -> (2,)``; its first and second
  derivatives come from forward-mode autodiff.
* :func:`check` -- what :func:`heli_jax.simulate` asks of any reference: a
  callable tracing to ``(r, r_dot, r_ddot)``, each of shape (2,).

References are pytrees: their numeric fields are arrays, so they can be vmapped
(a batch of set-points) or differentiated.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..model.params import concrete, is_real_dtype, numeric, show

__all__ = ["Setpoint", "Sinusoid", "FunctionReference", "setpoint", "sinusoid",
           "from_function", "check", "as_pytree"]


def _vec2(name: str, value: Any) -> jnp.ndarray:
    numeric(name, value)                        # refuses strings, None, bools, complex...
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    arr = jnp.broadcast_to(arr, (2,)) if arr.ndim == 0 else arr
    c = concrete(arr)
    if c is not None:
        if c.shape != (2,):
            raise ValueError(f"{name} must be a scalar or have shape (2,), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"{name} must be finite, got {c.tolist()}")
    return arr


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Setpoint:
    """Constant reference angles (theta_r, alpha_r) [rad]."""

    angles: Any  # (2,) [rad]

    def __call__(self, t: Any):
        z = jnp.zeros_like(self.angles)
        return self.angles + 0.0 * t, z, z


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sinusoid:
    """``offset + amplitude * sin(omega t + phase)`` per channel, analytic derivatives."""

    amplitude: Any  # (2,) [rad]
    omega: Any      # (2,) [rad/s]
    phase: Any      # (2,) [rad]
    offset: Any     # (2,) [rad]

    def __call__(self, t: Any):
        arg = self.omega * t + self.phase
        s, c = jnp.sin(arg), jnp.cos(arg)
        return (self.offset + self.amplitude * s, self.amplitude * self.omega * c,
                -self.amplitude * self.omega ** 2 * s)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FunctionReference:
    """A user function ``fn(t) -> (2,)``; derivatives by nested ``jax.jvp``."""

    fn: Callable[[Any], Any] = dataclasses.field(metadata=dict(static=True))

    def __call__(self, t: Any):
        t = jnp.asarray(t, dtype=jnp.result_type(float))
        one = jnp.ones_like(t)

        def first(tt):
            return jax.jvp(self.fn, (tt,), (one,))

        (r, rd), (_, rdd) = jax.jvp(first, (t,), (one,))
        return r, rd, rdd


def setpoint(theta: Any = 1.0, alpha: Any = 2.0) -> Setpoint:
    """Constant reference; the defaults are the paper's Case 1, (1, 2) rad.

    Raises:
      ValueError: naming ``theta`` or ``alpha`` if it is not a real scalar, or not
        finite in the default float dtype.
    """
    dtype = jnp.result_type(float)
    angles = []
    for name, v in (("theta", theta), ("alpha", alpha)):
        numeric(f"setpoint {name}", v)
        if np.ndim(v) != 0:
            raise ValueError(f"setpoint {name} must be a scalar, got shape {np.shape(v)}")
        a = jnp.asarray(v, dtype)
        c = concrete(a)
        if c is not None and not np.isfinite(c):
            raise ValueError(f"setpoint angles must be finite (setpoint {name} = {show(v)} "
                             f"in {dtype.name})")
        angles.append(a)
    return Setpoint(jnp.stack(angles))


def sinusoid(amplitude: Any = 1.0, omega: Any = 1.0, phase: Any = (0.0, math.pi / 2),
             offset: Any = 0.0) -> Sinusoid:
    """Sinusoidal reference; the defaults are the paper's Case 2, (sin t, cos t)."""
    ref = Sinusoid(_vec2("sinusoid amplitude", amplitude), _vec2("sinusoid omega", omega),
                   _vec2("sinusoid phase", phase), _vec2("sinusoid offset", offset))
    return ref


def from_function(fn: Callable[[Any], Any]) -> FunctionReference:
    """Wrap a JAX-traceable ``fn(t) -> array of shape (2,)`` as a reference.

    Raises:
      ValueError: if ``fn`` is not callable, does not trace on a scalar time,
        does not return a float array of shape (2,), or cannot be differentiated
        twice by ``jax.jvp`` (only shapes are traced: nothing is compiled).
    """
    if not callable(fn):
        raise ValueError(f"reference function must be callable, got {type(fn).__name__}")
    t = jax.ShapeDtypeStruct((), jnp.result_type(float))
    out = traced_shapes("reference function", fn, t)
    if not isinstance(out, jax.ShapeDtypeStruct) or out.shape != (2,):
        raise ValueError(f"reference function must return shape (2,), got {describe(out)}")
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(f"reference function must return floats, got {describe(out)}")
    traced_shapes("reference function (differentiated twice by jax.jvp)",
                  FunctionReference(fn), t)
    return FunctionReference(fn)


def check(reference: Any) -> None:
    """Raise ``ValueError`` unless ``reference(t)`` traces to ``(r, r_dot, r_ddot)``, each (2,).

    Any callable passes that returns three real arrays of shape (2,) for a
    scalar time; only shapes are traced (``jax.eval_shape``), nothing is run.
    """
    if not callable(reference):
        raise ValueError(f"reference must be callable t -> (r, r_dot, r_ddot), "
                         f"got {type(reference).__name__}")
    out = traced_shapes("reference", reference, jax.ShapeDtypeStruct((), jnp.result_type(float)))
    if not (isinstance(out, (tuple, list)) and len(out) == 3
            and all(isinstance(o, jax.ShapeDtypeStruct) and o.shape == (2,)
                    and is_real_dtype(o.dtype) for o in out)):
        raise ValueError(f"reference must return (r, r_dot, r_ddot), each a real array of "
                         f"shape (2,), got {describe(out)}")


def as_pytree(fn: Any) -> Any:
    """``fn`` if it is a pytree of arrays (jit traces them), else ``fn`` in a static ``Partial``."""
    leaves = jax.tree_util.tree_leaves(fn)
    if any(not (isinstance(v, (jax.Array, np.ndarray, np.generic, float, int, complex))
                or isinstance(v, jax.core.Tracer)) for v in leaves):
        # A plain function (a leaf of itself) or an object holding non-arrays: static.
        return jax.tree_util.Partial(fn)
    return fn


@functools.partial(jax.jit, static_argnames=("static",))
def _call(fn: Any, args: tuple, static: tuple = ()) -> Any:
    return fn(*args, *static)


def traced_shapes(name: str, fn: Callable, *args: Any, static: tuple = ()) -> Any:
    """The shapes of ``fn(*args, *static)`` (``jax.eval_shape``): nothing compiled or run.

    ``fn`` travels as a pytree argument of one jitted caller, so a second check of
    the same function on the same shapes reuses JAX's trace cache. ``static``
    holds hashable non-array arguments (a :class:`~heli_jax.SimConfig`).

    Raises:
      ValueError: naming ``name``, with the first line of whatever tracing ``fn``
        raised (a wrong signature, Python control flow on a tracer...).
    """
    try:
        return _call.eval_shape(as_pytree(fn), args, static=static)
    except Exception as err:  # any failure of user code becomes one clear error
        first = (str(err).strip().splitlines() or [""])[0]
        raise ValueError(f"{name} failed when traced on {describe(args[:3])}: "
                         f"{type(err).__name__}: {first[:200]}") from err


def describe(tree: Any) -> str:
    """Shapes of a pytree of arrays as ``float32[2]``..., one line (for error messages)."""
    def one(leaf):
        if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):
            return f"{jnp.dtype(leaf.dtype).name}{list(leaf.shape)}"
        return show(leaf)
    if isinstance(tree, tuple) and len(tree) == 1:
        tree = tree[0]
    leaves = jax.tree_util.tree_map(one, tree, is_leaf=lambda v: not isinstance(
        v, (tuple, list, dict)))
    return show(leaves, limit=120).replace("'", "")
