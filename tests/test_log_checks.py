"""Plausibility against the rig: degrees, milliseconds, voltages beyond the limits (clipped, or
refused far beyond), rates that disagree with the angles, logs that excite nothing; each refusal
is one line naming the file and the flag that overrides it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.identify.log_checks import FLAGS, Allow, check_log
from heli_jax.identify.logs import Log, LogError

QUANSER = hj.get_rig("quanser_2dof")            # +-24/15 V, 1 kHz, pitch +-0.7 rad
N = 3000


def _log(dt=1e-3, theta_scale=1.0, alpha_scale=1.0, V=None, rates=False, yaw_spin=1.0):
    t = np.arange(N) * dt
    s = np.arange(N) * 1e-3                     # the motion's own clock
    theta = 0.4 * np.sin(2 * s)
    alpha = yaw_spin * s + 0.2 * np.sin(3 * s)   # a free axis: it winds up
    V = np.stack([3 + 2 * np.sin(5 * s), 4 * np.cos(3 * s)], 1) if V is None else V
    r = None
    if rates:
        r = np.stack([0.8 * np.cos(2 * s), yaw_spin + 0.6 * np.cos(3 * s)], 1) / (dt / 1e-3)
    return Log(t=t, V=V, y=np.stack([theta_scale * theta, alpha_scale * alpha], 1),
               experiment=np.zeros(N, np.int64), names=("",), dt=dt, source="lab.csv", rates=r)


def _refused(log, rig, check, match):
    with pytest.raises(LogError, match=match) as e:
        check_log(log, rig)
    msg = str(e.value)
    assert msg.startswith("lab.csv: ") and msg.endswith(f"{FLAGS[check]} overrides this check")
    assert "\n" not in msg
    check_log(log, rig, Allow(**{check: True}))  # the flag lets it through


def test_a_plausible_log_passes_unchanged():
    log = _log(rates=True)
    assert check_log(log, QUANSER) is log
    # The Aero's yaw turned through 8.8 rad in 35 s: a free axis has no range.
    spun = _log(yaw_spin=7.0)
    assert np.ptp(spun.y[:, 1]) > 20 and check_log(spun, QUANSER) is spun


def test_degrees_are_refused_on_both_axes():
    _refused(_log(theta_scale=180 / np.pi, alpha_scale=180 / np.pi), QUANSER, "angles",
             "theta spans -22.92 ... 22.92 rad, beyond the rig's pitch range -0.7 ... 0.7 rad: "
             "in degrees\\? \\(as radians it would span -0.4 ... 0.4")
    # Only the free yaw in degrees: its speed gives it away (about 1.6 rad/s as radians).
    _refused(_log(alpha_scale=180 / np.pi), QUANSER, "angles",
             "alpha \\(a free axis\\) moves at .* rad/s .* in degrees\\?")
    # No pitch range stated (the Aero): a beam beyond +-pi/2 is implausible.
    aero = dataclasses.replace(QUANSER, pitch_range=None)
    _refused(_log(theta_scale=180 / np.pi), aero, "angles",
             "beyond the rig's plausible pitch \\(no range stated\\)")
    # A pitch read from the bottom stop (an encoder zeroed there) fits the width: an offset.
    off = _log()
    off = dataclasses.replace(off, y=off.y + [0.7, 0.0])
    _refused(off, QUANSER, "angles", "an offset\\?")


def test_milliseconds_are_refused():
    _refused(_log(dt=1.0), QUANSER, "step",
             "the sample step 1 s is 1000x the rig's loop period 0.001 s \\(1000 Hz\\): time in "
             "milliseconds\\?")
    check_log(_log(dt=2e-3), QUANSER)           # a log at half the loop rate is fine
    paper = hj.get_rig("paper")                  # no loop rate: an absolute bound
    _refused(_log(dt=1.0), paper, "step", "longer than 0.05 s: time in milliseconds")


def test_voltages_beyond_the_limits_are_clipped_with_a_note():
    V = np.stack([np.linspace(-30, 30, N), np.linspace(0, 36, N)], 1)
    out = check_log(_log(V=V), QUANSER)
    np.testing.assert_array_equal(out.V, np.clip(V, [-24, -15], [24, 15]))
    assert len(out.notes) == 2 and "V_y beyond +-15 V in 1750 of 3000 samples (up to 36 V)" \
        in out.notes[1] and "clipped" in out.notes[0]
    mv = np.stack([1e3 * np.sin(np.arange(N) * 1e-2), np.zeros(N) + 1], 1)
    _refused(_log(V=mv), QUANSER, "voltage", "V_p reaches 1000 V, 41.7x the rig's limit "
             "\\+-24 V: another unit \\(mV\\?\\)")
    clipped = check_log(_log(V=mv), QUANSER, Allow(voltage=True))
    assert np.abs(clipped.V[:, 0]).max() == 24


def test_logs_that_excite_nothing_are_refused():
    flat = np.tile([1.0, 2.0], (N, 1))
    _refused(_log(V=flat), QUANSER, "still", "both voltages are constant \\(V_p = 1 V, "
             "V_y = 2 V\\): the log excites nothing")
    still = _log()
    still = dataclasses.replace(still, y=np.zeros((N, 2)) + 1e-4 * (np.arange(N) % 2)[:, None])
    _refused(still, QUANSER, "still", "nothing moves: theta spans 0 ... 0.0001")
    one = _log(V=np.stack([np.sin(np.arange(N) * 1e-2), np.zeros(N)], 1))
    out = check_log(one, QUANSER)
    assert out.notes == ("lab.csv: V_y is constant (0 V): the terms it drives cannot be "
                         "identified from this log",)


@pytest.mark.parametrize("factor, match", [
    (-1.0, "a flipped sign\\? \\(sign = -1\\)"),
    (180 / np.pi, "in degrees per second\\?"),
    (10.0, "another scale, or another signal\\?"),
    (0.0, "alpha_dot is zero throughout|theta_dot is zero throughout"),
])
def test_rates_that_disagree_with_the_angles(factor, match):
    log = _log(rates=True)
    log = dataclasses.replace(log, rates=log.rates * factor)
    _refused(log, QUANSER, "rates", match)


def test_the_checks_run_in_order_and_the_first_failure_is_reported():
    # Milliseconds also slow every motion down 1000x; the step is what is wrong.
    both = _log(dt=1.0, theta_scale=180 / np.pi)
    with pytest.raises(LogError, match="milliseconds.*--allow-step overrides"):
        check_log(both, QUANSER)
    with pytest.raises(LogError, match="degrees.*--allow-angles overrides"):
        check_log(both, QUANSER, Allow(step=True))
