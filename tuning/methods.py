"""The tuner's optimisers as plug-in objects: Levenberg-Marquardt (the default) and Adam.

A method is an object with this call signature, used by :mod:`tuning.run`:

* ``init_state(theta0, lr) -> opt_state``: an array pytree (it checkpoints by path);
* ``prepare(opt_state, lr) -> opt_state``: before each step (Adam writes the
  scheduled learning rate into its state; LM changes nothing);
* ``batch_key(train_key, iteration)``: the training batch of a step (Adam: a
  fresh one each step; LM: the same one, the sample average it minimises);
* ``make_step(problem, batch) -> step`` with
  ``step(theta, opt_state, key, refs, weights) -> (theta, opt_state, StepOut)``;
* ``rate(opt_state) -> float``: what ``history.csv`` logs as ``lr`` (Adam's
  learning rate, LM's damping lambda);
* ``skip_note``: what the log says when a step is skipped (``StepOut.skipped``);
* ``rollouts_per_step(batch) -> int``: closed-loop samples simulated per step
  (``summary.json``'s ``rollouts``; LM's tangents are not counted as rollouts);
* ``gradient(theta, key, refs, weights, problem, batch) -> (n_tuned,)``: the
  gradient the method follows, for the finite-difference check.

A run takes its method from the options once (:func:`from_options`): a
:class:`Tuner`, the method with its training batch size (``--batch``) and its
learning-rate schedule (:func:`schedule`: ``--lr``, ``--schedule``,
``--iterations``), so the run's loop passes iterations, never settings.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import numpy as np

from . import lm as tlm
from . import problem as tp
from .options import TuneOptions


class Adam:
    """optax Adam on fresh batches with the robust (median-clipped) gradient."""

    name = "adam"
    skip_note = "non-finite gradient, step skipped"

    def init_state(self, theta0: Any, lr: float) -> Any:
        return tp.init_opt_state(theta0, lr)

    def prepare(self, opt_state: Any, lr: float) -> Any:
        return tp.set_learning_rate(opt_state, lr)

    def batch_key(self, train_key: Any, iteration: int) -> Any:
        return jax.random.fold_in(train_key, iteration)

    def make_step(self, problem: Any, batch: int):
        return tp.make_train_step(problem, batch)

    def rate(self, opt_state: Any) -> float:
        return tp.learning_rate(opt_state)

    def rollouts_per_step(self, batch: int) -> int:
        return batch

    def gradient(self, theta, key, refs, weights, problem, batch) -> np.ndarray:
        from heli_jax.evaluation import cost
        g, _, _ = cost.robust_mean(tp.per_sample_grads(theta, key, refs, weights, problem,
                                                       batch), problem.clip_factor)
        mask = np.concatenate([np.ravel(m) for m in problem.mask]) > 0
        return np.concatenate([np.ravel(np.asarray(x)) for x in g])[mask]


class LevenbergMarquardt:
    """Levenberg-Marquardt on the tracking residuals of one fixed batch (:mod:`tuning.lm`)."""

    name = "lm"
    skip_note = "no damped step lowered the training cost: gains kept, damping raised"

    def init_state(self, theta0: Any, lr: float) -> Any:
        return tlm.init_state(np.asarray(theta0.T).dtype)

    def prepare(self, opt_state: Any, lr: float) -> Any:
        return opt_state

    def batch_key(self, train_key: Any, iteration: int) -> Any:
        return jax.random.fold_in(train_key, 0)

    def make_step(self, problem: Any, batch: int):
        return tlm.make_step(problem, batch)

    def rate(self, opt_state: Any) -> float:
        return float(opt_state.lam)

    def rollouts_per_step(self, batch: int) -> int:
        return batch * (1 + len(tlm.LAMBDA_GRID))    # the primal pass and the candidates

    def gradient(self, theta, key, refs, weights, problem, batch) -> np.ndarray:
        return np.asarray(tlm.batch_gradient(theta, key, refs, weights, problem, batch))


METHODS = {m.name: m for m in (LevenbergMarquardt(), Adam())}


def get(name: str):
    """The method called ``name`` (:data:`METHODS`)."""
    return METHODS[name]


def schedule(opts: TuneOptions) -> Callable[[int], float]:
    """Learning rate against iteration (evaluated in Python, written into the optimiser state)."""
    import optax
    if opts.schedule == "constant":
        return optax.constant_schedule(opts.lr)
    if opts.schedule == "cosine":
        return optax.cosine_decay_schedule(opts.lr, opts.iterations, alpha=0.1)
    return optax.exponential_decay(opts.lr, transition_steps=opts.iterations, decay_rate=0.1)


@dataclasses.dataclass(frozen=True)
class Tuner:
    """A run's method with its settings: what :mod:`tuning.run` calls, by iteration."""

    method: Any                            # Adam or LevenbergMarquardt
    batch: int                             # training samples per step (--batch)
    rate_at: Callable[[int], float]        # the learning-rate schedule (:func:`schedule`)

    @property
    def name(self) -> str:
        return self.method.name

    @property
    def skip_note(self) -> str:
        return self.method.skip_note

    def init_state(self, theta0: Any) -> Any:
        return self.method.init_state(theta0, self.rate_at(0))

    def prepare(self, opt_state: Any, iteration: int) -> Any:
        return self.method.prepare(opt_state, self.rate_at(iteration))

    def batch_key(self, train_key: Any, iteration: int) -> Any:
        return self.method.batch_key(train_key, iteration)

    def make_step(self, problem: Any):
        return self.method.make_step(problem, self.batch)

    def rate(self, opt_state: Any) -> float:
        return self.method.rate(opt_state)

    def rollouts_per_step(self) -> int:
        return self.method.rollouts_per_step(self.batch)

    def gradient(self, theta, key, refs, weights, problem) -> np.ndarray:
        return self.method.gradient(theta, key, refs, weights, problem, self.batch)


def from_options(opts: TuneOptions) -> Tuner:
    """The method of ``--method`` with its batch size and learning-rate schedule."""
    return Tuner(get(opts.method), opts.batch, schedule(opts))
