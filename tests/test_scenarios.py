"""heli_jax.scenarios: the paper's cases under one naming, and the sampler as a pure function of (key, index)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax import scenarios


def test_the_papers_cases():
    assert set(scenarios.CASES) == {"regulation", "tracking"}
    reg, trk = scenarios.get("regulation"), scenarios.get("tracking")
    assert (reg.paper_case, trk.paper_case) == (1, 2)
    assert reg.title.startswith("Case 1") and trk.title.startswith("Case 2")
    assert reg.x0 == trk.x0 == hj.PAPER_X0 == (2.0, 2.0, 3.0, 3.0)
    assert (reg.dist_bound, reg.dist_hold) == (2.0, 0.05)
    assert scenarios.get(reg) is reg                  # a Scenario passes through
    assert hash(reg) == hash(scenarios.get("regulation"))
    assert reg.ic_low == tuple(v - reg.ic_spread for v in hj.PAPER_X0)
    assert reg.ic_high == tuple(v + reg.ic_spread for v in hj.PAPER_X0)
    with pytest.raises(ValueError, match="unknown case 'case1'; choose from tracking, regulation"):
        scenarios.get("case1")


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
