"""The 2-DOF helicopter plant, eqs. (1)-(4).

State ``x = (theta, theta_dot, alpha, alpha_dot)`` [rad, rad/s, rad, rad/s],
input ``V = (V_p, V_y)`` [V], disturbance ``d = (d_2, d_4)`` [rad/s^2] added to
the two accelerations (eq. 4). With ``ml2 = m l_cm^2`` and ``a1 = J_p + ml2``:

    theta_ddot = (-m g l_cm cos(theta) - D_p theta_dot - ml2 alpha_dot^2 sin cos
                  + K_pp V_p + K_py V_y) / a1 + d_2
    alpha_ddot = (-D_y alpha_dot + 2 ml2 alpha_dot theta_dot sin cos
                  + K_yp V_p + K_yy V_y) / b1(theta) + d_4,
    b1(theta) = J_y + ml2 cos^2(theta).

Every function takes the component axis first and broadcasts over any trailing
batch axes, so the same code serves one trajectory and a batch laid out last.
"""
from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from . import trig

__all__ = ["plant_vf", "drift", "input_accel", "solve_voltages"]


def drift(sin_th: Any, cos_th: Any, dtheta: Any, dalpha: Any, params: Any):
    """Drift accelerations ``f2 = a2/a1``, ``f4 = b2/b1`` and inertia ``b1`` (eqs. 2-4).

    ``sin_th``/``cos_th`` are passed in (not ``theta``) so that a caller that
    needs them several times per stage computes them once.
    """
    ml2 = params.m * params.l_cm ** 2
    a1 = params.J_p + ml2
    sc = sin_th * cos_th
    b1 = params.J_y + ml2 * cos_th ** 2
    f2 = (-params.m * params.g * params.l_cm * cos_th - params.D_p * dtheta
          - ml2 * dalpha ** 2 * sc) / a1
    f4 = (-params.D_y * dalpha + 2.0 * ml2 * dalpha * dtheta * sc) / b1
    return f2, f4, b1


def input_accel(V: Any, b1: Any, params: Any):
    """Accelerations produced by the voltages: ``(u_2, u_4)`` of eq. (4)."""
    a1 = params.J_p + params.m * params.l_cm ** 2
    u2 = (params.K_pp * V[0] + params.K_py * V[1]) / a1
    u4 = (params.K_yp * V[0] + params.K_yy * V[1]) / b1
    return u2, u4


def solve_voltages(u2: Any, u4: Any, b1: Any, params: Any):
    """Invert eq. (4) for ``V``: solve ``K V = (a1 u2, b1 u4)``, i.e. eq. (23)/(32).

    Written as the explicit 2x2 inverse; identical to eq. (23) algebraically and
    free of its division by ``K_py``.
    """
    a1 = params.J_p + params.m * params.l_cm ** 2
    r1, r2 = a1 * u2, b1 * u4
    det = params.K_pp * params.K_yy - params.K_py * params.K_yp
    Vp = (params.K_yy * r1 - params.K_py * r2) / det
    Vy = (params.K_pp * r2 - params.K_yp * r1) / det
    return jnp.stack([Vp, Vy])


def plant_vf(x: Any, V: Any, d: Any, params: Any, sincos: Any = None) -> jnp.ndarray:
    """Right-hand side of eq. (4): ``xdot = F(x, V, d)``.

    Args:
      x: state, shape (4, ...).
      V: voltages, shape (2, ...).
      d: acceleration disturbances, shape (2, ...).
      params: :class:`~heli_jax.PlantParams`.
      sincos: optional precomputed ``(sin theta, cos theta)``.

    Returns:
      ``xdot``, shape (4, ...).
    """
    s, c = trig.sincos(x[0]) if sincos is None else sincos
    f2, f4, b1 = drift(s, c, x[1], x[3], params)
    u2, u4 = input_accel(V, b1, params)
    return jnp.stack([x[1], f2 + u2 + d[0], x[3], f4 + u4 + d[1]])
