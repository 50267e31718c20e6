"""The loop's static settings: :class:`SimConfig`, hashable, so jit treats them as constants.

The settings that are not arrays: the exponents of the terminal law, the step,
the integrator, the control loop (continuous, held or sampled, with its
sensors), the saturation and the metrics' window. :mod:`heli_jax.sim.loop` gives
the loop and the integrator as typed objects, which the rollout dispatches on.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np

from ..model.params import show
from . import actuators, integrators, loop

__all__ = ["SimConfig", "INTEGRATORS", "ANGLES", "CONTROL_MODES", "ADJOINTS", "require_sampled"]


INTEGRATORS = ("rk4", "euler")
ANGLES = ("measured", "estimated")
CONTROL_MODES = ("continuous", "zoh", "sampled")
ADJOINTS = ("autodiff", "recompute")
MAX_STEPS = 2 ** 31 - 1   # the step counter of the time loop is int32


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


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
      integrator: ``"rk4"`` or ``"euler"``, or the object
        :class:`heli_jax.sim.integrators.RK4` / ``Euler`` (or its transform
        :func:`~heli_jax.sim.integrators.rk4`); stored by name, ``config.solver``
        gives the object.
      save_every: keep every n-th step in the :class:`~heli_jax.Trajectory`.
      angles: ``"measured"`` (controller uses the measured angles, default) or
        ``"estimated"`` (uses the observer's angles, as eq. 32 literally writes).
      control: a loop of :mod:`heli_jax.sim.loop` (``Continuous()``,
        ``ZeroOrderHold()``, ``Sampled(every, encoders, noise)``) or its name:
        ``"continuous"`` (control law evaluated at every RK4 stage),
        ``"zoh"`` (evaluated once per step and held: sampled-data at rate 1/dt)
        or ``"sampled"``: the digital loop of a real rig. Every
        ``control_every`` steps the angles are read (through the encoders and
        the noise below), the law runs and its voltages are held (zero-order
        hold), and the observer takes one step of length ``control_period``
        with that reading and those voltages held (see :mod:`heli_jax.sim.rollout`).
      control_every: the control period in integration steps (``"sampled"``
        only; 1 elsewhere).
      v_max: actuator saturation [V]: ``None`` (off), one number for both
        channels, ``(v_p, v_y)`` per channel, or a
        :class:`heli_jax.sim.actuators.Saturation` (stored as its limits;
        ``config.saturation`` gives the object).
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
        self._normalise()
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
        if self.v_max is not None:
            actuators.Saturation(self.v_max)        # validates the limits
        if not _is_int(self.control_every) or self.control_every < 1:
            raise ValueError(f"SimConfig.control_every must be an integer >= 1, "
                             f"got {show(self.control_every)}")
        # The loop's objects validate its settings (the sensors' only in the sampled loop).
        loop.from_name(self.control, self.control_every, self.encoder_step, self.noise_std)
        if self.n_steps % self.control_every:
            raise ValueError(f"SimConfig.control_every={self.control_every} must divide the "
                             f"number of steps {self.n_steps}")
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

    def _normalise(self) -> None:
        """A loop or an integrator given as an object becomes its name and flat fields."""
        if isinstance(self.control, (loop.Continuous, loop.ZeroOrderHold, loop.Sampled)):
            obj = self.control
            flat = {"control_every": 1, "encoder_step": None, "noise_std": None}
            given = [k for k, v in flat.items() if getattr(self, k) != v]
            if given:
                raise ValueError(f"SimConfig: give {', '.join(given)} inside control="
                                 f"{type(obj).__name__}(...), not beside it")
            set_ = functools.partial(object.__setattr__, self)
            set_("control", obj.name)
            if isinstance(obj, loop.Sampled):
                set_("control_every", obj.every)
                set_("encoder_step", obj.encoder_step)
                set_("noise_std", obj.noise_std)
        if isinstance(self.v_max, actuators.Saturation):
            object.__setattr__(self, "v_max", self.v_max.limits)
        if isinstance(self.integrator, (integrators.RK4, integrators.Euler)) or callable(
                self.integrator):
            object.__setattr__(self, "integrator", integrators.get(self.integrator).name)

    @property
    def loop(self) -> "loop.Loop":
        """The control loop as a typed object (:mod:`heli_jax.sim.loop`)."""
        return loop.from_name(self.control, self.control_every, self.encoder_step,
                              self.noise_std)

    @property
    def saturation(self) -> "actuators.Saturation | None":
        """The amplifiers as a typed object (:class:`heli_jax.sim.actuators.Saturation`), or ``None``."""
        return None if self.v_max is None else actuators.Saturation(self.v_max)

    @property
    def solver(self) -> "integrators.Solver":
        """The integrator as a typed object (:class:`heli_jax.sim.integrators.RK4` or ``Euler``)."""
        return integrators.get(self.integrator)

    @property
    def sampled(self) -> bool:
        """Whether this is a rig's sampled-data loop (:class:`heli_jax.sim.loop.Sampled`)."""
        return isinstance(self.loop, loop.Sampled)

    @property
    def control_period(self) -> float:
        """The period of the control law and of the observer's steps [s].

        ``control_every * dt`` for ``"sampled"``; ``dt`` otherwise (the
        observer is integrated with the plant at every step)."""
        return self.control_every * self.dt

    @property
    def v_limits(self) -> tuple | None:
        """``v_max`` as a per-channel pair ``(v_p, v_y)``, or ``None``."""
        sat = self.saturation
        return None if sat is None else sat.limits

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


def require_sampled(config: SimConfig, law: str) -> None:
    """Refuse a law with a state of its own (``law`` names it) outside the sampled loop,
    the only loop that carries such a state from one control instant to the next.

    Raises:
      ValueError: naming ``law`` and the config's ``control``.
    """
    if config.control != "sampled":
        raise ValueError(f"{law} runs only in the sampled loop "
                         f"(SimConfig(control='sampled')), got control={config.control!r}")
