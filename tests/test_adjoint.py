"""heli_jax.sim.adjoint: the recompute reverse pass on an analytic loop, and equal to JAX's on the closed loop.

The full closed-loop equality (gains, x0 and plant parameters, saturation, checkpointed
blocks, a batch) takes about a minute on two cores and runs with ``-m slow``; the default
suite checks the gains on one short trajectory.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.sim import adjoint

X0 = hj.PAPER_X0


def test_scan_of_a_linear_map_has_the_analytic_gradient():
    """c_n = a^n c_0 (a closed over): d/dc0 = a^n, d/da = n a^(n-1) c0; integer leaves pass through."""
    n = 7

    def final(c0, a):
        def step(carry):
            c, k = carry
            return a * c, k + 1
        return adjoint.scan(step, (c0, jnp.int32(0)), n)

    with jax.enable_x64(True):
        c0, a = jnp.asarray([1.5, -0.5]), jnp.asarray(0.9)
        (c, k) = final(c0, a)
        np.testing.assert_allclose(c, a ** n * c0, rtol=1e-14)
        assert int(k) == n
        loss = lambda c0, a: jnp.sum(final(c0, a)[0] ** 2)  # noqa: E731
        g_c0, g_a = jax.grad(loss, argnums=(0, 1))(c0, a)
        np.testing.assert_allclose(g_c0, 2 * a ** (2 * n) * c0, rtol=1e-13)
        np.testing.assert_allclose(g_a, 2 * n * a ** (2 * n - 1) * jnp.sum(c0 ** 2), rtol=1e-13)
        # A constant that is not differentiated (a symbolic zero) leaves the others exact.
        np.testing.assert_allclose(jax.grad(loss)(c0, a), g_c0, rtol=1e-15)


def test_recompute_adjoint_equals_autodiff_on_the_gains():
    """The fast version of the test below: gains only, one trajectory, no saturation or
    checkpointed blocks (float64, Euler, 50 steps)."""
    with jax.enable_x64(True):
        base = hj.SimConfig(t_final=0.05, save_every=50, integrator="euler")

        def loss(g, cfg):
            return hj.simulate(g, hj.references.sinusoid(), jnp.asarray(X0, jnp.float64),
                               config=cfg).metrics.ise

        gains = hj.paper_gains(jnp.float64)
        # Both gradients in one jit: one compile, not a forward and a backward one each.
        rec = base.replace(adjoint="recompute")
        want, got = jax.jit(lambda g: (jax.grad(loss)(g, base), jax.grad(loss)(g, rec)))(gains)
    for w, g in zip(want, got):
        assert np.all(np.isfinite(np.asarray(w)))
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-9, atol=1e-12)
    assert np.all(np.asarray(want.T) != 0)


@pytest.mark.slow
def test_recompute_adjoint_equals_autodiff_float64():
    """Same discrete gradient as JAX's own scan derivative, to rounding, with respect
    to gains, initial state and plant parameters: a random disturbance, saturation
    active, two checkpointed blocks (as the tuner runs it), and trailing batch axes
    (per-sample gains)."""
    with jax.enable_x64(True):
        B = 3
        # Euler: the adjoint does not depend on the integrator, and Euler compiles faster
        base = hj.SimConfig(t_final=0.2, save_every=100, v_max=24.0, remat=True,
                            integrator="euler")
        dist = hj.disturbances.BatchedDisturbance(
            hj.disturbances.bounded_random(jax.random.split(jax.random.key(5), B), 2.0))
        x0 = jnp.asarray(np.asarray(X0)[:, None] + np.linspace(-0.3, 0.3, B), jnp.float64)
        gains = jax.tree.map(lambda v: jnp.broadcast_to(v[:, None], v.shape + (B,)),
                             hj.paper_gains())

        def loss(g, x0, params, cfg):
            m = hj.rollout(g, hj.references.sinusoid(), x0, jnp.zeros_like(x0), dist,
                           params, cfg).metrics
            return jnp.sum(m.ise + 1e-6 * m.effort + 1e-3 * m.sat_excess)

        args = (gains, x0, hj.PlantParams())
        want = jax.grad(loss, argnums=(0, 1, 2))(*args, base)
        got = jax.grad(loss, argnums=(0, 1, 2))(*args, base.replace(adjoint="recompute"))
    flat_w, flat_g = jax.tree.leaves(want), jax.tree.leaves(got)
    assert len(flat_w) == len(flat_g) and all(np.any(np.asarray(w) != 0) for w in flat_w[:4])
    for w, g in zip(flat_w, flat_g):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-9, atol=1e-12)


def test_recompute_adjoint_refuses_forward_mode():
    cfg = hj.SimConfig(t_final=0.01, save_every=10, adjoint="recompute")

    def ise(T):
        g = hj.paper_gains()._replace(T=T)
        return hj.simulate(g, hj.references.sinusoid(), hj.PAPER_X0, config=cfg).metrics.ise

    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jacfwd(ise)(jnp.full(4, 0.08))
