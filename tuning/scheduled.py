"""The TSC with its T_i scheduled over the reference's pitch angle, and its tuning problem.

The law (:class:`ScheduledTSC`) holds a table ``log_T`` of shape ``(K, 4)``
on ``K`` knots evenly spaced over the reference pitch range that the
training window reaches, ``[lo, hi]`` (:func:`pitch_span`; ``tracking`` with
the 4 s window: ``r_theta = sin t`` on ``[0, 4]``, so ``[sin 4, 1] =
[-0.757, 1]``). Every knot is read in training; beyond the range (the
held-out runs are longer) the end values hold. At each call it interpolates the table linearly at the
reference pitch ``r_theta`` (constant outside ``[lo, hi]``), takes
``T = exp(.)`` and runs :func:`heli_jax.control` with that ``T``::

    s  = clip((r_theta - lo) / (hi - lo) * (K - 1), 0, K - 1)
    i  = min(floor(s), K - 2),  f = s - i
    T  = exp((1 - f) log_T[i] + f log_T[i + 1])           (K = 1: exp(log_T[0]))

The law is a pytree of arrays, so the table is traced and differentiable and
new values never recompile; it may carry trailing batch axes
(``log_T`` ``(K, 4, N)``: column ``j`` of a batch-last rollout has its own table).

The tuned vector (:class:`Theta`, flat: :func:`flatten`) is the ``4 K`` log-T
knots and the observer's ``log kappa`` and ``log l`` (4), so ``n = 4 K + 4``
(``K = 1``: the race's 8 tuned gains). Every knot has the same log box as the
problem's ``T``; ``kappa`` and ``l`` keep theirs. ``D`` stays the paper's.

The two tuners' programs on the problem's cost (:func:`heli_jax.evaluation.cost.sample_cost`,
the training sampler :func:`tuning.problem.sample_batch`):

* :func:`make_population_cost` -- ``P`` flat vectors on one batch of ``B``
  samples (common random numbers), one batched rollout of ``P B`` samples:
  what CMA-ES scores a generation with;
* :func:`make_adam_step` -- the race's Adam step (:data:`tuning.problem.OPTIMIZER`,
  median-clipped per-sample reverse-mode gradient, box projection) on a fresh
  batch, with the exact gradient through the time loop (``adjoint="autodiff"``,
  each step checkpointed).
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import heli_jax as hj
from heli_jax.evaluation import cost

from . import problem as tp


class ScheduledTSC(NamedTuple):
    """The TSC with ``T`` interpolated over the reference pitch (module docstring)."""

    log_T: Any   # (K, 4, ...) log T_i at the knots [log s]
    lo: Any      # () pitch of the first knot [rad]
    hi: Any      # () pitch of the last knot [rad]

    def __call__(self, y, x_hat, ref, gains, params, config):
        T = jnp.exp(interpolate(self.log_T, self.lo, self.hi, ref[0][0]))
        return hj.control(y, x_hat, ref, gains._replace(T=T), params, config)


def interpolate(table: Any, lo: Any, hi: Any, r: Any) -> Any:
    """Piecewise-linear interpolation of ``table`` ``(K, ...)`` at the scalar ``r``.

    The knots are ``lo + (hi - lo) k / (K - 1)``; outside ``[lo, hi]`` the end
    values hold. ``K = 1`` returns ``table[0]`` whatever ``r``. Returns ``table[0]``'s shape.
    """
    k = table.shape[0]
    if k == 1:
        return table[0]
    s = jnp.clip((r - lo) / (hi - lo) * (k - 1), 0.0, k - 1)
    i = jnp.minimum(jnp.floor(s), k - 2)
    f = s - i
    i = i.astype(jnp.int32)
    a = jax.lax.dynamic_index_in_dim(table, i, axis=0, keepdims=False)
    b = jax.lax.dynamic_index_in_dim(table, i + 1, axis=0, keepdims=False)
    return a + f * (b - a)


@functools.lru_cache(maxsize=None)
def pitch_span(case: str, horizon: float) -> tuple[float, float]:
    """``(lo, hi)``: the range of the case's reference pitch ``r_theta`` over ``[0, horizon]`` [rad].

    The training window's range: a knot outside it would never be read in
    training (its gradient exactly zero, its value whatever a search left
    there), yet the longer held-out runs would read it. Sampled every 1 ms;
    a set-point gives one value (``lo == hi``).
    """
    with jax.ensure_compile_time_eval():      # concrete numbers, also while tracing
        ref = hj.scenarios.reference(case)
        t = np.linspace(0.0, float(horizon), int(round(float(horizon) * 1000)) + 1)
        r = np.asarray(jax.vmap(ref)(jnp.asarray(t))[0][:, 0], float)
    return float(np.min(r)), float(np.max(r))


def scheduled(log_T: Any, lo: float, hi: float) -> ScheduledTSC:
    """A validated :class:`ScheduledTSC`.

    Args:
      log_T: ``(K, 4)`` log T at the knots (``(K, 4, N)`` with a trailing batch axis).
      lo, hi: pitch range of the knots [rad], ``lo < hi`` when ``K > 1``.

    Raises:
      ValueError: on a bad shape, a non-finite table or an empty range for ``K > 1``.
    """
    shape = np.shape(log_T)
    if len(shape) < 2 or shape[0] < 1 or shape[1] != 4:
        raise ValueError(f"scheduled log_T must have shape (K, 4) with K >= 1, got {shape}")
    c = hj.model.params.concrete(jnp.asarray(log_T))
    if c is not None and not np.all(np.isfinite(c)):
        raise ValueError("scheduled log_T must be finite")
    if not (np.isfinite(lo) and np.isfinite(hi)) or (shape[0] > 1 and not lo < hi):
        raise ValueError(f"scheduled knots need a finite range lo < hi for K = {shape[0]} > 1, "
                         f"got lo={lo}, hi={hi}")
    dtype = jnp.result_type(float)
    return ScheduledTSC(jnp.asarray(log_T, dtype), jnp.asarray(lo, dtype), jnp.asarray(hi, dtype))


class Theta(NamedTuple):
    """The tuned log-parameters of the scheduled law."""

    log_T: Any       # (K, 4) log T at the knots
    log_kappa: Any   # (2,) observer log kappa
    log_l: Any       # (2,) observer log l


def check_knots(knots: Any) -> int:
    """``knots`` as an ``int >= 1``; ``ValueError`` otherwise."""
    if isinstance(knots, bool) or not isinstance(knots, (int, np.integer)) or knots < 1:
        raise ValueError(f"knots K must be an integer >= 1, got {knots!r}")
    return int(knots)


def dimension(knots: int) -> int:
    """``n = 4 K + 4``: the tuned parameters of a ``K``-knot schedule."""
    return 4 * check_knots(knots) + 4


def initial(knots: int, problem: tp.Problem) -> Theta:
    """The paper's gains on every knot, clipped into the box."""
    th = cost.to_log(hj.paper_gains(), problem.box)
    return Theta(jnp.tile(th.T[None], (check_knots(knots), 1)), th.kappa, th.l)


def flatten(theta: Theta) -> Any:
    """``(4 K + 4,)``: the knots row by row, then log kappa, log l."""
    return jnp.concatenate([jnp.ravel(theta.log_T), theta.log_kappa, theta.log_l])


def unflatten(v: Any, knots: int) -> Theta:
    """:class:`Theta` from a flat ``(4 K + 4,)`` vector; ``ValueError`` on a wrong size."""
    n = dimension(knots)
    if v.shape[-1] != n:
        raise ValueError(f"a {knots}-knot schedule has {n} parameters, got {v.shape[-1]}")
    return Theta(v[..., :4 * knots].reshape(v.shape[:-1] + (knots, 4)),
                 v[..., 4 * knots:4 * knots + 2], v[..., 4 * knots + 2:])


def log_bounds(knots: int, problem: tp.Problem) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` flat bounds: the problem's T box on every knot, kappa's and l's."""
    lo, hi = problem.log_box
    flat = lambda g: np.concatenate([np.full(4 * knots, g.T), np.full(2, g.kappa),
                                     np.full(2, g.l)])
    return flat(lo), flat(hi)


def project(theta: Theta, problem: tp.Problem) -> Theta:
    """``theta`` projected onto the box (:func:`log_bounds`), as :func:`tuning.problem.project`."""
    lo, hi = problem.log_box
    return optax.projections.projection_box(theta, Theta(lo.T, lo.kappa, lo.l),
                                            Theta(hi.T, hi.kappa, hi.l))


def law_and_gains(theta: Theta, problem: tp.Problem) -> tuple[ScheduledTSC, hj.Gains]:
    """The law of ``theta`` and the :class:`heli_jax.Gains` it runs with (the paper's D).

    Leaves may carry trailing batch axes (``log_T`` ``(K, 4, N)``, ``log_kappa`` ``(2, N)``):
    the law keeps them there, as the loop reads a law's own arrays, and the gains
    come batch first (``kappa`` ``(N, 2)``), as :func:`heli_jax.rollout_batch` takes them.
    ``Gains.T`` is the first knot's (the law replaces it; only the observer reads the gains).
    """
    lo, hi = pitch_span(problem.case, problem.horizon)
    batch = jnp.shape(theta.log_kappa)[1:]
    first = (lambda v: jnp.moveaxis(v, -1, 0)) if batch else (lambda v: v)
    D = jnp.broadcast_to(hj.paper_gains().D, batch + (2,))
    gains = hj.Gains(T=first(jnp.exp(theta.log_T[0])), kappa=first(jnp.exp(theta.log_kappa)),
                     l=first(jnp.exp(theta.log_l)), D=D)
    dtype = jnp.result_type(float)
    law = ScheduledTSC(theta.log_T, jnp.asarray(lo, dtype), jnp.asarray(hi, dtype))
    return law, gains


def train_config(problem: tp.Problem) -> hj.SimConfig:
    """The problem's training loop with JAX's reverse mode (each step checkpointed), endpoints saved."""
    cfg = problem.train_config
    return cfg.replace(adjoint="autodiff", remat=False, save_every=cfg.n_steps)


def _column_costs(theta_cols: Theta, x0: Any, keys: Any, refs, weights, problem: tp.Problem):
    """Per-sample costs ``(N,)`` of one batched rollout; sample ``j`` runs ``theta_cols[..., j]``."""
    config = train_config(problem)
    law, gains = law_and_gains(theta_cols, problem)
    dist = hj.disturbances.bounded_random(keys, problem.dist_bound)
    tr = hj.rollout_batch(gains, hj.scenarios.reference(problem.case), x0,
                          problem.scenario.observer_start(x0, config), dist, problem.params,
                          config, law)
    return cost.sample_cost(tr.metrics, refs, weights, config.t_final, config.v_max,
                            config.metric_start)


def _columns(theta: Theta, n: int) -> Theta:
    """``theta`` (no batch axis) copied to ``n`` trailing columns."""
    return jax.tree_util.tree_map(lambda t: jnp.broadcast_to(t[..., None], t.shape + (n,)),
                                  theta)


def population_costs(vs: Any, batch: tp.Batch, refs, weights, problem: tp.Problem,
                     knots: int) -> Any:
    """Mean training cost ``(P,)`` of ``P`` flat vectors ``vs`` ``(P, 4K+4)`` on ``batch``.

    Every vector sees the same ``B`` samples; one with a non-finite sample scores ``inf``.
    """
    p, b = vs.shape[0], batch.x0.shape[0]
    rep = lambda a: jnp.moveaxis(jnp.repeat(a, b, axis=0), 0, -1)       # (P, ...) -> (..., P B)
    theta_cols = jax.tree_util.tree_map(rep, unflatten(vs, knots))
    c = _column_costs(theta_cols, jnp.tile(batch.x0, (p, 1)), jnp.tile(batch.keys, (p,)),
                      refs, weights, problem).reshape(p, b)
    return jnp.where(jnp.all(jnp.isfinite(c), axis=1), jnp.mean(c, axis=1), jnp.inf)


@functools.lru_cache(maxsize=None)
def make_population_cost(problem: tp.Problem, knots: int, popsize: int, batch_size: int):
    """Jitted ``cost(vs (P, 4K+4), key, refs, weights) -> (P,)`` on the batch of ``key``."""

    @jax.jit
    def population_cost(vs, key, refs, weights):
        return population_costs(vs, tp.sample_batch(key, batch_size, problem), refs, weights,
                                problem, knots)

    del popsize   # part of the cache key: the shapes the program is compiled for
    return population_cost


def per_sample_grads(theta: Theta, batch: tp.Batch, refs, weights, problem: tp.Problem):
    """``(costs (B,), grads with a leading batch axis)`` from one batch-last reverse pass.

    Each sample runs its own copy of ``theta`` (a trailing column), so the
    gradient of the summed cost with respect to the copies is the per-sample
    gradient, as in :func:`tuning.problem.per_sample_grads`.
    """
    n = batch.x0.shape[0]

    def total(cols):
        c = _column_costs(cols, batch.x0, batch.keys, refs, weights, problem)
        return jnp.sum(c), c

    (_, vals), grads = jax.value_and_grad(total, has_aux=True)(_columns(theta, n))
    return vals, jax.tree_util.tree_map(lambda g: jnp.moveaxis(g, -1, 0), grads)


@functools.lru_cache(maxsize=None)
def make_adam_step(problem: tp.Problem, batch_size: int):
    """The race's Adam step on the scheduled law: ``step(theta, opt_state, key, refs, weights)``.

    Returns ``(theta, opt_state, mean training cost)``; ``opt_state`` is
    :func:`tuning.problem.init_opt_state` of a :class:`Theta` (its learning
    rate a hyperparameter, so a schedule never recompiles).
    """

    @jax.jit
    def step(theta, opt_state, key, refs, weights):
        vals, grads = per_sample_grads(theta, tp.sample_batch(key, batch_size, problem), refs,
                                       weights, problem)
        clip = problem.clip_factor if problem.estimator == "clip" else jnp.inf
        g, _, n_finite = cost.robust_mean(grads, clip)
        g = jax.tree_util.tree_map(lambda x: jnp.where(n_finite > 0, x, jnp.nan), g)
        updates, opt_state = tp.OPTIMIZER.update(g, opt_state, theta)
        theta = project(optax.apply_updates(theta, updates), problem)
        fin = jnp.isfinite(vals)
        mean = jnp.sum(jnp.where(fin, vals, 0.0)) / jnp.maximum(jnp.sum(fin), 1)
        return theta, opt_state, mean

    return step


@functools.lru_cache(maxsize=None)
def make_evaluate(problem: tp.Problem):
    """Jitted held-out evaluation ``evaluate(theta, batch) -> Trajectory`` of the scheduled law."""
    evaluate = tp.make_evaluate(problem)

    @jax.jit
    def run(theta, batch):
        law, gains = law_and_gains(theta, problem)
        return evaluate(gains, batch, law)

    return run
