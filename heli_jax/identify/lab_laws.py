"""The lab's PD and PID laws as the Quanser Aero's closed-loop logs show them.

Each closed-loop run (``nominal_pd/``, ``nominal_pid/``: :mod:`heli_jax.identify.aero_data`)
logs the commanded voltages ``V`` (``real_control.mat``, before the ±24 V amplifier),
the angles and rates the controller saw (``measurements.mat``) and the reference
(``reference.mat``). :func:`fit_law` estimates the linear law of
:mod:`heli_jax.laws.pid`,

    V_j = c_j + K[j] . (e_theta, theta_dot, e_alpha, alpha_dot) + K_i[j] . (xi_theta, xi_alpha),

by ordinary least squares per channel, over the samples from the instant the reference
steps (the controller commands 0 V before it), with ``e = y - r`` and ``xi`` the
rectangle-rule integral of ``e`` from that instant (``K_i`` only for a PID law). The
fit quality is ``R^2 = 1 - var(residual) / var(V)`` per channel, on the same samples.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..laws.pid import LabPID, lab_pid
from .log_mat import load_matrix

__all__ = ["LawFit", "read_closed_loop", "fit_law", "law_of"]


class LawFit(NamedTuple):
    """A law estimated from one log (module docstring)."""

    K: np.ndarray        # (2, 4) [V/rad, V s/rad]
    K_i: np.ndarray      # (2, 2) [V/(rad s)], zeros for a PD law
    offset: np.ndarray   # (2,) [V]
    t_on: float          # the reference's step [s]
    r2: np.ndarray       # (2,) R^2 of each channel (pitch rotor, yaw rotor)
    rms: np.ndarray      # (2,) RMS residual of each channel [V]
    n: int               # samples fitted


def read_closed_loop(folder: Any) -> dict:
    """``{"t", "y", "rates", "V", "ref"}`` of a closed-loop run folder (each (n,) or (n, 2))."""
    folder = Path(folder)
    m = load_matrix(folder / "measurements.mat")
    v = load_matrix(folder / "real_control.mat")
    r = load_matrix(folder / "reference.mat")
    n = min(m.shape[1], v.shape[1], r.shape[1])
    return {"t": m[0, :n], "y": m[1:3, :n].T, "rates": m[3:5, :n].T, "V": v[1:3, :n].T,
            "ref": r[1:3, :n].T}


def fit_law(log: dict, integral: bool) -> LawFit:
    """The least-squares law of ``log`` (:func:`read_closed_loop`); ``integral``: PID."""
    t, y, rates, V, ref = (np.asarray(log[k], float) for k in ("t", "y", "rates", "V", "ref"))
    moved = np.flatnonzero(np.any(ref != ref[0], axis=1))
    if moved.size == 0:
        raise ValueError("the reference never steps: no instant the law switches on")
    k0 = int(moved[0])
    dt = float(np.median(np.diff(t)))
    e = y - ref
    cols = [e[:, 0], rates[:, 0], e[:, 1], rates[:, 1]]
    if integral:
        xi = np.cumsum(np.where(np.arange(len(t))[:, None] >= k0, e, 0.0), axis=0) * dt
        xi = np.concatenate([np.zeros((1, 2)), xi[:-1]])    # the integral before sample k
        cols += [xi[:, 0], xi[:, 1]]
    X = np.column_stack(cols + [np.ones(len(t))])[k0:]
    coef, r2, rms = [], [], []
    for j in range(2):
        c, *_ = np.linalg.lstsq(X, V[k0:, j], rcond=None)
        res = V[k0:, j] - X @ c
        coef.append(c)
        r2.append(1.0 - float(res.var() / V[k0:, j].var()))
        rms.append(float(np.sqrt(np.mean(res ** 2))))
    coef = np.array(coef)
    K_i = coef[:, 4:6] if integral else np.zeros((2, 2))
    return LawFit(coef[:, :4], K_i, coef[:, -1], float(t[k0] - t[0]), np.array(r2),
                  np.array(rms), len(X))


def law_of(fit: LawFit, **filter_kw: Any) -> LabPID:
    """The :class:`~heli_jax.laws.pid.LabPID` of ``fit`` (``filter_kw``: ``cutoff_hz``,
    ``zeta`` of its rate filter)."""
    return lab_pid(fit.K, fit.K_i, fit.offset, fit.t_on, **filter_kw)
