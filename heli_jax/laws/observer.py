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
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..sim import integrators
from .controller import sat
from ..model.params import Gains, PlantParams
from ..sim.config import SimConfig

__all__ = ["NSO", "observer_rhs", "error_modes", "integration_stable", "as_observer"]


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
    f2, f4, ctx = params.drift(x_hat)
    u2, u4 = params.input_accel(V, ctx)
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


class NSO(NamedTuple):
    """The NSO of eq. (25) as the loop's observer: the default of :func:`heli_jax.simulate`.

    An observer is a pytree with ``rhs(x_hat, y, V, gains, model, config) -> x_hat_dot``
    (the estimate ``x_hat`` (4, ...) of the mechanical state, the readings ``y``
    (2, ...), the applied voltages (2, ...), the loop's :class:`Gains`, the
    :class:`~heli_jax.model.protocol.Model` and the config) and, optionally,
    ``stable(gains, config)``: whether the integrator follows it (a flag per
    sample; the rollout marks a run that fails it as diverged from step 0).
    """

    def rhs(self, x_hat, y, V, gains, model, config):
        """Eq. (25): :func:`observer_rhs`."""
        return observer_rhs(x_hat, y, V, gains, model, config)

    def stable(self, gains, config):
        """:func:`integration_stable`."""
        return integration_stable(gains, config)


class _Function(NamedTuple):
    fn: Any        # a jax.tree_util.Partial

    def rhs(self, *args):
        return self.fn(*args)


def as_observer(observer: Any) -> Any:
    """``observer`` as a pytree observer: ``None`` is the :class:`NSO`; a plain function
    ``f(x_hat, y, V, gains, model, config)`` becomes one (without a stability check).

    Raises:
      ValueError: if it is neither.
    """
    if observer is None:
        return NSO()
    if callable(getattr(observer, "rhs", None)):
        return observer
    if callable(observer):
        fn = observer if isinstance(observer, jax.tree_util.Partial) else jax.tree_util.Partial(observer)
        return _Function(fn)
    raise ValueError("observer must be None, an object with rhs(x_hat, y, V, gains, model, "
                     f"config), or such a function, got {type(observer).__name__}")
