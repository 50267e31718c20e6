"""The Levenberg-Marquardt core: damping schedule, damped solve over free coordinates, accept
and stop tests, the same in NumPy and JAX (pure arithmetic, no compile to speak of)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from heli_jax.optim import lm as core

H = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
G = np.array([1.0, -2.0, 0.5])


def test_damping_schedule_stays_in_its_range():
    d = core.Damping(initial=1e-2, shrink=0.3, grow=100.0, low=1e-6, high=1e8)
    assert float(d.accepted(1e-2)) == pytest.approx(3e-3)
    assert float(d.rejected(1e-2)) == pytest.approx(1.0)
    assert float(d.accepted(2e-6)) == 1e-6 and float(d.rejected(1e7)) == 1e8
    assert d.exhausted(d.rejected(1e7)) and not d.exhausted(1e7)
    lam = jnp.float32(1e-2)             # traced values keep their dtype
    assert d.accepted(lam).dtype == jnp.float32


def test_damped_solve_restricted_to_the_free_coordinates():
    free = np.array([True, False, True])
    for xp in (np, jnp):
        A = core.damped(xp.asarray(H), 0.5, xp.diag(xp.asarray(H)))
        np.testing.assert_allclose(A, H + 0.5 * np.diag(np.diag(H)), rtol=1e-6)
        d = np.asarray(core.solve_free(A, xp.asarray(-G), xp.asarray(free)))
        sub = np.ix_(free, free)
        want = np.linalg.solve(np.asarray(A)[sub], -G[free])
        assert d[1] == 0.0
        np.testing.assert_allclose(d[free], want, rtol=1e-6)
    # Undamped and all free: Newton's step on 1/2 x^T H x + g^T x.
    np.testing.assert_allclose(core.solve_free(core.damped(H, 0.0, np.diag(H)), -G,
                                               np.ones(3, bool)), -np.linalg.solve(H, G))


def test_accept_and_stop():
    assert core.improves(1.0, 2.0) and not core.improves(2.0, 2.0)
    assert not core.improves(np.inf, np.inf) and not core.improves(np.nan, 2.0)
    assert bool(core.improves(jnp.float32(1.0), jnp.float32(2.0)))
    assert core.converged(1.0, 1.0 - 1e-12, np.array([0.1]), tol=1e-10, step_tol=1e-9)
    assert core.converged(1.0, 0.5, np.array([1e-10]), tol=1e-10, step_tol=1e-9)
    assert not core.converged(1.0, 0.5, np.array([0.1]), tol=1e-10, step_tol=1e-9)
