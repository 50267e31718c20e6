"""heli_jax.sim.disturbances: bounds, hold and interpolation of the realisations, one realisation per key."""
from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

SHORT = hj.SimConfig(t_final=0.01)  # 10 steps
N, DT = 1000, 1e-3                   # a 1 s horizon for the realisations below


def raises(field):
    return pytest.raises(ValueError, match=re.escape(field))


def _values(spec, n=N, dt=DT):
    """The disturbance held over each step, (n, 2), as the rollout reads it."""
    knots, hold = spec.table(n, dt)
    d = jax.vmap(lambda k: spec.at(knots, hold, k))(jnp.arange(n))   # one step at a time
    return np.asarray(d), np.asarray(knots), hold


def test_bounded_random_is_piecewise_constant_within_its_bound():
    d, knots, hold = _values(hj.disturbances.bounded_random(jax.random.key(3), bound=[2.0, 0.5],
                                                            hold=0.05))
    assert hold == 50 and knots.shape == (20, 2)                # ceil(1000 / 50) knots
    np.testing.assert_array_equal(d, np.repeat(knots, 50, axis=0))
    assert np.all(np.abs(d) <= [2.0, 0.5])
    # Uniform on [-bound, bound]: 20 knots fill most of the interval and average near 0.
    assert np.all(np.ptp(knots, axis=0) > [2.0, 0.5]) and np.all(np.abs(knots.mean(0)) < [1, 0.25])
    # A horizon that is not a whole number of holds keeps the last knot to the end.
    d2, knots2, _ = _values(hj.disturbances.bounded_random(jax.random.key(3), hold=0.3), n=1000)
    assert knots2.shape == (4, 2)
    np.testing.assert_array_equal(d2[900:], np.broadcast_to(knots2[3], (100, 2)))


def test_smooth_random_is_continuous_and_bounded():
    spec = hj.disturbances.smooth_random(jax.random.key(1), bound=2.0, hold=0.2)
    d, knots, hold = _values(spec)
    assert hold == 200 and knots.shape == (6, 2)                 # one knot more than holds
    np.testing.assert_array_equal(d[::200], knots[:5])           # passes through its knots
    assert np.all(np.abs(d) <= 2.0)
    # Raised-cosine interpolation between knots: steps of at most pi/2 |jump| / hold.
    jump = np.max(np.abs(np.diff(knots, axis=0)))
    assert np.max(np.abs(np.diff(d, axis=0))) <= np.pi / 2 * jump / hold * (1 + 1e-6)
    # Halfway between two knots it is their mean.
    np.testing.assert_allclose(d[100], 0.5 * (knots[0] + knots[1]), rtol=1e-6)


def test_one_realisation_per_key_in_either_precision():
    """The knots are drawn in float32: float64 holds the same values, to the last float32 bit."""
    key = jax.random.key(7)
    _, k32, _ = _values(hj.disturbances.bounded_random(key))
    with jax.enable_x64(True):
        _, k64, _ = _values(hj.disturbances.bounded_random(key))
    assert k32.dtype == np.float32 and k64.dtype == np.float64
    np.testing.assert_allclose(k64, k32, rtol=2 ** -23, atol=0)
    _, other, _ = _values(hj.disturbances.bounded_random(jax.random.key(8)))
    assert not np.allclose(other, k32)


def test_batched_disturbance_equals_each_key_alone():
    keys = jax.random.split(jax.random.key(0), 3)
    batched = hj.disturbances.BatchedDisturbance(hj.disturbances.bounded_random(keys, 2.0))
    knots, hold = batched.table(N, DT)
    assert knots.shape == (20, 2, 3)                            # batch laid out last
    d = np.asarray(jax.vmap(lambda k: batched.at(knots, hold, k))(jnp.arange(N)))
    for b in range(3):
        one, _, _ = _values(hj.disturbances.bounded_random(keys[b], 2.0))
        np.testing.assert_array_equal(d[..., b], one)


def test_zero_and_array_kinds():
    d, _, _ = _values(hj.disturbances.zero())
    np.testing.assert_array_equal(d, 0.0)
    rows = np.stack([np.linspace(-1, 1, N), np.cos(np.arange(N))], axis=1)
    spec = hj.disturbances.from_array(rows)
    np.testing.assert_allclose(_values(spec)[0], rows, rtol=1e-6)
    np.testing.assert_allclose(spec.bound, np.max(np.abs(rows), axis=0), rtol=1e-6)


def test_array_of_the_wrong_length():
    with raises(f"disturbance array must have n_steps={N} rows, got {N - 1}"):
        hj.disturbances.from_array(np.zeros((N - 1, 2))).table(N, DT)


@pytest.mark.parametrize("shape", [(10,), (10, 3), (10, 2, 1)])
def test_disturbance_array_wrong_shape(shape):
    with raises("disturbance array must have shape (n_steps, 2)"):
        hj.disturbances.from_array(np.zeros(shape))


def test_disturbance_array_above_bound():
    values = np.zeros((SHORT.n_steps, 2))
    values[4, 1] = 2.5
    with raises("disturbance array exceeds its bound"):
        hj.disturbances.from_array(values, bound=2.0)
    values[4, 1] = -2.0001
    with raises("disturbance array exceeds its bound"):
        hj.disturbances.from_array(values, bound=2.0)
    values[4, 1] = 2.0  # on the bound is fine
    assert hj.disturbances.from_array(values, bound=2.0).kind == "array"


def test_disturbance_array_non_finite():
    values = np.zeros((SHORT.n_steps, 2))
    values[0, 0] = np.nan
    with raises("disturbance array must be finite"):
        hj.disturbances.from_array(values)


@pytest.mark.parametrize("make", [
    lambda: hj.disturbances.bounded_random(jax.random.key(0), bound=-1.0),
    lambda: hj.disturbances.smooth_random(jax.random.key(0), bound=[2.0, np.inf]),
    lambda: hj.disturbances.bounded_random(jax.random.key(0), bound=[1.0, 2.0, 3.0]),
])
def test_disturbance_bound(make):
    with raises("disturbance bound"):
        make()


def test_disturbance_key_and_hold():
    with raises("disturbance key"):
        hj.disturbances.bounded_random(0)
    with raises("disturbance hold"):
        hj.disturbances.bounded_random(jax.random.key(0), hold=0.0)


