"""Baseline control laws to test the paper's claims against.

Each law has the pluggable signature of :func:`heli_jax.control`; its own gains
are arrays bound in a ``jax.tree_util.Partial`` (so changing them does not
retrace), which the factories below build::

    traj = hj.simulate(hj.paper_gains(), ref, x0, controller=hj.baselines.sliding_mode())

Like the TSC, every law uses the measured angles (or the observer's, with
``SimConfig(angles="estimated")``) and the observer's rates ``x_hat[1]``,
``x_hat[3]``: the same Nonlinear State Observer (eq. 25, gains ``kappa``, ``l``
from :class:`~heli_jax.Gains`) runs in every closed loop. All the physics comes
from the plant model (:class:`heli_jax.model.protocol.Model`: ``drift``,
``solve_voltages``; ``vector_field`` for the linearisation).

With ``e = theta - theta_r``, ``e_dot = theta_hat_dot - theta_r_dot`` (and the
same for yaw):

* :func:`sliding_mode` -- first-order sliding-mode control (SMC) with ``sign``::

      s   = e_dot + lam e                      (sliding surface)
      u_2 = -f_2 + theta_r_ddot - lam e_dot - k s - K sign(s)

  ``s`` is the paper's macro variable psi_2 built on the *linear* manifold
  ``psi_1 + T_1 psi_1_dot = 0`` (``lam = 1/T_1``): the equivalent control
  ``-f_2 + theta_r_ddot - lam e_dot`` (f_2 at the observer's rates, as in the
  TSC) plus a proportional reaching term ``-k s`` (``k = 1/T_2``) and the
  discontinuous switching term ``-K sign(s)``. With exact states and
  ``K >= max|d_2|``, ``s s_dot <= -k s^2 - (K - |d_2|)|s| <= 0``. The defaults
  take the paper's numbers: ``T = 0.08`` gives ``lam = k = 12.5`` [1/s], and
  ``K = D_2 = D_4 = 2`` [rad/s^2], the TSC's robust gain; so SMC and TSC differ
  in ``sign`` versus ``sat`` and in the manifold, not in their gain levels.
  ``sign`` is kept literally (no boundary layer): this baseline exists to
  measure the chattering the synergetic design claims to avoid.

* :func:`lqr` -- LQR on the linearisation about an operating point, with the
  reference's feedforward::

      V = V_ff(r, r_dot, r_ddot) - K_lqr (theta - theta_r, theta_hat_dot - theta_r_dot,
                                          alpha - alpha_r, alpha_hat_dot - alpha_r_dot)

  ``V_ff`` is the open-loop voltage that makes the nominal plant follow the
  reference exactly (eq. 4 inverted along the reference with zero disturbance:
  for a set-point, the trim that holds the beam against gravity). ``K_lqr``
  minimises ``int dx^T Q dx + dV^T R dV dt`` for ``(A, B)``, the Jacobians of
  :func:`heli_jax.plant_vf` (by ``jax.jacfwd``, not re-derived) at
  ``(theta_lin, 0, alpha, 0)`` with the trim voltage there. It is computed once,
  in NumPy, by :func:`care` (stable invariant subspace of the Hamiltonian), and
  is not re-scheduled along a moving reference. Default tuning, Bryson's rule:
  ``Q = diag(1/0.05^2, 1/0.5^2, 1/0.05^2, 1/0.5^2)`` (0.05 rad, 0.5 rad/s) and
  ``R = diag(1/24^2, 1/24^2)`` (24 V, a Quanser-class supply).

* :func:`heli_jax.laws.lqr_i.lqr_i` (its own module, :mod:`heli_jax.laws.lqr_i`) -- the
  lab's LQR with integral action, Quanser's controller, for the sampled loop of
  a rig (``SimConfig(control="sampled")``): unlike the laws here it ignores the
  observer, estimating the rates by filtered differences of the encoder
  readings, and it is stateful (filter and integrators, with anti-windup).

The macro variables reported as ``psi`` are ``(e_theta, s_theta, e_alpha,
s_alpha)`` for the SMC and the feedback error ``dx`` for the LQR.

:func:`switch` picks one of several laws by a traced index, so that a sweep
over laws compiles once. For parameter uncertainty pass the law's (and the
observer's) model as ``model_params`` to :func:`heli_jax.simulate`.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .controller import control
from ..model.params import Gains, PlantParams, concrete
from ..sim.config import SimConfig

__all__ = ["SMCGains", "LQRGains", "sliding_mode", "sliding_mode_control", "lqr",
           "lqr_control", "lqr_gain", "linearize", "care", "switch", "BRYSON_Q",
           "BRYSON_R"]

# Bryson's rule: Q_ii = 1/(acceptable |dx_i|)^2, R_jj = 1/(acceptable |V_j|)^2.
BRYSON_Q = np.diag([1 / 0.05 ** 2, 1 / 0.5 ** 2, 1 / 0.05 ** 2, 1 / 0.5 ** 2])
BRYSON_R = np.diag([1 / 24.0 ** 2, 1 / 24.0 ** 2])


class SMCGains(NamedTuple):
    """Gains of :func:`sliding_mode_control`; each (2,) = (pitch, yaw)."""

    lam: Any  # sliding-surface slope [1/s], > 0
    k: Any    # proportional reaching gain [1/s], >= 0
    K: Any    # switching gain [rad/s^2], >= 0 (>= disturbance bound for sliding)


class LQRGains(NamedTuple):
    """Gain of :func:`lqr_control`."""

    K: Any  # (2, 4) state-feedback gain [V/rad, V s/rad]


def _angles(y, x_hat, config):
    if config.angles == "measured":
        return y[0], y[1]
    return x_hat[0], x_hat[2]


def sliding_mode_control(smc: SMCGains, y: Any, x_hat: Any, ref: Any, gains: Gains,
                         params: PlantParams, config: SimConfig):
    """First-order SMC with ``sign`` (module docstring); the pluggable signature.

    Args:
      smc: :class:`SMCGains` (bound by :func:`sliding_mode`).
      y, x_hat, ref, gains, params, config: as :func:`heli_jax.control`;
        ``gains`` is unused (the observer reads its own gains from it).

    Returns:
      ``(V, psi)``: voltages (2, ...) and ``(e_theta, s_theta, e_alpha, s_alpha)`` (4, ...).
    """
    del gains
    th, al = _angles(y, x_hat, config)
    dth, dal = x_hat[1], x_hat[3]
    ref_ang, ref_vel, ref_acc = ref
    lam, k, K = smc
    e1, e3 = th - ref_ang[0], al - ref_ang[1]
    de1, de3 = dth - ref_vel[0], dal - ref_vel[1]
    s1 = de1 + lam[0] * e1
    s3 = de3 + lam[1] * e3
    f2, f4, ctx = params.drift((th, dth, al, dal))
    u2 = -f2 + ref_acc[0] - lam[0] * de1 - k[0] * s1 - K[0] * jnp.sign(s1)
    u4 = -f4 + ref_acc[1] - lam[1] * de3 - k[1] * s3 - K[1] * jnp.sign(s3)
    return params.solve_voltages(u2, u4, ctx), jnp.stack([e1, s1, e3, s3])


def _vec2(name: str, v: Any) -> jnp.ndarray:
    a = jnp.broadcast_to(jnp.asarray(v, jnp.result_type(float)), (2,))
    c = concrete(a)
    if c is not None and (not np.all(np.isfinite(c)) or np.any(c < 0)):
        raise ValueError(f"{name} must be finite and >= 0, got {c.tolist()}")
    return a


def sliding_mode(lam: Any = 12.5, k: Any = 12.5, K: Any = 2.0) -> jax.tree_util.Partial:
    """The SMC baseline as a ``controller`` for :func:`heli_jax.simulate`.

    Args:
      lam: sliding-surface slope(s) [1/s], scalar or (2,); default ``1/T_1 = 12.5``.
      k: proportional reaching gain(s) [1/s]; default ``1/T_2 = 12.5``.
      K: switching gain(s) [rad/s^2]; default ``D_2 = D_4 = 2``.

    Raises:
      ValueError: on a negative or non-finite gain, or ``lam == 0``.
    """
    g = SMCGains(_vec2("SMC lam", lam), _vec2("SMC k", k), _vec2("SMC K", K))
    c = concrete(g.lam)
    if c is not None and np.any(c <= 0):
        raise ValueError(f"SMC lam must be > 0, got {c.tolist()}")
    return jax.tree_util.Partial(sliding_mode_control, g)


def _feedforward(ref: Any, params: PlantParams):
    """Voltage that makes the nominal, undisturbed plant follow ``ref`` exactly."""
    ref_ang, ref_vel, ref_acc = ref
    f2, f4, ctx = params.drift((ref_ang[0], ref_vel[0], ref_ang[1], ref_vel[1]))
    return params.solve_voltages(ref_acc[0] - f2, ref_acc[1] - f4, ctx)


def lqr_control(lq: LQRGains, y: Any, x_hat: Any, ref: Any, gains: Gains,
                params: PlantParams, config: SimConfig):
    """LQR with reference feedforward (module docstring); the pluggable signature.

    Args:
      lq: :class:`LQRGains` (bound by :func:`lqr`).
      y, x_hat, ref, gains, params, config: as :func:`heli_jax.control`;
        ``gains`` is unused.

    Returns:
      ``(V, dx)``: voltages (2, ...) and the feedback error (4, ...).
    """
    del gains
    th, al = _angles(y, x_hat, config)
    ref_ang, ref_vel, _ = ref
    dx = jnp.stack([th - ref_ang[0], x_hat[1] - ref_vel[0],
                    al - ref_ang[1], x_hat[3] - ref_vel[1]])
    K, ff = lq.K, _feedforward(ref, params)
    # Spelled out per component instead of ff - K @ dx, so that trailing batch axes
    # (on the state, the gain or the reference) broadcast.
    V = jnp.stack([ff[j] - sum(K[j, i] * dx[i] for i in range(4)) for j in range(2)])
    return V, dx


def linearize(params: PlantParams, theta: float = 0.0, alpha: float = 0.0):
    """``(A, B, V_trim)`` of eq. (4) at rest at ``(theta, 0, alpha, 0)``, zero disturbance.

    ``V_trim`` holds the beam still there; ``A = dF/dx``, ``B = dF/dV`` come from
    ``jax.jacfwd`` of :func:`heli_jax.plant_vf`, so no equation is re-derived.
    Returns NumPy float64 arrays of shapes (4, 4), (4, 2), (2,).
    """
    A, B, V = _linearize(jnp.asarray(theta, float), jnp.asarray(alpha, float), params)
    return (np.asarray(A, np.float64), np.asarray(B, np.float64),
            np.asarray(V, np.float64))


@jax.jit
def _linearize(theta: Any, alpha: Any, params: PlantParams):
    # One compiled program (per dtype) instead of the ~100 one-operation programs
    # that eager jacfwd dispatches, each compiled on its first call.
    zero = jnp.zeros(2, theta.dtype)
    x = jnp.stack([theta, zero[0], alpha, zero[0]])
    V = _feedforward((jnp.stack([theta, alpha]), zero, zero), params)
    A = jax.jacfwd(params.vector_field, argnums=0)(x, V, zero)
    B = jax.jacfwd(params.vector_field, argnums=1)(x, V, zero)
    return A, B, V


def care(A: Any, B: Any, Q: Any, R: Any) -> np.ndarray:
    """Stabilising solution ``P`` of ``A^T P + P A - P B R^-1 B^T P + Q = 0``.

    From the stable invariant subspace of the Hamiltonian
    ``[[A, -B R^-1 B^T], [-Q, -A^T]]`` (its n eigenvectors with Re < 0 stacked
    as ``[U1; U2]`` give ``P = U2 U1^-1``). NumPy only; fine for the small,
    well-conditioned systems here (a test checks it against SciPy).

    Raises:
      ValueError: if the Hamiltonian has eigenvalues on the imaginary axis
        (no stabilising solution: (A, B) not stabilisable or (Q, A) not detectable).
    """
    A, B, Q, R = (np.asarray(m, np.float64) for m in (A, B, Q, R))
    n = A.shape[0]
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    w, v = np.linalg.eig(H)
    scale = max(1.0, np.abs(w).max())
    if np.any(np.abs(w.real) <= 1e-10 * scale):
        raise ValueError("CARE has no stabilising solution (Hamiltonian eigenvalues on "
                         "the imaginary axis)")
    stable = v[:, w.real < 0]
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return 0.5 * (P + P.T)


def lqr_gain(params: PlantParams | None = None, theta: float = 0.0, alpha: float = 0.0,
             Q: Any = None, R: Any = None) -> np.ndarray:
    """LQR gain ``K = R^-1 B^T P`` (2, 4) at the rest point ``(theta, 0, alpha, 0)``."""
    params = PlantParams() if params is None else params
    Q = BRYSON_Q if Q is None else np.asarray(Q, np.float64)
    R = BRYSON_R if R is None else np.asarray(R, np.float64)
    if Q.shape != (4, 4) or R.shape != (2, 2):
        raise ValueError(f"LQR Q must be (4, 4) and R (2, 2), got {Q.shape}, {R.shape}")
    if np.any(np.linalg.eigvalsh(0.5 * (Q + Q.T)) < 0) or np.any(
            np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError("LQR Q must be positive semi-definite and R positive definite")
    A, B, _ = linearize(params, theta, alpha)
    P = care(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def lqr(params: PlantParams | None = None, theta: float = 0.0, alpha: float = 0.0,
        Q: Any = None, R: Any = None) -> jax.tree_util.Partial:
    """The LQR baseline as a ``controller`` for :func:`heli_jax.simulate`.

    Args:
      params: plant model for the linearisation (Table 1 by default).
      theta, alpha: linearisation point [rad] (set-point: the set-point; tracking
        ``sin t``: its mean, 0). The yaw angle does not enter the model.
      Q, R: weights, (4, 4) and (2, 2); :data:`BRYSON_Q`, :data:`BRYSON_R` by default.
    """
    K = lqr_gain(params, theta, alpha, Q, R)
    return jax.tree_util.Partial(lqr_control, LQRGains(jnp.asarray(K, jnp.result_type(float))))


def _call(law: Any, config: SimConfig, operands: tuple):
    y, x_hat, ref, gains, params = operands
    return law(y, x_hat, ref, gains, params, config)


def _switch(index: Any, laws: tuple, y: Any, x_hat: Any, ref: Any, gains: Gains,
            params: PlantParams, config: SimConfig):
    branches = [functools.partial(_call, law, config) for law in laws]
    return jax.lax.switch(index, branches, (y, x_hat, ref, gains, params))


def switch(index: Any, laws: Any) -> jax.tree_util.Partial:
    """The law ``laws[index]``, chosen by a traced integer: one compile for a sweep.

    Every law is traced once, in one ``lax.switch``; passing a different
    ``index`` (an int32 array) to the same jitted simulation does not recompile.
    Under ``vmap`` keep ``index`` unbatched, so that only the chosen branch runs.

    Args:
      index: int scalar (array), clamped to ``[0, len(laws) - 1]`` by ``lax.switch``.
      laws: sequence of control laws (``jax.tree_util.Partial``; ``None`` for the TSC),
        all returning ``(V, psi)`` of the same shapes.
    """
    laws = tuple(jax.tree_util.Partial(control) if law is None else law for law in laws)
    if not laws:
        raise ValueError("switch needs at least one law")
    return jax.tree_util.Partial(_switch, jnp.asarray(index, jnp.int32), laws)
