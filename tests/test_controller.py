"""heli_jax.laws.controller: the terminal law at psi = 0, the designed macro-variable dynamics, eq. (14).

The closed-loop property checked here is the one the law is built for: with
exact states (x_hat = x), the exact model and no disturbance, the macro
variables obey eqs. (8) and (13) with sat in place of sgn::

    psi1' = W(psi1; T1) + psi2
    psi2' = W(psi2; T2) - psi1 - D2 sat(psi2 / eps_c)

(and the same for psi3, psi4). psi' is measured independently of the law's own
phi_dot: as the forward-mode derivative of psi(x, t) along the plant's vector
field (eq. 1) under the commanded V.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

R = 15.0 / 17.0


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


def _macro_rates(law, x, t, reference, params=None, config=None):
    """``(psi, psi_dot)`` at state ``x``, time ``t``, exact states and d = 0 (float64)."""
    gains, params = hj.paper_gains(), params or hj.PlantParams()
    config = config or hj.SimConfig()

    def psi_of(x, t):
        return law(jnp.stack([x[0], x[2]]), x, reference(t), gains, params, config)[1]

    V, _ = law(jnp.stack([x[0], x[2]]), x, reference(t), gains, params, config)
    x_dot = hj.plant_vf(x, V, jnp.zeros(2), params)
    return jax.jvp(psi_of, (x, t), (x_dot, jnp.ones_like(t)))


STATES = [(2.0, 2.0, 3.0, 3.0), (0.3, -1.1, -0.7, 0.4), (1.2, 0.05, 2.3, -0.2)]


@pytest.mark.parametrize("law_name, law_fn", [
    ("tsc", hj.terminal_law), ("synergetic", hj.linear_law)])
@pytest.mark.parametrize("reference", [hj.references.sinusoid(), hj.references.setpoint()],
                         ids=["sinusoid", "setpoint"])
def test_macro_variables_follow_the_designed_dynamics(law_name, law_fn, reference):
    law = hj.control if law_name == "tsc" else hj.synergetic_control
    config = hj.SimConfig()
    with jax.enable_x64(True):
        T, D = np.asarray(hj.paper_gains(jnp.float64).T), np.asarray(hj.paper_gains().D)
        for x in STATES:
            for t in (0.0, 0.9):
                psi, dpsi = _macro_rates(law, jnp.asarray(x, jnp.float64),
                                         jnp.asarray(t, jnp.float64), reference)
                psi, dpsi = np.asarray(psi), np.asarray(dpsi)
                w = [float(law_fn(jnp.asarray(p), T[i], config.r)[0]) for i, p in enumerate(psi)]
                sat = np.clip(psi[[1, 3]] / config.eps_c, -1.0, 1.0)
                want = [w[0] + psi[1], w[1] - psi[0] - D[0] * sat[0],
                        w[2] + psi[3], w[3] - psi[2] - D[1] * sat[1]]
                np.testing.assert_allclose(dpsi, want, rtol=1e-9, atol=1e-9 * np.max(np.abs(dpsi)))


def test_linear_law_and_sat():
    psi = np.array([-2.0, -0.01, 0.0, 0.5])
    w, dw = hj.linear_law(jnp.asarray(psi), 0.08, R)
    np.testing.assert_allclose(w, -psi / 0.08, rtol=1e-6)
    np.testing.assert_allclose(dw, -1 / 0.08, rtol=1e-6)
    np.testing.assert_array_equal(hj.sat(jnp.asarray([-3.0, -1.0, 0.25, 1.0, 7.0])),
                                  [-1.0, -1.0, 0.25, 1.0, 1.0])


def test_settling_time_bound_by_hand():
    """Eq. (14) with the derivation's beta = 2^eta min_i (1/T_i)^(q/p), computed in NumPy."""
    config = hj.SimConfig()
    gains = hj.make_gains(T=[0.08, 0.1, 0.05, 0.2], kappa=2.0, l=40.0)
    psi0 = np.array([0.3, -0.4, 0.0, 1.2])
    eta = (17 + 15) / 34
    v0 = 0.5 * np.sum(psi0 ** 2)
    beta = 2 ** eta * (1 / 0.2) ** (15 / 17)      # the largest T_i gives the smallest lambda
    want = v0 ** (1 - eta) / (beta * (1 - eta))
    with jax.enable_x64(True):
        got = hj.settling_time_bound(jnp.asarray(psi0), gains, config)
        assert float(got) == pytest.approx(want, rel=1e-6)
        assert float(hj.settling_time_bound(jnp.asarray(psi0), gains, config, t0=2.5)) \
            == pytest.approx(2.5 + want, rel=1e-6)
        assert float(hj.settling_time_bound(jnp.zeros(4), gains, config)) == 0.0
