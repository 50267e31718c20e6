"""The plant, eqs. (1)-(4), against an independent NumPy/SciPy transcription.

The reference right-hand side below is written from eq. (1) of the paper
(Newton-Euler form, solved for the accelerations) with Table 1's values typed
in, sharing no code with :mod:`heli_jax.model.plant`.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import heli_jax as hj

# Table 1 of the paper, SI units.
TABLE1 = dict(J_p=0.0215, J_y=0.0237, l_cm=0.0071, m=1.0750, D_p=0.0071, D_y=0.0220,
              K_pp=0.0011, K_py=0.0021, K_yp=-0.0027, K_yy=0.0022, g=9.81)

D_CONST = np.array([0.3, -0.2])  # a constant acceleration disturbance (eq. 4) [rad/s^2]


def voltages(t):
    """Prescribed open-loop voltages [V]: enough thrust to swing the beam around."""
    return np.array([60.0 + 25.0 * np.sin(3.0 * t), 15.0 * np.cos(2.0 * t) - 5.0])


def eq1_rhs(t, x, d=D_CONST, P=TABLE1):
    """Eq. (1) solved for (theta_ddot, alpha_ddot), plus the disturbance of eq. (4)."""
    th, dth, al, dal = x
    Vp, Vy = voltages(t)
    ml2 = P["m"] * P["l_cm"] ** 2
    lhs_p = P["J_p"] + ml2
    lhs_y = P["J_y"] + ml2 * np.cos(th) ** 2
    tq_p = (P["K_pp"] * Vp + P["K_py"] * Vy - P["m"] * P["g"] * P["l_cm"] * np.cos(th)
            - P["D_p"] * dth - ml2 * dal ** 2 * np.sin(th) * np.cos(th))
    tq_y = (P["K_yp"] * Vp + P["K_yy"] * Vy - P["D_y"] * dal
            + 2.0 * ml2 * dal * dth * np.sin(th) * np.cos(th))
    return np.array([dth, tq_p / lhs_p + d[0], dal, tq_y / lhs_y + d[1]])


def test_default_params_are_table1():
    assert hj.PlantParams()._asdict() == TABLE1


def test_plant_vf_pointwise_and_batched():
    """plant_vf equals eq. (1) at random states, one at a time and with a trailing batch axis."""
    rng = np.random.default_rng(0)
    n = 16
    xs = rng.uniform([-np.pi, -5, -np.pi, -5], [np.pi, 5, np.pi, 5], size=(n, 4))
    ts = rng.uniform(0.0, 5.0, size=n)
    ds = rng.uniform(-2.0, 2.0, size=(n, 2))
    vf = jax.jit(hj.plant_vf)
    with jax.enable_x64(True):
        params = hj.PlantParams()
        want = np.stack([eq1_rhs(t, x, d) for t, x, d in zip(ts, xs, ds)])
        Vs = np.stack([voltages(t) for t in ts])
        one = np.stack([np.asarray(vf(jnp.asarray(x), jnp.asarray(V), jnp.asarray(d), params))
                        for x, V, d in zip(xs, Vs, ds)])
        batched = np.asarray(vf(jnp.asarray(xs.T), jnp.asarray(Vs.T), jnp.asarray(ds.T),
                                params)).T
    np.testing.assert_allclose(one, want, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(batched, want, rtol=1e-13, atol=1e-12)


T_FINAL = 2.0
DT = 1e-3  # RK4 global error ~ (dt * rate)^4 with rates ~ 10/s: far below the tolerance


@functools.partial(jax.jit, static_argnames=("n_steps",))
def _open_loop_rk4(x0, n_steps):
    """Integrate plant_vf with heli_jax's RK4 under the same prescribed voltages."""
    params = hj.PlantParams()
    d = jnp.asarray(D_CONST)

    def vf(t, x):
        V = jnp.stack([60.0 + 25.0 * jnp.sin(3.0 * t), 15.0 * jnp.cos(2.0 * t) - 5.0])
        return hj.plant_vf(x, V, d, params), None

    step = hj.integrators.rk4(vf, DT)

    def body(x, k):
        x_next, _ = step(k * DT, x)
        return x_next, x_next

    _, xs = jax.lax.scan(body, x0, jnp.arange(n_steps, dtype=x0.dtype))
    return jnp.concatenate([x0[None], xs])


@pytest.mark.parametrize("x0", [(0.0, 0.0, 0.0, 0.0), (2.0, 2.0, 3.0, 3.0), (-1.0, 0.5, 0.3, -4.0)])
def test_open_loop_matches_solve_ivp(x0):
    """Open loop, prescribed voltages, float64: JAX RK4 on plant_vf vs DOP853 on eq. (1)."""
    n = int(round(T_FINAL / DT))
    t_eval = np.arange(n + 1) * DT
    sol = solve_ivp(eq1_rhs, (0.0, T_FINAL), np.asarray(x0), method="DOP853", t_eval=t_eval,
                    rtol=1e-12, atol=1e-12)
    assert sol.success
    with jax.enable_x64(True):
        xs = np.asarray(_open_loop_rk4(jnp.asarray(x0, jnp.float64), n))
    # The motion is not trivial: both angles swing by more than half a radian.
    assert np.ptp(sol.y[0]) > 0.5 and np.ptp(sol.y[2]) > 0.5
    # Measured max |difference|: 1.5e-11 .. 6.6e-11 over the three initial states.
    np.testing.assert_allclose(xs, sol.y.T, rtol=0, atol=1e-9)


def test_solve_voltages_inverts_the_input_map():
    """eq. (23): the voltages that produce accelerations (u2, u4) do produce them, and
    drift + input_accel is plant_vf's acceleration rows."""
    from heli_jax.model.plant import drift, input_accel, solve_voltages
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        params = hj.PlantParams()
        for _ in range(5):
            x = jnp.asarray(rng.uniform([-np.pi, -5, -np.pi, -5], [np.pi, 5, np.pi, 5]))
            u = rng.uniform(-300, 300, size=2)
            f2, f4, b1 = drift(jnp.sin(x[0]), jnp.cos(x[0]), x[1], x[3], params)
            V = solve_voltages(u[0], u[1], b1, params)
            np.testing.assert_allclose(np.asarray(input_accel(V, b1, params)), u, rtol=1e-12)
            xd = np.asarray(hj.plant_vf(x, V, jnp.zeros(2), params))
            np.testing.assert_allclose(xd[[1, 3]], [f2 + u[0], f4 + u[1]], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(xd, eq1_rhs_at(x, V), rtol=1e-12, atol=1e-9)


def eq1_rhs_at(x, V):
    """eq1_rhs with the voltages given instead of prescribed, no disturbance."""
    th, dth, al, dal = np.asarray(x)
    P = TABLE1
    ml2 = P["m"] * P["l_cm"] ** 2
    tq_p = (P["K_pp"] * V[0] + P["K_py"] * V[1] - P["m"] * P["g"] * P["l_cm"] * np.cos(th)
            - P["D_p"] * dth - ml2 * dal ** 2 * np.sin(th) * np.cos(th))
    tq_y = (P["K_yp"] * V[0] + P["K_yy"] * V[1] - P["D_y"] * dal
            + 2.0 * ml2 * dal * dth * np.sin(th) * np.cos(th))
    return np.array([dth, tq_p / (P["J_p"] + ml2), dal,
                     tq_y / (P["J_y"] + ml2 * np.cos(th) ** 2)])
