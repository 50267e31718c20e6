"""A controller-independent lower bound on the ISE of the voltage-limited start on a rig.

On a rig the start is voltage-limited: from rest on the lower stop, no
controller can move the beam faster than the amplifiers, gravity, damping and
the worst disturbance allow. This module turns that into a number that every
controller's ISE must exceed, so that a table can say how close each one comes.

**Derivation (per channel).** Write eq. (4) for the pitch rate ``w = theta_dot``
(``a1 = J_p + m l_cm^2``, ``ml2 = m l_cm^2``)::

    w' = -c w + u,   c = D_p / a1,
    u  = (K_pp V_p + K_py V_y - m g l_cm cos(theta)
          - (ml2 / 2) alpha_dot^2 sin(2 theta)) / a1 + d_2.

Under the hypotheses (H): ``|V_p| <= v_p``, ``|V_y| <= v_y``, ``|d| <= d_bar``,
``theta`` inside the rig's pitch range ``[low, high]``, and ``|alpha_dot| <= Omega``,
``|theta_dot| <= W`` over the window, the push is bounded on both sides,
``-U_dn <= u <= U_up`` with::

    U_up = (K_pp v_p + |K_py| v_y - m g l_cm min cos + (ml2 / 2) Omega^2 s2) / a1 + d_bar,
    U_dn = (K_pp v_p + |K_py| v_y + m g l_cm max cos + (ml2 / 2) Omega^2 s2) / a1 + d_bar,

``min cos``/``max cos`` over the range and ``s2 = max |sin 2 theta|`` there. The
yaw rate ``w = alpha_dot`` obeys ``w' = -c(t) w + u`` with
``b1 = J_y + ml2 cos^2 theta`` in ``[b_lo, b_hi]`` over the range, so
``c(t) = D_y / b1`` lies in ``[D_y / b_hi, D_y / b_lo]`` and
``|u| <= (|K_yp| v_p + |K_yy| v_y + ml2 s2 Omega W) / b_lo + d_bar`` (the
Coriolis term ``2 ml2 sin cos alpha_dot theta_dot`` is the ``Omega W`` part).

*Comparison.* With ``c(t)`` in ``[c_min, c_max]`` and ``u <= U``, the rate
satisfies ``w' <= U - phi(w)``, ``phi(w) = c_min w`` for ``w >= 0`` and
``c_max w`` for ``w < 0`` (damping slows a forward motion by at least
``c_min``, a backward one by at most ``c_max``). ``phi`` is Lipschitz, so by the
comparison lemma ``w(t) <= z(t)``, the solution of ``z' = U - phi(z)``,
``z(0) = w(0)``: a bang-bang push at the full limit. In closed form
(:func:`rate_envelope`), ``z = U/c + (z_0 - U/c) exp(-c t)`` piecewise, with
``c = c_max`` while ``z < 0`` and ``c_min`` after. Integrating,
``y(t) <= y(0) + P(t)``, ``P = int_0^t z``, so the tracking error
``e = y - r`` obeys ``e(t) <= b_up(t) = y(0) + P_up(t) - r(t)`` and, the same
argument for ``-w``, ``e(t) >= b_dn(t) = y(0) - P_dn(t) - r(t)``. Where
``b_up < 0`` the error is at least ``|b_up|`` below zero, where ``b_dn > 0`` at
least ``b_dn`` above, hence (:func:`channel_bound`)::

    int_0^t_w e^2 dt >= int_0^t_w min(b_up, 0)^2 + max(b_dn, 0)^2 dt.

The reference enters exactly (no bound on ``r''`` is needed). The sum over
the two channels bounds the ISE over ``[0, t_w]``, hence the whole horizon's.

*The hypotheses.* The limits and ``d_bar`` hold by construction of the loop;
a run that leaves the pitch range is a failure (counted apart, and not
covered); ``W`` and ``Omega`` are taken as the largest ``|theta_dot|`` and
``|alpha_dot|`` over the window in *every* run of the table (with a 1 % margin
for the saved grid), so the one bound holds for each of those runs. With
``D_p = 0``, constant ``r`` and ``w(0) = 0``, the bound is the closed form
``(8/15) E^2 sqrt(2 E / U)`` for an initial error ``E`` (the test checks it).

**The voltage of exact tracking** (:func:`tracking_voltage`). Along the
reference itself, eq. (4) solved for ``V`` (the inverse of :func:`heli_jax.model.plant.
solve_voltages`, no disturbance) is the voltage that tracking it exactly takes.
From the end of the window on, every controller that tracks to within its
encoders pays about this much; the RMS it leaves of a voltage budget is what
the start from the stop may spend. It is a reference point, not a bound: a
controller that lags the reference (the LQR+I) or gives up on rejecting the
disturbance spends less after the window and more error.

*Numerics.* ``P`` is in closed form; the last integral is a trapezoidal sum on
a grid of ``h`` = 0.1 ms, whose error (``O(h^2)``) is below 1e-6 relative.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Push", "push_bounds", "rate_envelope", "channel_bound", "ise_lower_bound",
           "tracking_voltage", "WINDOW"]

WINDOW = 2.0  # [s] the transient window: the tables' RMS error starts where it ends


class Push(NamedTuple):
    """Bounds of one channel's rate equation ``w' = -c(t) w + u``."""

    up: float     # U_up: u <= up [rad/s^2]
    down: float   # U_dn: u >= -down [rad/s^2]
    c_min: float  # damping rate c(t) >= c_min [1/s]
    c_max: float  # damping rate c(t) <= c_max [1/s]


def _range_extrema(low: float, high: float) -> tuple[float, float, float, float]:
    """``(min cos, max cos, min cos^2, max |sin 2 theta|)`` over ``[low, high]``."""
    grid = np.linspace(low, high, 20001)
    # the extrema of cos and sin 2 theta lie at the ends or at their stationary points
    extra = [v for v in (0.0, math.pi / 4, -math.pi / 4) if low <= v <= high]
    th = np.concatenate([grid, extra])
    c = np.cos(th)
    s2 = float(np.abs(np.sin(2 * th)).max())
    return float(c.min()), float(c.max()), float((c ** 2).min()), s2


def push_bounds(params: Any, v_limits: tuple, d_bar: float, pitch_range: tuple,
                W: float, Omega: float) -> tuple[Push, Push]:
    """``(pitch, yaw)`` :class:`Push` bounds under the hypotheses (H) of the module docstring.

    Args:
      params: the rig's :class:`heli_jax.PlantParams` (the true plant).
      v_limits: ``(v_p, v_y)`` [V].
      d_bar: disturbance bound [rad/s^2].
      pitch_range: ``(low, high)`` [rad].
      W, Omega: bounds of ``|theta_dot|`` and ``|alpha_dot|`` over the window [rad/s].
    """
    if v_limits is None or pitch_range is None:
        raise ValueError("the ISE lower bound needs voltage limits and a pitch range")
    p = params
    v_p, v_y = (float(v) for v in v_limits)
    cmin, cmax, c2min, s2 = _range_extrema(*pitch_range)
    ml2 = p.m * p.l_cm ** 2
    a1 = p.J_p + ml2
    mgl = p.m * p.g * p.l_cm
    thrust = p.K_pp * v_p + abs(p.K_py) * v_y
    centrifugal = 0.5 * ml2 * Omega ** 2 * s2
    pitch = Push(up=(thrust - mgl * cmin + centrifugal) / a1 + d_bar,
                 down=(thrust + mgl * cmax + centrifugal) / a1 + d_bar,
                 c_min=p.D_p / a1, c_max=p.D_p / a1)
    b_lo, b_hi = p.J_y + ml2 * c2min, p.J_y + ml2
    u = (abs(p.K_yp) * v_p + abs(p.K_yy) * v_y + ml2 * s2 * Omega * W) / b_lo + d_bar
    yaw = Push(up=u, down=u, c_min=p.D_y / b_hi, c_max=p.D_y / b_lo)
    return pitch, yaw


def _phase(t: Any, z0: Any, U: float, c: float):
    """``z(t) = U/c + (z0 - U/c) e^{-ct}`` and ``int_0^t z`` (``c = 0``: ``z0 + U t``)."""
    if c <= 0:
        return z0 + U * t, z0 * t + 0.5 * U * t ** 2
    zs = U / c
    decay = np.exp(-c * t)
    return zs + (z0 - zs) * decay, zs * t + (z0 - zs) * (1 - decay) / c


def rate_envelope(t: Any, w0: Any, U: float, c_min: float, c_max: float):
    """The comparison solution ``z`` of ``z' = U - phi(z)``, ``z(0) = w0``, and ``P = int z``.

    Args:
      t: (n,) times >= 0 [s].
      w0: (B,) initial rates [rad/s].
      U: the push bound (>= 0) [rad/s^2].
      c_min, c_max: damping rates, ``0 <= c_min <= c_max`` [1/s].

    Returns:
      ``(z, P)``, each (B, n).
    """
    if U < 0 or not 0 <= c_min <= c_max:
        raise ValueError(f"need U >= 0 and 0 <= c_min <= c_max, got {U}, {c_min}, {c_max}")
    t = np.asarray(t, float)[None, :]
    w0 = np.asarray(w0, float)[:, None]
    z_f, P_f = _phase(t, w0, U, c_min)             # w0 >= 0: forward all along
    # w0 < 0: damped by c_max until z reaches 0 at t0, then forward from 0 with c_min
    neg = w0 < 0
    if c_max > 0:
        t0 = np.where(neg, np.log1p(-np.minimum(w0, 0) * c_max / max(U, 1e-300)) / c_max, 0.0)
    else:
        t0 = np.where(neg, -np.minimum(w0, 0) / max(U, 1e-300), 0.0)
    z1, P1 = _phase(t, w0, U, c_max)
    z2, P2 = _phase(np.maximum(t - t0, 0), 0.0, U, c_min)
    _, P10 = _phase(t0, w0, U, c_max)
    before = t < t0
    z_n = np.where(before, z1, z2)
    P_n = np.where(before, P1, P10 + P2)
    return np.where(neg, z_n, z_f), np.where(neg, P_n, P_f)


def channel_bound(t: Any, y0: Any, w0: Any, r: Any, push: Push) -> np.ndarray:
    """``int min(b_up, 0)^2 + max(b_dn, 0)^2 dt`` over ``t`` (trapezoidal), per sample.

    Args:
      t: (n,) grid from 0 [s].
      y0, w0: (B,) initial angle [rad] and rate [rad/s].
      r: (n,) the reference angle on the grid [rad].
      push: the channel's :class:`Push`.

    Returns:
      (B,) lower bounds of ``int e^2 dt`` over the grid [rad^2 s].
    """
    y0 = np.asarray(y0, float)[:, None]
    r = np.asarray(r, float)[None, :]
    _, P_up = rate_envelope(t, w0, push.up, push.c_min, push.c_max)
    _, P_dn = rate_envelope(t, -np.asarray(w0, float), push.down, push.c_min, push.c_max)
    b_up = y0 + P_up - r
    b_dn = y0 - P_dn - r
    f = np.minimum(b_up, 0.0) ** 2 + np.maximum(b_dn, 0.0) ** 2
    return np.trapezoid(f, t, axis=-1)


def ise_lower_bound(x0: Any, reference: Any, params: Any, v_limits: tuple, d_bar: float,
                    pitch_range: tuple, W: float, Omega: float, window: float = WINDOW,
                    h: float = 1e-4) -> dict:
    """The lower bound on ``int_0^window |e|^2 dt`` for each initial state.

    Args:
      x0: (B, 4) initial plant states.
      reference: a :mod:`heli_jax.sim.references` object (``r(t)`` for t of shape (n, 1)).
      params, v_limits, d_bar, pitch_range, W, Omega: as :func:`push_bounds`.
      window: the transient window [s].
      h: quadrature step [s].

    Returns:
      ``{"per_channel": (B, 2), "total": (B,), "push": {"pitch": Push, "yaw": Push}}``.
    """
    x0 = np.asarray(x0, float)
    n = int(round(window / h))
    t = np.linspace(0.0, window, n + 1)
    r = np.asarray(reference(t[:, None])[0], float)            # (n, 2)
    pitch, yaw = push_bounds(params, v_limits, d_bar, pitch_range, W, Omega)
    per = np.stack([channel_bound(t, x0[:, 0], x0[:, 1], r[:, 0], pitch),
                    channel_bound(t, x0[:, 2], x0[:, 3], r[:, 1], yaw)], axis=-1)
    return {"per_channel": per, "total": per.sum(axis=-1),
            "push": {"pitch": pitch._asdict(), "yaw": yaw._asdict()}}


def tracking_voltage(reference: Any, params: Any, t_start: float, t_final: float,
                     h: float = 1e-3) -> dict:
    """The voltage of exact, disturbance-free tracking of ``reference`` over ``[t_start, t_final]``.

    Args:
      reference: a :mod:`heli_jax.sim.references` object (``(r, r', r'')``, each (n, 2), for t
        of shape (n, 1)).
      params: the rig's :class:`heli_jax.PlantParams`.
      t_start, t_final: the interval [s].
      h: grid step of the left-point sums [s] (the loop's ``dt``).

    Returns:
      ``{"v_rms": [pitch, yaw] RMS [V], "energy": int V_p^2 + V_y^2 dt [V^2 s],
      "rms_voltage": the project's RMS |V| over the interval [V]}``.
    """
    from heli_jax.evaluation import metrics as hm
    from heli_jax.model.plant import drift, solve_voltages
    t = np.arange(t_start, t_final - 0.5 * h, h)
    r, rd, rdd = (np.asarray(a, float).T for a in reference(t[:, None]))    # (2, n) each
    f2, f4, b1 = drift(np.sin(r[0]), np.cos(r[0]), rd[0], rd[1], params)
    V = np.asarray(solve_voltages(rdd[0] - f2, rdd[1] - f4, b1, params), float)   # (2, n)
    energy = float(np.sum(V ** 2) * h)
    return {"v_rms": np.sqrt(np.mean(V ** 2, axis=1)).tolist(), "energy": energy,
            "rms_voltage": float(hm.rms_voltage(energy, t_final - t_start))}
