"""Gradients of a tracking cost through the whole closed loop with respect to every gain.

Finite-time convergence plus rounding drives psi to exactly 0, where |psi|^r
has an infinite derivative; a naive power law then gives NaN gradients for
every gain (tracking, zero disturbance, float32, from about 2 s of horizon on).
So the long run below is exactly that case, and it asserts that psi does hit 0
in the very run it differentiates. In float64 the same run gets no closer than
|psi| ~ 1e-12 (measured), so float64 at psi == 0 is checked on the terminal law
directly, in test_controller.py. The hand-scheduled reverse pass
(``SimConfig(adjoint="recompute")``) is tested in test_adjoint.py.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

X0 = hj.PAPER_X0


def _leaves(gains):
    return {name: np.asarray(v) for name, v in gains._asdict().items()}


# --- a long run in which psi hits exactly 0 -----------------------------------

LONG = hj.SimConfig(t_final=10.0, save_every=10)


@jax.jit
@functools.partial(jax.value_and_grad, has_aux=True)
def long_tracking_loss(gains):
    """ISE of the tracking case (the paper's Case 2) over 10 s, zero disturbance; aux: the saved psi."""
    traj = hj.simulate(gains, hj.references.sinusoid(), jnp.asarray(X0, gains.T.dtype),
                       config=LONG)
    return traj.metrics.ise, traj.psi


def _assert_finite_nonzero(grads):
    for name, g in _leaves(grads).items():
        assert np.all(np.isfinite(g)), f"non-finite d loss / d {name}: {g}"
    # The loss depends on every T_i and on the observer gains; a silently zero
    # gradient would hide a broken tape as well as a NaN would.
    assert np.all(_leaves(grads)["T"] != 0) and np.all(_leaves(grads)["l"] != 0)


@pytest.mark.slow  # over 40 s of compiles on 2 cores; run with -m slow
def test_long_run_gradients_finite_float32_with_psi_exactly_zero(count_compiles):
    gains = hj.paper_gains()
    (loss, psi), grads = long_tracking_loss(gains)
    psi = np.asarray(psi)
    assert psi.dtype == np.float32 and np.isfinite(float(loss))
    # Measured: 157, 3, 150 and 1 of the 1001 saved points have psi_1..psi_4 == 0.0
    # exactly. With the naive -sign(psi) (|psi/T| + 1e-30)^r law patched into
    # heli_jax.laws.controller.terminal_law, every gradient below is NaN (checked).
    assert np.any(psi == 0.0), f"min |psi| = {np.abs(psi).min(axis=0)}: the case is not exercised"
    _assert_finite_nonzero(grads)

    # New gain values reuse the compiled gradient (the tuner's inner loop).
    other = gains._replace(T=gains.T * 1.25, kappa=gains.kappa * 1.5, l=gains.l * 0.8)
    jax.block_until_ready(other)
    with count_compiles() as compiled:
        (_, _), grads2 = long_tracking_loss(other)
        jax.block_until_ready(grads2)
    assert compiled == [], f"compiled for new gain values: {compiled}"
    for name, g in _leaves(grads2).items():
        assert np.all(np.isfinite(g)), f"non-finite d loss / d {name} at other gains: {g}"


@pytest.mark.slow
def test_long_run_gradients_finite_float64():
    with jax.enable_x64(True):
        (loss, psi), grads = long_tracking_loss(hj.paper_gains())
        assert np.asarray(psi).dtype == np.float64 and np.isfinite(float(loss))
        _assert_finite_nonzero(grads)


# --- reverse mode against central differences --------------------------------

# 0.5 s crosses the first sat() transitions and sign changes of every psi_i
# (at 0.23-0.29 s, see test_integrator.py), so the check covers the kinks too.
SHORT = hj.SimConfig(t_final=0.5, save_every=500)


def _short_value_and_grad(config):
    """jit(value_and_grad(ISE of the tracking case under ``config``)): one compile serves
    the gradient and every finite-difference evaluation (20 sequential 500-step calls
    cost less than compiling a separate forward pass)."""
    def loss(gains):
        traj = hj.simulate(gains, hj.references.sinusoid(), jnp.asarray(X0, gains.T.dtype),
                           config=config)
        return traj.metrics.ise
    return jax.jit(jax.value_and_grad(loss))


def _check_grad_against_central_differences(value_and_grad):
    with jax.enable_x64(True):
        gains = hj.paper_gains()
        _, grads = value_and_grad(gains)
        grads = _leaves(grads)
        fd = {}
        for name, value in _leaves(gains).items():
            assert grads[name].dtype == np.float64 and np.all(np.isfinite(grads[name])), name
            fd[name] = np.zeros_like(value)
            for i in range(value.size):
                # Relative step 1e-6: truncation (curvature at the kinks) and
                # rounding errors both stay near 1e-6 relative (measured, RK4: max
                # relative error 4.7e-6 at step 1e-6; 3.4e-4 at 1e-5, 2e-5 at 1e-7).
                h = 1e-6 * abs(value[i])
                up, down = value.copy(), value.copy()
                up[i] += h
                down[i] -= h
                f_up, _ = value_and_grad(gains._replace(**{name: jnp.asarray(up)}))
                f_down, _ = value_and_grad(gains._replace(**{name: jnp.asarray(down)}))
                fd[name][i] = (float(f_up) - float(f_down)) / (2 * h)
    for name in grads:
        np.testing.assert_allclose(grads[name], fd[name], rtol=1e-4, atol=1e-7, err_msg=name)


def test_grad_matches_central_differences_float64():
    """Reverse mode through the closed loop equals central differences, float64, Euler.

    Euler: the check is of the reverse pass through the loop's kinks (sat(), the
    sign changes of psi), which Euler crosses as RK4 does, and its float64
    value_and_grad compiles in about a quarter of RK4's time (measured 9 s vs 34 s
    of CPU). The RK4 case is the slow twin below; the default suite still takes
    RK4 reverse mode through the loop in float32 (test_tuning's training steps).
    """
    _check_grad_against_central_differences(
        _short_value_and_grad(SHORT.replace(integrator="euler")))


@pytest.mark.slow  # a 35-45 s float64 RK4 value_and_grad compile; the Euler twin is the default
def test_grad_matches_central_differences_float64_rk4():
    _check_grad_against_central_differences(_short_value_and_grad(SHORT))


def test_jacfwd_of_simulate_matches_grad():
    """Forward mode through the whole closed loop equals reverse mode (float32, 0.3 s).

    Euler: the check is of the two autodiff modes through the loop, not of the
    integrator, and its one-stage step compiles four times faster. 0.3 s still
    crosses the first sat() transitions and sign changes of psi.
    """
    cfg = hj.SimConfig(t_final=0.3, save_every=100, integrator="euler")

    def ise(T):
        g = hj.paper_gains()._replace(T=T)
        return hj.simulate(g, hj.references.sinusoid(), hj.PAPER_X0, config=cfg).metrics.ise

    T = jnp.full(4, 0.08)
    # Both modes in one jit: one compile instead of one per mode and per pass
    # (measured 17 s of CPU instead of 28 s; the same numbers).
    fwd, rev = jax.jit(lambda T: (jax.jacfwd(ise)(T), jax.grad(ise)(T)))(T)
    assert np.all(np.isfinite(np.asarray(fwd))) and float(jnp.max(jnp.abs(fwd))) > 0.1
    np.testing.assert_allclose(fwd, rev, rtol=1e-3)
