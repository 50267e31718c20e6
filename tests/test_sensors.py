"""heli_jax.sim.sensors: the encoder quantiser, its straight-through gradient, the noise draws."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.sim import sensors

STEP = (2 * np.pi / 4096, 2 * np.pi / 8192)
CFG = hj.SimConfig(t_final=0.1, control="sampled", encoder_step=STEP)


def test_quantisation_is_exact_on_known_angles():
    s = np.array(STEP)
    counts = np.array([[0, 1, -1, 7, 2048, -1000], [0, 3, -3, 8191, 4096, 12345]])
    angles = counts * s[:, None]
    with jax.enable_x64(True):
        # exactly on a count, and a third of a step either side: the same count
        for shift in (0.0, 0.33, -0.33):
            got = np.asarray(sensors.measure(jnp.asarray(angles + shift * s[:, None]), CFG))
            np.testing.assert_array_equal(np.round(got / s[:, None]), counts)
            np.testing.assert_allclose(got, angles, rtol=0, atol=1e-15)
        # past half a step: the next count
        got = np.asarray(sensors.measure(jnp.asarray(angles + 0.51 * s[:, None]), CFG))
        np.testing.assert_array_equal(np.round(got / s[:, None]), counts + 1)


def test_quantiser_error_is_bounded_by_half_a_step_and_its_gradient_is_one():
    y = jax.random.uniform(jax.random.key(0), (2, 1000), minval=-3.0, maxval=3.0)
    q = sensors.measure(y, CFG)
    err = np.abs(np.asarray(q - y))
    assert np.all(err <= 0.5 * np.array(STEP)[:, None] * (1 + 1e-4))
    g = jax.grad(lambda v: jnp.sum(sensors.measure(v, CFG)))(y)
    np.testing.assert_array_equal(np.asarray(g), 1.0)


def test_no_sensor_settings_is_the_identity():
    y = jnp.array([[0.123456], [-2.5]])
    np.testing.assert_array_equal(sensors.measure(y, hj.SimConfig(t_final=0.1)), y)


def test_noise_is_scaled_reproducible_and_the_same_in_both_precisions():
    cfg = hj.SimConfig(t_final=0.1, control="sampled", noise_std=(1e-3, 2e-3))
    key = jax.random.key(5)
    z32 = np.asarray(sensors.noise_draw(key, 3, (2, 4000), jnp.float32))
    assert np.array_equal(z32, np.asarray(sensors.noise_draw(key, 3, (2, 4000), jnp.float32)))
    assert not np.array_equal(z32, np.asarray(sensors.noise_draw(key, 4, (2, 4000), jnp.float32)))
    with jax.enable_x64(True):
        z64 = np.asarray(sensors.noise_draw(key, 3, (2, 4000), jnp.float64))
    np.testing.assert_array_equal(z64.astype(np.float32), z32)
    y = jnp.zeros((2, 4000))
    r = np.asarray(sensors.measure(y, cfg, jnp.asarray(z32)))
    # 4000 draws: the sample std is within 5 % of the target with overwhelming probability
    np.testing.assert_allclose(r.std(axis=1), [1e-3, 2e-3], rtol=0.05)


@pytest.mark.parametrize("bad", [dict(encoder_step=(0.0, 1e-3)), dict(encoder_step=(1e-3,)),
                                 dict(noise_std=(-1e-3, 0.0)), dict(noise_std=[1e-3, 1e-3])])
def test_bad_sensor_settings_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        hj.SimConfig(t_final=0.1, control="sampled", **bad)


def test_sensors_need_the_sampled_loop():
    with pytest.raises(ValueError, match="needs control='sampled'"):
        hj.SimConfig(t_final=0.1, encoder_step=STEP)
