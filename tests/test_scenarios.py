"""heli_jax.evaluation.scenarios: the paper's and the rig's cases under one naming, and the sampler as a pure function of (key, index)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import scenarios


def test_the_papers_cases():
    assert scenarios.CASES == ("tracking", "regulation", "rig-tracking", "rig-regulation",
                               "aero-step")
    assert scenarios.PAPER_CASES == ("tracking", "regulation")
    assert scenarios.RIG_CASES == ("rig-tracking", "rig-regulation")
    reg, trk = scenarios.get("regulation"), scenarios.get("tracking")
    assert (reg.paper_case, trk.paper_case) == (1, 2)
    assert reg.title.startswith("Case 1") and trk.title.startswith("Case 2")
    assert reg.x0 == trk.x0 == hj.PAPER_X0 == (2.0, 2.0, 3.0, 3.0)
    assert (reg.dist_bound, reg.dist_hold) == (2.0, 0.05)
    assert scenarios.get(reg) is reg                  # a Scenario passes through
    assert hash(reg) == hash(scenarios.get("regulation"))
    assert reg.ic_low == tuple(v - reg.ic_spread for v in hj.PAPER_X0)
    assert reg.ic_high == tuple(v + reg.ic_spread for v in hj.PAPER_X0)
    assert reg.ic_box is None and not reg.rig and not trk.rig
    with pytest.raises(ValueError, match="unknown case 'case1'; choose from tracking, regulation, "
                                         "rig-tracking, rig-regulation, aero-step"):
        scenarios.get("case1")


def test_the_rig_cases():
    rig = hj.get_rig("quanser_2dof")
    low, high = rig.pitch_range
    for name in scenarios.RIG_CASES:
        sc = scenarios.get(name)
        assert sc.rig and sc.paper_case is None and sc.name == name
        assert sc.x0 == scenarios.RIG_X0 == (-0.7, 0.0, 0.0, 0.0)
        assert (sc.dist_bound, sc.dist_hold) == (2.0, 0.05)     # the paper's disturbance
        assert low <= sc.x0[0] <= high                           # on the lower stop, not beyond
        assert (sc.ic_low, sc.ic_high) == scenarios.RIG_IC_BOX
        assert low <= sc.ic_low[0] < sc.ic_high[0] <= high       # the box stays inside the stops
        assert sc.ic_low[1] >= 0.0                               # never moving into the lower stop
        assert all(lo <= v <= hi for lo, v, hi in zip(sc.ic_low, sc.x0, sc.ic_high))


@pytest.mark.parametrize("name, want", [
    ("rig-regulation", lambda t: ([0.3, 1.0], [0.0, 0.0], [0.0, 0.0])),
    ("rig-tracking", lambda t: ([0.35 * np.sin(t), np.cos(t)], [0.35 * np.cos(t), -np.sin(t)],
                                [-0.35 * np.sin(t), -np.cos(t)])),
])
def test_rig_references(name, want):
    ref = scenarios.reference(name)
    for t in (0.0, 0.4, 3.0):
        for got, w in zip(ref(t), want(t)):
            np.testing.assert_allclose(np.asarray(got), w, rtol=1e-6, atol=1e-6)


def test_rig_samples_stay_inside_the_box_and_the_stops():
    sc = scenarios.get("rig-tracking")
    _, kx, _ = scenarios.sample_keys(KEY, jnp.arange(256))
    x0 = np.asarray(scenarios.initial_states(kx, sc.ic_low, sc.ic_high))
    lo, hi = np.array(sc.ic_low), np.array(sc.ic_high)
    assert np.all((x0 >= lo) & (x0 <= hi))
    assert np.all(np.ptp(x0, axis=0) > 0.9 * (hi - lo))      # and fill it
    low, high = hj.get_rig("quanser_2dof").pitch_range
    assert np.all((x0[:, 0] >= low) & (x0[:, 0] <= high))


def test_observer_starts_from_the_first_encoder_reading():
    rig = hj.get_rig("quanser_2dof")
    config = rig.config(hj.SimConfig())
    step_p, step_y = rig.encoder_step
    x0 = np.array([[-0.7, 0.05, 0.2, -0.1], [-0.61, 0.0, -0.29, 0.1]], np.float32)
    got = np.asarray(scenarios.initial_estimates(x0, config))
    assert got.shape == (2, 4)
    np.testing.assert_array_equal(got[:, [1, 3]], 0.0)           # rates start at zero
    # The reading in whole counts, the nearest count to the true angle.
    np.testing.assert_allclose(got[:, 0], np.round(x0[:, 0] / step_p) * step_p, rtol=1e-6)
    np.testing.assert_allclose(got[:, 2], np.round(x0[:, 2] / step_y) * step_y, rtol=1e-6)
    assert np.all(np.abs(got[:, 0] - x0[:, 0]) <= 0.5 * step_p * (1 + 1e-5))
    # One state (4,) works too; without encoders the reading is exact.
    one = np.asarray(scenarios.initial_estimates(x0[0], config))
    np.testing.assert_array_equal(one, got[0])
    exact = np.asarray(scenarios.initial_estimates(x0, rig.config(hj.SimConfig(), encoders=False)))
    np.testing.assert_array_equal(exact, x0 * np.array([1, 0, 1, 0], np.float32))
    # Scenario.observer_start: the rig cases read the encoders, the paper's start at zero.
    np.testing.assert_array_equal(
        np.asarray(scenarios.get("rig-tracking").observer_start(x0, config)), got)
    np.testing.assert_array_equal(
        np.asarray(scenarios.get("tracking").observer_start(x0, config)), np.zeros((2, 4)))


@pytest.mark.parametrize("name, want", [
    ("regulation", lambda t: ([1.0, 2.0], [0.0, 0.0], [0.0, 0.0])),
    ("tracking", lambda t: ([np.sin(t), np.cos(t)], [np.cos(t), -np.sin(t)],
                            [-np.sin(t), -np.cos(t)])),
])
def test_references(name, want):
    ref = scenarios.reference(name)
    assert type(ref) is type(scenarios.get(name).reference())
    for t in (0.0, 0.4, 3.0):
        for got, w in zip(ref(t), want(t)):
            np.testing.assert_allclose(np.asarray(got), w, rtol=1e-6, atol=1e-6)


KEY = jax.random.key(42)


def test_sample_keys_are_a_pure_function_of_key_and_index():
    index = jnp.arange(8)
    d, x, p = scenarios.sample_keys(KEY, index)
    assert d.shape == x.shape == p.shape == (8,)
    # Sample i alone, or inside another batch, gets the same three keys.
    for i in (0, 5, 7):
        for whole, alone in zip((d, x, p), scenarios.sample_keys(KEY, jnp.array([i]))):
            np.testing.assert_array_equal(jax.random.key_data(whole[i]),
                                          jax.random.key_data(alone[0]))
    shuffled = scenarios.sample_keys(KEY, jnp.array([7, 3, 5]))
    for whole, part in zip((d, x, p), shuffled):
        np.testing.assert_array_equal(jax.random.key_data(whole[jnp.array([7, 3, 5])]),
                                      jax.random.key_data(part))
    # The three subkeys of a sample differ, and so do samples.
    data = [np.asarray(jax.random.key_data(k)) for k in (d, x, p)]
    assert not np.array_equal(data[0], data[1]) and not np.array_equal(data[1], data[2])
    assert len({tuple(row) for row in data[0]}) == 8


def test_same_samples_in_any_batch():
    _, kx, _ = scenarios.sample_keys(KEY, jnp.arange(16))
    whole = np.asarray(scenarios.uniform(kx, 4))
    _, kx3, _ = scenarios.sample_keys(KEY, jnp.array([3, 11]))
    np.testing.assert_array_equal(np.asarray(scenarios.uniform(kx3, 4)), whole[[3, 11]])
    assert whole.shape == (16, 4) and np.all((whole >= 0) & (whole < 1))


def test_same_samples_in_float32_and_float64():
    sc = scenarios.get("tracking")
    _, kx, _ = scenarios.sample_keys(KEY, jnp.arange(32))
    x32 = np.asarray(scenarios.initial_states(kx, sc.ic_low, sc.ic_high, jnp.float32))
    with jax.enable_x64(True):
        x64 = np.asarray(scenarios.initial_states(kx, sc.ic_low, sc.ic_high))
        u64 = np.asarray(scenarios.uniform(kx, 4, low=-1.0, high=1.0))
    assert x32.dtype == np.float32 and x64.dtype == np.float64 and x64.shape == (32, 4)
    # Drawn in float32 in both: equal to float32 resolution of values of size ~3.
    np.testing.assert_allclose(x64, x32, rtol=0, atol=4 * np.finfo(np.float32).eps * 3.5)
    np.testing.assert_array_equal(u64, np.asarray(scenarios.uniform(kx, 4, jnp.float32, -1.0, 1.0)))
    # Inside the box around x0, and filling it.
    assert np.all((x64 >= np.array(sc.ic_low)) & (x64 <= np.array(sc.ic_high)))
    assert np.all(np.ptp(x64, axis=0) > 0.8 * 2 * sc.ic_spread)
