"""Changed Quanser Aero rigs, derived physically from an identified plant, and their logs.

The identified plant (:mod:`heli_jax.identify.aero_fit`) is per unit inertia: every
coefficient of the pitch row is a torque divided by the pitch inertia ``J_p``, every
coefficient of the yaw row one divided by the yaw inertia ``J_y``. A change of the rig
is stated in SI units and mapped through the inertias of the Aero's user manual,
:data:`J_P` = 0.0219 and :data:`J_Y` = 0.022 kg m^2.

:func:`added_mass` -- a point mass ``m`` on the beam, ``d`` from the pivot on the main
(pitch) rotor's side, level with the beam's axis:

* the pitch inertia grows by ``m d^2``, the yaw inertia by ``m (d cos theta_0)^2``
  (the mass's distance from the yaw axis at the pitch ``theta_0`` where the
  step's logs spend most of their time; the plant's ``J_y`` is constant);
* every pitch-row coefficient (``D_p, K_pp, K_py, k_sin, k_cos, o_p, c_p, s_p, r_pp,
  r_py``) is scaled by ``J_p / (J_p + m d^2)``, every yaw-row one (``D_y, K_yp, K_yy,
  o_y, c_y, s_y, r_yp, r_yy``) by ``J_y / (J_y + m d^2 cos^2 theta_0)``;
* its weight adds the pitch torque ``-m g d cos(theta)``: the ``gravity`` term's
  ``k_cos`` grows by ``m g d / (J_p + m d^2)`` (a raised main rotor carries it up).

:func:`added_friction` -- a brake on an axis: Coulomb ``c`` [N m] and viscous ``b``
[N m s/rad] friction, added to ``c_y``, ``D_y`` (or ``c_p``, ``D_p``) divided by the
axis's inertia. The rotor lags and every other coefficient are kept.

:func:`simulate_log` runs a changed plant in the rig's sampled loop under a law of
:mod:`heli_jax.laws.pid`: the plant integrated by RK4 at a quarter of the loop's
period, the law at 500 Hz from encoder readings of 2048 / 4096 counts with Gaussian
noise before the quantiser, the voltages held and clipped to ±24 V. It returns the
log as the lab writes it (the readings, the rates the law used, the voltage)
and :func:`run_of` the :class:`~heli_jax.identify.aero_fit.AeroRun` the fit reads.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from ..model.aero import AeroPlant
from .aero_fit import V_MAX, AeroRun

__all__ = ["J_P", "J_Y", "G", "ENCODER_COUNTS", "RATE_HZ", "PITCH_ROW", "YAW_ROW",
           "added_mass", "added_friction", "simulate_log", "run_of"]

J_P, J_Y, G = 0.0219, 0.022, 9.81      # [kg m^2], [kg m^2], [m/s^2]
ENCODER_COUNTS, RATE_HZ = (2048, 4096), 500.0
PITCH_ROW = {"base": ("D_p", "K_pp", "K_py"),
             "coeffs": ("k_sin", "k_cos", "o_p", "c_p", "s_p", "r_pp", "r_py")}
YAW_ROW = {"base": ("D_y", "K_yp", "K_yy"),
           "coeffs": ("o_y", "c_y", "s_y", "r_yp", "r_yy")}


def _scaled(plant: AeroPlant, row: dict, factor: float) -> AeroPlant:
    base = plant.base._replace(**{n: getattr(plant.base, n) * factor for n in row["base"]})
    coeffs = plant.coeffs._replace(**{n: getattr(plant.coeffs, n) * factor
                                      for n in row["coeffs"]})
    return dataclasses.replace(plant, base=base, coeffs=coeffs)


def added_mass(plant: AeroPlant, mass: float, d: float, theta0: float = 0.524) -> AeroPlant:
    """``plant`` with a point mass ``mass`` [kg] ``d`` [m] out on the main rotor's side
    (module docstring); it needs the ``gravity`` term."""
    if not (mass > 0 and d > 0) or "gravity" not in plant.terms:
        raise ValueError(f"added_mass needs mass > 0, d > 0 and a plant with gravity, got "
                         f"mass={mass!r}, d={d!r}, terms={sorted(plant.terms)}")
    jp = J_P + mass * d ** 2
    jy = J_Y + mass * (d * math.cos(theta0)) ** 2
    out = _scaled(_scaled(plant, PITCH_ROW, J_P / jp), YAW_ROW, J_Y / jy)
    k_cos = out.coeffs.k_cos + mass * G * d / jp
    return dataclasses.replace(out, coeffs=out.coeffs._replace(k_cos=k_cos)).validate()


def added_friction(plant: AeroPlant, coulomb: float, viscous: float,
                   axis: str = "yaw") -> AeroPlant:
    """``plant`` with ``coulomb`` [N m] and ``viscous`` [N m s/rad] friction added on
    ``axis`` (``"yaw"`` or ``"pitch"``); it needs the ``coulomb`` term."""
    if axis not in ("yaw", "pitch") or min(coulomb, viscous) < 0 or "coulomb" not in plant.terms:
        raise ValueError(f"added_friction needs axis yaw or pitch, friction >= 0 and a plant "
                         f"with coulomb, got {axis!r}, {coulomb!r}, {viscous!r}")
    j, c, D = (J_Y, "c_y", "D_y") if axis == "yaw" else (J_P, "c_p", "D_p")
    base = plant.base._replace(**{D: getattr(plant.base, D) + viscous / j})
    coeffs = plant.coeffs._replace(**{c: getattr(plant.coeffs, c) + coulomb / j})
    return dataclasses.replace(plant, base=base, coeffs=coeffs).validate()


def simulate_log(plant: AeroPlant, law: Any, ref: tuple, t_final: float, key: Any,
                 noise_std: float = 1e-4, substeps: int = 4) -> dict:
    """The log of ``plant`` under ``law`` (:class:`~heli_jax.laws.pid.LabPID`) stepping to
    ``ref`` = (theta_r, alpha_r) at ``law.t_on``, from rest at 0: ``{"t", "y", "rates",
    "V", "ref"}`` at 500 Hz, ``y`` the encoder readings, ``rates`` the law's, ``V`` the
    voltages applied (clipped to ±24 V: the lab logs the command, which the fit clips
    the same way), ``ref`` 0 before the step, ``x`` the plant's true state."""
    import heli_jax as hj
    dt = 1.0 / (RATE_HZ * substeps)
    n = int(round(t_final * RATE_HZ))
    config = hj.SimConfig(control="sampled", control_every=substeps, dt=dt,
                          t_final=n * substeps * dt, save_every=substeps, v_max=V_MAX,
                          encoder_step=tuple(2 * math.pi / c for c in ENCODER_COUNTS),
                          noise_std=(noise_std, noise_std))
    x0 = np.zeros(plant.n_state)
    tr = hj.simulate(hj.paper_gains(), hj.references.setpoint(*ref), x0, params=plant,
                     model_params=plant.rigid_model(), config=config, controller=law,
                     noise_key=key)
    psi, V = np.asarray(tr.psi)[:n], np.asarray(tr.V)[:n]
    t = np.arange(n) / RATE_HZ
    on = t >= float(law.t_on) - 0.5 / RATE_HZ
    return {"t": t, "y": psi[:, [0, 2]], "rates": psi[:, [1, 3]], "V": V,
            "ref": np.where(on[:, None], np.asarray(ref, float)[None], 0.0),
            "x": np.asarray(tr.x)[:n]}


def run_of(name: str, log: dict) -> AeroRun:
    """The :class:`~heli_jax.identify.aero_fit.AeroRun` of a log (:func:`simulate_log`, or
    one read from a CSV): voltages clipped, rates by the fit's Savitzky-Golay derivative."""
    t, y = np.asarray(log["t"], float), np.asarray(log["y"], float)
    dt = float(np.median(np.diff(t)))
    return AeroRun(name, dt, np.clip(np.asarray(log["V"], float), -V_MAX, V_MAX), y,
                   savgol_filter(y, 31, 3, deriv=1, delta=dt, axis=0), None)

