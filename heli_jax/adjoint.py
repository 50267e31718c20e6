"""A time loop with a hand-scheduled reverse pass (``SimConfig(adjoint="recompute")``).

JAX differentiates ``lax.scan`` by saving, at every step, each intermediate
that the step's derivative needs, and reading them back in the reverse loop.
For the closed-loop step that is about 350 arrays per step, and XLA:CPU fuses
the reads of those stacked arrays into hundreds of small loops.

:func:`scan` saves only the carry of each step. Its reverse loop recomputes
one step from its carry and pulls the cotangent back through it with
``jax.vjp``, so the step's intermediates live within one loop iteration. The
carry of the step processed next is fetched one iteration ahead and passed in
the loop's own carry: read inside the step's loops, a slice of a stacked array
is fused into each of them, which XLA:CPU runs slowly (see the disturbance in
:mod:`heli_jax.rollout`).

The result is the same discrete gradient as JAX's (tested to rounding). The
loop is a ``jax.custom_vjp``: reverse mode (``grad``, ``vjp``) only; forward
mode (``jvp``, ``jacfwd``) raises, so the default stays ``"autodiff"``.
"""
from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp

__all__ = ["scan"]


def scan(step: Callable[[Any], Any], carry: Any, length: int) -> Any:
    """``length`` applications of ``step(carry) -> carry``; returns the final carry.

    Arrays that ``step`` closes over (gains, parameters...) are differentiated too.
    """
    closed, consts = jax.closure_convert(step, carry)
    return _scan(closed, length, carry, *consts)


def _split(tree: Any):
    """Float leaves, other leaves, and what :func:`_merge` needs to rebuild ``tree``."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    is_float = [jnp.issubdtype(jnp.result_type(v), jnp.inexact) for v in leaves]
    floats = [v for v, f in zip(leaves, is_float) if f]
    others = [v for v, f in zip(leaves, is_float) if not f]
    return floats, others, (treedef, is_float)


def _merge(floats: list, others: list, how: Any) -> Any:
    treedef, is_float = how
    fi, oi = iter(floats), iter(others)
    return jax.tree_util.tree_unflatten(treedef, [next(fi) if f else next(oi) for f in is_float])


def _float0(v: Any) -> Any:
    return jnp.zeros(jnp.shape(v), jax.dtypes.float0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _scan(step, length, carry, *consts):
    return jax.lax.scan(lambda c, _: (step(c, *consts), None), carry, None, length=length)[0]


def _scan_fwd(step, length, carry, *consts):
    out, saved = jax.lax.scan(lambda c, _: (step(c, *consts), c), carry, None, length=length)
    return out, (saved, consts)


def _scan_bwd(step, length, res, ct_out):
    saved, consts = res
    c_float, c_other, c_how = _split(list(consts))

    def load(j):
        return jax.tree_util.tree_map(
            lambda s: jax.lax.dynamic_index_in_dim(s, j, keepdims=False), saved)

    last = load(length - 1)
    _, _, how = _split(last)
    ct_float = [v for v, f in zip(jax.tree_util.tree_leaves(ct_out), how[1]) if f]

    def body(state, j):
        ct, ct_consts, carry = state
        ahead = load(jnp.maximum(j - 1, 0))   # the carry of the next iteration's step
        floats, others, _ = _split(carry)

        def float_step(fl, cf):
            out = step(_merge(fl, others, how), *_merge(cf, c_other, c_how))
            return _split(out)[0]

        _, pull = jax.vjp(float_step, floats, c_float)
        ct, d_consts = pull(ct)
        return (ct, jax.tree_util.tree_map(jnp.add, ct_consts, d_consts), ahead), None

    init = (ct_float, jax.tree_util.tree_map(jnp.zeros_like, c_float), last)
    (ct, ct_consts, _), _ = jax.lax.scan(body, init, jnp.arange(length - 1, -1, -1))
    ct_carry = _merge(ct, [_float0(v) for v in _split(last)[1]], how)
    ct_c = _merge(ct_consts, [_float0(v) for v in c_other], c_how)
    return (ct_carry, *ct_c)


_scan.defvjp(_scan_fwd, _scan_bwd)
