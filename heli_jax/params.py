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
        except (TypeError, ValueError):
            return None
    return None


def _require(name: str, value: Any, *, shape: tuple[int, ...] | None = None,
             positive: bool = False, nonneg: bool = False, finite: bool = True) -> None:
    arr = concrete(value)
    if arr is None:
        return
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if positive and not np.all(arr > 0):
        raise ValueError(f"{name} must be > 0, got {arr.tolist()}")
    if nonneg and not np.all(arr >= 0):
        raise ValueError(f"{name} must be >= 0, got {arr.tolist()}")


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
        p = cls(**overrides)
        p.validate()
        return p

    def validate(self) -> "PlantParams":
        """Raise ``ValueError`` naming the field if a concrete value is invalid."""
        for name in ("J_p", "J_y", "l_cm", "m", "g"):
            _require(f"PlantParams.{name}", getattr(self, name), positive=True)
        for name in ("D_p", "D_y"):
            _require(f"PlantParams.{name}", getattr(self, name), nonneg=True)
        for name in ("K_pp", "K_py", "K_yp", "K_yy"):
            _require(f"PlantParams.{name}", getattr(self, name))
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

    def validate(self) -> "Gains":
        """Raise ``ValueError`` naming the field if a concrete value is invalid."""
        _require("Gains.T", self.T, shape=(4,), positive=True)
        _require("Gains.kappa", self.kappa, shape=(2,), positive=True)
        _require("Gains.l", self.l, shape=(2,), positive=True)
        _require("Gains.D", self.D, shape=(2,), nonneg=True)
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
    """Validated :class:`Gains` from array-likes (scalars broadcast to the right length)."""
    def arr(v, n):
        a = jnp.asarray(v, dtype=dtype if dtype is not None else jnp.result_type(float))
        return jnp.broadcast_to(a, (n,)) if a.ndim == 0 else a
    return Gains(T=arr(T, 4), kappa=arr(kappa, 2), l=arr(l, 2), D=arr(D, 2)).validate()


def paper_gains(dtype: Any = None) -> Gains:
    """Section 4's gains: T_i = 0.08, kappa_i = 2, l_i = 40, D_2 = D_4 = 2."""
    return make_gains(T=0.08, kappa=2.0, l=40.0, D=2.0, dtype=dtype)


INTEGRATORS = ("rk4", "euler")
ANGLES = ("measured", "estimated")
CONTROL_MODES = ("continuous", "zoh")
ADJOINTS = ("autodiff", "recompute")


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
      control: ``"continuous"`` (control law evaluated at every RK4 stage) or
        ``"zoh"`` (evaluated once per step and held: sampled-data at rate 1/dt).
      v_max: actuator saturation |V| <= v_max [V]; ``None`` disables it.
      metric_start: the tracking ISE accumulates from this time on [s].
      remat: checkpoint each saved block of ``save_every`` steps in reverse mode,
        trading recomputation for memory on long horizons.
      adjoint: how reverse mode runs the time loop. ``"autodiff"`` (default):
        JAX differentiates the scan; every transformation works. ``"recompute"``:
        a hand-scheduled reverse pass that recomputes each step from its saved
        carry (:mod:`heli_jax.adjoint`); the same gradient, faster on CPU, but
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
    v_max: float | None = None
    metric_start: float = 0.0
    remat: bool = False
    adjoint: str = "autodiff"

    def __post_init__(self) -> None:
        for name in ("p", "q"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0 or v % 2 == 0:
                raise ValueError(f"SimConfig.{name} must be an odd positive integer, got {v!r}")
        if not 1 < self.p / self.q < 2:
            raise ValueError(f"SimConfig.p/q must lie in (1, 2), got p={self.p}, q={self.q}")
        for name in ("eps_c", "eps_o", "dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SimConfig.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.t_final, (int, float)) and math.isfinite(self.t_final)
                and self.t_final >= self.dt):
            raise ValueError(f"SimConfig.t_final must be >= dt={self.dt}, got {self.t_final!r}")
        ratio = self.t_final / self.dt
        if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
            raise ValueError(f"SimConfig.t_final={self.t_final} is not a whole number of "
                             f"steps dt={self.dt}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"SimConfig.integrator must be one of {INTEGRATORS}, "
                             f"got {self.integrator!r}")
        if self.angles not in ANGLES:
            raise ValueError(f"SimConfig.angles must be one of {ANGLES}, got {self.angles!r}")
        if self.control not in CONTROL_MODES:
            raise ValueError(f"SimConfig.control must be one of {CONTROL_MODES}, "
                             f"got {self.control!r}")
        if self.adjoint not in ADJOINTS:
            raise ValueError(f"SimConfig.adjoint must be one of {ADJOINTS}, got {self.adjoint!r}")
        if (isinstance(self.save_every, bool) or not isinstance(self.save_every, (int, np.integer))
                or self.save_every < 1):
            raise ValueError(f"SimConfig.save_every must be an integer >= 1, "
                             f"got {self.save_every!r}")
        if self.n_steps % self.save_every:
            raise ValueError(f"SimConfig.save_every={self.save_every} must divide the number "
                             f"of steps {self.n_steps}")
        if self.v_max is not None and not (isinstance(self.v_max, (int, float))
                                           and self.v_max > 0):
            raise ValueError(f"SimConfig.v_max must be None or > 0, got {self.v_max!r}")
        if not (isinstance(self.metric_start, (int, float)) and 0 <= self.metric_start
                < self.t_final):
            raise ValueError(f"SimConfig.metric_start must lie in [0, t_final), "
                             f"got {self.metric_start!r}")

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
        return dataclasses.replace(self, **changes)
