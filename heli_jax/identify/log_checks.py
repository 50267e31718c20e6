"""Is a log plausible for this rig? The checks before a fit, each with the flag that overrides it.

A log that reads cleanly can still be wrong for the rig it is fitted to, and
then a fit returns confident nonsense (angles in degrees give accelerations
per volt 57 times too large). :func:`check_log` compares one run's
:class:`~heli_jax.identify.logs.Log` with the :class:`~heli_jax.model.rig.Rig`:

* **angles** -- the pitch against the rig's ``pitch_range`` (``±pi/2``, a beam
  on its stops, when the rig states none), widened by 10 % of its width. The
  yaw turns freely (a slip ring), so it has no range: its speed is checked
  instead, the 99.5th percentile of ``|Δalpha| / dt`` against
  :data:`FREE_RATE_MAX`. Both catch a log in degrees, and the message says so
  when the angles divided by 57.3 would fit. Flag ``--allow-angles``.
* **step** -- the sample step against the rig's loop period: more than
  :data:`STEP_FACTOR` times apart is another time unit (milliseconds);
  without a loop rate, a step over :data:`STEP_MAX` s. Flag ``--allow-step``.
* **voltages** -- beyond the rig's ``v_max``, a log recorded before the
  amplifier's saturation: clipped to the limit with a note, as the rig
  received them. Beyond :data:`VOLTAGE_FACTOR` times the limit, another unit
  or another rig: refused. Flag ``--allow-voltage`` (clips anyway).
* **rates** -- logged rates against the angles' derivative (central
  differences): the least-squares ratio must be within 1/2 ... 2 (a flipped
  sign gives -1, degrees per second 1/57). Flag ``--allow-rates``.
* **excitation** -- both voltages constant, or both angles still (within two
  encoder counts, or 2 mrad without encoders): the log excites nothing. One
  constant voltage is a note: its terms cannot be identified. Flag
  ``--allow-still`` (a free-decay run, for instance).

A refusal is one line: the file, what looks wrong, and the flag.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .logs import Log, LogError
from ..cli.io import one_line

__all__ = ["Allow", "FLAGS", "check_log", "FREE_RATE_MAX", "STEP_FACTOR", "STEP_MAX",
           "VOLTAGE_FACTOR"]

FREE_RATE_MAX = 20.0     # rad/s: over 3 turns a second, beyond what rotors give a yaw beam
STEP_FACTOR = 20.0       # a log may be decimated or oversampled, not 1000x (ms for s)
STEP_MAX = 0.05          # s: without a loop rate, 20 Hz is too slow for a 1-s transient
VOLTAGE_FACTOR = 3.0     # the Aero's pre-saturation commands reach 1.5x its +-24 V
PITCH_DEFAULT = (-math.pi / 2, math.pi / 2)
STILL_RAD = 2e-3         # rad, without encoders
FLAT_V = 1e-3            # V: a voltage moving less than a DAC count is constant
DEG = math.pi / 180.0


@dataclasses.dataclass(frozen=True)
class Allow:
    """Which checks the user overrides (each ``True`` skips one; see the module docstring)."""

    angles: bool = False
    step: bool = False
    voltage: bool = False
    rates: bool = False
    still: bool = False


FLAGS = {f.name: "--allow-" + f.name for f in dataclasses.fields(Allow)}


def _refuse(log: Log, check: str, msg: str) -> LogError:
    return LogError(one_line(f"{log.source}: {msg}; {FLAGS[check]} overrides this check"))


def _span(x: np.ndarray) -> str:
    return f"{x.min():.4g} ... {x.max():.4g}"


def _check_step(log: Log, rig) -> None:
    if rig.control_rate is not None:
        period = 1.0 / rig.control_rate
        ratio = log.dt / period
        if ratio > STEP_FACTOR or ratio < 1.0 / STEP_FACTOR:
            hint = (": time in milliseconds? (scale = 0.001 for t in the mapping)"
                    if 300 < ratio < 3000 else "")
            raise _refuse(log, "step", f"the sample step {log.dt:.6g} s is {ratio:.4g}x the "
                          f"rig's loop period {period:.6g} s ({rig.control_rate:g} Hz){hint}")
    elif log.dt > STEP_MAX:
        raise _refuse(log, "step", f"the sample step {log.dt:.6g} s is longer than "
                      f"{STEP_MAX:g} s: time in milliseconds? (scale = 0.001 for t in the "
                      f"mapping)")


def _check_range(log: Log, j: int, name: str, lim: tuple, what: str) -> None:
    lo, hi = lim
    pad = 0.1 * (hi - lo)
    x = log.y[:, j]
    if x.min() >= lo - pad and x.max() <= hi + pad:
        return
    hints = []
    if np.ptp(x) <= hi - lo + 2 * pad:
        hints.append("an offset? (offset = ... in the mapping)")
    if x.min() * DEG >= lo - pad and x.max() * DEG <= hi + pad:
        hints.append(f"in degrees? (as radians it would span {_span(x * DEG)}; "
                     f"scale = {DEG:.9g})")
    hint = (": " + " or ".join(hints)) if hints else ""
    raise _refuse(log, "angles", f"{name} spans {_span(x)} rad, beyond the rig's {what} "
                  f"{lo:.4g} ... {hi:.4g} rad{hint}")


def _check_free(log: Log, j: int, name: str) -> None:
    speed = []
    for a, b in log.blocks():
        if b - a > 1:
            speed.append(np.abs(np.diff(log.y[a:b, j])) / log.dt)
    if not speed:
        return
    q = float(np.percentile(np.concatenate(speed), 99.5))
    if q > FREE_RATE_MAX:
        hint = (": in degrees? (scale = 0.0174532925)" if q * DEG <= FREE_RATE_MAX else "")
        raise _refuse(log, "angles", f"{name} (a free axis) moves at {q:.4g} rad/s (99.5th "
                      f"percentile of its steps), faster than {FREE_RATE_MAX:g} rad/s{hint}")


def _check_angles(log: Log, rig) -> None:
    pitch = rig.pitch_range if rig.pitch_range is not None else PITCH_DEFAULT
    what = "pitch range" if rig.pitch_range is not None else "plausible pitch (no range stated)"
    _check_range(log, 0, "theta", pitch, what)
    yaw = getattr(rig, "yaw_range", None)      # a rig whose yaw has stops may state them
    if yaw is not None:
        _check_range(log, 1, "alpha", yaw, "yaw range")
    else:
        _check_free(log, 1, "alpha")


def _check_rates(log: Log, rig) -> None:
    if log.rates is None:
        return
    steps = rig.encoder_step or (STILL_RAD / 2, STILL_RAD / 2)
    for j, (name, rate) in enumerate((("theta", "theta_dot"), ("alpha", "alpha_dot"))):
        d = np.concatenate([np.gradient(log.y[a:b, j], log.dt) for a, b in log.blocks()
                            if b - a > 2] or [np.zeros(0)])
        r = np.concatenate([log.rates[a:b, j] for a, b in log.blocks() if b - a > 2]
                           or [np.zeros(0)])
        if np.ptp(log.y[:, j]) < 10 * steps[j] or d.size == 0:
            continue                            # too little motion to compare
        rr = float(r @ r)
        if rr == 0.0:
            raise _refuse(log, "rates", f"{rate} is zero throughout while {name} moves")
        ratio = float(d @ r) / rr
        if 0.5 <= ratio <= 2.0:
            continue
        hint = (": a flipped sign? (sign = -1)" if -2.0 <= ratio <= -0.5 else
                ": in degrees per second?" if abs(ratio * 57.29578 - 1) < 0.5 else
                ": another scale, or another signal?")
        raise _refuse(log, "rates", f"{rate} disagrees with the derivative of {name}: the "
                      f"derivative is {ratio:.4g}x the logged rate, not 1{hint}")


def _clip(log: Log, rig, allow: Allow) -> Log:
    if rig.v_max is None or np.all(np.abs(log.V) <= np.asarray(rig.v_max) * (1 + 1e-9)):
        return log
    V = log.V.copy()
    notes = list(log.notes)
    for j, (name, lim) in enumerate(zip(("V_p", "V_y"), rig.v_max)):
        peak = float(np.max(np.abs(V[:, j])))
        if peak <= lim * (1 + 1e-9):
            continue
        if peak > VOLTAGE_FACTOR * lim and not allow.voltage:
            raise _refuse(log, "voltage", f"{name} reaches {peak:.4g} V, {peak / lim:.3g}x "
                          f"the rig's limit +-{lim:g} V: another unit (mV?) or another "
                          f"rig's limits? ({FLAGS['voltage']} clips it to the limit)")
        n = int(np.sum(np.abs(V[:, j]) > lim))
        notes.append(f"{log.source}: {name} beyond +-{lim:g} V in {n} of {V.shape[0]} samples "
                     f"(up to {peak:.4g} V), clipped to the limit: logged before the "
                     f"amplifier's saturation, the rig received the clipped voltage")
        V[:, j] = np.clip(V[:, j], -lim, lim)
    return dataclasses.replace(log, V=V, notes=tuple(notes))


def _check_excitation(log: Log, rig, allow: Allow) -> Log:
    flat = [float(np.ptp(log.V[:, j])) <= FLAT_V for j in range(2)]
    steps = rig.encoder_step or (STILL_RAD / 2, STILL_RAD / 2)
    still = [float(np.ptp(log.y[:, j])) <= 2 * steps[j] for j in range(2)]
    if not allow.still:
        if all(flat):
            raise _refuse(log, "still", f"both voltages are constant (V_p = "
                          f"{log.V[0, 0]:.4g} V, V_y = {log.V[0, 1]:.4g} V): the log excites "
                          f"nothing")
        if all(still):
            raise _refuse(log, "still", f"nothing moves: theta spans {_span(log.y[:, 0])} and "
                          f"alpha {_span(log.y[:, 1])} rad, within two encoder counts")
    notes = [f"{log.source}: {name} is constant ({log.V[0, j]:.4g} V): the terms it drives "
             f"cannot be identified from this log"
             for j, name in enumerate(("V_p", "V_y")) if flat[j] and not all(flat)]
    return dataclasses.replace(log, notes=log.notes + tuple(notes)) if notes else log


def check_log(log: Log, rig, allow: Allow = Allow()) -> Log:
    """``log`` checked against ``rig`` (see the module docstring), its voltages clipped.

    Args:
      log: one run's :class:`~heli_jax.identify.logs.Log`.
      rig: the :class:`~heli_jax.model.rig.Rig` it is fitted to (limits, loop rate,
        encoders, pitch range).
      allow: the checks to skip.

    Returns:
      The log with its voltages clipped to ``rig.v_max``, and a note for each change.

    Raises:
      LogError: one line naming the file, what looks wrong and the flag that overrides it.
    """
    if not allow.step:
        _check_step(log, rig)
    if not allow.angles:
        _check_angles(log, rig)
    if not allow.rates:
        _check_rates(log, rig)
    log = _clip(log, rig, allow)
    return _check_excitation(log, rig, allow)
