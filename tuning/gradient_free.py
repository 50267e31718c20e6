"""Gradient-free tuners on the same box and cost: CMA-ES (pycma) and plain random search.

Both propose a population of ``K`` flat log-gain vectors
(:mod:`tuning.population`) per generation and score all of them on one
fresh training batch in ONE jitted, vmapped call (:func:`make_population_cost`:
fixed shapes ``(K, B)``, so new values never recompile).

* :class:`CMAES` is pycma's ``CMAEvolutionStrategy`` (ask / tell) on the
  tuned coordinates, with the log-gain box as pycma's ``bounds``; the
  incumbent a user would take is the distribution mean. pycma draws from
  numpy's global generator, seeded by its ``seed`` option when the strategy is
  made: reproducible with one strategy at a time (one per race process).
* :class:`RandomSearch` draws uniformly in the box and keeps the best
  candidate so far (its training cost on its own generation's batch).

pycma is a dependency of the project: the rig tune's dominance polish
(:mod:`tuning.dominance`) runs :class:`CMAES` too.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from . import population as tpop
from .problem import Problem, sample_batch


@functools.lru_cache(maxsize=None)
def make_population_cost(problem: Problem, popsize: int, batch_size: int):
    """Jitted ``cost(vs (K, 10), key, refs, weights) -> (K,)``: mean training costs on one batch."""

    @jax.jit
    def population_cost(vs, key, refs, weights):
        return tpop.population_costs(vs, sample_batch(key, batch_size, problem), refs, weights,
                                     problem)

    del popsize   # part of the cache key: the shapes the compiled program was made for
    return population_cost


def _finite_costs(costs: np.ndarray) -> np.ndarray:
    """Non-finite costs replaced by a value worse than every finite one (pycma needs numbers)."""
    c = np.asarray(costs, float)
    fin = np.isfinite(c)
    worst = (np.max(c[fin]) if fin.any() else 1.0)
    return np.where(fin, c, 10.0 * abs(worst) + 1e6)


class CMAES:
    """pycma's CMA-ES on the tuned log-gains, inside the box."""

    def __init__(self, v0: np.ndarray, problem: Problem, popsize: int | None = 8,
                 sigma0: float = 0.5, seed: int = 0, bounds: Any = None, stds: Any = None):
        """``bounds``: ``(lower, upper)`` of every entry of ``v0`` (all tuned), instead of the
        problem's 10-vector box; ``stds``: with ``bounds``, each entry's initial step in units
        of ``sigma0`` (pycma's ``CMA_stds``; 1 for all by default); ``popsize=None``: pycma's
        default for the dimension."""
        import cma
        self.v0 = np.asarray(v0, float)
        if bounds is None:
            self.idx = tpop.tuned_index(problem)
            lo, hi = tpop.log_bounds(problem)
        else:
            self.idx = np.arange(self.v0.size)
            lo, hi = (np.asarray(b, float) for b in bounds)
        opts = {"bounds": [lo[self.idx].tolist(), hi[self.idx].tolist()],
                "seed": int(seed) + 1, "verbose": -9}   # pycma: seed 0 means "from the clock"
        if popsize is not None:
            opts["popsize"] = popsize
        if stds is not None:
            opts["CMA_stds"] = np.broadcast_to(np.asarray(stds, float),
                                               self.v0.shape)[self.idx].tolist()
        self.es = cma.CMAEvolutionStrategy(self.v0[self.idx].tolist(), sigma0, opts)
        self.popsize = self.es.popsize
        self._asked = None

    def _full(self, sub: np.ndarray) -> np.ndarray:
        v = np.broadcast_to(self.v0, (len(sub), self.v0.size)).copy()
        v[:, self.idx] = sub
        return v

    def ask(self) -> np.ndarray:
        """``(K, len(v0))`` candidates of the next generation."""
        self._asked = self.es.ask()
        return self._full(np.asarray(self._asked))

    def tell(self, costs: np.ndarray) -> None:
        """Their costs (``(K,)``; non-finite ones count as the worst)."""
        self.es.tell(self._asked, _finite_costs(costs).tolist())

    def incumbent(self) -> np.ndarray:
        """The distribution mean, ``v0``'s shape: what CMA-ES would hand a user now."""
        return self._full(np.asarray(self.es.mean)[None])[0]


class RandomSearch:
    """Uniform random candidates in the box; the incumbent is the best one so far."""

    def __init__(self, v0: np.ndarray, problem: Problem, popsize: int = 8, seed: int = 0):
        self.v0 = np.asarray(v0, float)
        self.idx = tpop.tuned_index(problem)
        lo, hi = tpop.log_bounds(problem)
        self.lo, self.hi = lo[self.idx], hi[self.idx]
        self.rng = np.random.default_rng(seed)
        self.popsize = popsize
        self.best, self.best_cost = self.v0.copy(), np.inf
        self._asked = None

    def ask(self) -> np.ndarray:
        """``K - 1`` uniform candidates and the incumbent (scored again on the new batch)."""
        sub = self.rng.uniform(self.lo, self.hi, (self.popsize - 1, self.idx.size))
        v = np.broadcast_to(self.v0, (self.popsize - 1, self.v0.size)).copy()
        v[:, self.idx] = sub
        self._asked = np.concatenate([self.best[None], v])
        return self._asked

    def tell(self, costs: np.ndarray) -> None:
        c = _finite_costs(costs)
        j = int(np.argmin(c))
        self.best, self.best_cost = self._asked[j].copy(), float(c[j])

    def incumbent(self) -> np.ndarray:
        return self.best
