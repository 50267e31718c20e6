"""``sincos``: sine and cosine of one angle together; vectorisable polynomials on CPU.

XLA on CPU evaluates ``jnp.sin`` and ``jnp.cos`` one element at a time, and the
closed loop needs both for theta and theta_hat at every RK4 stage. On CPU this
module computes the pair with one shared argument reduction and two short
polynomials, plain elementwise ``jax.numpy`` that XLA vectorises: 2.81 G
pairs/s against 0.20 G for ``jnp.sin`` plus ``jnp.cos`` in float32, 1.23 G
against 0.10 G in float64 (one thread, 512-bit vectors,
``experiments.benchmark``'s profile). On every other platform (GPU, TPU),
where ``jnp.sin`` and ``jnp.cos`` are already vectorised, it calls them: the
choice is made by ``jax.lax.platform_dependent`` when the computation is
lowered, so the compiled program holds only one of the two, and the
polynomials' narrower accurate range (below) applies on CPU only.

Method on CPU (Cephes ``sinf``/``sin``): ``j = round(x 2/pi)``, ``r = x - j pi/2`` with
pi/2 split in three parts (Cody-Waite), so ``|r| <= pi/4``; minimax polynomials
for sin and cos on ``[-pi/4, pi/4]``; the quadrant ``j mod 4`` swaps and negates.
Accuracy (tested against NumPy): within 2 ulp of 1 for ``|x| <= 1e4`` in float32 and
``|x| <= 1e6`` in float64. Beyond that the reduction loses accuracy: the values
stay on the unit circle to about 1e-6 but the angle is wrong (a pitch angle
that large means the simulation has diverged). ``inf`` and ``nan`` give ``nan``.

The derivative is defined by hand (``d sin = cos dx``, ``d cos = -sin dx``), so
autodiff reuses the pair instead of differentiating the polynomials. The rule
sits outside the platform choice, so that autodiff never differentiates
through it (no tangents or residuals of the branch not taken).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sincos"]

# pi/2 = C1 + C2 + C3; C1 and C2 have few significant bits, so j * C1 and
# j * C2 are exact for the |j| of the accurate range.
_F32 = dict(c=(1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8),
            sin=(-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1),
            cos=(2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2))
_F64 = dict(c=(1.57079625129699707031, 7.54978941586159635336e-8,
               5.39030285815811905290e-15),
            sin=(1.58962301576546568060e-10, -2.50507477628578072866e-8,
                 2.75573136213857245213e-6, -1.98412698295895385996e-4,
                 8.33333333332211858878e-3, -1.66666666666666307295e-1),
            cos=(-1.13585365213876817300e-11, 2.08757008419747316778e-9,
                 -2.75573141792967388112e-7, 2.48015872888517045348e-5,
                 -1.38888888888730564116e-3, 4.16666666666665929218e-2))


def _horner(coeffs: tuple[float, ...], z: Any) -> Any:
    acc = coeffs[0]
    for a in coeffs[1:]:
        acc = acc * z + a
    return acc


@jax.custom_jvp
def sincos(x: Any) -> tuple[Any, Any]:
    """``(sin x, cos x)`` for a real array ``x`` (float32 or float64).

    The polynomials of this module on CPU, ``jnp.sin`` and ``jnp.cos`` elsewhere.
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return jax.lax.platform_dependent(x, cpu=_sincos_poly, default=_sincos_jnp)


def _sincos_jnp(x: Any) -> tuple[Any, Any]:
    return jnp.sin(x), jnp.cos(x)


def _sincos_poly(x: Any) -> tuple[Any, Any]:
    """The pair from one Cody-Waite reduction and two minimax polynomials (CPU)."""
    k = _F64 if x.dtype == jnp.float64 else _F32
    c1, c2, c3 = k["c"]
    j = jnp.round(x * (2.0 / np.pi))
    # In range |r| <= pi/4 (plus rounding). Beyond it the reduction can leave any
    # r; the clip (inactive in range) keeps the polynomials near their interval,
    # so the values stay bounded.
    r = jnp.clip(((x - j * c1) - j * c2) - j * c3, -1.0, 1.0)
    z = r * r
    s = r + r * z * _horner(k["sin"], z)
    c = 1.0 - 0.5 * z + z * z * _horner(k["cos"], z)
    # quadrant j mod 4 in floating point: exact, and no integer overflow for huge x
    q = j - 4.0 * jnp.floor(0.25 * j)
    odd = (q == 1.0) | (q == 3.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    sin = jnp.where(q >= 2.0, -sin, sin)
    cos = jnp.where((q == 1.0) | (q == 2.0), -cos, cos)
    return sin, cos


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
