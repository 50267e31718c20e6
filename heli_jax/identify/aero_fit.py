"""Identify an :class:`~heli_jax.model.aero.AeroPlant` from Quanser Aero logs by output error.

The logs measure angles only (and, in the open-loop run, the rotor speeds), so the plant
is identified per unit inertia: ``J_p = J_y = m = 1``, ``l_cm`` = :data:`L_CM` (its
centrifugal terms vanish; an along-beam centre of mass is the ``gravity`` term's
``k_cos``). The fitted quantities are eq. (1)'s ``D_p, D_y, K_pp, K_py, K_yp, K_yy`` and
the coefficients of the named terms (:data:`FIT_TERMS` by default), so every torque
below is an acceleration [rad/s^2].

Fit (:func:`fit`): output error over consecutive windows of ``window`` seconds, each
restarted from the measured angles, the rates of a Savitzky-Golay derivative (31
samples, cubic) and the rotor states of the lag run over the whole log (the lag is
decoupled from the mechanics, so the rotor states are known once ``tau`` is); RK4 at
the log's step with the voltage held over each step; SciPy's Levenberg-Marquardt with
a forward-mode Jacobian. Physical bounds through the coordinates: damping and ``k_sin``
are fitted as logarithms (> 0), the lags and the friction levels in the ranges of
:data:`BOUNDED` through a logistic map.

Staging (:func:`identify`): the output-error cost over the angles has local minima with
a lag at a bound of its range, so the lags are first measured where they are observed
directly, on the open-loop run's rotor speeds (:func:`lags_from_speeds`:
``omega_i = k_i w_i``, ``w_i`` the lag of ``V_i``); then every other quantity is fitted
with the lags held, and finally everything together but the main rotor's lag, which
the angles barely constrain. :attr:`FitResult.at_bounds` names what ends at a bound.

Validation (:func:`nrmse_fit`): ``100 (1 - |y - y_hat| / |y - mean y|)`` per channel,
``y_hat`` simulated from the measured state at the start of every window of a horizon
``H`` (MATLAB's ``compare(data, sys, H)``).
"""
from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.io import loadmat
from scipy.optimize import least_squares, minimize_scalar
from scipy.signal import savgol_filter

from ..model.aero import TERM_COEFFS, AeroCoeffs, AeroPlant
from ..model.params import PlantParams
from . import aero_data
from .log_mapping import load_mapping
from .log_sources import read_run

__all__ = ["FIT_TERMS", "DEFAULT_PRIOR", "ROTOR_ROWS", "AeroRun", "load_runs", "plant_from",
           "predict", "nrmse_fit", "validation", "prediction_table", "unphysical", "values_of",
           "lags_from_speeds", "fit", "identify", "FitResult"]

# The structure chosen on held-out logs (docs/aero.md): the thrust map lowered the held-out
# 2-s pitch fit on both splits, and the yaw's Stribeck excess went to 0 in both.
FIT_TERMS = ("gravity", "offsets", "coulomb", "lag", "reaction", "tilt")
TAU_MIN, TAU_MAX, V_MAX, L_CM = 0.02, 1.0, 24.0, 1e-4
BASE_FREE = ("D_p", "D_y", "K_pp", "K_py", "K_yp", "K_yy")
# Not fitted: the friction's shapes (documented in heli_jax.model.aero) and the pitch's
# static friction (its Stribeck excess; the yaw's is fitted).
FIXED = ("eps", "v_s", "s_p")
POSITIVE = ("D_p", "D_y", "k_sin", "g_p", "g_y")
# Fitted free of sign, yet their physics has one: a rotor's voltage drives its own axis
# forwards (the mappings orient the angles so). Damping, k_sin, friction and lags get
# their sign from their coordinates; the cross-couplings and the rest may take either.
SIGNED = {"K_pp": 1.0, "K_yy": 1.0}
# Friction levels in (0, 5) rad/s^2: a friction that the rotors' thrust at the voltage limit
# could not overcome would hold the beam for good (the logs show it moving).
BOUNDED = {"tau_p": (TAU_MIN, TAU_MAX), "tau_y": (TAU_MIN, TAU_MAX),
           "c_p": (0.0, 5.0), "c_y": (0.0, 5.0), "s_y": (0.0, 5.0)}
START = dict(D_p=0.5, D_y=0.3, K_pp=0.3, K_py=-0.1, K_yp=0.05, K_yy=0.1, k_sin=2.0, k_cos=0.0,
             o_p=0.0, o_y=0.0, c_p=0.01, c_y=0.01, s_p=0.0, s_y=0.01, tau_p=0.15, tau_y=0.15,
             r_pp=0.0, r_py=0.0, r_yp=0.0, r_yy=0.0, beta_p=0.0, beta_y=0.0, g_p=1.0, g_y=1.0)
SCALE = np.array([0.1, 1.0])   # residual scale [rad]: yaw moves about ten times as far
HORIZONS = (0.5, 2.0, 5.0)
# The smallest scale of a quantity in the prior of :func:`fit` (its unit's): a quantity
# identified at or near 0 may still move by about this much at unit cost.
PRIOR_FLOOR = {"K_pp": 0.02, "K_py": 0.02, "K_yp": 0.02, "K_yy": 0.02, "r_pp": 0.02,
               "r_py": 0.02, "r_yp": 0.02, "r_yy": 0.02, "tau_p": 0.05, "tau_y": 0.05}
# The rotors' coefficients of the pitch and the yaw row, scaled by one factor each in a
# re-identification (:func:`fit`'s ``scale_rotors``): torques per volt over an inertia.
ROTOR_ROWS = {"g_p": ("K_pp", "K_py", "r_pp", "r_py", "o_p"),
              "g_y": ("K_yp", "K_yy", "r_yp", "r_yy", "o_y")}
DEFAULT_PRIOR = 3.0        # the prior's weight of a re-identification (``--start``)
LIFT = 0.01                # where a positive quantity at 0 in a start plant starts
PRIOR_FLOOR_TORQUE = 0.5   # every other quantity: a torque per unit inertia [rad/s^2]


def _prior_scale(name: str, v0: float) -> float:
    return max(abs(float(v0)), PRIOR_FLOOR.get(name, PRIOR_FLOOR_TORQUE))


class AeroRun(NamedTuple):
    """One log: voltages clipped to the amplifier's range, angles, differentiated rates."""

    name: str
    dt: float
    V: np.ndarray        # (n, 2) [V], clip(V, -24, 24)
    y: np.ndarray        # (n, 2) [rad]
    rates: np.ndarray    # (n, 2) [rad/s], Savitzky-Golay
    speeds: np.ndarray | None = None   # (n, 2) rotor speeds as logged, or None


def _located(name: str, root: Path | None) -> tuple[Path, Any]:
    """The folder or file of a run and its mapping (``None``: the project's CSV columns)."""
    if name in aero_data.RUNS:
        root = aero_data.find() if root is None else Path(root)
        if root is None:
            raise FileNotFoundError(aero_data.where_to_get())
        return root / name, load_mapping(str(aero_data.MAPPINGS[name]))
    path = Path(name)
    if path.is_file():
        return path, None
    if path.is_dir():
        for layout in ("open_loop", "nominal_pd"):      # the two layouts of the lab's runs
            if all((path / f).is_file() for f in aero_data.RUNS[layout][:3]):
                return path, load_mapping(str(aero_data.MAPPINGS[layout]))
        open_, closed = aero_data.RUNS["open_loop"][:3], aero_data.RUNS["nominal_pd"]
        raise FileNotFoundError(f"{name}: a run folder holds {', '.join(open_)} (open loop) "
                                f"or {', '.join(closed)} (closed loop)")
    raise FileNotFoundError(f"{name}: neither a log of the Quanser Aero set "
                            f"{sorted(aero_data.RUNS)} nor a CSV file or a run folder")


def load_runs(names: Any, root: Path | None = None) -> dict:
    """The runs ``names``: keys of :data:`aero_data.RUNS` (under ``root``), read through the
    shipped mappings, or paths: a CSV log in the project's columns
    (:mod:`heli_jax.identify.logs`, one experiment) or a folder laid out as one of the
    lab's runs (open loop, or closed loop: ``measurements.mat``, ``real_control.mat``,
    ``reference.mat``), read through that layout's mapping."""
    runs = {}
    for name in names:
        where, mapping = _located(name, root)
        log = read_run(str(where), mapping)
        if len(log.names) > 1:
            raise ValueError(f"{name}: holds {len(log.names)} experiments; give each as its "
                             f"own log")
        dt, y = float(log.dt), np.asarray(log.y, float)
        speeds = None
        if (where / "motor_speeds.mat").is_file():
            speeds = np.asarray(loadmat(where / "motor_speeds.mat")["motor_speeds"],
                                float)[1:3].T[:len(y)]
        runs[name] = AeroRun(name, dt, np.clip(np.asarray(log.V, float), -V_MAX, V_MAX), y,
                             savgol_filter(y, 31, 3, deriv=1, delta=dt, axis=0), speeds)
    return runs


def free_names(terms: Any) -> tuple:
    """The quantities fitted for the structure ``terms``."""
    used = {n for t in terms for n in TERM_COEFFS[t]}
    return BASE_FREE + tuple(n for n in AeroCoeffs._fields if n in used and n not in FIXED)


def _physical(name: str, z: Any) -> Any:
    if name in POSITIVE:
        return jnp.exp(z)
    if name in BOUNDED:
        lo, hi = BOUNDED[name]
        return lo + (hi - lo) * jax.nn.sigmoid(z)
    return z


def _internal(name: str, v: float) -> float:
    if name in POSITIVE:
        return float(np.log(max(v, 1e-6)))
    if name in BOUNDED:
        lo, hi = BOUNDED[name]
        u = np.clip((v - lo) / (hi - lo), 1e-6, 1 - 1e-6)
        return float(np.log(u / (1 - u)))
    return float(v)


def plant_from(values: dict, terms: Any) -> AeroPlant:
    """The per-unit-inertia plant of ``values`` (names of :data:`START`) and ``terms``."""
    v = {**START, **values}
    base = PlantParams(J_p=1.0, J_y=1.0, m=1.0, l_cm=L_CM,
                       **{n: v[n] for n in BASE_FREE})
    coeffs = AeroCoeffs(**{n: v[n] for n in AeroCoeffs._fields if n in v})
    return AeroPlant(base, coeffs, frozenset(terms))


def values_of(plant: AeroPlant) -> dict:
    """The fitted quantities of ``plant`` by name (the inverse of :func:`plant_from`)."""
    return {**{n: float(getattr(plant.base, n)) for n in BASE_FREE},
            **{n: float(v) for n, v in plant.coeffs._asdict().items()}}


def _rk4(f, s, dt):
    k1 = f(s)
    k2 = f(s + dt / 2 * k1)
    k3 = f(s + dt / 2 * k2)
    return s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + f(s + dt * k3))


def predict(plant: AeroPlant, run: AeroRun, H: float, start_offsets: Any = None):
    """``(y_hat, idx)``: the angles (windows, n, 2) simulated from the measured state at the
    start of every window of ``H`` seconds, and the log's sample indices (windows, n).
    ``start_offsets`` (windows, 4), if given, corrects each window's measured start
    ``(theta, theta_dot, psi, psi_dot)`` (:func:`fit` estimates them)."""
    n = int(round(H / run.dt))
    starts = np.arange((len(run.y) - 1) // n) * n
    idx = starts[:, None] + np.arange(n)[None]
    V = jnp.asarray(run.V)
    zero = jnp.zeros(2, V.dtype)
    if "lag" in plant.terms:
        tau = jnp.stack([plant.coeffs.tau_p, plant.coeffs.tau_y])

        def lag_step(w, v):
            return _rk4(lambda w_: (v - w_) / tau, w, run.dt), w
        w_all = jax.lax.scan(lag_step, V[0], V)[1]
        rotors = [w_all[starts]]
    else:
        rotors = []
    mech = jnp.stack([run.y[starts, 0], run.rates[starts, 0],
                      run.y[starts, 1], run.rates[starts, 1]], 1)
    if start_offsets is not None:
        mech = mech + start_offsets
    s0 = jnp.concatenate([mech] + rotors, 1)

    def window(s0, Vw):
        def step(s, v):
            return _rk4(lambda s_: plant.vector_field(s_, v, zero), s, run.dt), s[jnp.array([0, 2])]
        return jax.lax.scan(step, s0, Vw)[1]
    return jax.vmap(window)(s0, V[idx]), idx


@functools.lru_cache(maxsize=None)
def _compiled_predict(H: float, dt: float):
    """:func:`predict`'s angles as one jitted program per horizon and sample time: run
    eagerly, each of its scans and array operations is a program of its own (about 180 for
    a validation of three logs), and each costs a compile, or a cache lookup, per shape."""
    return jax.jit(lambda plant, V, y, rates: predict(plant, AeroRun("", dt, V, y, rates), H)[0])


def _predicted(plant: AeroPlant, run: AeroRun, H: float) -> tuple:
    """``(y_hat, idx)`` of :func:`predict` (no start offsets), through :func:`_compiled_predict`."""
    n = int(round(H / run.dt))
    idx = (np.arange((len(run.y) - 1) // n) * n)[:, None] + np.arange(n)[None]
    return _compiled_predict(float(H), float(run.dt))(plant, run.V, run.y, run.rates), idx


def nrmse_fit(plant: AeroPlant, run: AeroRun, H: float) -> np.ndarray:
    """The NRMSE fit [%] of (theta, psi) at the horizon ``H`` [s]."""
    y_hat, idx = _predicted(plant, run, H)
    y_hat, y = np.asarray(y_hat).reshape(-1, 2), run.y[idx].reshape(-1, 2)
    return 100 * (1 - np.linalg.norm(y - y_hat, axis=0) / np.linalg.norm(y - y.mean(0), axis=0))


def lags_from_speeds(run: AeroRun) -> tuple[float, float] | None:
    """Each rotor's lag [s] from its logged speed: the ``tau`` (in the fit's bounds) whose
    lag of the voltage, scaled by least squares, best matches the speed; ``None``
    without speeds. The exact zero-order-hold step of the lag."""
    if run.speeds is None:
        return None
    out = []
    for i in range(2):
        V, omega = run.V[:, i], run.speeds[:, i]

        def misfit(tau):
            a = 1.0 - np.exp(-run.dt / tau)
            w = np.empty_like(V)
            w[0] = V[0]
            for k in range(1, len(V)):           # 17,500 steps: a few ms per call
                w[k] = w[k - 1] + a * (V[k - 1] - w[k - 1])
            gain = float(w @ omega / (w @ w))
            return float(np.sum((omega - gain * w) ** 2))
        out.append(float(minimize_scalar(misfit, bounds=(TAU_MIN, TAU_MAX),
                                         method="bounded", options={"xatol": 1e-4}).x))
    return out[0], out[1]


class FitResult(NamedTuple):
    """A fit: the plant, the values, and what SciPy said, read honestly."""

    plant: AeroPlant
    values: dict
    cost: float
    nfev: int
    status: int
    message: str
    converged: bool        # a tolerance was met (status > 0), not the evaluation budget
    at_bounds: tuple       # within 1 % of their range of a bound, or a positive one at 0
    wall_s: float
    std: dict = {}         # standard error of each fitted quantity (see :func:`fit`)


def fit(runs: Any, terms: Any = FIT_TERMS, start: dict | None = None, window: float = 2.0,
        hold: tuple = (), max_nfev: int = 120, estimate_starts: bool = False,
        prior: float = 0.0, center: dict | None = None,
        scale_rotors: bool = False) -> FitResult:
    """Output error on ``runs`` over windows of ``window`` s; ``hold`` names quantities kept
    at ``start``. Levenberg-Marquardt, forward-mode Jacobian.

    ``prior`` > 0 adds one residual per fitted quantity, ``prior (v - v_0) / s``, ``v_0``
    its value in ``center`` (default ``start``) and ``s = max(|v_0|, floor)``
    (:data:`PRIOR_FLOOR`, :data:`PRIOR_FLOOR_TORQUE`): a Gaussian prior of relative
    width ``1 / prior`` around a plant identified before (the residuals of the angles
    are in units of :data:`SCALE`). What the logs determine moves; what they
    leave undetermined stays where the earlier identification put it.

    ``scale_rotors`` keeps the rotors' coefficients of each row (:data:`ROTOR_ROWS`:
    thrust and reaction torques) in their ratios of ``start`` and fits one factor per
    row instead, the inverse of the axis's inertia relative to ``start``'s (``g_p``,
    ``g_y`` in :attr:`FitResult.values`): a mass or a brake added to the rig changes
    its inertias and its friction, not its rotors.

    ``estimate_starts`` also fits a correction of every window's measured start (the
    angles and the Savitzky-Golay rates, four numbers a window), as nuisance parameters:
    through encoders the rates at a window's start are off by about a count per 60 ms,
    which biases the plant's numbers (``scripts/aero_quantised_probe.py``). It costs four
    Jacobian columns a window.

    The standard errors (:attr:`FitResult.std`) are those of least squares with white
    residuals, ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (m - n)`` at the solution, mapped to
    physical units through the coordinates' derivative (delta method). Output-error
    residuals are correlated in time, so they understate the spread; a quantity
    at a bound of its range has none worth stating (:attr:`FitResult.at_bounds`)."""
    start = {**START, **(start or {})}
    center = start if center is None else {**START, **center}
    rotor = {n: g for g, row in ROTOR_ROWS.items() for n in row} if scale_rotors else {}
    names = tuple(n for n in free_names(terms) if n not in hold and n not in rotor)
    names += tuple(ROTOR_ROWS) if scale_rotors else ()

    def values_of(z):
        v = {**start, **{n: _physical(n, z[i]) for i, n in enumerate(names)}}
        # The rotors' coefficients at a factor of 1: start's, over start's factor.
        return {**v, **{n: start[n] / start[g] * v[g] for n, g in rotor.items()}}

    predict_idx = {}
    for r in runs:
        n = int(round(window / r.dt))
        predict_idx[r.name] = (np.arange((len(r.y) - 1) // n) * n)[:, None] + np.arange(n)[None]
    n_offsets = [4 * len(predict_idx[r.name]) if estimate_starts else 0 for r in runs]
    cuts = len(names) + np.cumsum([0] + n_offsets)

    def residuals(z):
        plant = plant_from(values_of(z), terms)
        out = [((predict(plant, r, window, z[a:b].reshape(-1, 4) if b > a else None)[0]
                 - r.y[predict_idx[r.name]]) / SCALE).reshape(-1)
               for r, a, b in zip(runs, cuts[:-1], cuts[1:])]
        if prior > 0:
            v = values_of(z)
            out.append(jnp.stack([prior * (v[n] - center[n]) / _prior_scale(n, center[n])
                                  for n in names if n in center]))
        return jnp.concatenate(out)
    f, J = jax.jit(residuals), jax.jit(jax.jacfwd(residuals))
    z0 = np.concatenate([[_internal(n, start[n]) for n in names], np.zeros(sum(n_offsets))])
    t0 = time.perf_counter()
    res = least_squares(lambda z: np.asarray(f(z)), z0, jac=lambda z: np.asarray(J(z)),
                        method="lm", x_scale="jac", max_nfev=max_nfev)
    values = {k: float(v) for k, v in values_of(res.x).items()}
    std = _standard_errors(res, names + (None,) * sum(n_offsets))
    # A positive quantity driven to 0 through its logarithm is at its bound too.
    at_bounds = tuple(n for n in names if (n in BOUNDED and min(
        values[n] - BOUNDED[n][0], BOUNDED[n][1] - values[n]) < 0.01 * np.ptp(BOUNDED[n]))
        or (n in POSITIVE and values[n] < 1e-6))
    return FitResult(plant_from(values, terms), values, float(res.cost), int(res.nfev),
                     int(res.status), str(res.message), res.status > 0, at_bounds,
                     time.perf_counter() - t0, std)


def _standard_errors(res: Any, names: tuple) -> dict:
    """Physical standard errors from SciPy's result (see :func:`fit`).

    A quantity that the residuals do not move at the solution (a zero Jacobian column:
    a damping driven to 0 through its logarithm, say) has an infinite one, and the
    others are computed without it."""
    J, r = np.asarray(res.jac, float), np.asarray(res.fun, float)
    norms = np.linalg.norm(J, axis=0)
    moved = norms > 1e-9 * max(float(norms.max()), 1e-300)
    std = {n: float("inf") for n in names if n is not None}
    try:
        Jm = J[:, moved]
        cov = np.linalg.inv(Jm.T @ Jm) * float(r @ r) / max(J.shape[0] - Jm.shape[1], 1)
    except np.linalg.LinAlgError:
        return std
    for i, j in enumerate(np.flatnonzero(moved)):
        n = names[j]
        if n is None:                        # a nuisance parameter (a window's start)
            continue
        slope = float(jax.grad(lambda z: _physical(n, z))(float(res.x[j])))
        std[n] = float(abs(slope) * np.sqrt(max(cov[i, i], 0.0)))
    return std


def unphysical(values: dict) -> list:
    """The fitted quantities whose sign contradicts their physics (:data:`SIGNED`)."""
    return [n for n, sign in SIGNED.items() if n in values and not values[n] * sign > 0]


def validation(plant: AeroPlant, runs: dict, horizons: Any = HORIZONS) -> list:
    """One entry ``{"log", "horizon_s", "fit_theta", "fit_alpha"}`` per log and horizon [%],
    plus the whole run (``horizon_s`` its length) for a log with rotor speeds (open loop);
    a horizon longer than a log has no entry for it."""
    rows = []
    for name, run in runs.items():
        hs = list(horizons) + ([(len(run.y) - 2) * run.dt] if run.speeds is not None else [])
        for h in hs:
            if int(round(h / run.dt)) > len(run.y) - 1:     # no whole window: no fit to state
                continue
            f = nrmse_fit(plant, run, h)
            rows.append({"log": name, "horizon_s": float(h), "fit_theta": float(f[0]),
                         "fit_alpha": float(f[1])})
    return rows


def prediction_table(plant: AeroPlant, run: AeroRun, H: float = 2.0) -> np.ndarray:
    """Columns ``t, theta, alpha, theta_hat, alpha_hat`` (the windows of ``H`` s that the
    fit measure uses): ``alpha`` is the yaw angle psi, as in the rest of the project."""
    y_hat, idx = _predicted(plant, run, H)
    idx = idx.reshape(-1)
    return np.column_stack([idx * run.dt, run.y[idx], np.asarray(y_hat).reshape(-1, 2)])


def identify(runs: Any, terms: Any = FIT_TERMS, window: float = 2.0,
             max_nfev: tuple = (40, 120), first_window: float = 0.5,
             hold: tuple = ("tau_p",), estimate_starts: bool = False,
             start: dict | None = None, prior: float = 0.0,
             scale_rotors: bool = False) -> tuple:
    """The staged fit: lags from the rotor speeds (when a run has them), the rest with the
    lags held on short windows of ``first_window`` s (``max_nfev[0]`` evaluations: a
    short horizon keeps the cost close to quadratic far from the optimum), then everything
    on windows of ``window`` s (``max_nfev[1]``) but for the lags in ``hold``, which keep
    the speeds' values: the speeds measure them, and the angles of the published logs
    barely constrain the main rotor's (freed, it runs to the lower bound at no gain in
    any held-out fit). ``estimate_starts`` (:func:`fit`) applies to the last stage.
    ``start`` (:func:`values_of`: a plant identified before, say) replaces :data:`START`
    as the first guess; its lags stand in for the rotor speeds' where no run has speeds
    (closed-loop logs), and ``hold`` then keeps them as the speeds' would be kept.
    ``prior`` (:func:`fit`, with ``start`` as its centre in both stages) keeps what the
    new logs leave undetermined at the start's values; a positive quantity of the
    start at its bound 0 starts at :data:`LIFT` instead, where its logarithm can move.
    ``scale_rotors`` (:func:`fit`) applies to both stages.

    Returns ``(final, stages)``: the last :class:`FitResult` and a list of
    ``(stage name, FitResult or lags)``.
    """
    stages = []
    given = start is not None
    start = {**START, **(start or {})}
    if given:
        start.update({n: max(start[n], LIFT) for n in POSITIVE})
    center = dict(start) if given else None
    lags = next((lg for lg in map(lags_from_speeds, runs) if lg is not None), None)
    if lags is not None and "lag" in terms:
        start.update(tau_p=lags[0], tau_y=lags[1])
        stages.append(("lags from rotor speeds", lags))
    elif given and "lag" in terms:
        stages.append(("lags from the start", (start["tau_p"], start["tau_y"])))
    held = fit(runs, terms, start, first_window, hold=("tau_p", "tau_y"), max_nfev=max_nfev[0],
               prior=prior if given else 0.0, center=center, scale_rotors=scale_rotors)
    stages.append(("lags held", held))
    hold = tuple(hold) if lags is not None or given else ()
    final = fit(runs, terms, held.values, window, hold=hold, max_nfev=max_nfev[1],
                estimate_starts=estimate_starts, prior=prior if given else 0.0, center=center,
                scale_rotors=scale_rotors)
    stages.append((f"all free but {', '.join(hold)}" if hold else "all free", final))
    return final, stages
