"""``heli_jax.model.power.rpow`` against NumPy in extended precision, and its derivatives.

The reference is ``np.power`` in ``np.longdouble`` (wider than float64 on x86).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from heli_jax.model.power import rpow

TINY64 = np.finfo(np.float64).tiny


def _ulp_err(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    spacing = np.spacing(ref.astype(np.float64)).astype(np.longdouble)
    return np.abs(got.astype(np.longdouble) - ref) / spacing


@pytest.mark.parametrize("r", [15 / 17, 0.5, 2 / 3, 0.1, -1.5, 1.5, 3.0])
def test_rpow_float64_within_documented_ulps(r):
    """Within 2 (1 + |r log a|) ulp over the whole normal range of a and of a**r."""
    rng = np.random.default_rng(0)
    a = np.concatenate([
        np.exp(rng.uniform(np.log(TINY64), np.log(np.finfo(np.float64).max), 100000)),
        np.geomspace(1e-12, 1e12, 20001),                # the terminal law's range
        [1.0, 2.0, 0.5, TINY64, np.finfo(np.float64).max, np.sqrt(2.0), np.sqrt(0.5)],
        np.nextafter(np.sqrt(2.0), [0.0, 3.0]),          # the mantissa fold
    ])
    with jax.enable_x64(True):
        got = np.asarray(jax.jit(rpow, static_argnums=1)(jnp.asarray(a), r))
    assert got.dtype == np.float64
    with np.errstate(over="ignore", under="ignore"):
        ref = np.power(a.astype(np.longdouble), np.longdouble(r))
        ref64 = ref.astype(np.float64)
    normal = np.isfinite(ref64) & (ref64 >= TINY64)
    y = np.abs(r * np.log(a))
    err = _ulp_err(got[normal], ref[normal])
    bound = 2.0 * (1.0 + y[normal])
    assert np.all(err <= bound), (err.max(), a[normal][np.argmax(err / bound)])
    # beyond the range: inf above it, 0 below it (subnormals flush to zero on CPU)
    assert np.all(np.isinf(got[~np.isfinite(ref64)]))
    below = ref64 < TINY64
    assert np.all((got[below] == 0) | (np.abs(got[below] - ref64[below]) <= TINY64))
    assert got[a == 1.0][0] == 1.0


def test_rpow_float32_is_xla_log_exp():
    a = jnp.geomspace(1e-12, 1e12, 1001, dtype=jnp.float32)
    got = rpow(a, 15 / 17)
    assert got.dtype == jnp.float32
    np.testing.assert_array_equal(got, jnp.exp((15 / 17) * jnp.log(a)))


@pytest.mark.parametrize("r, expected", [
    (0.88, [np.inf, np.nan]),
    (1.5, [np.inf, np.nan]),
    (-1.5, [0.0, np.nan]),
    (0.0, [1.0, 1.0]),
])
def test_rpow_special_values(r, expected):
    with jax.enable_x64(True):
        got = np.asarray(rpow(jnp.asarray([np.inf, np.nan]), r))
    np.testing.assert_array_equal(got, expected)


def test_rpow_derivatives_and_finite_differences():
    r = 15 / 17
    with jax.enable_x64(True):
        a = jnp.geomspace(1e-6, 1e6, 41)
        # Jitted: eagerly every operation of the transformed function is its own compile.
        d1 = jax.jit(jax.vmap(jax.grad(lambda v: rpow(v, r))))(a)
        d2 = jax.jit(jax.vmap(jax.jacfwd(jax.grad(lambda v: rpow(v, r)))))(a)
        an = np.asarray(a)
        np.testing.assert_allclose(d1, r * an ** (r - 1), rtol=1e-13)
        np.testing.assert_allclose(d2, r * (r - 1) * an ** (r - 2), rtol=1e-12)
        x = jnp.asarray([0.3, 1.7, 40.0])
        f = lambda v: jnp.sum(rpow(v, r) * rpow(2.0 * v, 0.5))  # noqa: E731
        g = jax.jit(jax.grad(f))(x)
        h = 1e-6 * x  # central differences, relative step: O(h^2) + O(eps/h) error
        fd = [(f(x.at[i].add(h[i])) - f(x.at[i].add(-h[i]))) / (2 * h[i]) for i in range(3)]
        np.testing.assert_allclose(g, fd, rtol=1e-8)


def test_rpow_accepts_python_and_integer_inputs():
    with jax.enable_x64(True):
        np.testing.assert_allclose(rpow(jnp.asarray(8.0), 1 / 3), 2.0, rtol=1e-15)
    np.testing.assert_allclose(rpow(8.0, 1 / 3), 2.0, rtol=1e-6)


@pytest.mark.parametrize("platform", ["cpu", "cuda", "tpu"])
def test_float64_polynomials_on_cpu_only(platform):
    """Lowered for the CPU, float64 rpow holds no log or exp; elsewhere it is XLA's log/exp.
    float32 is XLA's log/exp on every platform. Also under vmap(grad)."""
    def lowered(fn, x):
        return jax.jit(fn).trace(x).lower(lowering_platforms=(platform,)).as_text()

    f = lambda v: rpow(v, 15 / 17)  # noqa: E731
    df = jax.vmap(jax.grad(lambda v: rpow(v, 15 / 17) * rpow(2.0 * v, 0.5)))
    with jax.enable_x64(True):
        x = jnp.linspace(0.1, 2.0, 8)
        for fn in (f, df):
            text = lowered(fn, x)
            has_log_exp = "stablehlo.log" in text and "stablehlo.exponential" in text
            assert has_log_exp == (platform != "cpu")
            assert ("stablehlo.bitcast_convert" in text) == (platform == "cpu")
    text = lowered(f, jnp.linspace(0.1, 2.0, 8, dtype=jnp.float32))
    assert "stablehlo.log" in text and "stablehlo.exponential" in text


def test_jnp_kernel_under_transformations(monkeypatch):
    """The float64 kernel other platforms get, run here in place of the polynomials:
    the hand-written JVP and vmap/grad/jacfwd give exp(r log a)'s values and derivatives."""
    import heli_jax.model.power as power
    monkeypatch.setattr(power, "_rpow64_poly", power._rpow_jnp)
    r = 15 / 17
    with jax.enable_x64(True):
        a = jnp.geomspace(1e-6, 1e6, 101)
        np.testing.assert_array_equal(jax.jit(lambda v: rpow(v, r))(a),
                                      jnp.exp(r * jnp.log(a)))
        # Jitted: eagerly every operation of the transformed function is its own compile.
        d1 = jax.jit(jax.vmap(jax.grad(lambda v: rpow(v, r))))(a)
        d2 = jax.jit(jax.vmap(jax.jacfwd(jax.grad(lambda v: rpow(v, r)))))(a)
    an = np.asarray(a)
    np.testing.assert_allclose(d1, r * an ** (r - 1), rtol=1e-13)
    np.testing.assert_allclose(d2, r * (r - 1) * an ** (r - 2), rtol=1e-13)
