"""The closed loop written again in NumPy: the benchmark's baseline and the tests' oracle.

An independent re-implementation from the paper's equations (only the Table 1
values and the gains are shared with heli_jax): plant eqs. (1)-(4), TSC eqs.
(5)-(13)/(32) with sat, NSO eq. (25), sinusoidal reference, disturbance held
over each step, RK4 with the control law evaluated at every stage. It is
vectorised over a trailing batch axis, with the savings a careful NumPy author
would make (sin/cos once per stage, one log per power law), so the speed
comparison is fair to NumPy; ``tests/test_numpy_reference.py`` checks
:func:`heli_jax.simulate` and :func:`heli_jax.sim.rollout` against it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .workload import disturbance_table

__all__ = ["NumpyClosedLoop", "numpy_loop"]


class NumpyClosedLoop:
    """The closed loop in NumPy, batch-last, for the default :class:`heli_jax.SimConfig` modes.

    Args:
      gains: dict of arrays ``T`` (4,), ``kappa`` (2,), ``l`` (2,), ``D`` (2,).
      params: a :class:`heli_jax.PlantParams` (read as floats).
      config: a :class:`heli_jax.SimConfig` with RK4, continuous control,
        measured angles and no saturation; its ``dt``, ``p``, ``q``, ``eps_c``
        and ``eps_o`` are used.
      reference: dict of (2,) arrays ``amplitude``, ``omega``, ``phase``, ``offset``.
      knots: (n_knots, 2) disturbance values, each held ``hold_steps`` steps.
      dtype: the floating dtype of the run.
    """

    def __init__(self, gains: dict, params: Any, config: Any, reference: dict,
                 knots: np.ndarray, hold_steps: int, dtype: Any = np.float64):
        if (config.integrator != "rk4" or config.control != "continuous"
                or config.angles != "measured" or config.v_max is not None
                or config.metric_start != 0):
            raise ValueError("NumpyClosedLoop implements the default config only (rk4, "
                             "continuous, measured angles, no saturation, metric_start 0)")
        self.dtype = np.dtype(dtype)
        f = lambda v: np.asarray(v, self.dtype)  # noqa: E731
        self.T, self.kappa, self.l, self.D = (f(gains[k]) for k in ("T", "kappa", "l", "D"))
        p = params
        self.ml2 = float(p.m * p.l_cm ** 2)
        self.a1 = float(p.J_p + self.ml2)
        self.mgl = float(p.m * p.g * p.l_cm)
        self.p = p
        self.det = float(p.K_pp * p.K_yy - p.K_py * p.K_yp)
        self.r = config.q / config.p
        self.eps_c, self.eps_o, self.dt = config.eps_c, config.eps_o, config.dt
        self.ref = {k: f(v)[:, None] for k, v in reference.items()}
        self.knots = f(knots)
        self.hold = hold_steps
        self.floor = 1e-12  # |psi/T| floor, as in heli_jax (W' is infinite at 0)

    def _power_law(self, psi, T, with_derivative):
        a = np.maximum(np.abs(psi) / T, self.floor)
        la = np.log(a)
        w = -np.sign(psi) * np.exp(self.r * la)
        if not with_derivative:
            return w, None
        return w, -(self.r / T) * np.exp((self.r - 1.0) * la)

    def _drift(self, s, c, dth, dal):
        sc = s * c
        b1 = self.p.J_y + self.ml2 * c * c
        f2 = (-self.mgl * c - self.p.D_p * dth - self.ml2 * dal * dal * sc) / self.a1
        f4 = (-self.p.D_y * dal + 2.0 * self.ml2 * dal * dth * sc) / b1
        return f2, f4, b1

    def reference(self, t):
        """(r, r_dot, r_ddot), each (2, 1): offset + A sin(omega t + phase)."""
        arg = self.ref["omega"] * t + self.ref["phase"]
        s, c = np.sin(arg), np.cos(arg)
        A, w = self.ref["amplitude"], self.ref["omega"]
        return self.ref["offset"] + A * s, A * w * c, -A * w * w * s

    def vector_field(self, t, x, xh, d):
        """``(x_dot, xh_dot, V, psi, r)`` for state ``x``, estimate ``xh`` (4, B)."""
        r, rd, rdd = self.reference(t)
        th, al = x[0], x[2]
        dth, dal = xh[1], xh[3]
        T = self.T
        psi1, psi3 = th - r[0], al - r[1]
        w1, dw1 = self._power_law(psi1, T[0], True)
        w3, dw3 = self._power_law(psi3, T[2], True)
        psi2 = dth - (w1 + rd[0])
        psi4 = dal - (w3 + rd[1])
        w2, _ = self._power_law(psi2, T[1], False)
        w4, _ = self._power_law(psi4, T[3], False)
        s, c = np.sin(th), np.cos(th)
        f2, f4, b1 = self._drift(s, c, dth, dal)
        u2 = (w2 - f2 + dw1 * (dth - rd[0]) + rdd[0] - psi1
              - self.D[0] * np.clip(psi2 / self.eps_c, -1.0, 1.0))
        u4 = (w4 - f4 + dw3 * (dal - rd[1]) + rdd[1] - psi3
              - self.D[1] * np.clip(psi4 / self.eps_c, -1.0, 1.0))
        p = self.p
        r1, r2 = self.a1 * u2, b1 * u4
        Vp = (p.K_yy * r1 - p.K_py * r2) / self.det
        Vy = (p.K_pp * r2 - p.K_yp * r1) / self.det
        # plant at the true state (theta's sin/cos are the controller's)
        g2, g4, b1x = self._drift(s, c, x[1], x[3])
        x_dot = np.stack([x[1], g2 + (p.K_pp * Vp + p.K_py * Vy) / self.a1 + d[0],
                          x[3], g4 + (p.K_yp * Vp + p.K_yy * Vy) / b1x + d[1]])
        # observer at the estimate
        s1 = self.kappa[0] * np.clip((th - xh[0]) / self.eps_o, -1.0, 1.0)
        s3 = self.kappa[1] * np.clip((al - xh[2]) / self.eps_o, -1.0, 1.0)
        h2, h4, b1h = self._drift(np.sin(xh[0]), np.cos(xh[0]), xh[1], xh[3])
        xh_dot = np.stack([xh[1] + s1,
                           h2 + (p.K_pp * Vp + p.K_py * Vy) / self.a1 + self.l[0] * s1,
                           xh[3] + s3,
                           h4 + (p.K_yp * Vp + p.K_yy * Vy) / b1h + self.l[1] * s3])
        return x_dot, xh_dot, np.stack([Vp, Vy]), np.stack([psi1, psi2, psi3, psi4]), r

    def disturbance(self, k: int):
        return self.knots[min(k // self.hold, self.knots.shape[0] - 1)][:, None]

    def run(self, x0: np.ndarray, xh0: np.ndarray, n_steps: int,
            save_every: int | None = None) -> dict:
        """RK4 over ``n_steps`` from ``x0``, ``xh0`` (4, B).

        Returns:
          dict with the final ``x``, ``x_hat`` (4, B), the online metrics ``ise``
          and ``effort`` (B,) (left Riemann sums), and, with ``save_every``, the
          plant states ``xs`` (n_steps / save_every + 1, 4, B) at every
          ``save_every``-th step, the initial one first.
        """
        x = np.asarray(x0, self.dtype)
        xh = np.asarray(xh0, self.dtype)
        dt = self.dt
        batch = x.shape[1:]
        ise, effort = np.zeros(batch, self.dtype), np.zeros(batch, self.dtype)
        xs = [x]
        for k in range(n_steps):
            t = k * dt
            d = self.disturbance(k)
            k1x, k1h, V, _, r = self.vector_field(t, x, xh, d)
            ise += dt * ((x[0] - r[0]) ** 2 + (x[2] - r[1]) ** 2)
            effort += dt * (V[0] ** 2 + V[1] ** 2)
            k2x, k2h, *_ = self.vector_field(t + 0.5 * dt, x + 0.5 * dt * k1x,
                                             xh + 0.5 * dt * k1h, d)
            k3x, k3h, *_ = self.vector_field(t + 0.5 * dt, x + 0.5 * dt * k2x,
                                             xh + 0.5 * dt * k2h, d)
            k4x, k4h, *_ = self.vector_field(t + dt, x + dt * k3x, xh + dt * k3h, d)
            x = x + (dt / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            xh = xh + (dt / 6.0) * (k1h + 2.0 * k2h + 2.0 * k3h + k4h)
            if save_every and (k + 1) % save_every == 0:
                xs.append(x)
        out = dict(x=x, x_hat=xh, ise=ise, effort=effort)
        if save_every:
            out["xs"] = np.stack(xs)
        return out


def numpy_loop(w: dict, dtype: Any) -> NumpyClosedLoop:
    """A :class:`NumpyClosedLoop` for the workload ``w`` (:func:`.workload.workload`)."""
    knots, hold = disturbance_table(w)
    g = {k: np.asarray(v) for k, v in w["gains"]._asdict().items()}
    ref = {k: np.asarray(getattr(w["reference"], k))
           for k in ("amplitude", "omega", "phase", "offset")}
    return NumpyClosedLoop(g, w["params"], w["config"], ref, knots, hold, dtype)
