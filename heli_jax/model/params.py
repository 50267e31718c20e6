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

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PlantParams", "Gains", "SimConfig", "paper_gains", "make_gains"]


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


INTEGRATORS = ("rk4", "euler")
ANGLES = ("measured", "estimated")
CONTROL_MODES = ("continuous", "zoh", "sampled")
ADJOINTS = ("autodiff", "recompute")
MAX_STEPS = 2 ** 31 - 1   # the step counter of the time loop is int32


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _pair(v: Any, low: float | None) -> bool:
    """A tuple of two finite numbers, each ``> low`` (``>= 0`` when ``low`` is ``None``)."""
    return (isinstance(v, tuple) and len(v) == 2 and all(_is_finite_number(x) for x in v)
            and all((x > low) if low is not None else (x >= 0) for x in v))


def _is_finite_number(v: Any) -> bool:
    """A Python int or float (not a bool) of finite value; an int beyond float range is not."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static simulation settings (hashable; jit treats them as compile-time constants).

    Attributes:
      p, q: odd positive integers of the terminal law (eq. 7), 1 < p/q < 2.
      eps_c: width of sat() replacing sgn() in the controller (eq. 13).
      eps_o: width of sat() replacing sgn() in the observer (eq. 25).
      dt: integration step [s].
      t_final: horizon [s]; must be a whole number of steps.
      integrator: ``"rk4"`` or ``"euler"``.
      save_every: keep every n-th step in the :class:`~heli_jax.Trajectory`.
      angles: ``"measured"`` (controller uses the measured angles, default) or
        ``"estimated"`` (uses the observer's angles, as eq. 32 literally writes).
      control: ``"continuous"`` (control law evaluated at every RK4 stage),
        ``"zoh"`` (evaluated once per step and held: sampled-data at rate 1/dt)
        or ``"sampled"``: the digital loop of a real rig. Every
        ``control_every`` steps the angles are read (through the encoders and
        the noise below), the law runs and its voltages are held (zero-order
        hold), and the observer takes one step of length ``control_period``
        with that reading and those voltages held (see :mod:`heli_jax.sim.rollout`).
      control_every: the control period in integration steps (``"sampled"``
        only; 1 elsewhere).
      v_max: actuator saturation [V]: ``None`` (off), one number for both
        channels, or ``(v_p, v_y)`` per channel.
      encoder_step: ``None`` or the angle of one encoder count ``(pitch, yaw)``
        [rad]; the law and the observer see ``round(angle / step) * step``
        (``"sampled"`` only).
      noise_std: ``None`` or the standard deviation of Gaussian noise added to
        each angle reading, before quantisation ``(pitch, yaw)`` [rad]
        (``"sampled"`` only; the draws need ``noise_key`` in :func:`heli_jax.simulate`).
      pitch_range: ``None`` or the rig's pitch range ``(low, high)`` [rad]; the
        time spent outside it is the metric ``t_out``, and a trajectory with
        ``t_out > 0`` is counted as a failure (not clipped: the plant has no stops).
      metric_start: the tracking ISE accumulates from this time on [s].
      remat: checkpoint each saved block of ``save_every`` steps in reverse mode,
        trading recomputation for memory on long horizons.
      adjoint: how reverse mode runs the time loop. ``"autodiff"`` (default):
        JAX differentiates the scan, each step under ``jax.checkpoint`` (only the
        carry is saved per step); every transformation works. ``"recompute"``:
        a hand-scheduled reverse pass that recomputes each step from its saved
        carry (:mod:`heli_jax.sim.adjoint`); the same gradient, faster on CPU, but
        reverse mode only (``jvp``/``jacfwd`` raise). The tuner uses it.
    """

    p: int = 17
    q: int = 15
    eps_c: float = 0.05
    eps_o: float = 0.01
    dt: float = 1e-3
    t_final: float = 10.0
    integrator: str = "rk4"
    save_every: int = 1
    angles: str = "measured"
    control: str = "continuous"
    v_max: float | tuple | None = None
    metric_start: float = 0.0
    remat: bool = False
    adjoint: str = "autodiff"
    control_every: int = 1
    encoder_step: tuple | None = None
    noise_std: tuple | None = None
    pitch_range: tuple | None = None

    def __post_init__(self) -> None:
        for name in ("p", "q"):
            v = getattr(self, name)
            if not _is_int(v) or v <= 0 or v % 2 == 0:
                raise ValueError(f"SimConfig.{name} must be an odd positive integer, "
                                 f"got {show(v)}")
        if not self.q < self.p < 2 * self.q:    # integers: exact, even for huge p, q
            raise ValueError(f"SimConfig.p/q must lie in (1, 2), got p={self.p}, q={self.q}")
        for name in ("eps_c", "eps_o", "dt"):
            v = getattr(self, name)
            if not (_is_finite_number(v) and v > 0):
                raise ValueError(f"SimConfig.{name} must be a finite number > 0, got {show(v)}")
        if not (_is_finite_number(self.t_final) and self.t_final >= self.dt):
            raise ValueError(f"SimConfig.t_final must be a finite number >= dt={self.dt}, "
                             f"got {show(self.t_final)}")
        ratio = float(self.t_final) / float(self.dt)
        if not ratio <= MAX_STEPS:              # also catches an infinite ratio (tiny dt)
            raise ValueError(f"SimConfig.t_final/dt = {ratio:.4g} steps exceeds the int32 "
                             f"step counter ({MAX_STEPS})")
        if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
            raise ValueError(f"SimConfig.t_final={self.t_final} is not a whole number of "
                             f"steps dt={self.dt}")
        for name, allowed in (("integrator", INTEGRATORS), ("angles", ANGLES),
                              ("control", CONTROL_MODES), ("adjoint", ADJOINTS)):
            v = getattr(self, name)
            if not (isinstance(v, str) and v in allowed):
                raise ValueError(f"SimConfig.{name} must be one of {allowed}, got {show(v)}")
        if not _is_int(self.save_every) or self.save_every < 1:
            raise ValueError(f"SimConfig.save_every must be an integer >= 1, "
                             f"got {show(self.save_every)}")
        if self.n_steps % self.save_every:
            raise ValueError(f"SimConfig.save_every={self.save_every} must divide the number "
                             f"of steps {self.n_steps}")
        if self.v_max is not None and not (
                (_is_finite_number(self.v_max) and self.v_max > 0) or _pair(self.v_max, 0.0)):
            raise ValueError(f"SimConfig.v_max must be None, a finite number > 0 or a pair "
                             f"(v_p, v_y) of them, got {show(self.v_max)}")
        if not _is_int(self.control_every) or self.control_every < 1:
            raise ValueError(f"SimConfig.control_every must be an integer >= 1, "
                             f"got {show(self.control_every)}")
        sampled_only = {"control_every": self.control_every != 1,
                        "encoder_step": self.encoder_step is not None,
                        "noise_std": self.noise_std is not None}
        for name, used in sampled_only.items():
            if used and self.control != "sampled":
                raise ValueError(f"SimConfig.{name} needs control='sampled', "
                                 f"got control={self.control!r}")
        if self.n_steps % self.control_every:
            raise ValueError(f"SimConfig.control_every={self.control_every} must divide the "
                             f"number of steps {self.n_steps}")
        if self.encoder_step is not None and not _pair(self.encoder_step, 0.0):
            raise ValueError(f"SimConfig.encoder_step must be None or a pair (pitch, yaw) of "
                             f"finite numbers > 0 [rad], got {show(self.encoder_step)}")
        if self.noise_std is not None and not _pair(self.noise_std, None):
            raise ValueError(f"SimConfig.noise_std must be None or a pair (pitch, yaw) of "
                             f"finite numbers >= 0 [rad], got {show(self.noise_std)}")
        pr = self.pitch_range
        if pr is not None and not (isinstance(pr, tuple) and len(pr) == 2
                                   and all(_is_finite_number(v) for v in pr) and pr[0] < pr[1]):
            raise ValueError(f"SimConfig.pitch_range must be None or a pair (low, high) of "
                             f"finite numbers with low < high [rad], got {show(pr)}")
        if not (_is_finite_number(self.metric_start) and 0 <= self.metric_start < self.t_final):
            raise ValueError(f"SimConfig.metric_start must lie in [0, t_final), "
                             f"got {show(self.metric_start)}")
        if not isinstance(self.remat, (bool, np.bool_)):
            raise ValueError(f"SimConfig.remat must be a bool, got {show(self.remat)}")

    @property
    def control_period(self) -> float:
        """The period of the control law and of the observer's steps [s].

        ``control_every * dt`` for ``"sampled"``; ``dt`` otherwise (the
        observer is integrated with the plant at every step)."""
        return self.control_every * self.dt

    @property
    def v_limits(self) -> tuple | None:
        """``v_max`` as a per-channel pair ``(v_p, v_y)``, or ``None``."""
        if self.v_max is None:
            return None
        if isinstance(self.v_max, tuple):
            return tuple(float(v) for v in self.v_max)
        return (float(self.v_max),) * 2

    @property
    def n_steps(self) -> int:
        """Number of integration steps in the horizon."""
        return int(round(self.t_final / self.dt))

    @property
    def r(self) -> float:
        """Terminal exponent q/p of eq. (8)."""
        return self.q / self.p

    def replace(self, **changes: Any) -> "SimConfig":
        """A copy with ``changes`` applied (and validated)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown SimConfig field(s): {unknown}")
        return dataclasses.replace(self, **changes)
