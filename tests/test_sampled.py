"""The sampled-data loop (``SimConfig(control="sampled")``) of heli_jax.sim.rollout.

* against an independent NumPy loop written from the module's description:
  read through the encoders every ``control_every`` steps, TSC on the reading,
  per-channel clip and hold, one RK4 observer step of the control period with
  reading and voltages held, the plant in RK4 at ``dt``;
* with the control period equal to ``dt`` it reproduces the ``"zoh"`` path:
  exactly for a law that does not use the observer; with the TSC the two differ
  only by the observer's held reading, a first-order difference in ``dt``;
* the limits hold per channel, the pitch-range exit is flagged, noise is
  reproducible, batch equals vmap, and stateful laws are refused elsewhere.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from experiments.benchmark.numpy_reference import NumpyClosedLoop

QUANSER = hj.get_rig("quanser_2dof")
STEP = (2 * np.pi / 4096, 2 * np.pi / 8192)
REF = hj.references.sinusoid(amplitude=(0.35, 1.0))
X0 = (-0.7, 0.0, 0.0, 0.0)


def _numpy_sampled(cfg, params, n_steps, m, x0, xh0, lim, step):
    """Independent sampled loop; the TSC's voltages come from the NumPy oracle."""
    g = {k: np.asarray(v, float) for k, v in hj.paper_gains()._asdict().items()}
    ref = {k: np.asarray(getattr(REF, k), float) for k in ("amplitude", "omega", "phase", "offset")}
    nl = NumpyClosedLoop(g, params, cfg.replace(control="continuous", encoder_step=None,
                                                control_every=1, v_max=None),
                         ref, np.zeros((1, 2)), 1)
    p, dt, Tc = params, cfg.dt, m * cfg.dt
    lim, step = np.asarray(lim)[:, None], np.asarray(step)[:, None]

    def plant(x, V):
        f2, f4, b1 = nl._drift(np.sin(x[0]), np.cos(x[0]), x[1], x[3])
        return np.stack([x[1], f2 + (p.K_pp * V[0] + p.K_py * V[1]) / nl.a1,
                         x[3], f4 + (p.K_yp * V[0] + p.K_yy * V[1]) / b1])

    def observer(xh, y, V):
        s1 = g["kappa"][0] * np.clip((y[0] - xh[0]) / cfg.eps_o, -1, 1)
        s3 = g["kappa"][1] * np.clip((y[1] - xh[2]) / cfg.eps_o, -1, 1)
        f2, f4, b1 = nl._drift(np.sin(xh[0]), np.cos(xh[0]), xh[1], xh[3])
        return np.stack([xh[1] + s1, f2 + (p.K_pp * V[0] + p.K_py * V[1]) / nl.a1 + g["l"][0] * s1,
                         xh[3] + s3, f4 + (p.K_yp * V[0] + p.K_yy * V[1]) / b1 + g["l"][1] * s3])

    def rk4(f, z, h):
        k1 = f(z); k2 = f(z + 0.5 * h * k1); k3 = f(z + 0.5 * h * k2); k4 = f(z + h * k3)
        return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    x, xh = np.array(x0, float)[:, None], np.array(xh0, float)[:, None]
    xs, Vs = [x], []
    for k in range(n_steps):
        if k % m == 0:
            y = np.round(np.stack([x[0], x[2]]) / step) * step
            fake = np.stack([y[0], x[1], y[1], x[3]])         # the law sees the reading
            _, _, V_cmd, _, _ = nl.vector_field(k * dt, fake, xh, np.zeros((2, 1)))
            V = np.clip(V_cmd, -lim, lim)
            xh = rk4(lambda z: observer(z, y, V), xh, Tc)
        x = rk4(lambda z: plant(z, V), x, dt)
        xs.append(x)
        Vs.append(V)
    return np.stack(xs)[..., 0], np.stack(Vs)[..., 0]


def test_sampled_loop_matches_an_independent_numpy_loop():
    with jax.enable_x64(True):
        cfg = hj.SimConfig(t_final=0.2, control="sampled", control_every=4, v_max=(24.0, 15.0),
                           encoder_step=STEP)
        xh0 = (np.round(-0.7 / STEP[0]) * STEP[0], 0.0, 0.0, 0.0)
        tr = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), x_hat0=jnp.array(xh0),
                         params=QUANSER.params, config=cfg)
        xs, Vs = _numpy_sampled(cfg, QUANSER.params, cfg.n_steps, 4, X0, xh0, (24.0, 15.0), STEP)
        np.testing.assert_allclose(np.asarray(tr.x), xs, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(np.asarray(tr.V[:-1]), Vs, rtol=1e-9, atol=1e-9)
        # the hold: the applied voltage changes only at control instants
        changes = np.nonzero(np.any(np.diff(np.asarray(tr.V[:-1]), axis=0) != 0, axis=1))[0] + 1
        assert np.all(changes % 4 == 0)


def _y_only_law(y, x_hat, ref, gains, params, config):
    """A proportional law on the angles alone: it never reads the observer."""
    e = y - ref[0][:, None] if y.ndim == 2 else y - ref[0]
    V = -jnp.array([30.0, 10.0]).reshape((2,) + (1,) * (y.ndim - 1)) * e
    return V, jnp.concatenate([e, e])


def test_control_period_equal_to_dt_reproduces_the_zoh_path():
    cfg = hj.SimConfig(t_final=0.3, v_max=(24.0, 15.0))
    x0 = jnp.array([0.3, 0.0, 0.2, 0.0])
    a = hj.simulate(hj.paper_gains(), REF, x0, params=QUANSER.params,
                    config=cfg.replace(control="zoh"), controller=_y_only_law)
    b = hj.simulate(hj.paper_gains(), REF, x0, params=QUANSER.params,
                    config=cfg.replace(control="sampled"), controller=_y_only_law)
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    np.testing.assert_array_equal(np.asarray(a.V), np.asarray(b.V))
    assert float(a.metrics.ise) == float(b.metrics.ise)


def test_tsc_sampled_and_zoh_differ_at_first_order_in_dt():
    """With the TSC the only difference is the observer's held reading: O(dt)."""
    gaps = []
    with jax.enable_x64(True):
        for dt in (1e-3, 5e-4):
            cfg = hj.SimConfig(t_final=0.2, dt=dt, save_every=int(round(0.01 / dt)))
            run = lambda mode: hj.simulate(hj.paper_gains(), REF, jnp.array(X0),  # noqa: E731
                                           params=QUANSER.params, config=cfg.replace(control=mode))
            gaps.append(float(jnp.max(jnp.abs(run("zoh").x - run("sampled").x))))
    assert 1.6 < gaps[0] / gaps[1] < 2.4, gaps


def test_per_channel_limits_are_enforced():
    cfg = QUANSER.config(hj.SimConfig(t_final=0.3))
    tr = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=QUANSER.params, config=cfg)
    V = np.abs(np.asarray(tr.V))
    assert V[:, 0].max() <= 24.0 and V[:, 1].max() <= 15.0
    assert V[:, 0].max() == pytest.approx(24.0)           # the pitch channel does saturate
    assert float(tr.metrics.sat_time) > 0 and float(tr.metrics.v_peak) > 24.0
    # a scalar limit means both channels
    tr1 = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=QUANSER.params,
                      config=cfg.replace(v_max=5.0))
    assert np.abs(np.asarray(tr1.V)).max() <= 5.0


def test_leaving_the_pitch_range_is_flagged():
    cfg = hj.SimConfig(t_final=0.3, control="sampled", pitch_range=(-0.7, 0.7))
    # no voltage: the beam falls below its lower stop
    fall = hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=QUANSER.params, config=cfg,
                       controller=lambda y, xh, r, g, p, c: (jnp.zeros(2), jnp.zeros(4)))
    assert bool(fall.left_range) and bool(fall.failed) and not bool(fall.diverged)
    t_below = float(np.sum(np.asarray(fall.x[:-1, 0]) < -0.7) * cfg.dt)
    assert float(fall.metrics.t_out) == pytest.approx(t_below, abs=2 * cfg.dt)
    inside = hj.simulate(hj.paper_gains(), REF, jnp.array([0.0, 0, 0, 0]), params=QUANSER.params,
                         config=QUANSER.config(hj.SimConfig(t_final=0.3)))
    assert not bool(inside.left_range) and float(inside.metrics.t_out) == 0.0


def test_noise_needs_a_key_is_reproducible_and_each_batch_row_is_its_keys_run():
    cfg = hj.SimConfig(t_final=0.1, control="sampled", control_every=2, noise_std=(1e-3, 1e-3),
                       encoder_step=STEP, v_max=(24.0, 15.0))
    g, x0 = hj.paper_gains(), jnp.array(X0)
    with pytest.raises(ValueError, match="noise_key"):
        hj.simulate(g, REF, x0, params=QUANSER.params, config=cfg)
    with pytest.raises(ValueError, match="noise_std is None"):
        hj.simulate(g, REF, x0, params=QUANSER.params, config=cfg.replace(noise_std=None),
                    noise_key=jax.random.key(0))
    keys = jax.random.split(jax.random.key(1), 2)
    x0s = jnp.stack([x0, x0.at[2].set(0.1)])
    a = hj.simulate(g, REF, x0, params=QUANSER.params, config=cfg, noise_key=keys[0])
    b = hj.simulate(g, REF, x0, params=QUANSER.params, config=cfg, noise_key=keys[1])
    assert not np.array_equal(np.asarray(a.x_hat), np.asarray(b.x_hat))   # the observer reads the noise
    # Row i of a batch reads key i's noise: it is the single run with that key
    # (row 1 also starts elsewhere, so the rows are told apart by more than the key).
    batch = hj.simulate_batch(g, REF, x0s, params=QUANSER.params, config=cfg, noise_key=keys)
    b1 = hj.simulate(g, REF, x0s[1], params=QUANSER.params, config=cfg, noise_key=keys[1])
    np.testing.assert_allclose(np.asarray(batch.x[0]), np.asarray(a.x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(batch.x[1]), np.asarray(b1.x), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(batch.x_hat[1]), np.asarray(b1.x_hat), rtol=1e-5,
                               atol=1e-5)


def test_a_stateful_law_runs_only_in_the_sampled_loop():
    law = hj.lqr_i.lqr_i(QUANSER.params)
    with pytest.raises(ValueError, match="sampled"):
        hj.simulate(hj.paper_gains(), REF, jnp.array(X0), params=QUANSER.params,
                    config=hj.SimConfig(t_final=0.1), controller=law)


def test_observer_stability_is_checked_at_the_control_period():
    # stable at dt = 1 ms, outside RK4's region at a 10 ms control period
    g = hj.paper_gains()
    with pytest.raises(ValueError, match="control period"):
        hj.simulate(g, REF, jnp.array(X0), params=QUANSER.params,
                    config=hj.SimConfig(t_final=0.1, control="sampled", control_every=20))
