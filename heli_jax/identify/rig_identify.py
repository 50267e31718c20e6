"""Identify a rig from its log: the two-pass fit, uncertainties, flags and the identified :class:`Rig`.

:func:`identify` runs :func:`heli_jax.identify.identification.fit` from the rig's
parameters (the initial guess; an equation-error regression,
:func:`heli_jax.identify.identification.equation_error`, gives the shooting fit its
start), computes each combination's marginal standard
deviation (from the full covariance of all nine: an unexcited combination's
uncertainty spreads to those it is tied with, never held fixed as if known)
and the conditioning from the Gauss-Newton Hessian, flags the combinations
whose relative uncertainty is over the limit (reported as not identified,
without a standard deviation), and builds the identified
:class:`~heli_jax.Rig`: the rig's hardware with eq. (1)'s parameters mapped
back from the combinations, the scale fixed by the rig's mass (see
:mod:`heli_jax.identify.identification`). The fit runs in float64.

:func:`fit_status` says whether the result can stand as a rig: the fit
converged, the Jacobian has full rank in the nine combinations, and every
combination is identified. Where it cannot, ``report["status"]`` says why and
which parameters carry the initial guess (:func:`from_initial_guess`).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import numpy as np

from . import identification as idf
from .logs import Log
from ..model.rig import Rig

__all__ = ["Identified", "identify", "residual_sigma", "reweighted_sigma"]

WEAK_DIRECTION = 1e-6   # an eigenvalue of the unit-diagonal Hessian below this is unexcited
RANK_TOL = 1e-12        # ... below this (relative to the largest), the Jacobian is rank-deficient

# Which combinations each parameter of eq. (1) is mapped back from
# (heli_jax.identify.identification.to_params): a parameter is identified only if they all are.
PARAM_SOURCES = {
    "J_p": ("G", "c_p"), "l_cm": ("G", "c_p"), "J_y": ("G", "c_p", "r"),
    "D_p": ("G", "c_p", "d_p"), "D_y": ("G", "c_p", "r", "d_y"),
    "K_pp": ("G", "c_p", "b_pp"), "K_py": ("G", "c_p", "b_py"),
    "K_yp": ("G", "c_p", "r", "b_yp"), "K_yy": ("G", "c_p", "r", "b_yy"),
}


@dataclasses.dataclass
class Identified:
    """What :func:`identify` found.

    Attributes:
      rig: the identified rig (the base rig's hardware, the fitted parameters).
      report: the JSON-ready summary: combinations (initial, value, standard
        deviation, identified or not), conditioning, residuals, warnings.
      heldout: per held-out window ``(t, y_meas, y_sim, y_initial)``, each
        (L, 2) but ``t`` (L,), for the validation plot.
    """

    rig: Rig
    report: dict
    heldout: list


def residual_sigma(rig: Rig) -> np.ndarray:
    """The residual scale (2,) [rad]: an encoder's quantisation ``step / sqrt(12)``, or 1 mrad."""
    if rig.encoder_step is None:
        return np.array([1e-3, 1e-3])
    return np.asarray(rig.encoder_step) / math.sqrt(12.0)


def _uncertainty(res: idf.FitResult, windows: idf.Windows):
    """Marginal standard deviations (9,), the scaled Hessian's spectrum, ``s^2`` and the
    combinations the residuals depend on (:func:`marginal_std` of the fit's Hessian)."""
    S = idf.schur_hessian(res.lin, windows.fit)
    n_fit = int(np.sum(windows.w[windows.fit])) * 2
    dof = max(n_fit - 9 - 4 * int(windows.fit.sum()), 1)
    s2 = float(np.sum(np.asarray(res.lin.cost)[windows.fit])) / dof
    std, evals, evecs, seen = marginal_std(S, s2, idf.internal_slope(res.z))
    return std, evals, evecs, s2, seen


def marginal_std(S: np.ndarray, s2: float, slope: np.ndarray):
    """Each combination's marginal standard deviation from the Gauss-Newton Hessian ``S``.

    The covariance is ``s2 S^-1`` over all nine coordinates together, so a
    combination tied to a barely excited one carries that uncertainty too
    (holding the barely excited one fixed would report the conditional
    uncertainty, as if it were known). A coordinate the residuals do not depend
    on at all (a zero row of ``S``: a motor never driven) is uncorrelated with
    the others; it gets an infinite standard deviation and is left out of the
    spectrum.

    Args:
      S: (9, 9) Hessian in the solver's coordinates.
      s2: the residual variance.
      slope: (9,) ``d combination / d coordinate`` (the delta method).

    Returns:
      ``(std (9,), eigenvalues (k,), eigenvectors (k, k), seen (9,) bool)``, the
      spectrum of the unit-diagonal Hessian of the ``k`` seen coordinates.
    """
    diag = np.diag(S)
    seen = diag > 1e-12 * max(float(np.max(diag, initial=0.0)), 1e-300)
    std = np.full(S.shape[0], np.inf)
    if not seen.any():
        return std, np.zeros(0), np.zeros((0, 0)), seen
    Sf = S[np.ix_(seen, seen)]
    d = np.sqrt(np.diag(Sf))
    C = Sf / np.outer(d, d)                       # unit diagonal: conditioning without units
    evals, evecs = np.linalg.eigh(C)
    # The covariance from the eigen-decomposition: a direction the data barely see (a
    # tiny eigenvalue) gives the combinations in it a huge variance, and leaves those
    # outside it their own.
    floor = 1e-14 * float(evals.max())
    var_scaled = (evecs ** 2) @ (1.0 / np.maximum(evals, floor))
    std[seen] = (np.sqrt(s2 * var_scaled) / d) * np.asarray(slope)[seen]
    return std, evals, evecs, seen


def fit_status(converged: bool, evals: np.ndarray, seen: np.ndarray,
               identified: np.ndarray) -> dict:
    """Whether a fit can stand as a rig, and why not.

    Returns:
      ``{"converged", "rank_deficient", "identified": k of 9, "complete", "problems"}``:
      rank-deficient where a combination does not move the residuals at all or
      the unit-diagonal Hessian has an eigenvalue under :data:`RANK_TOL` of its
      largest; complete where the fit converged, has full rank and identified
      all nine.
    """
    evals = np.asarray(evals)
    singular = bool(evals.size and evals.min() < RANK_TOL * evals.max())
    rank_deficient = bool(not np.all(seen) or singular)
    problems = []
    if not converged:
        problems.append("the fit did not converge")
    if rank_deficient:
        problems.append("the Jacobian is rank-deficient ("
                        + (f"{int(np.sum(~np.asarray(seen)))} combination(s) do not move the "
                           "residuals" if not np.all(seen) else "a singular direction") + ")")
    missing = [n for n, ok in zip(idf.NAMES, identified) if not ok]
    if missing:
        problems.append(f"not identified: {', '.join(missing)}")
    return {"converged": bool(converged), "rank_deficient": rank_deficient,
            "identified": int(np.sum(identified)), "complete": not problems,
            "problems": problems}


def from_initial_guess(identified: np.ndarray) -> list[str]:
    """The parameters of eq. (1) whose value depends on a combination not identified."""
    missing = {n for n, ok in zip(idf.NAMES, identified) if not ok}
    return [p for p, srcs in PARAM_SOURCES.items() if missing & set(srcs)]


def reweighted_sigma(res: idf.FitResult, windows: idf.Windows, sigma: np.ndarray) -> np.ndarray:
    """The residual scale (2,) [rad] for a second pass: ``sigma`` times each channel's RMS
    residual (over the fit windows) over the channels' mean RMS, the factor clipped
    to :data:`~heli_jax.identify.identification.REWEIGHT_CLIP` either way.

    Only the ratio of the channels' weights changes, so a noise-free log (residuals at
    the solver's tolerance) keeps its scale; the pooled residual variance of the
    uncertainty then holds for both channels.
    """
    r = np.asarray(res.lin.r)[windows.fit]
    w = windows.w[windows.fit][..., None]
    rms = np.sqrt(np.sum(r ** 2 * w, axis=(0, 1)) / max(float(np.sum(w)), 1.0))
    if not np.all(np.isfinite(rms)) or np.max(rms) <= 0:
        return sigma
    factor = np.clip(rms / np.sqrt(np.mean(rms ** 2)), 1 / idf.REWEIGHT_CLIP,
                     idf.REWEIGHT_CLIP)
    return np.asarray(sigma, float) * factor


def _rms(r: np.ndarray, w: np.ndarray, sigma: np.ndarray) -> list:
    """RMS residual per channel [rad] over the samples of weight 1."""
    n = max(float(np.sum(w)), 1.0)
    return [float(np.sqrt(np.sum((r[..., j] * sigma[j]) ** 2 * w) / n)) for j in range(2)]


def identify(log: Log, rig: Rig, options: idf.IdentifyOptions | None = None,
             progress: Any = None) -> Identified:
    """Identify ``rig``'s eq. (1) parameters from ``log``, starting from ``rig.params``.

    Args:
      log: a validated :class:`~heli_jax.identify.logs.Log`.
      rig: the initial guess; its hardware is copied to the result and its
        mass ``m`` (and ``g``) fix the scale that motion cannot tell.
      options: the fit's settings (default :class:`IdentifyOptions`).
      progress: ``None`` or a callable ``progress(iteration, cost)``.

    Returns:
      :class:`Identified`.

    Raises:
      ValueError: one line, if the log is too short for two windows, the
        initial guess does not simulate, or the identified parameters are not
        a valid rig.
    """
    options = idf.IdentifyOptions() if options is None else options
    t_start = time.time()
    with jax.enable_x64(True):
        return _identify(log, rig, options, progress, t_start)


def _identify(log, rig, options, progress, t_start):
    """:func:`identify`'s steps, in float64: check the guess, fit, assess, build the rig, report."""
    windows = idf.make_windows(log, options)
    sigma = (np.asarray(options.sigma, float) if options.sigma is not None
             else residual_sigma(rig))
    p0 = rig.params
    c0 = idf.combinations(p0)
    if not (np.all(c0[[0, 1, 2, 5, 6]] > 0) and c0[2] < 1):
        raise ValueError(f"rig {rig.name}: its parameters give a non-positive gravity, damping "
                         f"or inertia ratio {dict(zip(idf.NAMES, c0.round(6).tolist()))}; "
                         f"the fit needs them > 0")
    c_start = idf.equation_error(log, c0)
    passes, sigma_final = _passes(idf.to_internal(c_start), windows, sigma, p0, log.dt,
                                  options, progress)
    final = passes[-1]
    std, evals, evecs, s2, seen = _uncertainty(final, windows)
    c = idf.from_internal(final.z)
    rel = std / np.maximum(np.abs(c), 1e-300)
    free = rel <= options.rel_std_limit
    params = idf.to_params(c, p0.m, p0.g)
    params = type(params)(*(float(v) for v in params))
    identified = _identified_rig(log, rig, params, ~free)
    # The initial guess on the held-out windows, for comparison (the same compiled function).
    r0 = np.asarray(idf.linearise(
        *(jax.numpy.asarray(np.asarray(a)) for a in (idf.to_internal(c0), windows.x0, windows.V,
                                                     windows.y, windows.w, windows.fit,
                                                     sigma_final, np.float64(p0.m),
                                                     np.float64(p0.g))),
        dt=log.dt).r)
    r = np.asarray(final.lin.r)
    names_free = [n for n, f in zip(idf.NAMES, seen) if f]
    status = fit_status(final.converged, evals, seen, free)
    status["params_from_initial_guess"] = from_initial_guess(free)
    report = {
        "combinations": {
            n: {"description": idf.DESCRIPTIONS[n], "initial": float(c0[i]),
                "start": float(c_start[i]),
                "value": float(c[i]), "std": float(std[i]) if free[i] else None,
                "rel_std": float(std[i] / abs(c[i])) if free[i] else None,
                "identified": bool(free[i])}
            for i, n in enumerate(idf.NAMES)},
        "scale": {"fixed": "m", "m": p0.m, "g": p0.g,
                  "why": "motion cannot tell one factor on every inertia, damping and torque "
                         "gain; the mass is the initial guess's"},
        "params": params._asdict(),
        "initial_params": p0._asdict(),
        "conditioning": {"cond": (float(evals.max() / max(evals.min(), 1e-300))
                                  if evals.size else None),
                         "eigenvalues": evals.tolist(), "of": names_free,
                         "note": "the Gauss-Newton Hessian of the identified combinations "
                                 "(window states eliminated), scaled to unit diagonal"},
        "residuals": _residuals(r, r0, windows, sigma_final, sigma, s2),
        "warnings": _warnings(c, c0, rel, evals, evecs, names_free, final.converged, options),
        "status": status,
        "solver": _solver_summary(passes, options),
        "data": {"source": log.source, "samples": log.n_samples, "dt": log.dt,
                 "experiments": list(log.names), "windows": int(windows.fit.size),
                 "fit_windows": int(windows.fit.sum()),
                 "heldout_windows": int((~windows.fit).sum()),
                 "window_samples": int(windows.w.shape[1])},
        "settings": dataclasses.asdict(options),
        "wall_time_s": time.time() - t_start,
    }
    return Identified(rig=identified, report=report,
                      heldout=_heldout(log, windows, r, r0, sigma_final))


def _passes(z_start, windows, sigma, p0, dt, options, progress):
    """The fits, each from the last: ``([FitResult], the final pass's sigma)``.

    Two stages: the inertia ratios c_p and r, which the data tell least, wait
    until the other seven fit; free from the start, r soaked up the yaw's scale
    error and fell into a minimum at r = 0 (measured on the demonstration's
    logs). Then, with ``options.reweight``, the channels' weights by their
    noise: the first pass's residual level per channel.
    """
    fit_args = (windows, sigma, p0.m, p0.g, dt, options)
    weak = np.isin(np.array(idf.NAMES), ("c_p", "r"))
    stage = idf.fit(z_start, *fit_args, free=~weak, progress=progress)
    passes = [stage, idf.fit(stage.z, *fit_args, progress=progress, X0=stage.X0)]
    if options.reweight:
        sigma = reweighted_sigma(passes[-1], windows, sigma)
        passes.append(idf.fit(passes[-1].z, windows, sigma, p0.m, p0.g, dt, options,
                              progress=progress, X0=passes[-1].X0))
    return passes, sigma


def _warnings(c, c0, rel, evals, evecs, names_free, converged, options) -> list[str]:
    """The report's warnings: combinations not identified, weak directions, no convergence."""
    warnings = []
    for i in np.flatnonzero(~(rel <= options.rel_std_limit)):
        warnings.append(f"{idf.NAMES[i]} ({idf.DESCRIPTIONS[idf.NAMES[i]]}) is "
                        f"not excited by this log: relative uncertainty "
                        f"{rel[i]:.3g} > {options.rel_std_limit:g} (marginal); not identified "
                        f"(the fit left it at {c[i]:.6g}, the initial guess is {c0[i]:.6g})")
    for val, vec in zip(evals, evecs.T):
        if val < WEAK_DIRECTION:
            top = np.argsort(-np.abs(vec))[:3]
            combo = " ".join(f"{vec[k]:+.2f} {names_free[k]}" for k in top)
            warnings.append(f"weakly excited direction (eigenvalue {val:.2g} of the unit-diagonal "
                            f"Hessian): {combo}")
    if not converged:
        warnings.append(f"the fit stopped at {options.max_iter} iterations before converging")
    return warnings


def _identified_rig(log: Log, rig: Rig, params, flagged: np.ndarray) -> Rig:
    """``rig``'s hardware with the identified parameters; ValueError (one line) if invalid."""
    try:
        return Rig(name=f"{rig.name}_identified", source=_source(log, rig, flagged),
                   units=rig.units, params=params, v_max=rig.v_max,
                   encoder_counts=rig.encoder_counts, pitch_range=rig.pitch_range,
                   control_rate=rig.control_rate)
    except ValueError as e:
        raise ValueError(f"the identified parameters are not a valid rig: {e}") from None


def _residuals(r, r0, windows, sigma, sigma_prior, s2) -> dict:
    """The report's residual levels: the fit's and the held-out windows', and the guess's."""
    hold, fitw = ~windows.fit, windows.fit
    return {"sigma_rad": sigma.tolist(), "sigma_prior_rad": sigma_prior.tolist(), "s2": s2,
            "fit_rms_rad": _rms(r[fitw], windows.w[fitw], sigma),
            "heldout_rms_rad": _rms(r[hold], windows.w[hold], sigma),
            "heldout_rms_initial_rad": _rms(r0[hold], windows.w[hold], sigma)}


def _solver_summary(passes, options) -> dict:
    """The report's solver entry: iterations and cost history per pass."""
    return {"iterations": sum(f.iterations for f in passes),
            "iterations_per_pass": [f.iterations for f in passes],
            "stages": "first without c_p and r, then all nine"
                      + (", then all nine with the channels reweighted by their "
                         "residuals" if options.reweight else ""),
            "converged": passes[-1].converged,
            "cost_history": [f.cost_history for f in passes]}


def _heldout(log: Log, windows, r, r0, sigma) -> list:
    """Per held-out window ``(t, y_meas, y_sim, y_initial)`` for the validation plot."""
    heldout = []
    L = windows.w.shape[1]
    for i in np.flatnonzero(~windows.fit):
        n = int(windows.w[i].sum())
        t = log.t[windows.start[i]] + np.arange(L)[:n] * log.dt
        y = windows.y[i, :n]
        heldout.append((t, y, y + r[i, :n] * sigma, y + r0[i, :n] * sigma))
    return heldout


def _source(log: Log, rig: Rig, flagged: np.ndarray) -> str:
    held = [n for n, f in zip(idf.NAMES, flagged) if f]
    text = (f"identified by tuning.identify from {log.source} ({log.n_samples} samples), "
            f"initial guess rig {rig.name}; motion fixes only the combinations "
            f"{', '.join(idf.NAMES)}: the scale is fixed by m = {rig.params.m:g} kg, the "
            f"initial guess's")
    if held:
        text += f"; not excited, not identified: {', '.join(held)}"
    return text
