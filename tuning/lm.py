"""Levenberg-Marquardt on the tracking residuals, on one fixed training batch: the default tuner.

The cost of :mod:`heli_jax.evaluation.cost` is (up to the saturation and observer terms)
a sum of squares: ``ISE / ISE_ref`` is the integral of the squared tracking
error and the effort term the integral of the squared voltages. On the saved
grid (every :data:`SAVE_EVERY` steps, ``dt_s = SAVE_EVERY dt``) the residuals
of sample ``i`` are::

    r_e(t_k) = sqrt(dt_s / ISE_ref) e(t_k)                        (t_k >= metric_start)
    r_V(t_k) = sqrt(rho dt_s / (t_f MSV_ref)) V(t_k)
    r_B      = sqrt(W_BUDGET) excess_i                            (one per sample)
    r_C,ch   = sqrt(W_CHATTER) chatter_i,ch                       (per sample and channel)

where ``excess_i`` is the voltage budget's (:func:`heli_jax.evaluation.cost.budget_excess`:
0 without a budget, so its rows of ``J_r`` are then exact zeros and change
nothing) and ``chatter_i,ch`` the chattering budget's
(:func:`heli_jax.evaluation.cost.chatter_excess`, likewise), so that ``c_i ~ sum_k r^2``
and the batch mean ``f = mean_i c_i`` has the Gauss-Newton matrix ``H = (2 / B) J_r^T J_r``. Without ``r_B`` the
curvature would not see the budget: a step that ends far beyond it looks as
cheap to ``H`` as one that keeps within it, and the accept test alone has to
reject it. The Jacobians come from forward
mode (``jax.jacfwd``: one tangent per tuned log-gain, 8 or 10, vmapped over
one shared primal pass), and ``g``, the gradient of ``f``, is the exact one
of the online metrics (the saturation and observer terms included, which
``H`` leaves out; the budget's is in both).

Sample-average approximation: the training batch is drawn once (common
random numbers), so ``f`` is deterministic and the accept/reject test of LM is
exact. Each step solves ``(H + lam_j diag(H)) d = -g`` for a small grid of
dampings ``lam_j = lam * LAMBDA_GRID`` at once, projects each candidate onto
the log-gain box (gains at a bound whose gradient points out of the box are
held there), evaluates all of them on the same batch in one batch-last
rollout (:func:`tuning.population.population_costs`), and takes the best one
if it lowers ``f``; ``lam`` then follows the accepted damping (down by
``DAMPING.shrink``), or grows by ``DAMPING.grow`` when no candidate helps. One
jitted call per step, fixed shapes: never a recompile. The damped solve, the
accept test and the damping schedule are the library's Levenberg-Marquardt
core (:mod:`heli_jax.optim.lm`), which the identifier shares.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.evaluation import cost
from heli_jax.optim import lm as core

from . import population as tpop
from .problem import Problem, StepOut, sample_batch

SAVE_EVERY = 10                     # residual grid: every 10 integration steps
LAMBDA_GRID = (1e-2, 1e-1, 1.0, 10.0)
# lam relative to diag(H): from 1e-2, times 0.3 after an accepted step (of the accepted
# damping), times 100 after a rejected one, within [1e-6, 1e8].
DAMPING = core.Damping(initial=1e-2, shrink=0.3, grow=100.0, low=1e-6, high=1e8)


class LMState(NamedTuple):
    """The optimiser state of LM (arrays, so it checkpoints like Adam's)."""

    lam: Any        # () damping, relative to diag(H)
    accepted: Any   # () int32: accepted steps so far


def init_state(dtype: Any = None) -> LMState:
    """LM's starting state."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    return LMState(jnp.asarray(DAMPING.initial, dtype), jnp.zeros((), jnp.int32))


def residual_config(problem: Problem):
    """The training loop with the residual grid saved (forward mode: no remat, plain scan)."""
    cfg = problem.train_config
    every = SAVE_EVERY if cfg.n_steps % SAVE_EVERY == 0 else 1
    return cfg.replace(save_every=every, remat=False, adjoint="autodiff")


def costs_and_residuals(v_sub: Any, v: Any, idx: np.ndarray, batch: Any, refs: cost.CostRefs,
                        weights: cost.CostWeights, problem: Problem):
    """Per-sample costs ``(B,)``, residuals ``(B, n_saved, 4)``, budget residuals ``(3, B)``
    and the mean squared slew per channel ``(2, B)``.

    The gains are ``v`` with ``v[idx] = v_sub``; the budget residuals are the
    voltage budget's ``sqrt(W_BUDGET) * excess`` and the chattering budget's two
    ``sqrt(W_CHATTER) * excess`` (module docstring), 0 without a budget.
    """
    config = residual_config(problem)
    b = batch.x0.shape[0]
    full = v.at[idx].set(v_sub)
    tr = tpop.rollout_rows(tpop.unflatten(jnp.broadcast_to(full, (b, 10))),
                           batch.x0, batch.keys, problem, config, batch.params)
    c = cost.sample_cost(tr.metrics, refs, weights, config.t_final, config.v_max,
                         config.metric_start)
    dts = config.dt * config.save_every
    on = (tr.t >= config.metric_start - 0.5 * config.dt).astype(c.dtype)[..., None]
    e = (tr.x[..., (0, 2)] - tr.ref) * on * jnp.sqrt(dts / refs.ise)
    u = tr.V * jnp.sqrt(weights.rho * dts / (config.t_final * refs.msv))
    rb = np.sqrt(cost.W_BUDGET) * cost.budget_excess(tr.metrics, refs, weights, config.t_final)
    rc = np.sqrt(cost.W_CHATTER) * cost.chatter_excess(tr.metrics, weights,
                                                       config.t_final - config.metric_start)
    return (c, jnp.concatenate([e, u], axis=-1), jnp.concatenate([rb[None], rc], axis=0),
            cost.mean_square_slew(tr.metrics, config.t_final - config.metric_start))


def _solve(H: Any, g: Any, lam: Any, free: Any) -> Any:
    """The damped step ``-(H + lam diag(H))^-1 g`` over the free coordinates (0 elsewhere).

    The scaling is ``diag(H)`` plus ``1e-9`` of its mean: a gain the residuals
    do not move (a zero row of ``H``) would leave the system singular.
    """
    d = jnp.diag(H)
    A = core.damped(H, lam, d + 1e-9 * jnp.maximum(jnp.mean(d), 1e-30))
    return core.solve_free(A, -g, free)


class GaussNewton(NamedTuple):
    """LM's model of the batch-mean cost at one point (over the samples that are finite)."""

    c: Any    # (B,) per-sample costs
    ok: Any   # (B,) finite cost and gradient
    g: Any    # (n,) the exact gradient of the mean cost
    H: Any    # (n, n) the Gauss-Newton matrix (2 / B) J_r^T J_r
    jc: Any   # (B, n) per-sample cost gradients
    rb: Any   # (3, B) budget residuals (voltage, chattering p, y)
    slew: Any  # (2, B) mean squared slew per channel


def gauss_newton(v_sub: Any, v: Any, idx: np.ndarray, batch: Any, refs: cost.CostRefs,
                 weights: cost.CostWeights, problem: Problem) -> GaussNewton:
    """Costs, gradient and Gauss-Newton matrix at ``v[idx] = v_sub`` (one forward-mode pass)."""
    f = lambda s: (lambda out: (out[:3], (out[0], out[2], out[3])))(
        costs_and_residuals(s, v, idx, batch, refs, weights, problem))
    (jc, jr, jb), (c, rb, slew) = jax.jacfwd(f, has_aux=True)(v_sub)
    ok = jnp.isfinite(c) & jnp.all(jnp.isfinite(jc), axis=1)
    n_ok = jnp.sum(ok)
    g = jnp.sum(jnp.where(ok[:, None], jc, 0.0), axis=0) / jnp.maximum(n_ok, 1)
    # Rows time-major, (n_saved, 4, B): the summation order of J_r^T J_r, which the
    # LM's accept/reject decisions are sensitive to, so part of a reproducible tune.
    jr = jnp.moveaxis(jnp.where(ok[:, None, None, None], jr, 0.0), 0, 2).reshape(-1, idx.size)
    jb = jnp.where(ok[None, :, None], jb, 0.0).reshape(-1, idx.size)
    # Without a budget jb is exactly 0 and H the same bits as without the term.
    H = (2.0 / jnp.maximum(n_ok, 1)) * (jr.T @ jr + jb.T @ jb)
    return GaussNewton(c, ok, g, H, jc, rb, slew)


@functools.lru_cache(maxsize=None)
def make_step(problem: Problem, batch_size: int):
    """One jitted LM step on the batch of ``key`` (the run passes the same key every step).

    ``step(theta, state, key, refs, weights) -> (theta, state, StepOut)``:
    the signature of :func:`tuning.problem.make_train_step`; ``StepOut.cost``
    is the cost before the step, ``skipped`` is True when no candidate lowered
    it. Cached per ``(problem, batch_size)``.
    """
    idx = tpop.tuned_index(problem)
    lo, hi = tpop.log_bounds(problem)
    lo_t, hi_t = lo[idx], hi[idx]
    grid = np.asarray(LAMBDA_GRID)

    @jax.jit
    def step(theta, state, key, refs, weights):
        batch = sample_batch(key, batch_size, problem)
        v = tpop.flatten(theta)
        v_sub = v[idx]
        c, ok, g, H, jc, _, slew = gauss_newton(v_sub, v, idx, batch, refs, weights, problem)
        n_ok = jnp.sum(ok)
        f0 = jnp.where(jnp.all(ok), jnp.mean(c), jnp.inf)
        at_lo, at_hi = v_sub <= lo_t + 1e-6, v_sub >= hi_t - 1e-6
        free = ~((at_lo & (g > 0)) | (at_hi & (g < 0)))
        lams = jnp.clip(state.lam * grid, DAMPING.low, DAMPING.high).astype(g.dtype)
        steps = jax.vmap(lambda lam: _solve(H, g, lam, free))(lams)
        cands = jnp.clip(v_sub[None] + steps, lo_t, hi_t)
        full = jnp.broadcast_to(v, (grid.size, v.size)).at[:, idx].set(cands)
        fc = tpop.population_costs(full, batch, refs, weights, problem)
        j = jnp.argmin(fc)
        good = jnp.isfinite(g).all() & core.improves(fc[j], f0)
        v_new = jnp.where(good, full[j], v)
        lam = jnp.where(good, DAMPING.accepted(lams[j]), DAMPING.rejected(state.lam))
        lam = lam.astype(state.lam.dtype)
        norms = jnp.where(ok, jnp.linalg.norm(jc, axis=1), jnp.nan)
        new = LMState(lam, state.accepted + good.astype(jnp.int32))
        mean_c = jnp.where(n_ok > 0, jnp.sum(jnp.where(ok, c, 0.0)) / jnp.maximum(n_ok, 1),
                           jnp.nan)
        return (tpop.unflatten(v_new), new,
                StepOut(mean_c, jnp.linalg.norm(g), norms, n_ok, ~good,
                        jnp.sum(jnp.where(ok, slew, 0.0), axis=1) / jnp.maximum(n_ok, 1)))

    return step


@functools.partial(jax.jit, static_argnums=(4, 5))
def batch_gradient(theta, key, refs, weights, problem: Problem, batch_size: int):
    """The gradient LM uses (mean over the batch of ``key``), flat over the tuned gains."""
    idx = tpop.tuned_index(problem)
    batch = sample_batch(key, batch_size, problem)
    v = tpop.flatten(theta)
    jc = jax.jacfwd(lambda s: costs_and_residuals(s, v, idx, batch, refs, weights,
                                                  problem)[0])(v[idx])
    return jnp.mean(jc, axis=0)
