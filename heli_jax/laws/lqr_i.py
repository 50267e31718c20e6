"""The lab's LQR with integral action (Quanser's 2-DOF Helicopter controller), a stateful law.

The bar a rig user compares against: the controller that ships with the
Quanser 2-DOF Helicopter lab, run on the same sampled-data loop
(``SimConfig(control="sampled")``) as the TSC, from the encoder readings alone
(it has no observer: ``x_hat`` is ignored). With the control period ``T``
(``config.control_period``), at each control instant ``t_k`` it:

1. **estimates the rates** from the quantised angles ``y_k = (theta, alpha)``:
   the backward difference ``u_k = (y_k - y_{k-1}) / T`` through a second-order
   low-pass ``H(s) = w^2 / (s^2 + 2 zeta w s + w^2)`` per channel (20 Hz,
   ``zeta = 0.85`` in the lab's model). The filter is discretised *exactly*
   (zero-order-hold equivalent): ``u_k`` is the mean rate over
   ``[t_{k-1}, t_k]``, and the filter is integrated exactly over that interval
   driven by it, ``f_k = (u_k, 0) + Phi (f_{k-1} - (u_k, 0))``, ``Phi = exp(A_f T)``
   (closed form, :func:`filter_matrix`), read after the update. Why exact
   rather than Tustin: the input really is piecewise constant; the exact form
   needs no frequency pre-warping, is stable for every period, holds a constant
   rate as a fixed point to rounding (DC gain 1 by construction), and its state
   is the filtered rate and its derivative, so "at rest" is zero. Reading the
   filter after the update with ``u_k`` advances it by half a sample, which
   cancels the backward difference's half-sample lag: at 1 kHz the estimate
   matches the continuous ``s H(s)`` at the 20 Hz cutoff to 0.13 % in gain and
   4e-6 rad in phase (a Tustin filter alone is 0.13 % low in gain there).
2. **forms the feedback error** ``dx = (theta - theta_r, rate_theta - theta_r_dot,
   alpha - alpha_r, rate_alpha - alpha_r_dot)`` (reported as ``psi``);
3. **commands** ``V = V_ff(ref) - K dx + w``, where ``V_ff`` is the reference
   feedforward of :mod:`heli_jax.laws.baselines` (eq. 4 inverted along the reference
   with zero disturbance). It **includes the gravity feedforward**: holding
   ``theta`` takes about ``m g l_cm cos(theta) / K_pp`` on pitch (12.4 V at
   ``theta = 0`` on the Quanser rig; exactly 12.5 V together with the -3.8 V on
   yaw that cancels the pitch rotor's yaw torque). The feedback acts on
   deviations from the trim only, so without the feedforward the integrators
   would have to hold the beam, which their 5 V limit forbids;
4. **integrates** the integral term per channel, in volts,
   ``w_{k+1} = clip(w_k - T K_i e_k, -w_max, w_max)``, ``e = (theta - theta_r,
   alpha - alpha_r)`` (forward Euler, the rig's discrete integrator).

**Anti-windup** (conditional integration). The integral term of each channel
saturates at ``w_max`` = 5 V (the lab's limit): the clip stops integrating in
the saturated direction and integrating back starts at once. In addition, a
channel whose command lies beyond its amplifier limit (``config.v_limits``)
does not integrate in the direction that drives it further out (the
amplifier cannot deliver more, so the integral would only store overshoot). On
the climb from the lower stop to the set-point (0.3, 1.0) on the Quanser rig,
where pitch is pinned at 24 V for the first 47 ms, this trims the pitch
overshoot from 0.155 to 0.141 rad; most of the overshoot is the integral
action's own (the integral terms reach 3.4 V and 3.9 V).

**Design.** ``(K, K_i)`` is the LQR gain of the linearisation (``A``, ``B`` of
:func:`heli_jax.laws.baselines.linearize`: ``jax.jacfwd`` of :func:`heli_jax.plant_vf`
at ``(theta_lin, 0, 0, 0)`` with the trim voltage) augmented with the
integrals ``xi`` of the two angle errors::

    d/dt (dx, xi) = [[A, 0], [C, 0]] (dx, xi) + [[B], [0]] dV,   C = rows theta, alpha
    [K, K_i] = R^-1 B_a^T P,  P from :func:`heli_jax.laws.baselines.care` (NumPy)

minimising ``int z^T Q_i z + dV^T R dV dt``. Quanser orders the states
``(theta, alpha, theta_dot, alpha_dot, xi_theta, xi_alpha)`` with
``Q_i = diag(200, 150, 100, 200, 50, 50)``, ``R = I``; in our order
``(theta, theta_dot, alpha, alpha_dot, xi_theta, xi_alpha)`` that is
:data:`QUANSER_QI` = ``diag(200, 100, 150, 200, 50, 50)``. On the Quanser
parameters the closed-loop poles are about -25.6, -11.5, -1.19, -0.55 and
-0.64 +- 0.26j. The lab's 4-state weight ``Q = diag(200, 200, 100, 100)`` (no
integrators) is :data:`QUANSER_Q` in our order, for
:func:`heli_jax.laws.baselines.lqr`.

The law is a NamedTuple of arrays (gains and filter constants), so changing
them does not recompile; its ``init``/``step`` follow the stateful-law protocol
of :mod:`heli_jax.sim.rollout`. Batch axes are trailing, component axis first.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .baselines import _feedforward, care, linearize
from ..model.params import PlantParams, concrete
from ..sim.config import SimConfig, require_sampled

__all__ = ["LQRI", "LQRIState", "lqr_i", "lqr_i_gain", "augment", "filter_matrix",
           "rate_update", "QUANSER_QI", "QUANSER_Q", "QUANSER_R"]

# The lab's weights, mapped from Quanser's state order (theta, alpha, theta_dot,
# alpha_dot[, xi_theta, xi_alpha]) to ours (theta, theta_dot, alpha, alpha_dot[, ...]).
QUANSER_QI = np.diag([200.0, 100.0, 150.0, 200.0, 50.0, 50.0])
QUANSER_Q = np.diag([200.0, 100.0, 200.0, 100.0])
QUANSER_R = np.eye(2)


class LQRIState(NamedTuple):
    """The discrete state of :class:`LQRI` between control instants; each (2, ...)."""

    y_prev: Any    # previous reading (theta, alpha) [rad]
    rate: Any      # filtered rates (theta_dot, alpha_dot) [rad/s]
    rate_dot: Any  # their derivatives, the low-pass's second state [rad/s^2]
    integral: Any  # integral term per channel (pitch, yaw), -K_i int e dt, clipped [V]


def augment(A: Any, B: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(A_a, B_a)`` of the linearisation with the integrals of the angle errors appended.

    ``A`` (4, 4), ``B`` (4, 2) in the order (theta, theta_dot, alpha, alpha_dot);
    returns (6, 6), (6, 2) with states 4, 5 = ``int (theta - theta_r)``,
    ``int (alpha - alpha_r)``.
    """
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 2] = 1.0
    A_a = np.block([[A, np.zeros((4, 2))], [C, np.zeros((2, 2))]])
    return A_a, np.vstack([B, np.zeros((2, 2))])


def _weights(Qi: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    Qi = QUANSER_QI if Qi is None else np.asarray(Qi, np.float64)
    R = QUANSER_R if R is None else np.asarray(R, np.float64)
    if Qi.shape != (6, 6) or R.shape != (2, 2):
        raise ValueError(f"LQR+I Qi must be (6, 6) and R (2, 2), got {Qi.shape}, {R.shape}")
    if not (np.all(np.isfinite(Qi)) and np.all(np.isfinite(R))):
        raise ValueError("LQR+I Qi and R must be finite")
    if np.any(np.linalg.eigvalsh(0.5 * (Qi + Qi.T)) < 0) or np.any(
            np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError("LQR+I Qi must be positive semi-definite and R positive definite")
    return Qi, R


def lqr_i_gain(params: PlantParams | None = None, theta: float = 0.0, Qi: Any = None,
               R: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The LQR+I gains ``(K, K_i)``, (2, 4) and (2, 2), at the rest point ``theta`` [rad].

    ``[K, K_i] = R^-1 B_a^T P`` with ``P`` the stabilising solution of the CARE of
    :func:`augment` (module docstring). ``Qi`` (6, 6) defaults to
    :data:`QUANSER_QI`, ``R`` (2, 2) to the identity; ``params`` to Table 1.

    Raises:
      ValueError: on weights of the wrong shape, not finite, ``Qi`` not positive
        semi-definite or ``R`` not positive definite, or a CARE without a
        stabilising solution.
    """
    params = PlantParams() if params is None else params
    Qi, R = _weights(Qi, R)
    A, B, _ = linearize(params, theta)
    A_a, B_a = augment(A, B)
    K_a = np.linalg.solve(R, B_a.T @ care(A_a, B_a, Qi, R))
    return K_a[:, :4], K_a[:, 4:]


def _cosh_sinhc(z: Any):
    """``(cosh(sqrt z), sinh(sqrt z) / sqrt z)`` for real ``z`` of either sign, smooth at 0.

    For ``z < 0`` these are ``cos(sqrt -z)`` and ``sin(sqrt -z) / sqrt -z``; near
    0 a Taylor series (error below 1e-16 for ``|z| < 1e-2``) avoids 0/0 in value
    and gradient (the other branch sees a safe argument).
    """
    small = jnp.abs(z) < 1e-2
    zs = jnp.where(small, 1.0, z)
    r = jnp.sqrt(jnp.abs(zs))
    c_big = jnp.where(zs > 0, jnp.cosh(r), jnp.cos(r))
    s_big = jnp.where(zs > 0, jnp.sinh(r), jnp.sin(r)) / r
    c_ser = 1 + z / 2 * (1 + z / 12 * (1 + z / 30 * (1 + z / 56)))
    s_ser = 1 + z / 6 * (1 + z / 20 * (1 + z / 42 * (1 + z / 72)))
    return jnp.where(small, c_ser, c_big), jnp.where(small, s_ser, s_big)


def filter_matrix(omega: Any, zeta: Any, period: float):
    """``Phi = exp(A_f T)`` of the low-pass ``w^2 / (s^2 + 2 zeta w s + w^2)``, in closed form.

    With the state ``(r, r_dot)``, ``A_f = [[0, 1], [-w^2, -2 zeta w]]`` splits as
    ``-a I + N`` with ``a = zeta w`` and ``N^2 = (a^2 - w^2) I``, so
    ``exp(A_f T) = exp(-a T) (c I + s N)``, ``c = cosh(sqrt(b) T)``,
    ``s = sinh(sqrt(b) T) / sqrt(b)``, ``b = w^2 (zeta^2 - 1)`` -- valid under-,
    critically and over-damped, and differentiable in ``omega`` and ``zeta``.

    Args:
      omega: natural frequency [rad/s], any shape.
      zeta: damping ratio, broadcastable to ``omega``.
      period: the sample period ``T`` [s].

    Returns:
      ``((Phi_00, Phi_01), (Phi_10, Phi_11))``, each of the broadcast shape.
    """
    a = zeta * omega
    c, s = _cosh_sinhc(omega ** 2 * (zeta ** 2 - 1) * period ** 2)
    s = s * period
    decay = jnp.exp(-a * period)
    return ((decay * (c + s * a), decay * s),
            (-decay * s * omega ** 2, decay * (c - s * a)))


def rate_update(y_prev: Any, y: Any, rate: Any, rate_dot: Any, omega: Any, zeta: Any,
                period: float):
    """One step of the rate estimator: backward difference, then the exact low-pass.

    ``u = (y - y_prev) / T`` is held over the last period and the filter state
    ``f = (rate, rate_dot)`` integrated exactly across it:
    ``f_new = (u, 0) + Phi (f - (u, 0))``, so a constant ``u`` is a fixed point.

    Args:
      y_prev, y: the previous and the current reading [rad], shape (...).
      rate, rate_dot: the filter state, shape (...).
      omega, zeta: the low-pass's natural frequency [rad/s] and damping,
        broadcastable to ``y``.
      period: ``T`` [s].

    Returns:
      ``(rate_new, rate_dot_new)``.
    """
    (p00, p01), (p10, p11) = filter_matrix(omega, zeta, period)
    u = (y - y_prev) / period
    d0, d1 = rate - u, rate_dot
    return u + p00 * d0 + p01 * d1, p10 * d0 + p11 * d1


class LQRI(NamedTuple):
    """The lab's LQR+I as a stateful control law (module docstring); build it with :func:`lqr_i`.

    Every field is a float array, traced by jit (a new value does not recompile).
    """

    K: Any        # (2, 4) state-feedback gain on dx [V/rad, V s/rad]
    K_i: Any      # (2, 2) gain on the error integrals [V/(rad s)]
    omega: Any    # (2,) natural frequency of each rate filter [rad/s]
    zeta: Any     # (2,) damping ratio of each rate filter
    i_limit: Any  # (2,) limit of each channel's integral term [V]

    def init(self, y: Any, ref: Any, params: PlantParams, config: SimConfig) -> LQRIState:
        """The state before the first control instant: the filter at rest on ``y``.

        Args:
          y: the first reading (theta, alpha) [rad], (2, ...).
          ref, params: unused (the protocol's signature).
          config: must have ``control="sampled"``.

        Returns:
          :class:`LQRIState` with ``y_prev = y``, zero rates and zero integral terms,
          so the first step sees a zero difference.
        """
        del ref, params
        require_sampled(config, "the LQR+I law")
        y = jnp.asarray(y)
        zero = jnp.zeros_like(y)
        return LQRIState(y, zero, zero, zero)

    def step(self, state: LQRIState, y: Any, x_hat: Any, ref: Any, gains: Any,
             params: PlantParams, config: SimConfig):
        """One control instant: rates, feedback, command, then the integrator update.

        Args:
          state: :class:`LQRIState` from :meth:`init` or the previous step.
          y: the reading (theta, alpha) [rad], (2, ...).
          x_hat, gains: unused (the lab controller has no observer, so
            ``SimConfig.angles`` does not apply either).
          ref: ``(r, r_dot, r_ddot)``, each (2,) or (2, ...).
          params: the model for the feedforward.
          config: its ``control_period`` is ``T``; its ``v_limits`` gate the integrators.

        Returns:
          ``(V, dx, new_state)``: commanded voltages (2, ...), the feedback error
          ``(e_theta, e_theta_dot, e_alpha, e_alpha_dot)`` (4, ...) with the
          filtered rates, and the next :class:`LQRIState`.
        """
        del x_hat, gains
        T = config.control_period
        y = jnp.asarray(y)
        ref_ang, ref_vel, _ = ref
        rates = [rate_update(state.y_prev[j], y[j], state.rate[j], state.rate_dot[j],
                             self.omega[j], self.zeta[j], T) for j in range(2)]
        e = [y[0] - ref_ang[0], y[1] - ref_ang[1]]
        dx = jnp.stack([e[0], rates[0][0] - ref_vel[0], e[1], rates[1][0] - ref_vel[1]])
        ff = _feedforward(ref, params)
        w = state.integral
        K, K_i = self.K, self.K_i
        # Per component (not ff - K @ dx) so that trailing batch axes on the state,
        # the gains or the reference broadcast.
        V = jnp.stack([ff[j] - sum(K[j, i] * dx[i] for i in range(4)) + w[j]
                       for j in range(2)])
        w_new = []
        limits = config.v_limits
        for j in range(2):
            dw = -T * (K_i[j, 0] * e[0] + K_i[j, 1] * e[1])
            wj = jnp.clip(w[j] + dw, -self.i_limit[j], self.i_limit[j])
            if limits is not None:
                # Conditional integration on the amplifier too: no winding up while
                # the channel is pinned at its limit in the same direction.
                pinned = ((V[j] > limits[j]) & (dw > 0)) | ((V[j] < -limits[j]) & (dw < 0))
                wj = jnp.where(pinned, w[j], wj)
            w_new.append(wj)
        shape = jnp.broadcast_shapes(y.shape, V.shape)
        new = LQRIState(y, jnp.stack([rates[0][0], rates[1][0]]),
                        jnp.stack([rates[0][1], rates[1][1]]), jnp.stack(w_new))
        new = LQRIState(*(jnp.broadcast_to(v, shape) for v in new))
        return V, dx, new


def _pair(name: str, value: Any, *, positive: bool) -> np.ndarray:
    c = concrete(value)
    if c is None or c.shape not in ((), (2,)):
        raise ValueError(f"LQR+I {name} must be a number or a pair (pitch, yaw), got {value!r}")
    c = np.broadcast_to(c, (2,)).astype(np.float64)
    if not np.all(np.isfinite(c)) or np.any(c <= 0 if positive else c < 0):
        raise ValueError(f"LQR+I {name} must be finite and {'> 0' if positive else '>= 0'}, "
                         f"got {c.tolist()}")
    return c


def lqr_i(params: PlantParams | None = None, theta: float = 0.0, Qi: Any = None, R: Any = None,
          cutoff_hz: Any = 20.0, zeta: Any = 0.85, i_limit: Any = 5.0) -> LQRI:
    """The lab's LQR+I as a ``controller`` for :func:`heli_jax.simulate` (sampled loop only).

    ::

        cfg = hj.SimConfig(control="sampled", v_max=(24., 15.), encoder_step=(...))
        traj = hj.simulate(gains, ref, x0, params=p, config=cfg, controller=lqr_i(p))

    Args:
      params: plant model for the design and the feedforward (Table 1 by default;
        pass the rig's, e.g. the Quanser 2-DOF values).
      theta: linearisation pitch [rad] (yaw does not enter the model).
      Qi, R: weights, (6, 6) in the order (theta, theta_dot, alpha, alpha_dot,
        xi_theta, xi_alpha) and (2, 2); :data:`QUANSER_QI` and the identity by default.
      cutoff_hz: natural frequency of the rate filters [Hz], scalar or (pitch, yaw).
      zeta: their damping ratio, scalar or pair, > 0.
      i_limit: limit of each channel's integral term [V], scalar or pair, >= 0.

    Raises:
      ValueError: naming the argument that is invalid (see also :func:`lqr_i_gain`).
    """
    omega = 2 * np.pi * _pair("cutoff_hz", cutoff_hz, positive=True)
    z = _pair("zeta", zeta, positive=True)
    lim = _pair("i_limit", i_limit, positive=False)
    K, K_i = lqr_i_gain(params, theta, Qi, R)
    f = jnp.result_type(float)
    return LQRI(*(jnp.asarray(v, f) for v in (K, K_i, omega, z, lim)))
