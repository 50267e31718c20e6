"""The chattering family of heli_jax.evaluation.metrics against hand computations: a sine, a square wave,
quantised steps; the online slew of the sampled loop against the same sum on the saved grid."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from heli_jax.evaluation import metrics


def _sine(a, f, h, periods, endpoint=True):
    n = int(round(periods / (f * h)))
    t = np.arange(n + (1 if endpoint else 0)) * h
    return t, a * np.sin(2 * np.pi * f * t)


def test_sine_total_variation_and_rms_slew():
    a, f, h = 2.0, 5.0, 1e-3                     # 200 samples per period: peaks on the grid
    t, v = _sine(a, f, h, periods=3)
    # Per period the variation is 4 a; over whole periods the discrete
    # differences 2 a sin(w h / 2) cos(w (t + h/2)) have mean square 2 a^2 sin^2(w h / 2).
    w = 2 * np.pi * f
    assert metrics.chattering_index(t, v) == pytest.approx(4 * a * f, rel=1e-12)
    assert metrics.rms_slew(t, v) == pytest.approx(np.sqrt(2) * a * np.sin(w * h / 2) / h,
                                                   rel=1e-10)
    # ... which tends to the continuous a w / sqrt(2).
    assert metrics.rms_slew(t, v) == pytest.approx(a * w / np.sqrt(2), rel=1e-4)


def test_sine_high_band_share():
    h = 1e-3
    t, lo = _sine(1.0, 5.0, h, periods=5, endpoint=False)      # 1 s: whole periods of both
    _, hi = _sine(1.0, 20.0, h, periods=20, endpoint=False)
    assert metrics.high_band_share(t, 3 * lo) == pytest.approx(0.0, abs=1e-12)
    assert metrics.high_band_share(t, 3 * hi) == pytest.approx(1.0, rel=1e-12)
    # Mean squares: offset c^2, each sine a^2 / 2; the share is the 20 Hz sine's.
    c, a1, a2 = 1.5, 2.0, 0.5
    want = (a2 ** 2 / 2) / (c ** 2 + a1 ** 2 / 2 + a2 ** 2 / 2)
    v = np.stack([c + a1 * lo + a2 * hi, c + a1 * lo], axis=-1)
    np.testing.assert_allclose(metrics.high_band_share(t, v), [want, 0.0], atol=1e-12)
    # The band is a parameter: at 30 Hz nothing of either sine is above it.
    assert metrics.high_band_share(t, v[:, 0], f_band=30.0) == pytest.approx(0.0, abs=1e-12)


def test_square_wave():
    amp, period, h = 3.0, 1.0, 1e-3
    n_per = int(round(period / h))
    j = np.arange(4 * n_per + 1)
    t, v = j * h, np.where(j % n_per < n_per // 2, amp, -amp)
    # Two jumps of 2 amp per period.
    dur = 4 * period
    jumps = np.count_nonzero(np.diff(v))
    assert jumps == 8
    assert metrics.chattering_index(t, v) == pytest.approx(jumps * 2 * amp / dur, rel=1e-12)
    # Each jump counts (2 amp)^2 / h: RMS dV/dt grows as 1/sqrt(h).
    assert metrics.rms_slew(t, v) == pytest.approx(np.sqrt(jumps * (2 * amp) ** 2 / h / dur),
                                                   rel=1e-12)
    # Fourier series: harmonic k (odd) carries 8 / (k pi)^2 of the power. Above 2 Hz
    # (from the 3rd harmonic on) lies 1 - 8 / pi^2 (the discrete grid: within 1e-5).
    share = metrics.high_band_share(t[:-1], v[:-1], f_band=2.0)
    assert share == pytest.approx(1 - 8 / np.pi ** 2, abs=1e-5)
    above_4 = 1 - 8 / np.pi ** 2 * (1 + 1 / 9)
    assert metrics.high_band_share(t[:-1], v[:-1], f_band=4.0) == pytest.approx(above_4, abs=1e-5)


def test_quantised_steps():
    q, rate, h, dur = 0.01, 0.3, 1e-3, 1.0       # a ramp of 0.3 V/s read by a 10 mV quantiser
    t = np.arange(int(round(dur / h)) + 1) * h
    v = q * np.floor(rate * t / q + 1e-9)
    n = np.count_nonzero(np.diff(v))
    assert n == 30                               # one step of q every q / rate = 1/30 s
    assert metrics.chattering_index(t, v) == pytest.approx(n * q / dur, rel=1e-9)
    assert metrics.rms_slew(t, v) == pytest.approx(np.sqrt(n * q ** 2 / h / dur), rel=1e-9)
    # A limit cycle between two adjacent levels at every sample: half the mean square
    # ((q/2)^2 of the mean, (q/2)^2 of the alternation at Nyquist) is above any band.
    j = np.arange(1000)
    cycle = np.where(j % 2, q, 0.0)
    assert metrics.high_band_share(j * h, cycle) == pytest.approx(0.5, rel=1e-12)
    assert metrics.chattering_index(j * h, cycle) == pytest.approx(q / h, rel=1e-9)
    assert metrics.high_band_share(j * h, 0 * cycle) == 0.0     # no power, none above


def test_family_window_batch_and_jax_paths():
    h = 1e-3
    t, lo = _sine(1.0, 5.0, h, periods=10, endpoint=False)     # 2 s
    v = np.stack([lo, np.where(t < 1.0, 0.0, lo)], axis=-1)    # channel 1 off before 1 s
    fam = metrics.chattering_family(t, v, t_start=1.0)
    for k in ("chattering", "slew_rms", "high_band_share"):
        np.testing.assert_allclose(fam[k][0], fam[k][1], rtol=1e-12, err_msg=k)
    # A leading batch axis; the JAX path agrees with NumPy's.
    tb, vb = np.stack([t, t]), np.stack([v, 2 * v])
    got = metrics.chattering_family(tb, jnp.asarray(vb, jnp.float32), t_start=1.0)
    assert got["slew_rms"].shape == (2, 2)
    np.testing.assert_allclose(np.asarray(got["slew_rms"][1]), 2 * fam["slew_rms"], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(got["high_band_share"][0]), fam["high_band_share"],
                               atol=1e-5)


def test_high_band_share_limits():
    t = np.arange(100) * 1e-2                    # Nyquist 50 Hz
    with pytest.raises(ValueError, match="Nyquist frequency 50 Hz"):
        metrics.high_band_share(t, np.sin(t), f_band=50.0)


def test_online_slew_is_the_rms_slew_of_the_held_voltages():
    """Metrics.slew_* of the sampled loop: the same sum as rms_slew on every step saved."""
    import heli_jax as hj
    rig = hj.get_rig("quanser_2dof")
    cfg = rig.config(hj.SimConfig(t_final=0.3, save_every=1, metric_start=0.1))
    tr = hj.simulate(hj.paper_gains(), hj.scenarios.reference("rig-tracking"),
                     np.array([-0.6, 0.0, 0.1, 0.0]), params=rig.params, config=cfg)
    t, V = np.asarray(tr.t, np.float64), np.asarray(tr.V, np.float64)
    # Online: the jumps V_j - V_{j-1} at the control instants t_j in [0.1, 0.3), over 0.2 s.
    # Saved (V[k] is the voltage held over step k): the intervals [t_{j-1}, t_j], i.e. the
    # window [0.099, 0.299] of the grid without its last point (the loop's end), also 0.2 s.
    online = np.sqrt(np.array([float(tr.metrics.slew_p), float(tr.metrics.slew_y)])
                     / (cfg.t_final - cfg.metric_start))
    saved = metrics.rms_slew(t[:-1], V[:-1], cfg.metric_start - cfg.dt)
    np.testing.assert_allclose(online, saved, rtol=1e-4)
    assert np.all(online > 0)
    # The continuous loop has no held voltages: no slew.
    tc = hj.simulate(hj.paper_gains(), hj.scenarios.reference("tracking"), hj.PAPER_X0,
                     config=hj.SimConfig(t_final=0.05))
    assert float(tc.metrics.slew_p) == float(tc.metrics.slew_y) == 0.0
