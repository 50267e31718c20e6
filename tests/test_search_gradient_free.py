"""CMA-ES and random search on the tuner's box: ask/tell, bounds, seeds (no rollouts)."""
from __future__ import annotations

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from tuning import gradient_free as gf, population as tpop, problem as tp

pytest.importorskip("cma")


def _start(prob):
    return np.asarray(tpop.flatten(cost.to_log(hj.paper_gains(), prob.box)), float)


def test_cmaes_stays_in_the_box_and_finds_a_quadratic_minimum():
    prob = tp.Problem()
    v0 = _start(prob)
    lo, hi = tpop.log_bounds(prob)
    target = np.clip(v0 + 0.4, lo, hi)
    es = gf.CMAES(v0, prob, popsize=8, sigma0=0.5, seed=3)
    for _ in range(60):
        vs = es.ask()
        assert vs.shape == (8, 10)
        assert np.all(vs >= lo - 1e-9) and np.all(vs <= hi + 1e-9)
        np.testing.assert_array_equal(vs[:, 8:], np.broadcast_to(v0[8:], (8, 2)))  # D fixed
        c = np.sum((vs - target)[:, :8] ** 2, axis=1)
        c[0] = np.inf   # a failed candidate counts as the worst
        es.tell(c)
    assert np.linalg.norm((es.incumbent() - target)[:8]) < 0.1   # the tuned coordinates


def test_cmaes_and_random_search_are_reproducible_per_seed():
    prob = tp.Problem()
    v0 = _start(prob)
    # pycma draws from numpy's global generator, seeded by its ``seed`` option at
    # construction: one strategy at a time (one per race process) is reproducible.
    first = gf.CMAES(v0, prob, seed=1).ask()
    np.testing.assert_array_equal(gf.CMAES(v0, prob, seed=1).ask(), first)
    assert not np.array_equal(gf.CMAES(v0, prob, seed=2).ask(), first)
    r1, r2 = gf.RandomSearch(v0, prob, seed=4), gf.RandomSearch(v0, prob, seed=4)
    np.testing.assert_array_equal(r1.ask(), r2.ask())


def test_random_search_keeps_the_best_and_rescores_it():
    prob = tp.Problem()
    v0 = _start(prob)
    rs = gf.RandomSearch(v0, prob, popsize=5, seed=0)
    vs = rs.ask()
    np.testing.assert_array_equal(vs[0], v0)          # the incumbent is scored again
    rs.tell(np.array([3.0, 2.0, np.nan, 1.0, 5.0]))
    np.testing.assert_array_equal(rs.incumbent(), vs[3])
    assert rs.best_cost == 1.0
    np.testing.assert_array_equal(rs.ask()[0], vs[3])
