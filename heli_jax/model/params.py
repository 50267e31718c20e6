"""Plant parameters (Table 1), controller/observer gains (Section 4) and static config.

Three kinds of input, kept apart so that jit, vmap and grad see what they should:

* :class:`PlantParams` -- a pytree of floats: the physical constants of Table 1.
* :class:`Gains` -- a pytree of float arrays: the tunable gains ``T`` (eq. 7),
  ``kappa`` and ``l`` (eq. 25) and the robust term ``D`` (eq. 13).
* :class:`SimConfig` -- a frozen, hashable dataclass of settings that are not
  arrays (exponents, step size, integrator...). jit treats it as static.

The NamedTuples do not validate in ``__new__``, because JAX rebuilds them with
tracers, ``None`` and vmap axis specs as leaves. Validation happens in the
factories (:meth:`PlantParams.create`, :func:`make_gains`, :func:`paper_gains`)
and again at the API boundary in :func:`heli_jax.simulate`, whenever the values
are concrete.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import plant, trig

__all__ = ["PlantParams", "Gains", "paper_gains", "make_gains"]


def concrete(value: Any) -> np.ndarray | None:
    """``value`` as a NumPy array if it is concrete, else ``None`` (tracers etc.)."""
    if isinstance(value, jax.core.Tracer):
        return None
    if isinstance(value, (int, float, np.ndarray, np.generic, jax.Array, list, tuple)):
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            return None
    return None


def show(value: Any, limit: int = 60) -> str:
    """A one-line description of ``value``, at most ``limit`` characters, for error messages."""
    if isinstance(value, (np.ndarray, jax.Array)) and not isinstance(value, jax.core.Tracer):
        if value.size > 6:
            return f"{type(value).__name__} of {value.dtype} with shape {value.shape}"
    try:
        text = " ".join(repr(value).split())
    except Exception:  # a user object whose repr fails must not hide the real error
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def is_real_dtype(dtype: Any) -> bool:
    """Whether ``dtype`` holds real numbers: integers or floats (not bool, complex, keys...)."""
    try:
        return bool(jnp.issubdtype(dtype, jnp.integer) or jnp.issubdtype(dtype, jnp.floating))
    except TypeError:
        return False


def _real_leaf(v: Any) -> bool:
    # A bool is not a number here: True for a float field is a mistake, not 1.0.
    if isinstance(v, (bool, np.bool_)):
        return False
    if isinstance(v, (int, float, np.integer, np.floating)):
        return True
    if isinstance(v, (np.ndarray, jax.Array)):
        return is_real_dtype(v.dtype)
    return False


def _leaves(value: Any):
    if isinstance(value, (list, tuple)):
        for v in value:
            yield from _leaves(v)
    else:
        yield value


def numeric(name: str, value: Any) -> np.ndarray | None:
    """``value`` as a float64 NumPy array, or ``None`` if it is traced (nothing to check).

    Accepts Python and NumPy ints and floats, integer or floating arrays (NumPy
    or JAX) and nested lists of them.

    Raises:
      ValueError: naming ``name`` for anything else: ``None``, a bool, a string,
        a complex, boolean or object array, a ragged list, an integer beyond the
        float range.
    """
    if isinstance(value, jax.core.Tracer):
        return None
    leaves = list(_leaves(value)) if isinstance(value, (list, tuple)) else [value]
    if any(isinstance(v, jax.core.Tracer) for v in leaves):
        return None
    if all(_real_leaf(v) for v in leaves):
        try:
            return np.asarray(value, dtype=np.float64)
        except (ValueError, OverflowError):
            pass                                # ragged, or an int too large for a float
    raise ValueError(f"{name} must be a real number or an array of real numbers, "
                     f"got {show(value)}")


def _require(name: str, value: Any, *, shape: Any = None, positive: bool = False,
             nonneg: bool = False, finite: bool = True, float_array: bool = False) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a valid real array.

    ``shape`` is one shape, a list of allowed shapes, or ``None`` (any non-empty
    shape). Traced values are checked for their type only.
    """
    if float_array:
        dtype = getattr(value, "dtype", None)
        if (not isinstance(value, (np.ndarray, jax.Array))
                or not jnp.issubdtype(dtype, jnp.floating)):
            raise ValueError(f"{name} must be a float array (make_gains builds one), "
                             f"got {show(value)}")
    arr = numeric(name, value)
    if arr is None:
        return
    shapes = [shape] if isinstance(shape, tuple) else shape
    if shapes is not None and arr.shape not in shapes:
        allowed = " or ".join(str(s_) for s_ in shapes)
        raise ValueError(f"{name} must have shape {allowed}, got {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_values(arr)}")
    if positive and not np.all(arr > 0):
        raise ValueError(f"{name} must be > 0, got {_values(arr)}")
    if nonneg and not np.all(arr >= 0):
        raise ValueError(f"{name} must be >= 0, got {_values(arr)}")


def _values(arr: np.ndarray) -> str:
    return str(arr.tolist()) if arr.size <= 6 else show(arr)


class PlantParams(NamedTuple):
    """Physical parameters of the 2-DOF helicopter, Table 1 of the paper (SI units).

    Every field is a float (or an array, for batched parameters).
    """

    J_p: Any = 0.0215    # moment of inertia about the pitch axis [kg m^2]
    J_y: Any = 0.0237    # moment of inertia about the yaw axis [kg m^2]
    l_cm: Any = 0.0071   # distance from pivot to centre of mass [m]
    m: Any = 1.0750      # mass [kg]
    D_p: Any = 0.0071    # pitch viscous friction [N m s / rad]
    D_y: Any = 0.0220    # yaw viscous friction [N m s / rad]
    K_pp: Any = 0.0011   # pitch torque from the pitch (main) rotor [N m / V]
    K_py: Any = 0.0021   # pitch torque from the yaw (tail) rotor [N m / V]
    K_yp: Any = -0.0027  # yaw torque from the pitch rotor [N m / V]
    K_yy: Any = 0.0022   # yaw torque from the yaw rotor [N m / V]
    g: Any = 9.81        # gravitational acceleration [m / s^2]

    # The plant and model protocols (:mod:`heli_jax.model.protocol`): eq. (1) is one plant.
    n_state = 4

    def vector_field(self, x: Any, V: Any, d: Any) -> Any:
        """Eq. (4): ``x_dot = F(x, V, d)``, :func:`heli_jax.model.plant.plant_vf`."""
        return plant.plant_vf(x, V, d, self)

    def drift(self, x: Any):
        """``(f2, f4, b1)``: the drift accelerations of eq. (4) at ``x`` and the yaw inertia."""
        return plant.drift(*trig.sincos(x[0]), x[1], x[3], self)

    def input_accel(self, V: Any, ctx: Any):
        """``(u2, u4)``: the accelerations the voltages produce, given ``ctx = b1``."""
        return plant.input_accel(V, ctx, self)

    def solve_voltages(self, u2: Any, u4: Any, ctx: Any) -> Any:
        """The voltages that produce the accelerations ``(u2, u4)``: eq. (23)/(32)."""
        return plant.solve_voltages(u2, u4, ctx, self)

    @classmethod
    def create(cls, **overrides: Any) -> "PlantParams":
        """Table 1 with ``overrides`` applied, validated."""
        unknown = set(overrides) - set(cls._fields)
        if unknown:
            raise ValueError(f"unknown PlantParams field(s): {sorted(unknown)}")
        # A list would be a pytree node in the rollout, not a leaf: make it an array.
        for name, v in overrides.items():
            if isinstance(v, (list, tuple)):
                c = numeric(f"PlantParams.{name}", v)
                overrides[name] = jnp.asarray(v if c is None else c, jnp.result_type(float))
        p = cls(**overrides)
        p.validate()
        return p

    def validate(self, batch: tuple[int, ...] | None = None) -> "PlantParams":
        """Raise ``ValueError`` naming the field if a concrete value is invalid.

        Every field must be a real number or a non-empty real array (a batch), and
        the arrays must broadcast together.

        Args:
          batch: the shapes allowed: ``None`` any; ``()`` scalars only (one
            trajectory); ``(B,)`` scalars or shape (B,) (:func:`heli_jax.simulate_batch`).
        """
        for name in self._fields:
            if isinstance(getattr(self, name), (list, tuple)):
                raise ValueError(f"PlantParams.{name} must be a number or an array, got a "
                                 f"{type(getattr(self, name)).__name__} (PlantParams.create "
                                 "converts lists)")
        for name in ("J_p", "J_y", "l_cm", "m", "g"):
            _require(f"PlantParams.{name}", getattr(self, name), positive=True)
        for name in ("D_p", "D_y"):
            _require(f"PlantParams.{name}", getattr(self, name), nonneg=True)
        for name in ("K_pp", "K_py", "K_yp", "K_yy"):
            _require(f"PlantParams.{name}", getattr(self, name))
        shapes = {n: np.shape(getattr(self, n)) for n in self._fields}
        try:
            np.broadcast_shapes(*shapes.values())
        except ValueError:
            batched = {n: s_ for n, s_ in shapes.items() if s_ != ()}
            raise ValueError(f"PlantParams fields must broadcast to one batch shape, got "
                             f"shapes {batched}") from None
        for name, s_ in shapes.items():
            if batch is not None and s_ not in ((), batch):
                want = (f"a scalar or have shape {batch}" if batch else
                        "a scalar (one trajectory: a batch goes to simulate_batch or jax.vmap)")
                raise ValueError(f"PlantParams.{name} must be {want}, got shape {s_}")
        ks = [concrete(getattr(self, n)) for n in ("K_pp", "K_py", "K_yp", "K_yy")]
        if all(k is not None for k in ks):
            det = ks[0] * ks[3] - ks[1] * ks[2]
            scale = np.abs(ks[0] * ks[3]) + np.abs(ks[1] * ks[2])
            if np.any(np.abs(det) <= 1e-9 * scale):
                raise ValueError(
                    "PlantParams input matrix [[K_pp, K_py], [K_yp, K_yy]] is singular "
                    f"(det = {np.asarray(det).tolist()})")
        return self


class Gains(NamedTuple):
    """Tunable gains: float arrays, so optax and jax.grad act on them directly."""

    T: Any       # (4,) terminal time constants T_1..T_4 of eq. (7) [s^(q/p)-ish], > 0
    kappa: Any   # (2,) observer gains kappa_1, kappa_2 of eq. (25) [rad/s], > 0
    l: Any       # (2,) observer gains l_1, l_2 of eq. (25) [1/s], > 0
    D: Any       # (2,) robust gains D_2, D_4 of eq. (13) [rad/s^2], >= 0

    def validate(self, batch: int | None = None) -> "Gains":
        """Raise ``ValueError`` naming the field if a value is invalid.

        Every field must be a float array (a tracer is checked for its dtype only)
        of shape ``(k,)``, or also ``(batch, k)`` if ``batch`` is given.
        """
        for name, k, positive in (("T", 4, True), ("kappa", 2, True), ("l", 2, True),
                                  ("D", 2, False)):
            shapes = [(k,)] if batch is None else [(k,), (batch, k)]
            _require(f"Gains.{name}", getattr(self, name), shape=shapes, positive=positive,
                     nonneg=not positive, float_array=True)
        return self

    def to_dict(self) -> dict:
        """``{"T": [...], "kappa": [...], "l": [...], "D": [...]}`` of Python floats (concrete gains)."""
        return {k: [float(v) for v in np.asarray(getattr(self, k)).reshape(-1)]
                for k in self._fields}

    @classmethod
    def from_dict(cls, d: Any, dtype: Any = None) -> "Gains":
        """Validated gains from a mapping with keys ``T``, ``kappa``, ``l`` (and ``D``).

        Raises:
          ValueError: naming the missing, unknown or invalid entry.
        """
        if not isinstance(d, dict):
            raise ValueError(f"gains must be a mapping with keys T, kappa, l, D, "
                             f"got {type(d).__name__}")
        missing = [k for k in ("T", "kappa", "l") if k not in d]
        if missing:
            raise ValueError(f"gains lack {', '.join(missing)}")
        vals = {}
        for k in cls._fields:
            if k not in d:
                continue
            v = d[k]
            ok = isinstance(v, (int, float, list, tuple)) and not isinstance(v, bool)
            if ok and isinstance(v, (list, tuple)):
                ok = all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v)
            if not ok:
                raise ValueError(f"Gains.{k} must be a number or a list of numbers, got {v!r}")
            vals[k] = v
        return make_gains(**vals, dtype=dtype)


def make_gains(T: Any, kappa: Any, l: Any, D: Any = (2.0, 2.0), dtype: Any = None) -> Gains:
    """Validated :class:`Gains` from array-likes (scalars broadcast to the right length).

    Raises:
      ValueError: naming the field (``Gains.T``...) that is not a real number or
        array of the right length, is not finite or not positive (``D``: negative)
        once cast to ``dtype``; or if ``dtype`` is not a floating dtype.
    """
    try:
        floating = dtype is None or jnp.issubdtype(jnp.dtype(dtype), jnp.floating)
    except TypeError:
        floating = False
    if not floating:
        raise ValueError(f"make_gains dtype must be a floating dtype, got {show(dtype)}")

    def arr(name, v, n):
        numeric(f"Gains.{name}", v)             # refuses strings, None, bools, complex...
        a = jnp.asarray(v, dtype=dtype if dtype is not None else jnp.result_type(float))
        return jnp.broadcast_to(a, (n,)) if a.ndim == 0 else a
    return Gains(T=arr("T", T, 4), kappa=arr("kappa", kappa, 2), l=arr("l", l, 2),
                 D=arr("D", D, 2)).validate()


def paper_gains(dtype: Any = None) -> Gains:
    """Section 4's gains: T_i = 0.08, kappa_i = 2, l_i = 40, D_2 = D_4 = 2."""
    return make_gains(T=0.08, kappa=2.0, l=40.0, D=2.0, dtype=dtype)
