"""Convergence order of the fixed-step integrators on the full closed loop.

The closed loop (plant + TSC + NSO) has kinks: sat() in the controller and the
observer, and |psi|^r, whose derivative is singular at psi = 0. A step that
straddles a kink or a zero of psi spoils the classical order, so the horizon is
chosen where none occurs. From the paper's x0 = (2, 2, 3, 3), x_hat0 = 0, the tracking
reference, zero disturbance, paper gains (float64, dt = 1e-4, saved densely):

* the observer sat()s leave saturation first at t = 0.231 s (pitch) and 0.294 s (yaw),
* the controller sat(psi2/eps_c), sat(psi4/eps_c) at t = 0.242 s and 0.272 s,
* psi_1..psi_4 first change sign at t = 0.242, 0.242, 0.257, 0.272 s.

So on [0, 0.2] s every sat() is pinned at +-1, every |psi| is bounded away from
0, and the vector field is smooth along the solution: RK4 must show order 4
and Euler order 1. The observer is on and the controller is evaluated at every
RK4 stage (the default "continuous" mode).

Cost. Each step size is a new static SimConfig, hence a new 2-3 s compile of
the rollout. So the default tests measure the order on the closed loop
composed here from the public pieces (control, plant_vf, observer_rhs and the
integrators.rk4/euler transforms) with dt a traced argument: one compile per
integrator. One more test ties that composition to heli_jax.simulate: at
dt = 1e-3 the two agree to rounding, so the rollout inherits the measured
order (a reference or observer read at the wrong stage time would break the
agreement). The slow tests measure the order through simulate itself, one
compile per step size:

    python -m pytest tests/test_integrator.py -m slow -s
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

T_FINAL = 0.2
RK4_DTS = [4e-3, 2e-3, 1e-3, 5e-4]
EULER_DTS = [1e-3, 5e-4, 2.5e-4]


def _closed_loop(t, z):
    """The closed loop of rollout.py, zero disturbance, default SimConfig, paper gains."""
    gains, params, config = hj.paper_gains(), hj.PlantParams(), hj.SimConfig()
    x, x_hat = z
    y = jnp.stack([x[0], x[2]])
    V, _ = hj.control(y, x_hat, hj.references.sinusoid()(t), gains, params, config)
    return (hj.plant_vf(x, V, jnp.zeros(2), params),
            hj.observer_rhs(x_hat, y, V, gains, params, config)), None


def _integrate(integrator):
    @jax.jit
    def run(dt, n):
        step = hj.integrators.get(integrator)(_closed_loop, dt)
        x0 = jnp.asarray(hj.PAPER_X0)
        # t_k = k dt, as the rollout computes it (no accumulated rounding).
        z = jax.lax.fori_loop(0, n, lambda k, z: step(k * dt, z)[0], (x0, jnp.zeros(4)))
        return jnp.concatenate(z)
    return run


_INTEGRATE = {name: _integrate(name) for name in ("rk4", "euler")}


def composed_final_state(integrator: str, dt: float) -> np.ndarray:
    """(x, x_hat) at T_FINAL from the composition above, float64."""
    with jax.enable_x64(True):
        return np.asarray(_INTEGRATE[integrator](jnp.asarray(dt), int(round(T_FINAL / dt))))


def simulate_final_state(integrator: str, dt: float) -> np.ndarray:
    """(x, x_hat) at T_FINAL from heli_jax.simulate, float64, one saved block."""
    n = int(round(T_FINAL / dt))
    config = hj.SimConfig(t_final=T_FINAL, dt=dt, integrator=integrator, save_every=n)
    with jax.enable_x64(True):
        traj = hj.simulate(hj.paper_gains(), hj.references.sinusoid(),
                           jnp.array(hj.PAPER_X0), config=config)
        assert int(traj.diverged_at) == -1
        return np.concatenate([np.asarray(traj.x[-1]), np.asarray(traj.x_hat[-1])])


def observed_orders(final_state, integrator: str, dts: list[float]) -> np.ndarray:
    """log2 of the ratio of successive differences between dt-halved solutions."""
    ys = [final_state(integrator, dt) for dt in dts]
    diffs = np.array([np.max(np.abs(a - b)) for a, b in zip(ys[:-1], ys[1:])])
    orders = np.log2(diffs[:-1] / diffs[1:])
    print(f"\n{final_state.__name__} {integrator}: dt {dts}, differences {diffs}, "
          f"orders {orders}")
    return orders


def test_rk4_is_fourth_order_on_closed_loop():
    # Measured orders 4.09, 4.05 (successive differences 8.2e-9, 4.8e-10, 2.9e-11;
    # printed under python -m pytest tests/test_integrator.py -s). The smallest
    # difference stays well above float64 rounding of the O(10) state.
    orders = observed_orders(composed_final_state, "rk4", RK4_DTS)
    np.testing.assert_allclose(orders, 4.0, atol=0.3)


def test_euler_is_first_order_on_closed_loop():
    # Measured order 1.003 (differences 1.5e-2, 7.6e-3).
    orders = observed_orders(composed_final_state, "euler", EULER_DTS)
    np.testing.assert_allclose(orders, 1.0, atol=0.1)


def test_simulate_matches_the_composed_closed_loop():
    """simulate's rollout is the loop whose order was measured (rk4, dt = 1e-3)."""
    got = simulate_final_state("rk4", 1e-3)
    want = composed_final_state("rk4", 1e-3)
    # Measured max |difference| 1.1e-16 of states of size <= 13; RK4's own error
    # here is ~3e-11 (the dt = 1e-3 vs 5e-4 difference above).
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("integrator, dts, order, atol", [
    ("rk4", RK4_DTS, 4.0, 0.3), ("euler", EULER_DTS, 1.0, 0.1)])
def test_simulate_order(integrator, dts, order, atol):
    orders = observed_orders(simulate_final_state, integrator, dts)
    np.testing.assert_allclose(orders, order, atol=atol)


@pytest.mark.parametrize("integrator, stability", [
    ("rk4", lambda z: 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24), ("euler", lambda z: 1 + z)])
def test_one_step_is_the_stability_polynomial(integrator, stability):
    """On x' = lam x (+ a pytree of two states), one step multiplies by R(lam dt) exactly."""
    lam = np.array([-3.0, 0.5])

    def vf(t, z):
        return (lam[0] * z[0], lam[1] * z[1]), t

    dt = 0.1
    with jax.enable_x64(True):
        step = hj.integrators.get(integrator)(vf, dt)
        (a, b), aux = step(0.25, (jnp.asarray(1.5), jnp.asarray(-2.0)))
    np.testing.assert_allclose([float(a), float(b)],
                               [1.5 * stability(lam[0] * dt), -2.0 * stability(lam[1] * dt)],
                               rtol=1e-14)
    assert float(aux) == 0.25    # the first stage's aux, at the step's start time


def test_unknown_integrator():
    with pytest.raises(ValueError, match="unknown integrator 'rk45'"):
        hj.integrators.get("rk45")
