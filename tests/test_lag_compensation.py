"""heli_jax.laws.lag: off is the wrapped law bit for bit, the rotor follows the low-pass
exactly (against scipy.signal.lfilter), jit/vmap, and gradients against central differences."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.laws.lag import LagState, lag_compensated
from heli_jax.model.aero import AeroPlant

signal = pytest.importorskip("scipy.signal")

ENC = (2 * math.pi / 2048, 2 * math.pi / 4096)      # the Aero's encoders [rad]
TAU = (0.15, 0.25)                                 # the toy rotors' lags [s]
REF = hj.references.setpoint(0.3, 0.5)


def aero_like() -> AeroPlant:
    """A per-unit-inertia plant with the identified Aero's structure (rounded values)."""
    base = hj.PlantParams.create(J_p=1.0, J_y=1.0, l_cm=1e-4, m=1.0, D_p=0.3, D_y=0.05,
                                 K_pp=0.046, K_py=0.028, K_yp=-0.027, K_yy=0.036)
    return AeroPlant.create(["gravity", "offsets", "coulomb", "lag", "reaction", "tilt"],
                            base=base, k_sin=2.1, k_cos=2.2, o_p=2.2, o_y=0.01, c_p=0.03, c_y=0.2,
                            tau_p=TAU[0], tau_y=TAU[1], r_pp=0.007, r_py=0.05, r_yp=-0.03,
                            r_yy=0.014)


GAINS = dict(T=(1.0, 0.3, 1.0, 0.3), kappa=0.5, l=10.0, D=0.1)
# The Aero's loop at 500 Hz (one compile, shared by two tests).
CFG = hj.SimConfig(control="sampled", control_every=2, encoder_step=ENC, v_max=24.0, t_final=0.2)


def test_off_is_the_tsc_bit_for_bit():
    plant = aero_like()
    cfg = CFG
    g = hj.make_gains(**GAINS)
    kw = dict(params=plant, model_params=plant.rigid_model(), config=cfg)
    plain = hj.simulate(g, REF, [0.0] * 6, **kw)
    off = hj.simulate(g, REF, [0.0] * 6, controller=lag_compensated(0.0, 0.0), **kw)
    on = hj.simulate(g, REF, [0.0] * 6, controller=lag_compensated(TAU, 0.03), **kw)
    for a, b in ((plain.x, off.x), (plain.V, off.V), (plain.psi, off.psi)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.max(np.abs(np.asarray(on.V) - np.asarray(plain.V))) > 1.0   # on changes the loop


def _toy_law(y, x_hat, ref, gains, model, config):
    """A prescribed command, a function of the (sinusoidal) reference only: w_des(t)."""
    del y, x_hat, gains, model, config
    r = ref[0]
    return jnp.stack([5.0 * r[0] + 1.0, -3.0 * r[1]]), jnp.zeros(4, r.dtype)


@pytest.mark.parametrize("tau_f", [0.0, 0.04])
def test_rotor_follows_the_low_pass_of_the_command_exactly(tau_f):
    """The linear toy: two first-order rotors, no mechanics in the way. With the model's lag
    equal to the rotor's, the rotor's state at every control instant is ``w_des`` through
    the low-pass ``tau_f`` (scipy's lfilter of the command, an independent reference)."""
    with jax.enable_x64(True):
        plant = AeroPlant.create(["lag"], tau_p=TAU[0], tau_y=TAU[1])
        cfg = hj.SimConfig(control="sampled", control_every=2, t_final=1.0)
        ref = hj.references.sinusoid(amplitude=(1.0, 0.7), omega=(6.0, 11.0))
        g = hj.make_gains(**GAINS, dtype=jnp.float64)
        law = lag_compensated(TAU, tau_f, law=_toy_law)
        kw = dict(params=plant, model_params=plant.rigid_model(), config=cfg)
        on = hj.simulate(g, ref, jnp.zeros(6), controller=law, **kw)
        off = hj.simulate(g, ref, jnp.zeros(6), controller=_toy_law, **kw)
        period = cfg.control_period
        t_k = np.arange(round(cfg.t_final / period)) * period
        w_des = np.stack([np.asarray(_toy_law(None, None, ref(t), None, None, None)[0])
                          for t in t_k])                       # (K, 2): command at t_k
    w = np.asarray(on.x)[2::2, 4:6]                            # rotor state at t_{k+1}
    for j in range(2):
        b = 1.0 if tau_f == 0 else 1.0 - math.exp(-period / tau_f)
        z = signal.lfilter([b], [1.0, -(1.0 - b)], w_des[:, j])   # z_{k+1}
        np.testing.assert_allclose(w[:, j], z, rtol=0, atol=1e-10)
        lagged = np.asarray(off.x)[2::2, 4 + j]
        assert np.max(np.abs(lagged - z)) > 0.5                 # the lag is there without it


def test_rotor_model_follows_the_delivered_voltage_under_saturation():
    """``w_hat`` is the exact discretised lag of the clipped voltage (NumPy, written here),
    and a clipped period restarts the low-pass from it (anti-windup)."""
    cfg = hj.SimConfig(control="sampled", control_every=2, v_max=3.0, t_final=0.1)
    law = lag_compensated(TAU, 0.02, law=_toy_law)
    ref = hj.references.sinusoid(amplitude=(1.0, 0.7), omega=(6.0, 11.0))
    state = law.init(jnp.zeros(2), ref(0.0), None, cfg)
    w_ref = np.zeros(2)
    a = np.exp(-cfg.control_period / np.asarray(TAU))
    saturated = False
    for k in range(20):
        V, _, state = law.step(state, jnp.zeros(2), jnp.zeros(4), ref(k * cfg.control_period),
                               None, None, cfg)
        clipped = np.abs(np.asarray(V)) > 3.0
        saturated |= bool(np.any(clipped))
        w_ref = a * w_ref + (1 - a) * np.clip(np.asarray(V), -3.0, 3.0)
        np.testing.assert_allclose(np.asarray(state.w_hat), w_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(state.z)[clipped],
                                      np.asarray(state.w_hat)[clipped])
    assert saturated


def test_jit_vmap_over_the_lag_model_matches_one_by_one():
    plant = aero_like()
    cfg = CFG
    g = hj.make_gains(**GAINS)
    law = lag_compensated(TAU, 0.03)
    taus = jnp.array([[0.1, 0.1], [0.15, 0.25], [0.2, 0.3]])

    def ise(tau):
        return hj.simulate(g, REF, jnp.zeros(6), params=plant, model_params=plant.rigid_model(),
                           config=cfg, controller=law._replace(tau=tau)).metrics.ise
    batched = np.asarray(jax.jit(jax.vmap(ise))(taus))
    single = np.array([float(ise(t)) for t in taus])
    np.testing.assert_allclose(batched, single, rtol=1e-5)
    assert len(set(np.round(single, 7))) == 3


def test_law_gradient_matches_central_differences():
    """d V / d (T_1, tau_p, tau_f) of 30 control instants of the law alone, fed a fixed
    reading sequence (float64): the cheap check of what reverse mode sees in the loop."""
    with jax.enable_x64(True):
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), aero_like())
        model = plant.rigid_model()
        cfg = hj.SimConfig(control="sampled", control_every=2, v_max=24.0)
        g0 = hj.make_gains(**GAINS, dtype=jnp.float64)
        law0 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64),
                                      lag_compensated(TAU, 0.03))
        t = jnp.arange(30) * cfg.control_period
        ys = jnp.stack([0.3 * (1 - jnp.exp(-t / 0.2)), 0.5 * (1 - jnp.exp(-t / 0.3))], 1)
        x_hats = jnp.stack([ys[:, 0], 0.3 / 0.2 * jnp.exp(-t / 0.2),
                            ys[:, 1], 0.5 / 0.3 * jnp.exp(-t / 0.3)], 1)

        @jax.jit
        def f(p):                                   # p = (T_1, tau_p, tau_f)
            g = g0._replace(T=g0.T.at[0].set(p[0]))
            law = law0._replace(tau=law0.tau.at[0].set(p[1]), tau_f=law0.tau_f.at[0].set(p[2]))
            def one(state, inputs):
                y, x_hat, tk = inputs
                V, _, state = law.step(state, y, x_hat, REF(tk), g, model, cfg)
                return state, jnp.sum(jnp.clip(V, -24.0, 24.0) * jnp.array([1.0, -0.5]))
            _, out = jax.lax.scan(one, law.init(ys[0], REF(0.0), model, cfg), (ys, x_hats, t))
            return jnp.sum(out)
        p0 = jnp.array([1.0, TAU[0], 0.03])
        grad = np.asarray(jax.grad(f)(p0))
        h = 1e-6
        fd = np.array([(float(f(p0.at[i].add(h))) - float(f(p0.at[i].add(-h)))) / (2 * h)
                       for i in range(3)])
    assert np.all(np.abs(grad) > 1e-3)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


@pytest.mark.slow
def test_gradient_matches_central_differences():
    """d ISE / d (T_1, tau_p, tau_f) of the closed loop in float64 on a short horizon (no
    encoders, no clip: the gradient of the loop itself)."""
    with jax.enable_x64(True):
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), aero_like())
        cfg = hj.SimConfig(control="sampled", control_every=2, t_final=0.3)
        g0 = hj.make_gains(**GAINS, dtype=jnp.float64)
        law0 = lag_compensated(TAU, 0.03)
        law0 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), law0)

        def f(p):                                   # p = (T_1, tau_p, tau_f)
            g = g0._replace(T=g0.T.at[0].set(p[0]))
            law = law0._replace(tau=law0.tau.at[0].set(p[1]), tau_f=law0.tau_f.at[0].set(p[2]))
            return hj.simulate(g, REF, jnp.zeros(6, jnp.float64), params=plant,
                               model_params=plant.rigid_model(), config=cfg,
                               controller=law).metrics.ise
        p0 = jnp.array([1.0, TAU[0], 0.03])
        grad = np.asarray(jax.grad(f)(p0))
        h = 1e-6
        fd = np.array([(float(f(p0.at[i].add(h))) - float(f(p0.at[i].add(-h)))) / (2 * h)
                       for i in range(3)])
    assert np.all(np.abs(grad) > 0)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-10)


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError, match="tau must be finite and >= 0"):
        lag_compensated(-0.1)
    with pytest.raises(ValueError, match="tau_f must be a number or a pair"):
        lag_compensated(0.1, (0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match="law must be callable"):
        lag_compensated(0.1, law=3)
    with pytest.raises(ValueError, match="sampled"):
        hj.simulate(hj.make_gains(**GAINS), REF, [0.0] * 6, params=aero_like(),
                    model_params=aero_like().rigid_model(), controller=lag_compensated(0.1))
    assert LagState._fields == ("z", "w_hat")


def test_monte_carlo_plants_scale_every_identified_quantity_within_the_spread():
    """The Aero study's sampler (experiments.rig.aero_lag): each fitted quantity times its own
    factor in 1 +- spread, each lag in its range, the rest as identified."""
    from experiments.rig.aero_lag import perturbed
    plant = aero_like()
    n, spread, lags = 200, 0.2, (0.1, 0.25)
    p = perturbed(plant, jax.random.key(3), n, spread, lags)
    fitted_base = ("D_p", "D_y", "K_pp", "K_py", "K_yp", "K_yy")
    fitted = ("k_sin", "k_cos", "o_p", "o_y", "c_p", "c_y", "r_pp", "r_py", "r_yp", "r_yy")
    for group, names, nominal in ((p.base, fitted_base, plant.base),
                                  (p.coeffs, fitted, plant.coeffs)):
        for name in names:
            f = np.asarray(getattr(group, name)) / float(getattr(nominal, name))
            assert f.shape == (n,) and np.all(np.abs(f - 1) <= spread + 1e-6), name
            assert np.std(f) > 0.05, name                      # drawn, not copied
    for name in ("tau_p", "tau_y"):
        v = np.asarray(getattr(p.coeffs, name))
        assert np.all((v >= lags[0]) & (v <= lags[1])) and np.ptp(v) > 0.1
    same = lambda v, nominal: np.testing.assert_array_equal(
        np.asarray(v), np.asarray(nominal, np.asarray(v).dtype))
    for name in ("J_p", "J_y", "m", "l_cm"):
        same(getattr(p.base, name), getattr(plant.base, name))
    same(p.coeffs.eps, plant.coeffs.eps)
    assert not np.allclose(np.asarray(p.base.K_pp), np.asarray(p.base.K_yy)
                           / float(plant.base.K_yy) * float(plant.base.K_pp))   # independent
    p.validate((n,))
