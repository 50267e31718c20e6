"""Performance metrics of saved trajectories, and the one definition of RMS voltage.

Every function takes saved times ``t`` and a signal, and reduces over time
only. The batch convention is the user's, a *leading* batch axis: ``t`` of
shape (n,) with a signal (n, ...) for one trajectory (``simulate``), or ``t``
of shape (B, n) with a signal (B, n, ...) for a batch (``jax.vmap(simulate)``
or :func:`heli_jax.simulate_batch`); the axis after ``t``'s is time, and the
results have the batch axes first, then the components. The trajectories of
a batch share one time grid (``t[0]`` is used). The internal batch-last layout
of :func:`heli_jax.sim.rollout`, ``t`` (n,) with a signal (n, 2, B), works too,
as any trailing axes do. Given a
JAX array (or a tracer, under ``jit``/``vmap``) they compute in ``jax.numpy``;
given only NumPy arrays, in NumPy, which spares one-off evaluations the compile
of small XLA programs. Sums over time use the trapezoidal rule on the saved
grid; a window ``[t_start, t_end]`` keeps the samples with ``t >= t_start``.

Definitions (``e`` a tracking or estimation error, ``v`` a voltage):

* settling time -- the earliest saved time ``t_s`` with ``|e(t)| <= tol`` for
  every saved ``t >= t_s``; ``tol = band * scale + atol``, with ``band = 0.02``
  (the 2 % band) and ``scale = |e(0)|`` (the initial error) by default; ``inf``
  if the last sample is still outside the band.
* steady-state error -- the mean of ``|e|`` over the last ``window`` seconds.
* ISE -- ``int e^2 dt`` over the window; RMS error -- ``sqrt(ISE / duration)``.
* peak ``|v|`` and RMS ``|v|`` over the window.
* RMS voltage -- :func:`rms_voltage`: ``sqrt(int V_p^2 + V_y^2 dt / (2 t_f))``,
  the quadratic mean over time *and* the two channels, i.e. the RMS voltage
  of one channel, averaged in the square. Every table of the project that says
  "RMS |V|" uses it; the per-channel values of :func:`trajectory_metrics`
  (``v_rms``) have it as their quadratic mean.
* chattering index -- the total variation of ``v`` per second over the window,
  ``sum_k |v_{k+1} - v_k| / duration`` [V/s]. It depends on the sampling: use
  every step (``save_every = 1``) when comparing controllers.

The chattering family (:func:`chattering_family`, per channel; every table
that shows chattering shows all three) adds to it, on the saved grid of
intervals ``h_k = t_{k+1} - t_k``:

* RMS dV/dt -- :func:`rms_slew`: ``sqrt(sum_k (v_{k+1} - v_k)^2 / h_k / duration)``
  [V/s], the discrete ``sqrt(int (dv/dt)^2 dt / duration)``. Squared, a jump
  counts more than the same change spread over many steps: it is the one of
  the three that punishes steps the most.
* high-band share -- :func:`high_band_share`: the fraction of the voltage's
  power (its mean square, DC included) above ``f_band`` [Hz]
  (:data:`HIGH_BAND_HZ` by default), from the FFT of the window.

How the saved interval ``h`` limits them. A sampled-data loop holds its
voltages over the control period ``T_c`` and steps them at the control
instants. Saved at ``h <= T_c`` the total variation is exact, and saved at
``h = T_c`` (``save_every = control_every``) the RMS dV/dt is the slew of the
held voltages (:attr:`heli_jax.Metrics.slew_p`, accumulated online, is the
same sum); at ``h < T_c`` every jump counts ``T_c / h`` times more, and at
``h > T_c`` both lose what moves between samples. The spectrum reaches the
Nyquist frequency ``1 / (2 h)``: power above it folds back below (aliasing),
and a band at or above it cannot be measured (a ``ValueError``).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["settling_time", "steady_state_error", "ise", "rms", "peak_abs", "rms_abs",
           "rms_voltage", "chattering_index", "rms_slew", "high_band_share",
           "chattering_family", "HIGH_BAND_HZ", "tracking_error", "estimation_error",
           "trajectory_metrics"]

N_CHANNELS = 2  # voltages (V_p, V_y)
# Lower edge of the high band [Hz]. The rotors lag the voltage by about 0.17 s
# (Quanser Aero, measured), a bandwidth of 1/(2 pi 0.17 s) ~ 1 Hz, and the tracked
# references are below 0.2 Hz: power a decade above the rotors' bandwidth cannot
# move the helicopter and only heats and buzzes the motors. A rig with faster
# rotors passes its own band (about 10x its rotor bandwidth).
HIGH_BAND_HZ = 10.0


def _xp(*arrays: Any):
    """``jax.numpy`` if any input is a JAX array (or tracer), else ``numpy``."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def _asarrays(*arrays: Any):
    xp = _xp(*arrays)
    return (xp,) + tuple(xp.asarray(a) for a in arrays)


def _layout(xp, t: Any, *signals: Any):
    """Move leading batch axes (those of ``t`` before its time axis) to the end.

    Returns ``(t (n,), signals with time first, back)``, where ``back`` moves
    the trailing batch axes of a result to the front again.
    """
    nb = t.ndim - 1
    if nb <= 0:
        return t, signals, lambda r: r
    lead = tuple(range(nb))
    moved = tuple(xp.moveaxis(s, lead, tuple(range(s.ndim - nb, s.ndim))) for s in signals)

    def back(r):
        r = xp.asarray(r)
        return xp.moveaxis(r, tuple(range(r.ndim - nb, r.ndim)), lead)

    return t[(0,) * nb], moved, back


def _tb(t: Any, like: Any):
    """``t`` reshaped to broadcast against ``like`` (time axis 0)."""
    return t.reshape(t.shape + (1,) * (like.ndim - 1))


def _per_component(xp, v: Any, like: Any):
    """A per-component ``v`` of shape (c,) (or a scalar) reshaped to broadcast
    against ``like`` of shape (n, c, ...), i.e. against ``like.shape[1:]``."""
    v = xp.asarray(v)
    return v.reshape(v.shape + (1,) * (like.ndim - 1 - v.ndim)) if v.ndim else v


def _window(xp, t: Any, t_start: Any):
    # Half a sample of slack so a t_start on the grid is included despite rounding.
    dt = xp.abs(t[-1] - t[0]) / max(t.shape[0] - 1, 1)
    return t >= t_start - 0.5 * dt


def _duration(xp, t: Any, t_start: Any):
    w = _window(xp, t, t_start)
    return t[-1] - xp.min(xp.where(w, t, xp.inf))


def settling_time(t: Any, e: Any, *, band: float = 0.02, scale: Any = None,
                  atol: Any = 0.0):
    """Time after which ``|e|`` stays within ``tol = band * scale + atol``.

    Args:
      t: (n,) saved times [s].
      e: (n, ...) error signal.
      band: relative band (0.02 = 2 %).
      scale: reference magnitude per component, shape ``e.shape[1:]``, or (c,)
        for ``e`` of shape (n, c, ...), or a scalar; ``|e(0)|`` by default.
      atol: absolute allowance added to the band (e.g. a known noise floor),
        shaped like ``scale``.

    Returns:
      ``e.shape[1:]`` settling times [s]: ``t[0]`` if ``e`` is never outside
      the band, ``inf`` if it is outside at the last sample.
    """
    xp, t, e = _asarrays(t, e)
    t, (e,), back = _layout(xp, t, e)
    scale = xp.abs(e[0]) if scale is None else _per_component(xp, scale, e)
    tol = band * scale + _per_component(xp, atol, e)
    n = e.shape[0]
    idx = xp.arange(n).reshape((n,) + (1,) * (e.ndim - 1))
    last_out = xp.max(xp.where(xp.abs(e) > tol, idx, -1), axis=0)
    t_after = t[xp.clip(last_out + 1, 0, n - 1)]
    return back(xp.where(last_out >= n - 1, xp.inf, t_after))


def steady_state_error(t: Any, e: Any, window: float = 2.0):
    """Mean ``|e|`` over the final ``window`` seconds, shape ``e.shape[1:]``."""
    xp, t, e = _asarrays(t, e)
    t, (e,), back = _layout(xp, t, e)
    m = _tb(_window(xp, t, t[-1] - window), e)
    return back(xp.sum(xp.abs(e) * m, axis=0) / xp.sum(m, axis=0))


def ise(t: Any, e: Any, t_start: float = 0.0):
    """Integral of ``e^2`` over ``[t_start, t_end]`` (trapezoidal), shape ``e.shape[1:]``."""
    xp, t, e = _asarrays(t, e)
    t, (e,), back = _layout(xp, t, e)
    w = _window(xp, t, t_start)
    m = _tb(w[1:] & w[:-1], e)
    dt = _tb(xp.diff(t), e)
    e2 = e ** 2
    return back(xp.sum(0.5 * dt * (e2[1:] + e2[:-1]) * m, axis=0))


def rms(t: Any, e: Any, t_start: float = 0.0):
    """Root mean square ``sqrt(ISE / duration)`` over ``[t_start, t_end]``."""
    xp, t, e = _asarrays(t, e)
    t0 = t[(0,) * (t.ndim - 1)]
    return xp.sqrt(ise(t, e, t_start) / _duration(xp, t0, t_start))


def peak_abs(t: Any, v: Any, t_start: float = 0.0):
    """``max |v|`` over ``[t_start, t_end]``, shape ``v.shape[1:]``."""
    xp, t, v = _asarrays(t, v)
    t, (v,), back = _layout(xp, t, v)
    m = _tb(_window(xp, t, t_start), v)
    return back(xp.max(xp.where(m, xp.abs(v), 0.0), axis=0))


def rms_abs(t: Any, v: Any, t_start: float = 0.0):
    """RMS of ``v`` over ``[t_start, t_end]`` (same as :func:`rms`, named for voltages)."""
    return rms(t, v, t_start)


def rms_voltage(effort: Any, t_final: Any):
    """RMS applied voltage per channel, ``sqrt(effort / (2 t_final))`` [V].

    Args:
      effort: the online :attr:`heli_jax.Metrics.effort`, ``int V_p^2 + V_y^2 dt``
        [V^2 s], any shape (one value per trajectory).
      t_final: the horizon it was accumulated over [s].
    """
    xp = _xp(effort)
    return xp.sqrt(xp.asarray(effort) / (N_CHANNELS * t_final))


def chattering_index(t: Any, v: Any, t_start: float = 0.0):
    """Total variation of ``v`` per second over ``[t_start, t_end]`` [units of v / s]."""
    xp, t, v = _asarrays(t, v)
    t, (v,), back = _layout(xp, t, v)
    w = _window(xp, t, t_start)
    m = _tb(w[1:] & w[:-1], v)
    tv = xp.sum(xp.abs(xp.diff(v, axis=0)) * m, axis=0)
    return back(tv / _duration(xp, t, t_start))


def rms_slew(t: Any, v: Any, t_start: float = 0.0):
    """RMS of ``dv/dt`` over ``[t_start, t_end]`` on the saved grid [units of v / s].

    ``sqrt(sum_k (v_{k+1} - v_k)^2 / h_k / duration)`` over the intervals inside
    the window (module docstring: what the saved interval ``h`` does to it).
    """
    xp, t, v = _asarrays(t, v)
    t, (v,), back = _layout(xp, t, v)
    w = _window(xp, t, t_start)
    m = _tb(w[1:] & w[:-1], v)
    s = xp.sum(xp.diff(v, axis=0) ** 2 / _tb(xp.diff(t), v) * m, axis=0)
    return back(xp.sqrt(s / _duration(xp, t, t_start)))


def high_band_share(t: Any, v: Any, f_band: float = HIGH_BAND_HZ, t_start: float = 0.0):
    """Fraction of the power of ``v`` above ``f_band`` [Hz] over ``[t_start, t_end]``.

    With ``X_k`` the DFT of the ``N`` samples in the window (a uniform grid of
    interval ``h``, a rectangular window) at ``f_k = k / (N h)``, the share is
    ``sum_{f_k > f_band} |X_k|^2 / sum_k |X_k|^2`` over all ``N`` bins, i.e. by
    Parseval the part of the mean square of ``v`` (DC included) that lies
    above the band; 0 for a signal that is zero throughout. A window of a
    whole number of periods puts a sine's power in its own bin; otherwise
    some leaks into the neighbouring ones.

    ``t`` must be concrete (the window's length sets the FFT's); ``v`` may be
    traced.

    Raises:
      ValueError: if ``f_band`` is not below the Nyquist frequency ``1 / (2 h)``
        of the saved grid, or ``t`` is traced.
    """
    if isinstance(t, jax.core.Tracer):
        raise ValueError("high_band_share needs concrete saved times t (the window's length "
                         "sets the FFT's); compute it outside jit")
    t = np.asarray(t)
    xp = _xp(v)
    v = xp.asarray(v)
    tt, (v,), back = _layout(xp, t, v)
    i0 = int(np.argmax(np.asarray(_window(np, tt, t_start))))
    n = tt.shape[0] - i0
    h = (tt[-1] - tt[i0]) / max(n - 1, 1)
    nyquist = 0.5 / h
    if not f_band < nyquist:
        raise ValueError(f"f_band {f_band:g} Hz is not below the Nyquist frequency "
                         f"{nyquist:g} Hz of the saved interval {h:g} s")
    power = xp.abs(xp.fft.fft(v[i0:], axis=0)) ** 2
    f = np.abs(np.fft.fftfreq(n, h))
    high = _tb(xp.asarray(f > f_band, power.dtype), power)
    total = xp.sum(power, axis=0)
    share = xp.sum(power * high, axis=0) / xp.where(total > 0, total, 1.0)
    return back(share)


def chattering_family(t: Any, v: Any, t_start: float = 0.0,
                      f_band: float = HIGH_BAND_HZ) -> dict:
    """The three chattering measures of ``v`` over ``[t_start, t_end]``, per component.

    Returns:
      ``{"chattering": total variation per second, "slew_rms": RMS dv/dt,
      "high_band_share": power share above f_band}``, each shaped
      ``v.shape[1:]`` (module docstring; ``t`` concrete, as for :func:`high_band_share`).
    """
    return {"chattering": chattering_index(t, v, t_start), "slew_rms": rms_slew(t, v, t_start),
            "high_band_share": high_band_share(t, v, f_band, t_start)}


def tracking_error(traj: Any):
    """``(theta - theta_r, alpha - alpha_r)`` of a :class:`~heli_jax.Trajectory`.

    Shape (n, 2) for one trajectory, (B, n, 2) for a batch (the layout of ``traj.ref``).
    """
    xp, x, ref = _asarrays(traj.x, traj.ref)
    ax = xp.ndim(traj.t)                       # the component axis follows time
    return xp.stack([xp.take(x, 0, axis=ax), xp.take(x, 2, axis=ax)], axis=ax) - ref


def estimation_error(traj: Any):
    """Observer error ``x - x_hat`` of a :class:`~heli_jax.Trajectory`, shaped like ``traj.x``."""
    xp, x, xh = _asarrays(traj.x, traj.x_hat)
    return x - xh


def trajectory_metrics(traj: Any, *, band: float = 0.02, ss_window: float = 2.0,
                       t_chatter: float = 0.0, obs_floor: Any = 0.0,
                       f_band: float | None = None) -> dict:
    """All of the above for one (or a trailing-batch) :class:`~heli_jax.Trajectory`.

    Args:
      traj: one trajectory (``simulate``), a batch with a leading axis
        (``jax.vmap(simulate)``, ``simulate_batch``), or ``rollout``'s batch-last one.
      band: relative band of the settling times.
      ss_window: final window of the steady-state error [s].
      t_chatter: start of the window of the chattering index [s] (after the
        initial transient, so that it measures switching, not the transient).
      obs_floor: absolute allowance of the observer convergence time, (4,) or
        scalar: e.g. the estimation error that a bounded disturbance sustains.
      f_band: with a band [Hz], also ``high_band_share`` of the voltages
        (:func:`high_band_share`, from ``t_chatter`` on; ``traj`` concrete).

    Returns:
      A dict of arrays; per-channel entries have an axis of 2 (pitch, yaw) or
      4 (the state components) after the batch axes (before them for the
      batch-last layout), and ``*_max`` entries the worst one:
      ``settling_time``, ``settling_time_max``, ``steady_state_error``, ``ise``,
      ``ise_total``, ``rms_error``, ``v_peak``, ``v_rms``, ``chattering``,
      ``chattering_total``, ``slew_rms`` (:func:`rms_slew`, from ``t_chatter``),
      ``observer_time``, ``observer_time_max``.
    """
    xp, t, V = _asarrays(traj.t, traj.V)
    if xp is jnp:
        # One compiled call: run op by op, the dozens of small reductions below
        # each compile on their first use (measured: tens of seconds on 2 cores).
        out = _trajectory_metrics_jit(traj, band=band, ss_window=ss_window,
                                      t_chatter=t_chatter, obs_floor=obs_floor)
    else:
        out = _trajectory_metrics(traj, band=band, ss_window=ss_window, t_chatter=t_chatter,
                                  obs_floor=obs_floor)
    if f_band is not None:
        t, (V,), back = _layout(np, np.asarray(traj.t), np.asarray(traj.V))
        out["high_band_share"] = back(high_band_share(t, V, f_band, t_chatter))
    return out


def _trajectory_metrics(traj: Any, *, band: float, ss_window: float, t_chatter: float,
                        obs_floor: Any) -> dict:
    xp, t, V = _asarrays(traj.t, traj.V)
    t, (e, eo, V), back = _layout(xp, t, tracking_error(traj), estimation_error(traj), V)
    ts = settling_time(t, e, band=band)
    to = settling_time(t, eo, band=band, atol=obs_floor)
    ch = chattering_index(t, V, t_chatter)
    ise_ = ise(t, e)
    out = dict(
        settling_time=ts, settling_time_max=xp.max(ts, axis=0),
        steady_state_error=steady_state_error(t, e, ss_window),
        ise=ise_, ise_total=xp.sum(ise_, axis=0), rms_error=rms(t, e),
        v_peak=peak_abs(t, V), v_rms=rms_abs(t, V),
        chattering=ch, chattering_total=xp.sum(ch, axis=0),
        slew_rms=rms_slew(t, V, t_chatter),
        observer_time=to, observer_time_max=xp.max(to, axis=0))
    return {k: back(v) for k, v in out.items()}


_trajectory_metrics_jit = jax.jit(_trajectory_metrics,
                                  static_argnames=("band", "ss_window", "t_chatter"))
