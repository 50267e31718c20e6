"""A linear PD/PID law as a lab's logs show it: a stateful law for the sampled loop.

The Quanser Aero's closed-loop logs (a PD and a PID run, 500 Hz) hold the commanded
voltages, the angles and rates the controller saw, and the reference. A law that is
linear in what it saw is, per channel ``j`` (pitch rotor, yaw rotor),

    V_j = c_j + sum_i K[j, i] z_i + sum_i K_i[j, i] xi_i,
    z = (theta - theta_r, rate_theta, alpha - alpha_r, rate_alpha),   xi_dot = (e_theta, e_alpha)

with ``c`` a constant (the trim that holds the beam: the logs show no gravity
feedforward beyond it), ``K`` the proportional and derivative gains on the errors and
the rates, and ``K_i`` the gains on the error integrals (zero for a PD law);
:func:`heli_jax.identify.lab_laws.fit_law` estimates them by least squares. Unlike
:mod:`heli_jax.laws.lqr_i` the signs are the regression's (no ``-K``) and there is no
model-based feedforward: the law is what the logs say, not a design.

The law **switches on** at ``t_on`` (the logs show zero voltage before the reference
steps at 5 s): before it, it commands 0 V and does not integrate. The rates come from
the encoder readings through :func:`heli_jax.laws.lqr_i.rate_update` (backward
difference and a second-order low-pass, exact discretisation), the lab model's 20 Hz
and ``zeta = 0.85`` by default: the logged rates are filtered, by a filter that the
logs do not state. The integrals are forward Euler, unlimited (the logged PID law's
integral terms stay well inside ±24 V).

The diagnostic output ``psi`` is ``(theta, rate_theta, alpha, rate_alpha)``, the
readings and rates the law used: what the lab's ``measurements.mat`` logs.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .lqr_i import rate_update
from ..sim.config import SimConfig, require_sampled

__all__ = ["LabPID", "LabPIDState", "lab_pid"]


class LabPIDState(NamedTuple):
    """The discrete state of :class:`LabPID` between control instants; each (2, ...)."""

    y_prev: Any    # previous reading (theta, alpha) [rad]
    rate: Any      # filtered rates [rad/s]
    rate_dot: Any  # their derivatives, the low-pass's second state [rad/s^2]
    integral: Any  # int e dt per angle since t_on [rad s]
    t: Any         # time of the next control instant [s], (...)


class LabPID(NamedTuple):
    """The linear law of the module docstring; build it with :func:`lab_pid`."""

    K: Any        # (2, 4) gains on (e_theta, rate_theta, e_alpha, rate_alpha) [V/rad, V s/rad]
    K_i: Any      # (2, 2) gains on the error integrals [V/(rad s)]
    offset: Any   # (2,) constant voltages [V]
    omega: Any    # (2,) natural frequency of each rate filter [rad/s]
    zeta: Any     # (2,) damping ratio of each rate filter
    t_on: Any     # () time the law switches on [s]

    def init(self, y: Any, ref: Any, params: Any, config: SimConfig) -> LabPIDState:
        """The state before the first control instant: the filter at rest on ``y``."""
        del ref, params
        require_sampled(config, "the lab PID law")
        y = jnp.asarray(y)
        zero = jnp.zeros_like(y)
        return LabPIDState(y, zero, zero, zero, jnp.zeros(y.shape[1:], y.dtype))

    def step(self, state: LabPIDState, y: Any, x_hat: Any, ref: Any, gains: Any,
             params: Any, config: SimConfig):
        """One control instant: ``(V, psi, new_state)`` (module docstring)."""
        del x_hat, gains, params
        T = config.control_period
        y = jnp.asarray(y)
        r = ref[0]
        rates = [rate_update(state.y_prev[j], y[j], state.rate[j], state.rate_dot[j],
                             self.omega[j], self.zeta[j], T) for j in range(2)]
        e = [y[0] - r[0], y[1] - r[1]]
        z = [e[0], rates[0][0], e[1], rates[1][0]]
        on = state.t >= self.t_on - T / 2
        xi = state.integral
        # Per component, so that trailing batch axes broadcast (as in lqr_i).
        V = jnp.stack([jnp.where(on, self.offset[j] + sum(self.K[j, i] * z[i] for i in range(4))
                                 + self.K_i[j, 0] * xi[0] + self.K_i[j, 1] * xi[1], 0.0)
                       for j in range(2)])
        xi_new = jnp.stack([xi[j] + jnp.where(on, T * e[j], 0.0) for j in range(2)])
        psi = jnp.stack([y[0], rates[0][0], y[1], rates[1][0]])
        shape = jnp.broadcast_shapes(y.shape, V.shape)
        new = LabPIDState(*(jnp.broadcast_to(v, shape) for v in (
            y, jnp.stack([rates[0][0], rates[1][0]]), jnp.stack([rates[0][1], rates[1][1]]),
            xi_new)), state.t + T)
        return V, psi, new


def lab_pid(K: Any, K_i: Any = None, offset: Any = (0.0, 0.0), t_on: float = 0.0,
            cutoff_hz: float = 20.0, zeta: float = 0.85) -> LabPID:
    """A validated :class:`LabPID` (``K_i`` ``None``: a PD law).

    Raises:
      ValueError: naming the argument with a wrong shape or a non-finite value.
    """
    def arr(name, v, shape):
        a = np.asarray(v, float)
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"lab_pid {name} must be finite of shape {shape}, got {v!r}")
        return a
    K = arr("K", K, (2, 4))
    K_i = np.zeros((2, 2)) if K_i is None else arr("K_i", K_i, (2, 2))
    offset = arr("offset", offset, (2,))
    if not (cutoff_hz > 0 and zeta > 0 and np.isfinite(t_on)):
        raise ValueError(f"lab_pid needs cutoff_hz > 0, zeta > 0 and a finite t_on, got "
                         f"{cutoff_hz!r}, {zeta!r}, {t_on!r}")
    f = jnp.result_type(float)
    return LabPID(*(jnp.asarray(v, f) for v in (
        K, K_i, offset, np.full(2, 2 * np.pi * cutoff_hz), np.full(2, zeta), t_on)))
