"""Terminal Synergetic Controller (TSC), eqs. (5)-(13) and (32), and Theorem 1.

Macro variables (g1 = g3 = 1, f1 = f3 = 0)::

    psi1 = theta - theta_r                   psi3 = alpha - alpha_r          (5)
    phi2 = W(psi1; T1) + theta_r_dot         phi4 = W(psi3; T3) + alpha_r_dot (11)
    psi2 = theta_hat_dot - phi2              psi4 = alpha_hat_dot - phi4      (6)

Terminal dynamics. Eq. (7) is garbled in the text; we read it as
``T psi_dot^(p/q) + psi = 0``, i.e. ``psi_dot = W(psi; T)`` (eq. 8) with the
real odd root ``W(psi; T) = -sign(psi) |psi/T|^r``, ``r = q/p = 15/17``.

External controls, eq. (13) with sgn replaced by sat (end of Section 3)::

    u2 = W(psi2; T2) - f2 + phi2_dot - psi1 - D2 sat(psi2/eps_c)
    u4 = W(psi4; T4) - f4 + phi4_dot - psi3 - D4 sat(psi4/eps_c)
    phi2_dot = W'(psi1; T1) (theta_hat_dot - theta_r_dot) + theta_r_ddot

with ``W'(psi; T) = -(r/T)|psi/T|^(r-1)``; f2, f4, b1 are evaluated at
(theta, theta_hat_dot, alpha, alpha_hat_dot). The voltages solve
``K V = (a1 u2, b1 u4)`` (eq. 23/32).
"""
from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from ..model import power
from ..model.params import Gains, PlantParams
from ..sim.config import SimConfig

__all__ = ["terminal_law", "linear_law", "control", "synergetic_control",
           "settling_time_bound", "sat"]

# |psi/T| below this is treated as this value inside the power law. It keeps the
# value *and* every derivative of W and W' finite at psi == 0 (finite-time
# convergence plus rounding does land on exactly 0).
# W' = -(r/T) a^(r-1) is infinite at a = 0; at the floor it is 26 r/T, and its
# own derivative ~ a^(r-2) stays below 3e13, finite in float32. The floor only
# changes the law where |psi| < 1e-12 T, far below float32 resolution.
A_FLOOR = 1e-12


def sat(s: Any) -> Any:
    """Saturation ``clip(s, -1, 1)``, the paper's chattering-free sgn."""
    return jnp.clip(s, -1.0, 1.0)


def terminal_law(psi: Any, T: Any, r: float):
    """``W(psi; T) = -sign(psi)|psi/T|^r`` and ``W'(psi; T)`` from one power (eq. 8).

    Returns ``(W, dW/dpsi)``. Both values and all their derivatives are finite
    everywhere, including ``psi == 0`` exactly (where ``W = 0``).
    """
    a = jnp.maximum(jnp.abs(psi) / T, A_FLOOR)
    a_r = power.rpow(a, r)
    # a^(r-1) = a^r / a: one division instead of a second power. In float64
    # rpow itself ends in a division, which XLA would merge with "/ a" and so
    # evaluate the power twice (once for W, once for W'); "* (1 / a)" keeps one.
    a_r1 = a_r * (1.0 / a) if a.dtype == jnp.float64 else a_r / a
    return -jnp.sign(psi) * a_r, -(r / T) * a_r1


def linear_law(psi: Any, T: Any, r: float):
    """Conventional synergetic law ``T psi_dot + psi = 0``: ``W = -psi/T``, ``W' = -1/T``.

    ``r`` is ignored; the signature matches :func:`terminal_law`.
    """
    del r
    return -psi / T, -1.0 / T + 0.0 * psi


def control(y: Any, x_hat: Any, ref: Any, gains: Gains, params: PlantParams,
            config: SimConfig):
    """The TSC law with observer rates, eqs. (5)-(13), (32).

    Args:
      y: measured angles ``(theta, alpha)``, shape (2, ...).
      x_hat: observer state ``(theta_hat, theta_hat_dot, alpha_hat, alpha_hat_dot)``,
        shape (4, ...).
      ref: ``(r, r_dot, r_ddot)``, each shape (2, ...): reference angles and derivatives.
      gains: :class:`Gains` (``T`` and ``D`` are used here).
      params: :class:`PlantParams`.
      config: :class:`SimConfig` (``p``, ``q``, ``eps_c``, ``angles``).

    Returns:
      ``(V, psi)``: commanded voltages, shape (2, ...), and macro variables
      ``(psi1, psi2, psi3, psi4)``, shape (4, ...).
    """
    return _synergetic(y, x_hat, ref, gains, params, config, terminal_law)


def synergetic_control(y: Any, x_hat: Any, ref: Any, gains: Gains, params: PlantParams,
                       config: SimConfig):
    """Conventional synergetic control: :func:`control` with the linear manifold law.

    The same structure as eqs. (5)-(13) with ``T psi_dot + psi = 0`` in place of
    the terminal dynamics (7); a baseline for the paper's claim of faster
    convergence. Pass it to :func:`heli_jax.simulate` as ``controller=synergetic_control``.
    """
    return _synergetic(y, x_hat, ref, gains, params, config, linear_law)


def _synergetic(y, x_hat, ref, gains, params, config, law):
    r = config.r
    if config.angles == "measured":
        th, al = y[0], y[1]
    else:
        th, al = x_hat[0], x_hat[2]
    dth, dal = x_hat[1], x_hat[3]
    ref_ang, ref_vel, ref_acc = ref
    T, D = gains.T, gains.D

    psi1 = th - ref_ang[0]
    psi3 = al - ref_ang[1]
    w1, dw1 = law(psi1, T[0], r)
    w3, dw3 = law(psi3, T[2], r)
    psi2 = dth - (w1 + ref_vel[0])
    psi4 = dal - (w3 + ref_vel[1])
    phi2_dot = dw1 * (dth - ref_vel[0]) + ref_acc[0]
    phi4_dot = dw3 * (dal - ref_vel[1]) + ref_acc[1]
    w2, _ = law(psi2, T[1], r)
    w4, _ = law(psi4, T[3], r)

    # The plant evaluates sincos(theta) too; XLA merges the two (same HLO), so a
    # law needs no precomputed argument to be as fast.
    f2, f4, ctx = params.drift((th, dth, al, dal))
    u2 = w2 - f2 + phi2_dot - psi1 - D[0] * sat(psi2 / config.eps_c)
    u4 = w4 - f4 + phi4_dot - psi3 - D[1] * sat(psi4 / config.eps_c)
    V = params.solve_voltages(u2, u4, ctx)
    return V, jnp.stack([psi1, psi2, psi3, psi4])


def settling_time_bound(psi0: Any, gains: Gains, config: SimConfig, t0: float = 0.0) -> Any:
    """Theorem 1, eq. (14): ``T_s = t0 + V(t0)^(1-eta) / (beta (1 - eta))``.

    ``V = 0.5 sum psi_i^2`` and ``eta = (p + q) / (2p)``. The paper prints
    ``beta = 2^eta min(1/T_i)``, but its own derivation (eqs. 20-21) gives
    ``lambda_i = (1/T_i)^(q/p)`` and ``beta = 2^eta min_i lambda_i``; this
    function implements the derivation. The bound assumes exact states and sgn.

    Args:
      psi0: macro variables at ``t0``, shape (4,) (e.g. ``traj.psi[0]``).
      gains: :class:`Gains` (only ``T`` is used).
      config: :class:`SimConfig` (``p``, ``q``).
      t0: start time [s].
    """
    eta = (config.p + config.q) / (2.0 * config.p)
    v0 = 0.5 * jnp.sum(jnp.asarray(psi0) ** 2, axis=0)
    lam = jnp.min((1.0 / gains.T) ** config.r, axis=0)
    beta = 2.0 ** eta * lam
    return t0 + v0 ** (1.0 - eta) / (beta * (1.0 - eta))
