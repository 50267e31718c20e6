"""Nonlinear State Observer (NSO), eq. (25), with sat in place of sgn.

With ``e1 = theta - theta_hat`` and ``e3 = alpha - alpha_hat``::

    theta_hat'     = theta_hat_dot + kappa1 sat(e1/eps_o)
    theta_hat_dot' = f2(x_hat) + u2(V, x_hat) + l1 kappa1 sat(e1/eps_o)
    alpha_hat'     = alpha_hat_dot + kappa2 sat(e3/eps_o)
    alpha_hat_dot' = f4(x_hat) + u4(V, x_hat) + l2 kappa2 sat(e3/eps_o)

(the second line of eq. (24) is a typo for x24-dot). Following eq. (25), the
model terms f and g are evaluated at the estimate ``x_hat`` with the applied V.
"""
from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from . import trig
from .controller import sat
from .params import Gains, PlantParams, SimConfig
from .plant import drift, input_accel

__all__ = ["observer_rhs"]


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
