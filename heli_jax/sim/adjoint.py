"""A time loop with a hand-scheduled reverse pass (``SimConfig(adjoint="recompute")``).

JAX differentiates ``lax.scan`` by saving, at every step, each intermediate
that the step's derivative needs, and reading them back in the reverse loop.
For the closed-loop step XLA:CPU compiles that into several hundred small
loops (fusions) per step, against about 50 for the forward step
(``experiments.benchmark`` counts them).

:func:`scan` saves only the carry of each step. Its reverse loop recomputes
one step from its carry and pulls the cotangent back through it with
``jax.vjp``, so the step's intermediates live within one loop iteration. The
carry of the step processed next is fetched one iteration ahead and passed in
the loop's own carry: read inside the step's loops, a slice of a stacked array
is fused into each of them, which XLA:CPU runs slowly (see the disturbance in
:mod:`heli_jax.sim.rollout`).

The result is the same discrete gradient as JAX's (tested to rounding). The
loop is a ``jax.custom_vjp``: reverse mode (``grad``, ``vjp``) only; forward
mode (``jvp``, ``jacfwd``) raises, so the default stays ``"autodiff"``.
"""
from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.extend
import jax.numpy as jnp
from jax.custom_derivatives import CustomVJPPrimal, SymbolicZero

__all__ = ["scan", "seed_tangents"]


def scan(step: Callable[[Any], Any], carry: Any, length: int) -> Any:
    """``length`` applications of ``step(carry) -> carry``; returns the final carry.

    Arrays that ``step`` closes over (gains, parameters...) are differentiated too.
    """
    # Every value the step closes over becomes an argument of the custom-VJP loop,
    # the non-float ones too (a noise key traced by an outer jit): a custom_vjp
    # cannot close over tracers, and jax.closure_convert hoists only the float ones.
    leaves, tree = jax.tree_util.tree_flatten(carry)
    closed_jaxpr = jax.make_jaxpr(
        lambda *ls: jax.tree_util.tree_leaves(step(jax.tree_util.tree_unflatten(tree, ls))))(*leaves)
    return _scan(_Closed(closed_jaxpr.jaxpr, tree), length, carry, *closed_jaxpr.consts)


class _Closed:
    """``step(carry, *consts)`` replaying the step's jaxpr (hashable by identity)."""

    def __init__(self, jaxpr: Any, tree: Any):
        self.jaxpr, self.tree = jaxpr, tree

    def __call__(self, carry: Any, *consts: Any) -> Any:
        out = jax.extend.core.jaxpr_as_fun(jax.extend.core.ClosedJaxpr(self.jaxpr, consts))(
            *jax.tree_util.tree_leaves(carry))
        return jax.tree_util.tree_unflatten(self.tree, out)


def _split(tree: Any):
    """Float leaves, other leaves, and what :func:`_merge` needs to rebuild ``tree``."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    is_float = [_is_float(v) for v in leaves]
    floats = [v for v, f in zip(leaves, is_float) if f]
    others = [v for v, f in zip(leaves, is_float) if not f]
    return floats, others, (treedef, is_float)


def _merge(floats: list, others: list, how: Any) -> Any:
    treedef, is_float = how
    fi, oi = iter(floats), iter(others)
    return jax.tree_util.tree_unflatten(treedef, [next(fi) if f else next(oi) for f in is_float])


def _is_float(v: Any) -> bool:
    return jnp.issubdtype(jnp.result_type(v), jnp.inexact)


def _float0(v: Any) -> Any:
    return jnp.zeros(jnp.shape(v), jax.dtypes.float0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _scan(step, length, carry, *consts):
    return jax.lax.scan(lambda c, _: (step(c, *consts), None), carry, None, length=length)[0]


def _scan_fwd(step, length, carry, *consts):
    # symbolic_zeros=True: each argument arrives as a CustomVJPPrimal that says
    # whether it is being differentiated, so constants that are not (the plant
    # parameters, the disturbance knots, while tuning gains) get no cotangent
    # pass at all; a zero-width marker in the residuals carries that to _scan_bwd.
    carry = jax.tree_util.tree_map(lambda p: p.value, carry,
                                   is_leaf=lambda p: isinstance(p, CustomVJPPrimal))
    values = [c.value for c in consts]
    wanted = tuple(() if c.perturbed else None for c in consts)
    out, saved = jax.lax.scan(lambda c, _: (step(c, *values), c), carry, None, length=length)
    return out, (saved, values, wanted)


def _scan_bwd(step, length, res, ct_out):
    saved, consts, wanted = res
    wanted = [w is not None for w in wanted]
    diff = [c for c, w in zip(consts, wanted) if w and _is_float(c)]

    def all_consts(d):
        it = iter(d)
        return [next(it) if (w and _is_float(c)) else c for c, w in zip(consts, wanted)]

    def load(j):
        return jax.tree_util.tree_map(
            lambda s: jax.lax.dynamic_index_in_dim(s, j, keepdims=False), saved)

    last = load(length - 1)
    _, _, how = _split(last)
    ct_leaves = jax.tree_util.tree_leaves(ct_out, is_leaf=lambda x: isinstance(x, SymbolicZero))
    ct0 = [jnp.zeros_like(v) if isinstance(c, SymbolicZero) else c
           for c, v, f in zip(ct_leaves, jax.tree_util.tree_leaves(last), how[1]) if f]

    def body(state, j):
        ct, ct_consts, carry = state
        ahead = load(jnp.maximum(j - 1, 0))   # the carry of the next iteration's step
        floats, others, _ = _split(carry)

        def float_step(fl, d):
            return _split(step(_merge(fl, others, how), *all_consts(d)))[0]

        _, pull = jax.vjp(float_step, floats, diff)
        ct, d_consts = pull(ct)
        return (ct, jax.tree_util.tree_map(jnp.add, ct_consts, d_consts), ahead), None

    init = (ct0, jax.tree_util.tree_map(jnp.zeros_like, diff), last)
    (ct, ct_diff, _), _ = jax.lax.scan(body, init, jnp.arange(length - 1, -1, -1))
    ct_carry = _merge(ct, [_float0(v) for v in _split(last)[1]], how)
    it = iter(ct_diff)
    ct_consts = [next(it) if (w and _is_float(c)) else None for c, w in zip(consts, wanted)]
    return (ct_carry, *ct_consts)


_scan.defvjp(_scan_fwd, _scan_bwd, symbolic_zeros=True)


def seed_tangents(carry0: Any, inputs: Any, config: Any) -> Any:
    """The loop's ``carry0`` (a :class:`heli_jax.sim.trajectory.Carry`), tangent-seeded.

    The leaves that any input's tangent reaches are marked as tangent-carrying.

    The identity on values. JAX finds a scan's nonzero carry tangents by a fixed
    point, one linearisation of the body per pass, and the saved-block scan
    re-runs the inner one on each outer pass. A zero that depends on every input
    (``where(False, sum(inputs), 0)``) gives these leaves a tangent from the
    start, so the first pass is the fixed point and a gradient traces in fewer
    passes, with the same derivatives.
    """
    floats = [v for v in jax.tree_util.tree_leaves(inputs)
              if jnp.issubdtype(jnp.result_type(v), jnp.floating)]
    dtype = jnp.result_type(carry0.plant.x)
    seed = jnp.where(False, sum(jnp.sum(v) for v in floats), 0.0).astype(dtype)

    def add(tree):
        return jax.tree_util.tree_map(
            lambda v: v + seed if jnp.issubdtype(jnp.result_type(v), jnp.floating) else v, tree)

    acc = carry0.acc.metrics
    # The metrics that the loop's config makes identically zero stay untouched.
    seeded = (("ise", "effort", "obs_err", "v_peak")
              + (() if config.v_max is None else ("sat_excess",))
              + (("slew_p", "slew_y") if config.sampled else ()))
    acc = acc._replace(**{f: add(getattr(acc, f)) for f in seeded})
    first = carry0.acc.first
    first = first._replace(x=add(first.x), x_hat=add(first.x_hat), V=add(first.V),
                           psi=add(first.psi))
    return carry0._replace(plant=carry0.plant._replace(x=add(carry0.plant.x)),
                           observer=add(carry0.observer),
                           law=carry0.law._replace(held=add(carry0.law.held),
                                                   state=add(carry0.law.state)),
                           acc=carry0.acc._replace(metrics=acc, first=first))
