"""``rpow(a, r)``: the power ``a**r`` of a positive array, vectorisable in float64 on CPU.

The terminal law (eq. 8) needs ``|psi/T|^r`` four times per control evaluation,
so 16 times per RK4 step. XLA on CPU evaluates float64 ``log`` and ``exp`` one
element at a time: in ``experiments.benchmark``'s profile before this module,
they were 40 % and 16 % of the float64 step's needed time. On CPU, in float64,
this module computes ``exp(r log a)`` from fdlibm's polynomials in plain
elementwise ``jax.numpy``, which XLA vectorises: 0.58 G powers/s against 0.18 G
for ``jnp.exp(r * jnp.log(a))`` (one thread, 512-bit vectors), and the float64
closed loop (batch-last ``rollout``, B = 1024) runs about 3x faster than with
``jnp`` powers (see docs/performance.md). float32, and every platform other
than the CPU, keep ``jnp.exp(r * jnp.log(a))``: XLA's own functions, vectorised
there already. The platform is chosen by ``jax.lax.platform_dependent`` when
the computation is lowered.

Method on CPU in float64 (fdlibm ``e_log.c``, ``e_exp.c``; musl's bit split): ``a = 2^k m`` from
the bits, with ``m`` in ``[sqrt(1/2), sqrt(2))``; ``log m = 2s + s R(s^2)`` with
``s = (m - 1) / (m + 1)`` and fdlibm's minimax ``R``; then ``y = r log a`` is
reduced as ``y = n ln2 + t`` (ln2 in two parts), ``exp t`` comes from fdlibm's
rational form, and ``2^n`` is built in the exponent bits.
Accuracy (tested against NumPy in extended precision): within
``2 (1 + |r log a|)`` ulp of ``a**r`` for positive normal ``a``; the rounding of
``y = r log a`` is amplified by the exponential, as it is for
``jnp.exp(r * jnp.log(a))``. ``inf`` gives ``inf`` for ``r > 0`` and 0 for
``r < 0``; ``nan`` gives ``nan``. Results beyond the float64 range are ``inf``,
results below the smallest normal number 0 (XLA:CPU flushes subnormals).
Zero, negative and subnormal ``a`` are outside the domain: the terminal law
floors ``a`` at 1e-12.

In float64 the derivative is defined by hand (``d a^r = r a^r / a da``), so
autodiff reuses the power instead of differentiating the polynomials; the rule
sits outside the platform choice, so autodiff never differentiates through it.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from .trig import _horner

__all__ = ["rpow"]

_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e+00
# log: R(z) = z (Lg1 + z (Lg2 + ... + z Lg7)) on s^2 <= 0.0295
_LG = (1.479819860511658591e-01, 1.531383769920937332e-01, 1.818357216161805012e-01,
       2.222219843214978396e-01, 2.857142874366239149e-01, 3.999999999940941908e-01,
       6.666666666666735130e-01)
# exp: c = t - t^2 (P1 + t^2 (P2 + ... + t^2 P5)) on |t| <= ln2 / 2
_P = (4.13813679705723846039e-08, -1.65339022054652515390e-06, 6.61375632143793436117e-05,
      -2.77777777770155933842e-03, 1.66666666666666019037e-01)
_MANT = (1 << 52) - 1
_SQRT_HALF_BITS = 0x3FE6A09E << 32          # high word of sqrt(1/2)
_FOLD = (0x3FF00000 - 0x3FE6A09E) << 32


def _log64(a: Any) -> Any:
    # musl's split without a compare: adding (1 - sqrt(1/2)) to the high word
    # carries into the exponent exactly when the mantissa is >= sqrt(2).
    ix = jax.lax.bitcast_convert_type(a, jnp.int64) + _FOLD
    k = ((ix >> 52) - 1023).astype(jnp.float64)
    m = jax.lax.bitcast_convert_type((ix & _MANT) + _SQRT_HALF_BITS, jnp.float64)
    f = m - 1.0                   # m in [sqrt(1/2), sqrt(2))
    s = f / (2.0 + f)             # log m = 2 atanh(s) = 2s + s R(s^2)
    z = s * s
    # only s (a division, which XLA does not duplicate) and k (three integer ops)
    # leave this point, so consumer fusions recompute little
    return k * _LN2_HI + (s * (2.0 + z * _horner(_LG, z)) + k * _LN2_LO)


def _exp64_scaled(y: Any, r: float, special: Any, special_value: Any) -> Any:
    """``exp(y)`` for ``y = r log a``, or ``special_value`` where ``special``.

    fdlibm's ``exp(t) = 1 + t + t c / (2 - c)`` is written as
    ``(2 + 2t - c) / (2 - c)``, with ``2^n`` (and the special cases) folded into
    the numerator, so the result leaves a division. XLA duplicates cheap
    elementwise producers into each consumer fusion but never a division, so
    the power is computed once, not once per consumer.
    """
    n = jnp.round(y * _INV_LN2)
    t = (y - n * _LN2_HI) - n * _LN2_LO
    t2 = t * t
    c = t - t2 * _horner(_P, t2)
    num, den = 2.0 + 2.0 * t - c, 2.0 - c
    if abs(r) <= 0.99:
        # log a of a positive normal float64 lies in [-708.4, 709.8], so here
        # |n| <= 1014 and 2^n is a normal float64
        num = num * _pow2(n.astype(jnp.int64))
    else:
        # 2^n split as 2^n1 / 2^-n2 (both normal), so overflow to inf and
        # underflow to 0 happen in the final division, as in libm
        ni = jnp.clip(n, -2000.0, 2000.0).astype(jnp.int64)
        n1 = ni >> 1
        num, den = num * _pow2(n1), den * _pow2(n1 - ni)
    num = jnp.where(special, special_value, num)
    return num / den


def _pow2(i: Any) -> Any:
    """``2.0**i`` for int64 ``i`` in the normal range [-1022, 1023], from the bits."""
    return jax.lax.bitcast_convert_type((i + 1023) << 52, jnp.float64)


def rpow(a: Any, r: float) -> Any:
    """``a**r`` for a positive array ``a`` and a Python float ``r``.

    float64 on CPU uses the polynomials of this module; other dtypes and
    platforms use ``exp(r log a)`` with XLA's own functions.
    """
    a = jnp.asarray(a)
    if a.dtype != jnp.float64:
        return _rpow_jnp(a, r)
    return _rpow64(a, float(r))


def _rpow_jnp(a: Any, r: float) -> Any:
    return jnp.exp(r * jnp.log(a))


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _rpow64(a: Any, r: float) -> Any:
    return jax.lax.platform_dependent(a, cpu=lambda v: _rpow64_poly(v, r),
                                      default=lambda v: _rpow_jnp(v, r))


def _rpow64_poly(a: Any, r: float) -> Any:
    """``a**r`` in float64 from fdlibm's log and exp polynomials (CPU)."""
    if r == 0.0:
        return jnp.ones_like(a)
    # a = inf or nan: inf**r is inf (r > 0) or 0 (r < 0); nan stays nan. For
    # r > 0 that is a itself.
    special_value = a if r > 0 else jnp.where(jnp.isnan(a), a, 0.0)
    return _exp64_scaled(r * _log64(a), r, ~jnp.isfinite(a), special_value)


@_rpow64.defjvp
def _rpow64_jvp(r, primals, tangents):
    (a,), (da,) = primals, tangents
    p = _rpow64(a, r)
    return p, (r * p * (1.0 / a)) * da  # not p / a: XLA would merge it into p (see above)
