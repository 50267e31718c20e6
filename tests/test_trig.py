"""``heli_jax.model.trig.sincos`` against NumPy's libm, in ulps, and its derivatives.

The reference is ``np.sin``/``np.cos`` evaluated in float64 (float32 inputs) or
in extended precision (float64 inputs, via ``np.longdouble`` where it is wider).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from heli_jax.model.trig import sincos

# The accurate range documented in heli_jax.model.trig, per dtype.
RANGE = {np.dtype("float32"): 1e4, np.dtype("float64"): 1e6}


def _ref(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    wide = np.longdouble if x.dtype == np.float64 else np.float64
    xw = x.astype(wide)
    return np.sin(xw), np.cos(xw)


def _ulp_err(got: np.ndarray, ref: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """|got - ref| in units of the spacing of ``dtype`` at max(|ref|, tiny)."""
    spacing = np.spacing(np.maximum(np.abs(ref), np.finfo(dtype).tiny).astype(dtype))
    return np.abs(got.astype(ref.dtype) - ref) / spacing.astype(ref.dtype)


def test_sincos_within_2_ulp(x64):
    dtype = x64
    rng = np.random.default_rng(0)
    lim = RANGE[dtype]
    x = np.concatenate([
        np.linspace(-10.0, 10.0, 40001),                      # the loop's angles
        rng.uniform(-lim, lim, 20000),                         # the whole accurate range
        np.pi / 4 * np.arange(-64, 65),                        # octant boundaries
        [0.0, -0.0, 1e-30, -1e-30, 1e-8, np.finfo(dtype).tiny],
    ]).astype(dtype)
    s, c = (np.asarray(v) for v in jax.jit(sincos)(jnp.asarray(x)))
    assert s.dtype == dtype and c.dtype == dtype
    rs, rc = _ref(x)
    # relative to the larger of |value| and the spacing at 1 near zeros of sin/cos,
    # where the reduced argument carries the absolute error of pi/2's split
    scale = np.spacing(np.asarray(1.0, dtype)).astype(rs.dtype)
    err_s = np.minimum(_ulp_err(s, rs, dtype), np.abs(s - rs) / scale)
    err_c = np.minimum(_ulp_err(c, rc, dtype), np.abs(c - rc) / scale)
    assert err_s.max() <= 2.0, (err_s.max(), x[np.argmax(err_s)])
    assert err_c.max() <= 2.0, (err_c.max(), x[np.argmax(err_c)])
    # small arguments are exact in relative terms (sin x = x to rounding)
    tiny = np.abs(x) < 1e-4
    np.testing.assert_allclose(s[tiny], rs[tiny].astype(dtype), rtol=np.finfo(dtype).eps)
    assert np.all(s[x == 0] == 0) and np.all(c[x == 0] == 1)


def test_sincos_pythagoras_and_bounds_far_out(x64):
    """Beyond the accurate range the values stay near the unit circle (no blow-up)."""
    x = np.geomspace(1e6, 1e30, 2001)
    x = jnp.asarray(np.concatenate([x, -x]), x64)
    s, c = (np.asarray(v, np.float64) for v in jax.jit(sincos)(x))
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(c))
    np.testing.assert_allclose(s ** 2 + c ** 2, 1.0, rtol=1e-5)
    s, c = jax.jit(sincos)(jnp.asarray([np.inf, -np.inf, np.nan], x64))
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))


def test_sincos_derivatives(x64):
    x = jnp.linspace(-7.0, 7.0, 101, dtype=x64)
    # Jitted: eagerly every operation of the transformed function is its own compile.
    ds = jax.jit(jax.vmap(jax.grad(lambda v: sincos(v)[0])))(x)
    dc = jax.jit(jax.vmap(jax.grad(lambda v: sincos(v)[1])))(x)
    tol = dict(rtol=1e-6, atol=1e-6) if x64 == np.float32 else dict(rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x, np.float64)), **tol)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x, np.float64)), **tol)
    # second derivatives go through the custom rule again: sin'' = -sin
    d2s = jax.jit(jax.vmap(jax.jacfwd(jax.grad(lambda v: sincos(v)[0]))))(x)
    np.testing.assert_allclose(d2s, -np.sin(np.asarray(x, np.float64)), **tol)


def test_sincos_finite_difference():
    with jax.enable_x64(True):
        x = jnp.asarray([0.3, 1.7, -2.9, 40.0])
        f = jax.jit(lambda v: jnp.sum(sincos(v)[0] * sincos(2.0 * v)[1]))
        g = jax.jit(jax.grad(f))(x)
        h = 1e-6
        fd = [(f(x.at[i].add(h)) - f(x.at[i].add(-h))) / (2 * h) for i in range(4)]
        np.testing.assert_allclose(g, fd, rtol=1e-8)


@pytest.mark.parametrize("value", [2, np.int32(3)])
def test_sincos_integer_and_python_inputs(value):
    s, c = sincos(value)
    np.testing.assert_allclose([s, c], [np.sin(float(value)), np.cos(float(value))],
                               rtol=1e-6, atol=1e-7)


def _lowered(fn, x, platform):
    return jax.jit(fn).trace(x).lower(lowering_platforms=(platform,)).as_text()


@pytest.mark.parametrize("transform", ["value", "vmap_grad", "jacfwd_grad"])
def test_polynomials_on_cpu_only(x64, transform):
    """Lowered for the CPU the program holds the polynomials; for GPU or TPU, jnp.sin/cos."""
    fn = {"value": lambda v: sum(sincos(v)),
          "vmap_grad": jax.vmap(jax.grad(lambda v: sincos(v)[0] * sincos(v)[1])),
          "jacfwd_grad": jax.vmap(jax.jacfwd(jax.grad(lambda v: sincos(v)[0])))}[transform]
    x = jnp.linspace(-3.0, 3.0, 8, dtype=x64)
    cpu = _lowered(fn, x, "cpu")
    assert "stablehlo.sine" not in cpu and "stablehlo.cosine" not in cpu
    assert "stablehlo.round_nearest_even" in cpu  # the argument reduction
    for platform in ("cuda", "rocm", "tpu"):
        other = _lowered(fn, x, platform)
        # (what a derivative does not use is dropped, e.g. cos from d2 sin)
        assert "stablehlo.sine" in other or "stablehlo.cosine" in other
        assert "stablehlo.round_nearest_even" not in other


def test_jnp_kernel_under_transformations(x64, monkeypatch):
    """The kernel other platforms get, run here in place of the polynomials: the custom
    JVP, vmap, grad and jacfwd give jnp's values and derivatives."""
    import heli_jax.model.trig as trig
    monkeypatch.setattr(trig, "_sincos_poly", trig._sincos_jnp)
    x = jnp.linspace(-20.0, 20.0, 101, dtype=x64)
    s, c = jax.jit(sincos)(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
    tol = dict(rtol=1e-6, atol=1e-6) if x64 == np.float32 else dict(rtol=1e-14, atol=1e-14)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    d2c = jax.vmap(jax.jacfwd(jax.grad(lambda v: sincos(v)[1])))(x)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x)), **tol)
    np.testing.assert_allclose(d2c, -np.cos(np.asarray(x)), **tol)
