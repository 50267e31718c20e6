"""System identification: fit eq. (1)'s identifiable combinations to a rig's logs.

**What motion can tell.** Divide each equation of eq. (1) by its inertia
(``a1 = J_p + m l_cm^2`` for pitch, ``J_y`` for yaw):

    theta_ddot = -G cos(theta) - d_p theta_dot - c_p alpha_dot^2 sin cos + b_pp V_p + b_py V_y
    alpha_ddot = (-d_y alpha_dot + 2 r alpha_dot theta_dot sin cos + b_yp V_p + b_yy V_y)
                 / (1 + r cos^2(theta))

with the nine combinations of :data:`NAMES`:

* ``G = m g l_cm / a1`` -- the gravity term per pitch inertia [1/s^2];
* ``d_p = D_p / a1``, ``d_y = D_y / J_y`` -- damping per inertia [1/s];
* ``c_p = m l_cm^2 / a1`` and ``r = m l_cm^2 / J_y`` -- the inertia ratios that
  enter through the centrifugal, Coriolis and ``cos^2 theta`` terms [-];
* ``b_pp = K_pp / a1``, ``b_py = K_py / a1``, ``b_yp = K_yp / J_y``,
  ``b_yy = K_yy / J_y`` -- the accelerations per volt [rad/s^2/V].

The angles depend on the ten entries of Table 1 (``g`` is known) only through
these nine: scaling every inertia, damping and torque gain by one factor
(``J_p, J_y, m, D, K`` times ``s``, ``l_cm`` fixed) gives the same motion. So
the fit estimates the nine, and :func:`to_params` maps them back to a full
:class:`~heli_jax.PlantParams` by fixing that scale: the mass ``m`` is the
initial guess's (a mass can be weighed; motion cannot tell it), and then
``l_cm = c_p g / G``, ``a1 = m l_cm^2 / c_p``, ``J_p = a1 (1 - c_p)``,
``J_y = m l_cm^2 / r``, ``D_p = d_p a1``, ``K_p. = b_p. a1``, ``D_y = d_y J_y``,
``K_y. = b_y. J_y``. The motion of the mapped parameters is that of the
combinations exactly.

**Multiple shooting.** Yaw is a free integrator and the pitch is unstable
above the horizontal, so one simulation over a whole log drifts away from it
and the least-squares surface is full of local minima. Each experiment is cut
into windows (5 s by default). Each window is simulated from its own
initial state, driven by the logged voltages held over each step (the
zero-order hold of the rig's loop), with RK4 at the log's step through
:func:`heli_jax.plant_vf`. The initial state ``(theta, theta_dot, alpha,
alpha_dot)`` of every fit window is a free parameter of the fit (four per
window), started from a local quadratic fit to the window's first samples
(:func:`smoothed_state`): an encoder difference is too noisy to give the
rates, and a wrong start would bias the nine shared parameters. The windows
are not tied together by continuity constraints: each is an independent
short experiment, which keeps the fit's Jacobian block-sparse.

**Solver.** Levenberg-Marquardt on the residuals ``(y_sim - y_meas) / sigma``
(``sigma`` per channel: the encoder's quantisation ``step / sqrt(12)``, or
1 mrad; a second pass reweights the channels by the first pass's residuals).
One jitted function (:func:`linearise`) takes every window at once (fixed
shapes: windows padded to one length, padding weighted zero) and returns the
residuals and the Gauss-Newton blocks, from a forward-mode Jacobian (13
tangents per window: the nine shared parameters and the window's four initial
states), the window states eliminated by a Schur complement on the host; the
damping, the accept test and the stop are the Levenberg-Marquardt core that
the tuner shares (:mod:`heli_jax.optim.lm`). The coordinates: log for the
positive combinations, logit for ``c_p`` (below 1 for ``J_p > 0``), linear for
the accelerations per volt.

**What is reported** (by :mod:`heli_jax.identify.rig_identify`): each combination
with its standard deviation from the Gauss-Newton Hessian at the optimum (the
window states eliminated), the Hessian's conditioning and weakest directions;
a combination whose relative standard deviation exceeds
``IdentifyOptions.rel_std_limit`` is reported as *not identified*, never as a
confident number. Every fifth window is held out of the fit, to validate.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.params import PlantParams
from ..model.plant import plant_vf
from ..optim import lm as core
from ..sim.integrators import rk4
from .logs import Log

__all__ = ["NAMES", "KINDS", "DESCRIPTIONS", "IdentifyOptions", "Windows", "combinations",
           "to_params", "smoothed_state", "make_windows", "linearise", "fit", "FitResult",
           "equation_error"]

NAMES = ("G", "d_p", "c_p", "b_pp", "b_py", "r", "d_y", "b_yp", "b_yy")
# The coordinates the solver moves in: log for positive, logit for c_p in (0, 1), linear.
KINDS = ("log", "log", "logit", "lin", "lin", "log", "log", "lin", "lin")
DESCRIPTIONS = {
    "G": "m g l_cm / (J_p + m l_cm^2): gravity per pitch inertia [1/s^2]",
    "d_p": "D_p / (J_p + m l_cm^2): pitch damping per inertia [1/s]",
    "c_p": "m l_cm^2 / (J_p + m l_cm^2): the centrifugal term's inertia ratio [-]",
    "b_pp": "K_pp / (J_p + m l_cm^2): pitch acceleration per pitch volt [rad/s^2/V]",
    "b_py": "K_py / (J_p + m l_cm^2): pitch acceleration per yaw volt [rad/s^2/V]",
    "r": "m l_cm^2 / J_y: the cos^2(theta) and Coriolis terms' inertia ratio [-]",
    "d_y": "D_y / J_y: yaw damping per inertia [1/s]",
    "b_yp": "K_yp / J_y: yaw acceleration per pitch volt (at cos theta = 0) [rad/s^2/V]",
    "b_yy": "K_yy / J_y: yaw acceleration per yaw volt (at cos theta = 0) [rad/s^2/V]",
}
STEP_TOL = 1e-9   # converged when no shared coordinate moves more than this (relative)
DAMPING = core.Damping(initial=1e-3, shrink=1 / 3, grow=4.0, low=1e-12, high=1e12)
REWEIGHT_CLIP = 10.0   # the second pass moves a channel's weight by at most this factor
_LOG = np.array([k == "log" for k in KINDS])
_LOGIT = np.array([k == "logit" for k in KINDS])


@dataclasses.dataclass(frozen=True)
class IdentifyOptions:
    """Settings of the fit (each validated; see the module docstring).

    Attributes:
      window: shooting window length [s].
      holdout_every: every n-th window is held out of the fit (validation).
      smooth: length of the local quadratic fit that starts a window [s].
      max_iter: Levenberg-Marquardt iterations at most (per pass).
      tol: stop when an accepted step lowers the cost by less than this fraction
        (or moves no shared coordinate by more than :data:`STEP_TOL`).
      rel_std_limit: a combination with a larger relative standard deviation
        is not identified (held at the initial guess, with a warning).
      sigma: ``None`` (the encoders' ``step / sqrt(12)``, else 1 mrad) or the
        residual scale per channel ``(theta, alpha)`` [rad].
      reweight: a second pass whose channel weights follow the first pass's
        residuals (each channel's ``sigma`` times its RMS residual over the
        channels' mean, clipped to a factor :data:`REWEIGHT_CLIP`): the
        encoders' quantisation is only part of the noise, and a pooled residual
        variance with wrong channel weights misstates every standard deviation.
    """

    window: float = 5.0
    holdout_every: int = 5
    smooth: float = 0.03
    max_iter: int = 60
    tol: float = 1e-10
    rel_std_limit: float = 0.10
    sigma: tuple | None = None
    reweight: bool = True

    def __post_init__(self):
        for name in ("window", "smooth", "tol", "rel_std_limit"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and np.isfinite(v) and v > 0):
                raise ValueError(f"IdentifyOptions.{name} must be a number > 0, got {v!r}")
        for name, low in (("holdout_every", 2), ("max_iter", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                raise ValueError(f"IdentifyOptions.{name} must be an integer >= {low}, "
                                 f"got {v!r}")
        if not isinstance(self.reweight, bool):
            raise ValueError(f"IdentifyOptions.reweight must be True or False, "
                             f"got {self.reweight!r}")
        if self.sigma is not None and not (
                len(self.sigma) == 2 and all(np.isfinite(s) and s > 0 for s in self.sigma)):
            raise ValueError(f"IdentifyOptions.sigma must be None or two numbers > 0, "
                             f"got {self.sigma!r}")

    def samples(self, dt: float) -> tuple[int, int]:
        """``(window, smoothing)`` lengths in samples at step ``dt``."""
        return max(int(round(self.window / dt)), 8), max(int(round(self.smooth / dt)), 5)


def combinations(params: PlantParams) -> np.ndarray:
    """The nine identifiable combinations (:data:`NAMES`) of ``params``, shape (9,)."""
    p = params
    ml2 = p.m * p.l_cm ** 2
    a1 = p.J_p + ml2
    return np.array([p.m * p.g * p.l_cm / a1, p.D_p / a1, ml2 / a1, p.K_pp / a1, p.K_py / a1,
                     ml2 / p.J_y, p.D_y / p.J_y, p.K_yp / p.J_y, p.K_yy / p.J_y], float)


def to_params(c: Any, m: Any, g: Any) -> PlantParams:
    """A :class:`PlantParams` with combinations ``c`` (9,), the mass ``m`` and gravity ``g``.

    The scale that motion cannot tell is fixed by ``m`` (module docstring).
    Works on NumPy values and JAX tracers alike.
    """
    G, d_p, c_p, b_pp, b_py, r, d_y, b_yp, b_yy = (c[i] for i in range(9))
    l_cm = c_p * g / G
    ml2 = m * l_cm ** 2
    a1 = ml2 / c_p
    J_y = ml2 / r
    return PlantParams(J_p=a1 * (1.0 - c_p), J_y=J_y, l_cm=l_cm, m=m, D_p=d_p * a1,
                       D_y=d_y * J_y, K_pp=b_pp * a1, K_py=b_py * a1, K_yp=b_yp * J_y,
                       K_yy=b_yy * J_y, g=g)


def to_internal(c: np.ndarray) -> np.ndarray:
    """Combinations (9,) -> the solver's coordinates (log / logit / linear)."""
    c = np.asarray(c, float)
    z = c.copy()
    z[_LOG] = np.log(np.maximum(c[_LOG], 1e-12))
    cl = np.clip(c[_LOGIT], 1e-9, 1 - 1e-9)
    z[_LOGIT] = np.log(cl / (1 - cl))
    return z


def from_internal(z: Any) -> Any:
    """The solver's coordinates (9,) -> combinations (JAX or NumPy)."""
    xp = jnp if isinstance(z, jax.Array) or isinstance(z, jax.core.Tracer) else np
    return xp.where(_LOG, xp.exp(z), xp.where(_LOGIT, 1.0 / (1.0 + xp.exp(-z)), z))


def internal_slope(z: np.ndarray) -> np.ndarray:
    """``d combination / d coordinate`` (9,) at ``z``: the delta method's factors."""
    c = from_internal(np.asarray(z, float))
    return np.where(_LOG, c, np.where(_LOGIT, c * (1 - c), 1.0))


class Windows(NamedTuple):
    """The shooting windows of a log, padded to one length ``L`` (NumPy arrays).

    Attributes:
      V: (W, L, 2) voltages held over each step [V].
      y: (W, L, 2) measured angles [rad].
      w: (W, L) 1 on real samples, 0 on padding.
      fit: (W,) True for a fit window, False for a held-out one.
      start: (W,) the row of the log where each window starts.
      x0: (W, 4) initial states from :func:`smoothed_state`.
    """

    V: np.ndarray
    y: np.ndarray
    w: np.ndarray
    fit: np.ndarray
    start: np.ndarray
    x0: np.ndarray


def smoothed_state(y: np.ndarray, dt: float, n: int) -> np.ndarray:
    """``(theta, theta_dot, alpha, alpha_dot)`` at the first sample of ``y`` (n, 2).

    A least-squares quadratic through the first ``n`` samples of each angle:
    its value and slope at the first sample. A smoothing difference: an
    encoder's one-step difference is quantised to ``step / dt``.
    """
    n = min(n, y.shape[0])
    tt = np.arange(n) * dt
    A = np.stack([np.ones(n), tt, tt ** 2], axis=1)
    coef, *_ = np.linalg.lstsq(A, y[:n], rcond=None)      # (3, 2)
    return np.array([coef[0, 0], coef[1, 0], coef[0, 1], coef[1, 1]])


def make_windows(log: Log, options: IdentifyOptions) -> Windows:
    """Cut every experiment of ``log`` into windows of ``options.window`` seconds.

    A window never spans two experiments; the last one of an experiment is
    kept if it has at least the smoothing length, padded with weight 0. Every
    ``holdout_every``-th window (counting across experiments) is held out.

    Raises:
      ValueError: if the log gives fewer than two windows (one fit, one held out).
    """
    L, n_s = options.samples(log.dt)
    starts = []
    for a, b in log.blocks():
        starts += [s for s in range(a, b, L) if b - s >= max(n_s, L // 2)]
    if len(starts) < 2:
        raise ValueError(f"{log.source}: {log.n_samples} samples give {len(starts)} window(s) "
                         f"of {options.window:g} s; the fit needs at least 2 (one held out)")
    stops = {s: b for a, b in log.blocks() for s in range(a, b)}
    W = len(starts)
    V = np.zeros((W, L, 2))
    y = np.zeros((W, L, 2))
    w = np.zeros((W, L))
    x0 = np.zeros((W, 4))
    for i, s in enumerate(starts):
        e = min(s + L, stops[s])
        V[i, : e - s], y[i, : e - s], w[i, : e - s] = log.V[s:e], log.y[s:e], 1.0
        y[i, e - s:] = log.y[e - 1]
        x0[i] = smoothed_state(log.y[s:e], log.dt, n_s)
    fit_mask = (np.arange(W) % options.holdout_every) != options.holdout_every - 1
    return Windows(V=V, y=y, w=w, fit=fit_mask, start=np.asarray(starts), x0=x0)


def _simulate_window(z, x0, V, m, g, dt):
    """Angles (L, 2) of one window from ``x0`` (4,), voltages ``V`` (L, 2) held per step."""
    params = to_params(from_internal(z), m, g)
    zero = jnp.zeros((2,), x0.dtype)

    def body(x, v):
        # The voltage is held over the step (zero-order hold), as the rig's loop holds it.
        step = rk4(lambda t, xx: (plant_vf(xx, v, zero, params), None), dt)
        x_next, _ = step(0.0, x)
        return x_next, jnp.stack([x[0], x[2]])

    _, ys = jax.lax.scan(body, x0, V)
    return ys


class Linearisation(NamedTuple):
    """What :func:`linearise` returns (JAX arrays; ``W`` windows)."""

    r: Any      # (W, L, 2) weighted residuals (y_sim - y_meas) / sigma (0 on padding)
    cost: Any   # (W,) sum of squared residuals per window
    Htt: Any    # (9, 9) J_z^T J_z over the fit windows
    Htx: Any    # (W, 9, 4) J_z^T J_x per window (0 for held-out windows)
    Hxx: Any    # (W, 4, 4) J_x^T J_x per window
    gt: Any     # (9,) J_z^T r over the fit windows
    gx: Any     # (W, 4) J_x^T r per window


@functools.partial(jax.jit, static_argnames=("dt",))
def linearise(z, X0, V, y, w, fit, sigma, m, g, *, dt):
    """Residuals and Gauss-Newton blocks of every window at once (one compile per shape).

    Args:
      z: (9,) the combinations in the solver's coordinates.
      X0: (W, 4) window initial states.
      V, y, w, fit: the :class:`Windows` arrays.
      sigma: (2,) residual scale per channel [rad].
      m, g: the fixed mass and gravity.
      dt: the log's step [s] (static).
    """
    def resid(zz, x0, Vw, yw, ww):
        ys = _simulate_window(zz, x0, Vw, m, g, dt)
        r = (ys - yw) / sigma
        return jnp.where(ww[:, None] > 0, r, 0.0)

    def one(x0, Vw, yw, ww):
        r = resid(z, x0, Vw, yw, ww)
        Jz, Jx = jax.jacfwd(resid, argnums=(0, 1))(z, x0, Vw, yw, ww)   # (L, 2, 9), (L, 2, 4)
        Jz, Jx = Jz.reshape(-1, 9), Jx.reshape(-1, 4)
        rf = r.reshape(-1)
        return r, jnp.sum(rf ** 2), Jz.T @ Jz, Jz.T @ Jx, Jx.T @ Jx, Jz.T @ rf, Jx.T @ rf

    r, cost, Htt, Htx, Hxx, gt, gx = jax.vmap(one)(X0, V, y, w)
    f = fit.astype(r.dtype)
    return Linearisation(r=r, cost=cost, Htt=jnp.einsum("w,wij->ij", f, Htt),
                         Htx=Htx * f[:, None, None], Hxx=Hxx, gt=f @ gt,
                         gx=gx * f[:, None])


def _schur(lin: Linearisation, fit: np.ndarray, free: np.ndarray, lam: float):
    """The damped Gauss-Newton step ``(dz, dX)`` with the window states eliminated.

    ``free`` (9,) masks the combinations that move (the others' rows and columns
    of the reduced system are the identity's); held-out windows' states stay.
    Marquardt's scaling is floored: a combination the log does not excite has a zero row.
    """
    Htt, Htx = np.asarray(lin.Htt), np.asarray(lin.Htx)
    Hxx, gt, gx = np.asarray(lin.Hxx), np.asarray(lin.gt), np.asarray(lin.gx)
    S, rhs = core.damped(Htt, lam, np.maximum(np.diag(Htt), 1e-12)), -gt
    inv = np.zeros_like(Hxx)
    for i in np.flatnonzero(fit):
        inv[i] = np.linalg.inv(core.damped(Hxx[i], lam, np.maximum(np.diag(Hxx[i]), 1e-12)))
        S -= Htx[i] @ inv[i] @ Htx[i].T
        rhs += Htx[i] @ inv[i] @ gx[i]
    dz = core.solve_free(S, rhs, free)
    dX = np.zeros_like(gx)
    for i in np.flatnonzero(fit):
        dX[i] = -inv[i] @ (gx[i] + Htx[i].T @ dz)
    return dz, dX


def schur_hessian(lin: Linearisation, fit: np.ndarray) -> np.ndarray:
    """The Gauss-Newton Hessian of the nine coordinates with the window states eliminated."""
    S = np.array(lin.Htt)
    for i in np.flatnonzero(fit):
        Htx = np.asarray(lin.Htx[i])
        S -= Htx @ np.linalg.pinv(np.asarray(lin.Hxx[i])) @ Htx.T
    return S


@dataclasses.dataclass
class FitResult:
    """The optimum of one Levenberg-Marquardt run (NumPy values)."""

    z: np.ndarray            # (9,) coordinates
    X0: np.ndarray           # (W, 4) window initial states
    lin: Linearisation       # at the optimum
    iterations: int
    cost_history: list
    converged: bool


def fit(z0: np.ndarray, windows: Windows, sigma: np.ndarray, m: float, g: float, dt: float,
        options: IdentifyOptions, free: np.ndarray | None = None, progress: Any = None,
        X0: np.ndarray | None = None) -> FitResult:
    """Levenberg-Marquardt from ``z0`` (9,) on the fit windows; see the module docstring.

    Each trial point is linearised once by :func:`linearise`: when accepted,
    that linearisation serves the next step, so there is one compiled function
    and one evaluation per trial.

    Args:
      free: (9,) bool, the combinations that move (default all).
      progress: ``None`` or a callable ``progress(iteration, cost)`` (a bar).
      X0: initial window states (default ``windows.x0``).
    """
    free = np.ones(9, bool) if free is None else np.asarray(free, bool)
    args = tuple(jnp.asarray(a) for a in (windows.V, windows.y, windows.w, windows.fit, sigma))
    mg = (jnp.asarray(np.float64(m)), jnp.asarray(np.float64(g)))

    def lin_at(z, X):
        return linearise(jnp.asarray(z), jnp.asarray(X), *args, *mg, dt=dt)

    def fit_cost(lin):
        c = float(np.sum(np.asarray(lin.cost)[windows.fit]))
        finite = all(np.all(np.isfinite(np.asarray(a))) for a in (lin.Htt, lin.Hxx, lin.gt))
        return c if np.isfinite(c) and finite else np.inf

    def too_long(dz, z):
        # A trust region on the shared coordinates: at most a factor e per step on the
        # log / logit ones, half the value on the linear ones. A Gauss-Newton step from
        # far away can otherwise send a weakly determined ratio to exp(-700). A step
        # beyond it raises the damping (no simulation needed), so dX stays consistent.
        cap = np.where(_LOG | _LOGIT, 1.0, 0.5 * np.maximum(np.abs(z), 1e-3))
        return bool(np.any(np.abs(dz) > cap))

    z, X = np.array(z0, float), np.array(windows.x0 if X0 is None else X0, float)
    lin = lin_at(z, X)
    cost = fit_cost(lin)
    if not np.isfinite(cost):
        raise ValueError("the initial guess's simulation of the log is not finite")
    lam, history, converged, it = DAMPING.initial, [cost], False, 0
    for it in range(1, options.max_iter + 1):
        improved = False
        while not DAMPING.exhausted(lam):
            dz, dX = _schur(lin, windows.fit, free, lam)
            if too_long(dz, z):
                lam = DAMPING.rejected(lam)
                continue
            trial = lin_at(z + dz, X + dX)
            c_new = fit_cost(trial)
            if core.improves(c_new, cost):
                improved = True
                break
            lam = DAMPING.rejected(lam)
        if not improved:
            converged = True                 # no descent left at any damping
            break
        stop = core.converged(cost, c_new, dz, options.tol, STEP_TOL)
        z, X, lin, cost = z + dz, X + dX, trial, c_new
        lam = DAMPING.accepted(lam)
        history.append(cost)
        if progress is not None:
            progress(it, cost)
        if stop:
            converged = True
            break
    return FitResult(z=z, X0=X, lin=lin, iterations=it, cost_history=history,
                     converged=converged)


def _savgol(n: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """Savitzky-Golay weights (2n+1,) of the ``deriv``-th derivative at the centre."""
    k = np.arange(-n, n + 1) * dt
    A = np.vander(k, order + 1, increasing=True)
    return np.linalg.pinv(A)[deriv] * math.factorial(deriv)


def equation_error(log: Log, c_guess: np.ndarray, smooth: float = 0.025) -> np.ndarray:
    """A start for the shooting fit: eq. (1) as linear regressions on smoothed derivatives.

    Both divided equations are linear in their combinations once the rates
    and accelerations are known (the yaw one after multiplying by
    ``1 + r cos^2 theta``): a Savitzky-Golay filter (cubic, ``2 smooth``
    wide) gives them, and two least-squares solves give the nine. The noise
    in the derivatives biases them, which the shooting fit then removes. ``r``
    is not regressed (see the comment below). A
    combination that comes out non-physical (a positive one <= 0, ``c_p >= 1``)
    or whose regressor is zero (a motor never driven) keeps ``c_guess`` (the
    rig's value).

    Returns:
      (9,) combinations.
    """
    n = max(int(round(smooth / log.dt)), 3)
    w1, w2 = _savgol(n, 3, 1, log.dt), _savgol(n, 3, 2, log.dt)
    rows_p, rows_y, tp, ty = [], [], [], []
    for a, b in log.blocks():
        if b - a < 2 * n + 1:
            continue
        th, al = log.y[a:b, 0], log.y[a:b, 1]
        # correlate: np.convolve flips the kernel, the weights are for increasing time.
        d = [np.convolve(s, w[::-1], mode="valid") for s in (th, al) for w in (w1, w2)]
        dth, ddth, dal, ddal = d
        thc = th[n: b - a - n]
        Vc = 0.5 * (log.V[a + n: b - n] + log.V[a + n - 1: b - n - 1])  # centred on t_k
        s, c = np.sin(thc), np.cos(thc)
        rows_p.append(np.stack([-c, -dth, -dal ** 2 * s * c, Vc[:, 0], Vc[:, 1]], axis=1))
        tp.append(ddth)
        rows_y.append(np.stack([-dal, Vc[:, 0], Vc[:, 1]], axis=1))
        ty.append(np.stack([ddal, 2 * dal * dth * s * c - ddal * c ** 2], axis=1))
    if not rows_p:
        return np.asarray(c_guess, float)
    cp = np.linalg.lstsq(np.concatenate(rows_p), np.concatenate(tp), rcond=None)[0]
    # r multiplies a regressor that holds the target itself (alpha_ddot cos^2): a noisy
    # derivative on both sides would bias it badly. r is taken from the pitch's c_p
    # and the guess's inertia ratio a1 / J_y; the yaw regression fits the other three.
    c_p = cp[2] if 0 < cp[2] < 1 else c_guess[2]
    r = c_p * c_guess[5] / c_guess[2]
    ty = np.concatenate(ty)
    cy = np.linalg.lstsq(np.concatenate(rows_y), ty[:, 0] - r * ty[:, 1], rcond=None)[0]
    c = np.array([cp[0], cp[1], cp[2], cp[3], cp[4], r, cy[0], cy[1], cy[2]])
    # A regressor that is (nearly) zero -- a motor never driven -- tells nothing.
    norms = np.concatenate([np.linalg.norm(np.concatenate(rows_p), axis=0)[:5], [np.inf],
                            np.linalg.norm(np.concatenate(rows_y), axis=0)])
    unexcited = norms <= 1e-9 * np.max(norms[np.isfinite(norms)])
    bad = unexcited | (_LOG & ~(c > 0)) | (_LOGIT & ~((c > 0) & (c < 1))) | ~np.isfinite(c)
    return np.where(bad, c_guess, c)
