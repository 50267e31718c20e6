"""heli_jax.laws.lqr_i: the lab's LQR+I against SciPy, its rate filter, anti-windup and closed loop."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.laws import baselines, lqr_i
from heli_jax.sim import sensors

scipy_linalg = pytest.importorskip("scipy.linalg")

# Quanser's state order (theta, alpha, theta_dot, alpha_dot, xi_theta, xi_alpha) and its weights.
QUANSER_ORDER_QI = np.diag([200.0, 150.0, 100.0, 200.0, 50.0, 50.0])
OURS_FROM_QUANSER = [0, 2, 1, 3, 4, 5]      # our state i is Quanser's state OURS_FROM_QUANSER[i]
# The closed-loop poles of the rigs.md weights on the Quanser parameters (computed, float64).
QUANSER_POLES = np.array([-25.6465, -11.4976, -1.18780, -0.640083 - 0.260891j,
                          -0.640083 + 0.260891j, -0.551423])
STEP = (2 * math.pi / 4096, 2 * math.pi / 8192)   # encoder counts [rad]
X0 = (-0.7, 0.0, 0.0, 0.0)                  # at rest on the lower pitch stop
TARGET = (0.3, 1.0)                         # the rig-regulation set-point


def quanser_params() -> hj.PlantParams:
    return hj.get_rig("quanser_2dof").params


@pytest.fixture(scope="module")
def law() -> lqr_i.LQRI:
    """The lab's law for the Quanser rig, designed in float64, held in float32 (the loop's)."""
    with jax.enable_x64(True):
        law64 = lqr_i.lqr_i(quanser_params())
    return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a), jnp.float32), law64)


def quanser_config(**changes) -> hj.SimConfig:
    """The Quanser rig's loop: 1 kHz, +-24/+-15 V, 4096/8192-count encoders, the stops."""
    base = hj.SimConfig(t_final=12.0, save_every=10).replace(**changes)
    cfg = hj.get_rig("quanser_2dof").config(base)
    assert cfg.control_every == 1 and cfg.encoder_step == STEP
    return cfg


def _poles(params, **kw):
    A, B, _ = baselines.linearize(params)
    A_a, B_a = lqr_i.augment(A, B)
    K, K_i = lqr_i.lqr_i_gain(params, **kw)
    return np.linalg.eigvals(A_a - B_a @ np.hstack([K, K_i]))


def test_weights_are_quanser_s_in_our_state_order():
    np.testing.assert_array_equal(
        QUANSER_ORDER_QI[np.ix_(OURS_FROM_QUANSER, OURS_FROM_QUANSER)], lqr_i.QUANSER_QI)
    q4 = np.diag([200.0, 200.0, 100.0, 100.0])[np.ix_([0, 2, 1, 3], [0, 2, 1, 3])]
    np.testing.assert_array_equal(q4, lqr_i.QUANSER_Q)


@pytest.mark.parametrize("rig", ["quanser", "table1"])
def test_gain_matches_scipy_on_the_augmented_system(rig):
    with jax.enable_x64(True):
        p = quanser_params() if rig == "quanser" else hj.PlantParams()
        A, B, _ = baselines.linearize(p, theta=0.2)
        # The augmentation written out independently: xi_dot = (theta, alpha).
        A_a = np.zeros((6, 6))
        A_a[:4, :4] = A
        A_a[4, 0] = A_a[5, 2] = 1.0
        B_a = np.zeros((6, 2))
        B_a[:4] = B
        R = np.diag([1.0, 2.0])
        P = scipy_linalg.solve_continuous_are(A_a, B_a, lqr_i.QUANSER_QI, R)
        K_ref = np.linalg.solve(R, B_a.T @ P)
        K, K_i = lqr_i.lqr_i_gain(p, theta=0.2, R=R)
    np.testing.assert_allclose(np.hstack([K, K_i]), K_ref, rtol=1e-7,
                               atol=1e-9 * np.abs(K_ref).max())
    assert np.all(np.linalg.eigvals(A_a - B_a @ K_ref).real < 0)


def test_closed_loop_poles_on_the_quanser_rig():
    with jax.enable_x64(True):
        p = quanser_params()
        poles = _poles(p)
        A, B, _ = baselines.linearize(p)      # the lab's 4-state design, for baselines.lqr
        poles_4 = np.linalg.eigvals(A - B @ baselines.lqr_gain(p, Q=lqr_i.QUANSER_Q,
                                                                R=lqr_i.QUANSER_R))
    assert np.all(poles.real < 0) and np.all(poles_4.real < 0)
    order = lambda z: np.sort_complex(np.round(z, 6))   # noqa: E731
    np.testing.assert_allclose(order(poles), order(QUANSER_POLES), atol=1e-4)
    # rigs.md's rounded values: -25.7, -11.5, -1.19, -0.55, -0.64 +- 0.26j.
    np.testing.assert_allclose(order(poles), order(np.array(
        [-25.7, -11.5, -1.19, -0.55, -0.64 + 0.26j, -0.64 - 0.26j])), atol=0.06)


@pytest.mark.parametrize("zeta", [0.3, 0.85, 1.0, 1.7])
@pytest.mark.parametrize("period", [1e-3, 2e-3, 0.05])
def test_filter_matrix_is_the_exact_exponential(zeta, period):
    with jax.enable_x64(True):
        w = 2 * np.pi * 20.0
        phi = np.array(lqr_i.filter_matrix(jnp.asarray(w), jnp.asarray(zeta), period))
    ref = scipy_linalg.expm(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]) * period)
    np.testing.assert_allclose(phi, ref, rtol=1e-12, atol=1e-13)


def test_filter_gradient_is_finite_at_critical_damping():
    with jax.enable_x64(True):
        g = float(jax.jit(jax.grad(lambda z: lqr_i.filter_matrix(125.0, z, 1e-3)[0][1]))(1.0))
        h = 1e-6
        fd = float(lqr_i.filter_matrix(125.0, 1.0 + h, 1e-3)[0][1]
                   - lqr_i.filter_matrix(125.0, 1.0 - h, 1e-3)[0][1]) / (2 * h)
    assert np.isfinite(g) and g == pytest.approx(fd, rel=1e-6)


def _run_filter(y, period, omega=2 * np.pi * 20.0, zeta=0.85):
    """The rate estimate along the readings ``y`` (n,), starting at rest on ``y[0]``."""
    def body(c, yk):
        y_prev, r, rd = c
        r, rd = lqr_i.rate_update(y_prev, yk, r, rd, omega, zeta, period)
        return (yk, r, rd), r
    zero = jnp.zeros((), y.dtype)
    _, rates = jax.lax.scan(body, (y[0], zero, zero), y)
    return np.asarray(rates)


def test_rate_filter_ramp_gives_the_slope(x64):
    T, slope = 1e-3, 2.5
    t = jnp.arange(400, dtype=x64) * T
    rates = _run_filter(0.3 + slope * t, T)
    assert rates[0] == 0.0                       # at rest on the first reading
    # The 20 Hz, zeta = 0.85 filter's transient (time constant 1/(zeta w) = 9 ms) is
    # gone by 0.2 s. Float32: a difference may be off by eps(1.3) / T = 1.2e-4 rad/s,
    # 5e-5 of the slope (measured: 7e-7).
    tol = 1e-9 if x64 == np.float64 else 1e-4
    np.testing.assert_allclose(rates[200:], slope, rtol=tol)


def test_rate_filter_dc_gain_and_response_at_the_cutoff():
    """z-domain response of difference + filter against the continuous ``s H(s)``.

    1 at DC (per unit of d/dt); at the cutoff ``|H| = 1/(2 zeta)``, and the
    backward difference's half-sample lag is cancelled by reading the filter
    after its update (a half-sample lead), so the phase is the continuous one.
    """
    w, zeta, T = 2 * np.pi * 20.0, 0.85, 1e-3
    with jax.enable_x64(True):
        phi = np.array(lqr_i.filter_matrix(jnp.asarray(w), jnp.asarray(zeta), T))
    e1 = np.array([1.0, 0.0])

    def lowpass(z):   # f_k = Phi f_{k-1} + (I - Phi) e1 u_k, output f_k[0]
        return e1 @ np.linalg.solve(np.eye(2) - phi / z, (np.eye(2) - phi) @ e1)

    assert lowpass(1.0) == pytest.approx(1.0, abs=1e-12)
    for f in (0.5, 5.0, 20.0):
        s = 2j * np.pi * f
        z = np.exp(s * T)
        estimate = lowpass(z) * (1 - 1 / z) / T        # rate estimate per unit of angle
        continuous = s * w ** 2 / (s ** 2 + 2 * zeta * w * s + w ** 2)
        ratio = estimate / continuous
        # Measured: -0.13 % and 4e-6 rad at 20 Hz (sinc of the difference and the
        # filter's own ZOH error; a half-sample delay would be 0.063 rad).
        assert abs(ratio) == pytest.approx(1.0, abs=2e-3)
        assert abs(np.angle(ratio)) < 1e-4


REF = hj.references.setpoint(*TARGET)


def _sampled(v_max=None) -> hj.SimConfig:
    return hj.SimConfig(control="sampled", v_max=v_max, t_final=1.0)


def test_init_starts_at_rest_and_the_first_step_sees_no_rate(law):
    p, cfg, ref = quanser_params(), _sampled(), REF(0.0)
    y = jnp.array([-0.7, 0.2])
    s = law.init(y, ref, p, cfg)
    np.testing.assert_array_equal(s.y_prev, y)
    for leaf in (s.rate, s.rate_dot, s.integral):
        np.testing.assert_array_equal(leaf, 0.0)
    V, psi, _ = law.step(s, y, None, ref, None, p, cfg)
    np.testing.assert_array_equal(psi[jnp.array([1, 3])], 0.0)
    np.testing.assert_allclose(psi[jnp.array([0, 2])], y - jnp.array(TARGET), rtol=1e-6)
    # The feedforward holds the beam at the set-point (gravity included, ~12.5 V)...
    ff = baselines._feedforward(ref, p)
    x_ref = jnp.array([TARGET[0], 0.0, TARGET[1], 0.0])
    np.testing.assert_allclose(hj.plant_vf(x_ref, ff, jnp.zeros(2), p), 0.0, atol=1e-5)
    assert float(ff[0]) == pytest.approx(p.m * p.g * p.l_cm * np.cos(TARGET[0]) / p.K_pp, rel=0.03)
    # ... and the first command is that minus the state feedback (integral term 0).
    np.testing.assert_allclose(V, ff - law.K @ psi, rtol=1e-5)
    with pytest.raises(ValueError, match="only in the sampled loop"):
        law.init(y, ref, p, hj.SimConfig(control="zoh"))


def test_trailing_batch_axes_match_one_by_one(law):
    p, cfg, ref = quanser_params(), _sampled((24.0, 15.0)), REF(0.0)
    y0 = jnp.array([[-0.7, 0.1, 0.4], [0.0, 2.0, 0.9]])
    y1 = y0 + jnp.array([[1e-3, -2e-3, 0.0], [3e-3, 0.0, -1e-3]])

    def two_steps(y0, y1):
        s = law.step(law.init(y0, ref, p, cfg), y1, None, ref, None, p, cfg)[2]
        return law.step(s, y1 + 1e-3, None, ref, None, p, cfg)

    V, psi, s2 = jax.jit(two_steps)(y0, y1)
    Vb, psib, s2b = jax.jit(jax.vmap(two_steps, in_axes=1, out_axes=-1))(y0, y1)
    for a, b in zip((V, psi, *s2), (Vb, psib, *s2b)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def _drive(law, cfg, y, n, w0=None):
    """The integral terms over ``n`` steps at the fixed reading ``y`` (from ``w0``)."""
    p, ref = quanser_params(), REF(0.0)
    s0 = law.init(y, ref, p, cfg)
    s0 = s0 if w0 is None else s0._replace(integral=w0)

    def body(s, _):
        _, _, s = law.step(s, y, None, ref, None, p, cfg)
        return s, s.integral
    return np.asarray(jax.lax.scan(body, s0, None, length=n)[1])


def test_integral_term_saturates_at_its_limit_and_unwinds_at_once(law):
    cfg = _sampled()
    below = _drive(law, cfg, jnp.array([0.0, 0.5]), 3000)      # errors (-0.3, -0.5)
    assert np.all(np.abs(below) <= 5.0 + 1e-6)
    np.testing.assert_allclose(below[-1], [5.0, 5.0])           # both held at +5 V
    # Before the clip: forward Euler of -K_i e, T = 1 ms.
    e = np.array([-0.3, -0.5])
    np.testing.assert_allclose(below[9], -10e-3 * np.asarray(law.K_i) @ e, rtol=1e-5)
    # The error reversed: the terms leave the limit at the very next step.
    back = _drive(law, cfg, jnp.array([0.6, 1.5]), 1, w0=jnp.array(below[-1]))
    assert np.all(back[0] < 5.0)


def test_no_integration_while_the_amplifier_is_pinned(law):
    # Far below the set-point, both commands are far above a 1 V limit and both
    # integral terms would grow: they stay at 0.
    w = _drive(law, _sampled((1.0, 1.0)), jnp.array([-0.5, -1.0]), 500)
    np.testing.assert_array_equal(w, 0.0)


def _own_loop(law, params, config, n):
    """The sampled loop written out: read, law, clip, one RK4 step of the plant (dt = T)."""
    dt, lim = config.dt, jnp.array(config.v_limits)
    ref = REF(0.0)

    def read(x):
        return sensors.measure(jnp.stack([x[0], x[2]]), config)

    def body(c, _):
        x, s = c
        V, _, s = law.step(s, read(x), None, ref, None, params, config)
        V = jnp.clip(V, -lim, lim)
        f = lambda z: hj.plant_vf(z, V, jnp.zeros(2), params)   # noqa: E731
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        return (x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), s), (x, s.integral)
    x0 = jnp.array(X0)
    return jax.lax.scan(body, (x0, law.init(read(x0), ref, params, config)), None, length=n)[1]


_own_loop_jit = jax.jit(_own_loop, static_argnums=(2, 3))
OWN_STEPS = 2000                            # 2 s: the climb from the stop and the overshoot


@pytest.fixture(scope="module")
def setpoint_run(law):
    """The rig-regulation set-point on the nonlinear Quanser plant through hj.simulate, 12 s."""
    traj = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=quanser_params(),
                       config=quanser_config(), controller=law)
    return jax.tree_util.tree_map(np.asarray, traj)


def test_holds_the_setpoint_on_the_nonlinear_rig(setpoint_run):
    traj = setpoint_run
    assert not bool(traj.diverged) and not bool(traj.left_range)
    counts = np.abs(traj.x[:, [0, 2]] - np.array(TARGET)) / np.array(STEP)
    t = traj.t
    # Measured (float32): pitch within 1.1 counts from 8 s; yaw, on the slow poles
    # (-0.55, -0.64 +- 0.26j), 25 counts at 8 s, 6.6 from 10 s, 1.6 at 12 s.
    assert counts[t >= 8.0, 0].max() <= 2.0
    assert counts[t >= 10.0, 1].max() <= 8.0
    assert counts[-1, 1] <= 2.0
    # Off the stop, the commands stay inside the amplifiers' range.
    assert np.all(np.abs(traj.V[t >= 1.0]) <= np.array([24.0, 15.0]))


def test_simulate_runs_the_law_as_written_out(law, setpoint_run):
    cfg = quanser_config()
    xs, ws = _own_loop_jit(law, quanser_params(), cfg, OWN_STEPS)
    xs = np.asarray(xs)[::cfg.save_every]
    # Float32 rounding may move a reading across a count now and then; the filter
    # damps the one-count rate kick, so the paths agree to a fraction of a count.
    np.testing.assert_allclose(setpoint_run.x[:len(xs), [0, 2]], xs[:, [0, 2]],
                               atol=0.05 * STEP[1])
    assert np.all(np.abs(np.asarray(ws)) <= 5.0 + 1e-6)


def test_anti_windup_in_the_closed_loop(law):
    """With a 1 V integral limit the climb from the stop saturates it; it never exceeds it."""
    law1 = law._replace(i_limit=jnp.array([1.0, 1.0], jnp.float32))
    _, ws = _own_loop_jit(law1, quanser_params(), quanser_config(), OWN_STEPS)
    ws = np.abs(np.asarray(ws))
    assert np.all(ws <= 1.0 + 1e-6)
    np.testing.assert_allclose(ws.max(axis=0), 1.0, rtol=1e-6)


def test_changing_the_gains_does_not_retrace(law, setpoint_run, count_compiles):
    other = law._replace(K=1.1 * law.K, K_i=0.9 * law.K_i, omega=0.8 * law.omega,
                         zeta=law.zeta + 0.1, i_limit=2.0 * law.i_limit)
    jax.block_until_ready(other)
    with count_compiles() as compiled:
        traj = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=quanser_params(),
                           config=quanser_config(), controller=other)
        ise = float(traj.metrics.ise)
    assert compiled == []
    assert np.isfinite(ise) and ise != float(setpoint_run.metrics.ise)


def test_gradient_through_the_law(law, count_compiles):
    """d/d(gains) of a cost over 50 control steps on a ramp of readings: finite, one compile."""
    p, cfg, ref = quanser_params(), _sampled((24.0, 15.0)), REF(0.0)
    ys = jnp.stack([jnp.linspace(-0.7, -0.6, 50), jnp.linspace(0.0, 0.2, 50)], axis=1)

    @jax.jit
    @jax.grad
    def cost_grad(law):
        def body(s, y):
            V, psi, s = law.step(s, y, None, ref, None, p, cfg)
            return s, jnp.sum(V ** 2) + jnp.sum(psi ** 2)
        return jnp.sum(jax.lax.scan(body, law.init(ys[0], ref, p, cfg), ys)[1])

    g = cost_grad(law)
    for name, leaf in g._asdict().items():
        assert np.all(np.isfinite(leaf)), name
    assert np.all(np.asarray(g.K) != 0) and np.any(np.asarray(g.omega) != 0)
    other = law._replace(K=1.1 * law.K, omega=0.8 * law.omega)
    jax.block_until_ready(other)
    with count_compiles() as compiled:
        jax.block_until_ready(cost_grad(other))
    assert compiled == []


@pytest.mark.slow
def test_gradient_through_simulate(law):
    def ise(law):
        return hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=quanser_params(),
                           config=quanser_config(t_final=0.3), controller=law).metrics.ise
    g = jax.grad(ise)(law)
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(g))
    assert np.any(np.asarray(g.K) != 0)


def test_factory_validation():
    with pytest.raises(ValueError, match="LQR\\+I Qi must be \\(6, 6\\)"):
        lqr_i.lqr_i(Qi=np.eye(4))
    with pytest.raises(ValueError, match="positive semi-definite"):
        lqr_i.lqr_i(Qi=-np.eye(6))
    with pytest.raises(ValueError, match="LQR\\+I cutoff_hz must be finite and > 0"):
        lqr_i.lqr_i(cutoff_hz=0.0)
    with pytest.raises(ValueError, match="LQR\\+I zeta must be a number or a pair"):
        lqr_i.lqr_i(zeta=(0.5, 0.6, 0.7))
    with pytest.raises(ValueError, match="LQR\\+I i_limit must be finite and >= 0"):
        lqr_i.lqr_i(i_limit=-1.0)
