"""heli_jax.sim.references: values and analytic derivatives, autodiff derivatives of user functions."""
from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

TS = np.array([0.0, 0.37, 1.9, 5.0])


def raises(field):
    return pytest.raises(ValueError, match=re.escape(field))


def _eval(ref, ts=TS):
    """``(r, r_dot, r_ddot)`` at each t, each (len(ts), 2), float64."""
    with jax.enable_x64(True):
        out = jax.vmap(ref)(jnp.asarray(ts, jnp.float64))
    return [np.asarray(o) for o in out]


def test_default_sinusoid_is_sin_cos():
    with jax.enable_x64(True):
        r, rd, rdd = _eval(hj.references.sinusoid())
    np.testing.assert_allclose(r, np.stack([np.sin(TS), np.cos(TS)], 1), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(rd, np.stack([np.cos(TS), -np.sin(TS)], 1), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(rdd, -r, rtol=1e-7, atol=1e-7)


def test_sinusoid_derivatives_match_central_differences():
    with jax.enable_x64(True):
        ref = hj.references.sinusoid(amplitude=[0.5, 2.0], omega=[3.0, 0.7], phase=[0.1, -1.0],
                                     offset=[1.0, -0.5])
        h = 1e-5
        r, rd, rdd = _eval(ref)
        rp, rdp, _ = _eval(ref, TS + h)
        rm, rdm, _ = _eval(ref, TS - h)
    np.testing.assert_allclose(rd, (rp - rm) / (2 * h), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(rdd, (rdp - rdm) / (2 * h), rtol=1e-7, atol=1e-7)


def test_setpoint_is_constant():
    r, rd, rdd = _eval(hj.references.setpoint(1.0, 2.0))
    np.testing.assert_array_equal(r, np.broadcast_to([1.0, 2.0], r.shape))
    np.testing.assert_array_equal(rd, 0.0)
    np.testing.assert_array_equal(rdd, 0.0)


def test_from_function_derivatives_are_exact_for_polynomials():
    ref = hj.references.from_function(lambda t: jnp.stack([t ** 3, 2.0 - 0.5 * t ** 2]))
    r, rd, rdd = _eval(ref)
    np.testing.assert_allclose(r, np.stack([TS ** 3, 2 - 0.5 * TS ** 2], 1), rtol=1e-14)
    np.testing.assert_allclose(rd, np.stack([3 * TS ** 2, -TS], 1), rtol=1e-14)
    np.testing.assert_allclose(rdd, np.stack([6 * TS, -np.ones_like(TS)], 1), rtol=1e-14)
    # The same sinusoid through autodiff and through its closed form.
    wrapped = hj.references.from_function(lambda t: jnp.stack([jnp.sin(t), jnp.cos(t)]))
    with jax.enable_x64(True):
        closed_form = hj.references.sinusoid()      # phase pi/2 in float64
    for a, b in zip(_eval(wrapped), _eval(closed_form)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_references_are_pytrees_that_vmap():
    refs = jax.vmap(hj.references.setpoint)(jnp.array([0.0, 1.0, -1.0]), jnp.array([2.0, 0.5, 0.0]))
    r, rd, _ = jax.vmap(lambda ref: ref(0.3))(refs)
    np.testing.assert_array_equal(np.asarray(r), [[0.0, 2.0], [1.0, 0.5], [-1.0, 0.0]])
    assert np.asarray(rd).shape == (3, 2)


def test_bad_references():
    with raises("setpoint theta must be a scalar"):
        hj.references.setpoint(np.array([1.0, 2.0]), 2.0)
    with raises("setpoint angles must be finite"):
        hj.references.setpoint(1.0, np.nan)
    with raises("sinusoid omega must be finite"):
        hj.references.sinusoid(omega=[1.0, np.nan])
    with raises("reference function must return shape (2,)"):
        hj.references.from_function(lambda t: jnp.stack([t, t, t]))


