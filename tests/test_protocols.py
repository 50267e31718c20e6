"""Plants, models, laws and observers that are not the paper's, through the public API.

* eq. (1) written as a foreign object (delegating to ``PlantParams``) gives the
  same trajectory, bit for bit: the loop reaches the plant only through its protocol;
* a damped double integrator under a proportional law and a custom observer
  against SciPy's ``solve_ivp`` of the same closed loop (an independent reference);
* a plant with more states than four, its gradient against central differences;
* one-line errors for plants, models, observers and loop options that cannot run;
* the README's "Bring your own plant" example, run as written.
"""
from __future__ import annotations

import contextlib
import math
import io
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import heli_jax as hj
from heli_jax.model.protocol import Model, Plant
from heli_jax.sim import actuators, integrators, loop, sensors

from test_readme import README, expected_prints, extract_example


class Delegating(NamedTuple):
    """Eq. (1) as a user would wrap it: a pytree that only forwards the protocol."""

    p: hj.PlantParams
    n_state = 4

    def vector_field(self, x, V, d):
        return self.p.vector_field(x, V, d)

    def drift(self, x):
        return self.p.drift(x)

    def input_accel(self, V, ctx):
        return self.p.input_accel(V, ctx)

    def solve_voltages(self, u2, u4, ctx):
        return self.p.solve_voltages(u2, u4, ctx)


class DoubleIntegrator(NamedTuple):
    """``theta'' = -c theta' + b V_p + d_2`` and the same for alpha with ``V_y``; a Model too."""

    b: Any = 2.0
    c: Any = 0.5
    n_state = 4

    def vector_field(self, x, V, d):
        return jnp.stack([x[1], -self.c * x[1] + self.b * V[0] + d[0],
                          x[3], -self.c * x[3] + self.b * V[1] + d[1]])

    def drift(self, x):
        return -self.c * x[1], -self.c * x[3], None

    def input_accel(self, V, ctx):
        return self.b * V[0], self.b * V[1]

    def solve_voltages(self, u2, u4, ctx):
        return jnp.stack([u2 / self.b, u4 / self.b])


class Lagged(NamedTuple):
    """Eq. (1) behind a first-order rotor lag: six states."""

    p: hj.PlantParams = hj.PlantParams()
    tau: Any = 0.05
    n_state = 6

    def vector_field(self, x, V, d):
        return jnp.concatenate([self.p.vector_field(x[:4], x[4:], d), (V - x[4:]) / self.tau])


def proportional(y, x_hat, ref, gains, model, config, kp=4.0):
    """``V = -kp (y - r)``: a law that reads neither the observer nor the model."""
    return -kp * (y - ref[0]), jnp.zeros(4, y.dtype)


class Frozen(NamedTuple):
    """An observer that keeps its estimate (a valid observer: the loop must not care)."""

    def rhs(self, x_hat, y, V, gains, model, config):
        return jnp.zeros_like(x_hat)


CFG = hj.SimConfig(t_final=0.2, save_every=10)
X0 = jnp.array([0.3, 0.0, -0.2, 0.1])


def test_paper_plant_and_params_meet_the_protocols():
    assert isinstance(hj.PlantParams(), Plant) and isinstance(hj.PlantParams(), Model)
    assert isinstance(DoubleIntegrator(), Model) and not isinstance(Lagged(), Model)


def test_a_foreign_wrapper_of_eq1_gives_the_same_trajectory_bit_for_bit():
    ref, g = hj.references.sinusoid(), hj.paper_gains()
    a = hj.simulate(g, ref, X0, config=CFG)
    b = hj.simulate(g, ref, X0, config=CFG, params=Delegating(hj.PlantParams()))
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    np.testing.assert_array_equal(np.asarray(a.V), np.asarray(b.V))


def test_double_integrator_under_a_custom_law_and_observer_matches_solve_ivp():
    with jax.enable_x64(True):
        ref = hj.references.setpoint(0.1, -0.05)
        plant = DoubleIntegrator(jnp.float64(2.0), jnp.float64(0.5))
        cfg = hj.SimConfig(t_final=1.0, save_every=100)
        tr = hj.simulate(hj.paper_gains(jnp.float64), ref, jnp.asarray(X0, jnp.float64),
                         params=plant, controller=proportional, observer=Frozen(), config=cfg)

        def f(t, x):
            V = -4.0 * (np.array([x[0], x[2]]) - np.array([0.1, -0.05]))
            return [x[1], -0.5 * x[1] + 2.0 * V[0], x[3], -0.5 * x[3] + 2.0 * V[1]]
        sol = solve_ivp(f, (0.0, 1.0), np.asarray(X0, float), t_eval=np.asarray(tr.t),
                        rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(np.asarray(tr.x), sol.y.T, rtol=0, atol=1e-9)
        # The frozen observer never moved, so the observer error is that of x0 against 0.
        assert float(tr.x_hat[-1].sum()) == 0.0


def test_more_states_run_batch_and_differentiate():
    ref, g = hj.references.sinusoid(), hj.paper_gains()
    x0 = jnp.concatenate([X0, jnp.zeros(2)])
    tr = hj.simulate(g, ref, x0, config=CFG, params=Lagged(), model_params=hj.PlantParams())
    assert tr.x.shape == (21, 6) and tr.x_hat.shape == (21, 4) and not bool(tr.diverged)
    batch = hj.simulate_batch(g, ref, jnp.stack([x0, 0.5 * x0]), config=CFG, params=Lagged(),
                              model_params=hj.PlantParams())
    np.testing.assert_allclose(np.asarray(batch.x[0]), np.asarray(tr.x), rtol=2e-5, atol=2e-6)

    with jax.enable_x64(True):
        g64 = hj.paper_gains(jnp.float64)
        x64 = jnp.asarray(x0, jnp.float64)

        def ise(tau):
            return hj.simulate(g64, ref, x64, config=CFG, params=Lagged(tau=tau),
                               model_params=hj.PlantParams()).metrics.ise
        tau, h = 0.05, 1e-5
        fd = (ise(tau + h) - ise(tau - h)) / (2 * h)
        np.testing.assert_allclose(float(jax.grad(ise)(jnp.float64(tau))), float(fd), rtol=1e-5)


@pytest.mark.parametrize("kwargs, message", [
    (dict(params=object()), "params must be a PlantParams or a Plant"),
    (dict(params=Lagged()), "the TSC needs the plant model's drift, input_accel, solve_voltages"),
    (dict(params=Delegating(hj.PlantParams())._replace(p=hj.PlantParams()),
          model_params=object()), "model_params must be a PlantParams or a Model"),
    (dict(observer=3), "observer must be None, an object with rhs"),
])
def test_plants_models_and_observers_that_cannot_run_fail_in_one_line(kwargs, message):
    x0 = jnp.zeros(6) if isinstance(kwargs.get("params"), Lagged) else X0
    with pytest.raises(ValueError, match=message) as err:
        hj.simulate(hj.paper_gains(), hj.references.sinusoid(), x0, config=CFG, **kwargs)
    assert "\n" not in str(err.value)


def test_a_plant_that_is_not_a_pytree_or_has_too_few_states_is_refused():
    class Opaque:
        n_state = 4

        def vector_field(self, x, V, d):
            return x

    class Three(NamedTuple):
        n_state = 3

        def vector_field(self, x, V, d):
            return x
    for plant, message in ((Opaque(), "must be a pytree"), (Three(), "n_state must be an int >= 4")):
        with pytest.raises(ValueError, match=message):
            hj.simulate(hj.paper_gains(), hj.references.sinusoid(), X0, config=CFG,
                        params=plant, model_params=hj.PlantParams())
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        hj.simulate(hj.paper_gains(), hj.references.sinusoid(), X0, config=CFG,
                    params=Lagged(), model_params=hj.PlantParams())


def test_loop_options_are_objects_and_bad_ones_fail_at_construction():
    enc = sensors.Encoders((1e-3, 1e-3))
    c = hj.SimConfig(control=loop.Sampled(every=2, encoders=enc), t_final=0.2)
    assert c.loop == loop.Sampled(2, enc) and c.control_every == 2 and c.sampled
    assert c.encoder_step == (1e-3, 1e-3) and c.loop.noise is None
    noisy = hj.SimConfig(control=loop.Sampled(noise=sensors.GaussianNoise((0.0, 1e-4))))
    assert noisy.noise_std == (0.0, 1e-4) and noisy.loop.noise == sensors.GaussianNoise((0.0, 1e-4))
    assert sensors.Encoders.from_counts(4096, 8192).step == (2 * math.pi / 4096, 2 * math.pi / 8192)
    assert hj.SimConfig(control="zoh").loop == loop.ZeroOrderHold()
    assert hj.SimConfig().loop == loop.Continuous() and not hj.SimConfig().sampled
    assert hj.SimConfig(integrator=hj.integrators.euler).integrator == "euler"
    assert hj.SimConfig(integrator=integrators.Euler()).solver == integrators.Euler()
    assert hj.SimConfig().solver == integrators.RK4() and integrators.RK4().order == 4
    sat = hj.SimConfig(v_max=actuators.Saturation(24)).saturation
    assert sat == actuators.Saturation((24.0, 24.0)) and hj.SimConfig().saturation is None
    assert hj.SimConfig(v_max=(10.0, 12.0)).saturation.limits == (10.0, 12.0)
    for build, message in (
            (lambda: loop.Sampled(every=0), "control_every must be an integer >= 1"),
            (lambda: sensors.GaussianNoise((-1.0, 0.0)), "noise_std must be None or a pair"),
            (lambda: sensors.Encoders((0.0, 1.0)), "encoder_step must be None or a pair"),
            (lambda: sensors.Encoders.from_counts(0, 10), "pitch counts must be an integer"),
            (lambda: loop.Sampled(encoders=(1e-3, 1e-3)), "Sampled.encoders must be None or"),
            (lambda: loop.Sampled(noise=0.1), "Sampled.noise must be None or"),
            (lambda: actuators.Saturation((24.0, -1.0)), "v_max must be None, a finite number"),
            (lambda: actuators.Saturation(float("inf")), "v_max must be None, a finite number"),
            (lambda: hj.SimConfig(integrator="rk45"), "integrator must be one of"),
            (lambda: integrators.get("rk45"), "unknown integrator 'rk45'"),
            (lambda: hj.SimConfig(control=loop.Sampled(), control_every=2),
             "give control_every inside control=Sampled"),
            (lambda: hj.SimConfig(control="zoh", encoder_step=(1e-3, 1e-3)),
             "encoder_step needs control='sampled'")):
        with pytest.raises(ValueError, match=message) as err:
            build()
        assert "\n" not in str(err.value)


def test_typed_options_give_the_same_loop_as_their_flat_fields():
    """The objects are another spelling: the same trajectory, bit for bit."""
    flat = hj.SimConfig(t_final=0.05, control="sampled", control_every=2, v_max=(5.0, 6.0),
                        encoder_step=(1e-3, 2e-3), noise_std=(1e-4, 1e-4), integrator="euler")
    typed = hj.SimConfig(t_final=0.05, integrator=integrators.Euler(),
                         v_max=actuators.Saturation((5.0, 6.0)),
                         control=loop.Sampled(2, sensors.Encoders((1e-3, 2e-3)),
                                              sensors.GaussianNoise((1e-4, 1e-4))))
    assert typed == flat
    run = lambda cfg: hj.simulate(hj.paper_gains(), hj.references.sinusoid(), X0[:4],
                                  config=cfg, noise_key=jax.random.key(3))
    a, b = run(flat), run(typed)
    assert np.array_equal(np.asarray(a.x), np.asarray(b.x)) and np.ptp(np.asarray(a.V)) > 0


def test_a_rig_yields_its_plant_and_its_loop():
    rig = hj.get_rig("quanser_2dof")
    assert rig.plant() == rig.params
    assert rig.loop() == loop.Sampled(1, sensors.Encoders(rig.encoder_step))
    assert rig.loop(encoders=False) == loop.Sampled(1, None)
    assert hj.get_rig("paper").loop() == loop.Continuous()


def test_readme_own_plant_example_runs_and_prints_what_it_says():
    code = extract_example(README.read_text(encoding="utf-8"), "## Bring your own plant")
    promised = expected_prints(code)
    assert promised, "the example should show what it prints"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), {"__name__": "readme_own_plant"})
    assert out.getvalue().splitlines() == promised
