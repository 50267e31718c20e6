"""Nonlinear State Observer (NSO), eq. (25), with sat in place of sgn.

With ``e1 = theta - theta_hat`` and ``e3 = alpha - alpha_hat``::

    theta_hat'     = theta_hat_dot + kappa1 sat(e1/eps_o)
    theta_hat_dot' = f2(x_hat) + u2(V, x_hat) + l1 kappa1 sat(e1/eps_o)
    alpha_hat'     = alpha_hat_dot + kappa2 sat(e3/eps_o)
    alpha_hat_dot' = f4(x_hat) + u4(V, x_hat) + l2 kappa2 sat(e3/eps_o)

(the second line of eq. (24) is a typo for x24-dot). Following eq. (25), the
model terms f and g are evaluated at the estimate ``x_hat`` with the applied V.

Stiffness. Inside the linear zone of sat (``|e1| < eps_o``) the error of each
channel obeys ``e1' = e2 - a e1``, ``e2' = -l a e1`` (plus bounded terms), with
``a = kappa / eps_o``: the eigenvalues ``lambda`` solve ``lambda^2 + a lambda
+ a l = 0`` (:func:`error_modes`). At the paper's gains they are about -144
and -56 /s; large ``kappa`` or ``l`` make them stiff, and past the integrator's
stability region (``|R(h lambda)| > 1`` with ``h`` the step, ``dt`` or the sampled
loop's control period; :func:`heli_jax.sim.integrators.amplification`;
RK4 on the real axis: ``dt |lambda| < 2.785``) the simulated observer error is
an integration artefact, finite but meaningless. :func:`heli_jax.simulate`
refuses such gains and the rollout flags them (``Trajectory.unstable``).
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from ..sim import integrators
from ..model import trig
from .controller import sat
from ..model.params import Gains, PlantParams, SimConfig
from ..model.plant import drift, input_accel

__all__ = ["observer_rhs", "error_modes", "integration_stable"]


def observer_rhs(x_hat: Any, y: Any, V: Any, gains: Gains, params: PlantParams,
                 config: SimConfig) -> jnp.ndarray:
    """Right-hand side of the observer, eq. (25).

    Args:
      x_hat: estimate ``(theta_hat, theta_hat_dot, alpha_hat, alpha_hat_dot)``, (4, ...).
      y: measured angles ``(theta, alpha)``, (2, ...).
      V: applied voltages, (2, ...).
      gains: :class:`Gains` (``kappa`` and ``l`` are used).
      params: :class:`PlantParams`.
      config: :class:`SimConfig` (``eps_o``).

    Returns:
      ``d x_hat / dt``, shape (4, ...).
    """
    k, l = gains.kappa, gains.l
    s1 = k[0] * sat((y[0] - x_hat[0]) / config.eps_o)
    s3 = k[1] * sat((y[1] - x_hat[2]) / config.eps_o)
    f2, f4, b1 = drift(*trig.sincos(x_hat[0]), x_hat[1], x_hat[3], params)
    u2, u4 = input_accel(V, b1, params)
    return jnp.stack([x_hat[1] + s1, f2 + u2 + l[0] * s1,
                      x_hat[3] + s3, f4 + u4 + l[1] * s3])


def error_modes(gains: Gains, config: SimConfig):
    """Eigenvalues of the observer's linear-zone error dynamics, complex, shape (2, 2, ...).

    Axis 0: the two roots; axis 1: pitch and yaw; trailing axes: any batch of
    the gains. See the module docstring.
    """
    return _modes(gains.kappa, gains.l, config.eps_o)


def _modes(kappa: Any, l: Any, eps_o: Any):
    a = jnp.asarray(kappa) / eps_o
    l = jnp.asarray(l)
    ctype = jnp.result_type(a.dtype, jnp.complex64)
    root = jnp.sqrt((a * a - 4.0 * a * l).astype(ctype))
    return jnp.stack([(-a + root) / 2.0, (-a - root) / 2.0])


def integration_stable(gains: Gains, config: SimConfig, slack: float = 1e-6):
    """True where every observer error mode is inside the integrator's stability region.

    Shape: the batch shape of the gains (``()`` for one set). A flag, not
    differentiated.
    """
    kappa, l = jax.lax.stop_gradient((gains.kappa, gains.l))
    return _stable(kappa, l, config.eps_o, config.control_period, config.integrator, slack)


# Jitted, because simulate checks concrete gains on the host before every run and
# eagerly each operation here would be its own compiled program; the config's
# numbers are arguments, so that a new dt or eps_o compiles nothing.
@functools.partial(jax.jit, static_argnames=("integrator", "slack"))
def _stable(kappa: Any, l: Any, eps_o: Any, period: Any, integrator: str, slack: float):
    r = jnp.abs(integrators.amplification(integrator, period * _modes(kappa, l, eps_o)))
    return jnp.all(r <= 1.0 + slack, axis=(0, 1))
