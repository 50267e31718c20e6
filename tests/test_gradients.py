"""Gradients of a tracking cost with respect to every gain.

Pitfall 1 of the design note: finite-time convergence plus rounding drives psi
to exactly 0, where |psi|^r has an infinite derivative; a naive power law then
gives NaN gradients for every gain (Case 2, zero disturbance, float32, from
about 2 s of horizon on). So the long run below is exactly that case, and it
asserts that psi does hit 0 in the very run it differentiates. In float64 the
same run gets no closer than |psi| ~ 1e-12 (measured), so float64 at psi == 0
is checked on the terminal law directly.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

R = 15.0 / 17.0
X0 = hj.PAPER_X0


def _leaves(gains):
    return {name: np.asarray(v) for name, v in gains._asdict().items()}


# --- the terminal law itself -------------------------------------------------

@jax.jit
def _law_derivatives(psi, T):
    """W, W' and their first and second derivatives at each psi (one compile per dtype)."""
    def w_of(p, T):
        return hj.terminal_law(p, T, R)[0]

    def dw_of(p, T):
        return hj.terminal_law(p, T, R)[1]

    def at(p):
        out = {"value": hj.terminal_law(p, T, R)}
        for fn in (w_of, dw_of):
            out[fn.__name__ + "_rev"] = jax.grad(fn, argnums=(0, 1))(p, T)
            out[fn.__name__ + "_fwd"] = jax.jacfwd(fn, argnums=(0, 1))(p, T)
        # Second derivatives of W enter reverse mode through phi_dot = W'(psi1)(...).
        out["w_hessian"] = jax.hessian(w_of, argnums=(0, 1))(p, T)
        return out

    return jax.vmap(at)(psi)


def test_terminal_law_value_and_derivatives_finite_at_zero(x64):
    tiny = float(jnp.finfo(x64).tiny)
    psi = jnp.asarray([0.0, -0.0, tiny, -tiny, 1e-30, -1e-30])
    out = _law_derivatives(psi, jnp.asarray(0.08))
    w, dw = out["value"]
    assert w.dtype == x64
    np.testing.assert_array_equal(np.asarray(w[:2]), 0.0)
    for name, leaf in jax.tree_util.tree_flatten_with_path(out)[0]:
        assert np.all(np.isfinite(np.asarray(leaf))), f"non-finite {jax.tree_util.keystr(name)}"


@jax.jit
def _law_and_autodiff(psi, T):
    w, dw = hj.terminal_law(psi, T, R)
    auto = jax.vmap(jax.grad(lambda p: hj.terminal_law(p, T, R)[0]))(psi)
    return w, dw, auto


def test_terminal_law_matches_closed_form_away_from_zero(x64, tol):
    psi = np.array([-1.3, -0.02, 1e-4, 0.3, 2.0])
    w, dw, auto = _law_and_autodiff(jnp.asarray(psi), jnp.asarray(0.08))
    want = -np.sign(psi) * np.abs(psi / 0.08) ** R
    np.testing.assert_allclose(np.asarray(w), want, rtol=10 * tol(x64)["rtol"])
    # The analytic W' returned alongside W is W's derivative.
    np.testing.assert_allclose(np.asarray(dw), np.asarray(auto), rtol=10 * tol(x64)["rtol"])


# --- a long run in which psi hits exactly 0 -----------------------------------

LONG = hj.SimConfig(t_final=10.0, save_every=10)


@jax.jit
@functools.partial(jax.value_and_grad, has_aux=True)
def long_case2_loss(gains):
    """ISE of the paper's Case 2 over 10 s, zero disturbance; aux: the saved psi."""
    traj = hj.simulate(gains, hj.references.sinusoid(), jnp.asarray(X0, gains.T.dtype),
                       config=LONG)
    return traj.metrics.ise, traj.psi


def _assert_finite_nonzero(grads):
    for name, g in _leaves(grads).items():
        assert np.all(np.isfinite(g)), f"non-finite d loss / d {name}: {g}"
    # The loss depends on every T_i and on the observer gains; a silently zero
    # gradient would hide a broken tape as well as a NaN would.
    assert np.all(_leaves(grads)["T"] != 0) and np.all(_leaves(grads)["l"] != 0)


def test_long_run_gradients_finite_float32_with_psi_exactly_zero(count_compiles):
    gains = hj.paper_gains()
    (loss, psi), grads = long_case2_loss(gains)
    psi = np.asarray(psi)
    assert psi.dtype == np.float32 and np.isfinite(float(loss))
    # Measured: 157, 3, 150 and 1 of the 1001 saved points have psi_1..psi_4 == 0.0
    # exactly. With the naive -sign(psi) (|psi/T| + 1e-30)^r law patched into
    # heli_jax.controller.terminal_law, every gradient below is NaN (checked).
    assert np.any(psi == 0.0), f"min |psi| = {np.abs(psi).min(axis=0)}: the case is not exercised"
    _assert_finite_nonzero(grads)

    # New gain values reuse the compiled gradient (the tuner's inner loop).
    other = gains._replace(T=gains.T * 1.25, kappa=gains.kappa * 1.5, l=gains.l * 0.8)
    jax.block_until_ready(other)
    with count_compiles() as compiled:
        (_, _), grads2 = long_case2_loss(other)
        jax.block_until_ready(grads2)
    assert compiled == [], f"compiled for new gain values: {compiled}"
    for name, g in _leaves(grads2).items():
        assert np.all(np.isfinite(g)), f"non-finite d loss / d {name} at other gains: {g}"


@pytest.mark.slow
def test_long_run_gradients_finite_float64():
    with jax.enable_x64(True):
        (loss, psi), grads = long_case2_loss(hj.paper_gains())
        assert np.asarray(psi).dtype == np.float64 and np.isfinite(float(loss))
        _assert_finite_nonzero(grads)


# --- reverse mode against central differences --------------------------------

# 0.5 s crosses the first sat() transitions and sign changes of every psi_i
# (at 0.23-0.29 s, see test_integrator.py), so the check covers the kinks too.
SHORT = hj.SimConfig(t_final=0.5, save_every=500)


def short_case2_loss(gains):
    traj = hj.simulate(gains, hj.references.sinusoid(), jnp.asarray(X0, gains.T.dtype),
                       config=SHORT)
    return traj.metrics.ise


# One compile serves the gradient and every finite-difference evaluation (20
# sequential 500-step calls cost less than compiling a separate forward pass).
short_value_and_grad = jax.jit(jax.value_and_grad(short_case2_loss))


def test_grad_matches_central_differences_float64():
    with jax.enable_x64(True):
        gains = hj.paper_gains()
        _, grads = short_value_and_grad(gains)
        grads = _leaves(grads)
        fd = {}
        for name, value in _leaves(gains).items():
            assert grads[name].dtype == np.float64 and np.all(np.isfinite(grads[name])), name
            fd[name] = np.zeros_like(value)
            for i in range(value.size):
                # Relative step 1e-6: truncation (curvature at the kinks) and
                # rounding errors both stay near 1e-6 relative (measured: max
                # relative error 4.7e-6 at step 1e-6; 3.4e-4 at 1e-5, 2e-5 at 1e-7).
                h = 1e-6 * abs(value[i])
                up, down = value.copy(), value.copy()
                up[i] += h
                down[i] -= h
                f_up, _ = short_value_and_grad(gains._replace(**{name: jnp.asarray(up)}))
                f_down, _ = short_value_and_grad(gains._replace(**{name: jnp.asarray(down)}))
                fd[name][i] = (float(f_up) - float(f_down)) / (2 * h)
    for name in grads:
        np.testing.assert_allclose(grads[name], fd[name], rtol=1e-4, atol=1e-7, err_msg=name)


def test_jacfwd_of_simulate_matches_grad():
    """Forward mode through the whole closed loop equals reverse mode (float32, 0.5 s)."""
    cfg = hj.SimConfig(t_final=0.5, save_every=100)

    def ise(T):
        g = hj.paper_gains()._replace(T=T)
        return hj.simulate(g, hj.references.sinusoid(), hj.PAPER_X0, config=cfg).metrics.ise

    T = jnp.full(4, 0.08)
    fwd, rev = jax.jacfwd(ise)(T), jax.grad(ise)(T)
    assert np.all(np.isfinite(np.asarray(fwd))) and float(jnp.max(jnp.abs(fwd))) > 0.1
    np.testing.assert_allclose(fwd, rev, rtol=1e-3)


# --- SimConfig(adjoint="recompute"): the hand-scheduled reverse pass ---------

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
