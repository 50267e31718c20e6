"""heli_jax.model.params: validated factories, SimConfig's checks, and the Gains dict round trip."""
from __future__ import annotations

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from conftest import BAD_GAINS


def raises(field):
    return pytest.raises(ValueError, match=re.escape(field))


GOOD = dict(T=0.08, kappa=2.0, l=40.0, D=2.0)


def test_paper_gains_are_section_4():
    g = hj.paper_gains()
    np.testing.assert_allclose(np.asarray(g.T), 0.08, rtol=1e-7)
    np.testing.assert_array_equal(np.asarray(g.kappa), [2.0, 2.0])
    np.testing.assert_array_equal(np.asarray(g.l), [40.0, 40.0])
    np.testing.assert_array_equal(np.asarray(g.D), [2.0, 2.0])
    assert g.T.dtype == jnp.result_type(float)
    assert hj.paper_gains(jnp.float16).T.dtype == jnp.float16


@pytest.mark.parametrize("field, value", BAD_GAINS)
def test_non_positive_gains(field, value):
    with raises(f"Gains.{field}"):
        hj.make_gains(**{**GOOD, field: value})


@pytest.mark.parametrize("field, value", [
    ("T", np.full(3, 0.08)), ("T", np.full((4, 1), 0.08)), ("kappa", np.full(3, 2.0)),
    ("l", np.full(1, 40.0)), ("D", np.full(4, 2.0)),
])
def test_gain_shapes(field, value):
    with raises(f"Gains.{field} must have shape"):
        hj.make_gains(**{**GOOD, field: value})


def test_non_finite_gains():
    with raises("Gains.T must be finite"):
        hj.make_gains(**{**GOOD, "T": [0.08, np.nan, 0.08, 0.08]})


def test_zero_robust_gain_is_allowed():
    assert float(hj.make_gains(**{**GOOD, "D": 0.0}).D[1]) == 0.0


@pytest.mark.parametrize("x64_on", [False, True], ids=["float32", "float64"])
def test_gains_dict_round_trip(x64_on):
    with jax.enable_x64(x64_on):
        g = hj.make_gains(T=[0.08, 0.1, 0.12, 0.3], kappa=[2.0, 3.5], l=[40.0, 55.0], D=[2.0, 0.5])
        d = g.to_dict()
        assert set(d) == {"T", "kappa", "l", "D"}
        assert all(isinstance(v, float) for vs in d.values() for v in vs)
        back = hj.Gains.from_dict(json.loads(json.dumps(d)))
        for a, b in zip(g, back):
            assert a.dtype == b.dtype == jnp.result_type(float)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        # Scalars broadcast; D defaults to the paper's; an explicit dtype is kept.
        s = hj.Gains.from_dict({"T": 0.1, "kappa": 2, "l": 40}, dtype=jnp.float32)
        assert s.T.dtype == jnp.float32 and s.to_dict()["D"] == [2.0, 2.0]
        assert s.to_dict()["T"] == pytest.approx([0.1] * 4)


@pytest.mark.parametrize("data, message", [
    ([0.08, 2.0, 40.0], "gains must be a mapping with keys T, kappa, l, D, got list"),
    ({"T": 0.08}, "gains lack kappa, l"),
    ({"kappa": 2.0, "l": 40.0}, "gains lack T"),
    ({"T": "0.08", "kappa": 2.0, "l": 40.0}, "Gains.T must be a number or a list of numbers"),
    ({"T": True, "kappa": 2.0, "l": 40.0}, "Gains.T must be a number or a list of numbers"),
    ({"T": 0.08, "kappa": [2.0, None], "l": 40.0}, "Gains.kappa must be a number or a list"),
    ({"T": 0.08, "kappa": 2.0, "l": [40.0, -1.0]}, "Gains.l must be > 0"),
    ({"T": [0.08] * 3, "kappa": 2.0, "l": 40.0}, "Gains.T must have shape (4,)"),
])
def test_gains_from_dict_errors_are_one_line(data, message):
    with raises(message) as info:
        hj.Gains.from_dict(data)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("p, q, field", [
    (16, 15, "SimConfig.p"), (17, 14, "SimConfig.q"), (-17, 15, "SimConfig.p"),
    (17.0, 15, "SimConfig.p"), (True, 1, "SimConfig.p"),
    (15, 17, "SimConfig.p/q"), (15, 15, "SimConfig.p/q"), (31, 15, "SimConfig.p/q"),
    (3, 1, "SimConfig.p/q"),
])
def test_exponents(p, q, field):
    with raises(field):
        hj.SimConfig(p=p, q=q)


def test_valid_exponents_accepted():
    assert hj.SimConfig(p=5, q=3).r == pytest.approx(0.6)


@pytest.mark.parametrize("kwargs, field", [
    (dict(dt=0.0), "SimConfig.dt"), (dict(dt=-1e-3), "SimConfig.dt"),
    (dict(dt=float("nan")), "SimConfig.dt"),
    (dict(t_final=5e-4), "SimConfig.t_final"), (dict(t_final=0.0), "SimConfig.t_final"),
    (dict(t_final=-1.0), "SimConfig.t_final"), (dict(t_final=0.1, dt=0.3), "SimConfig.t_final"),
    (dict(t_final=1.0005), "SimConfig.t_final"),              # not a whole number of steps
    (dict(eps_c=0.0), "SimConfig.eps_c"), (dict(eps_o=-0.01), "SimConfig.eps_o"),
    (dict(integrator="rk45"), "SimConfig.integrator"),
    (dict(integrator="RK4"), "SimConfig.integrator"),
    (dict(angles="true"), "SimConfig.angles"), (dict(control="digital"), "SimConfig.control"),
    (dict(adjoint="backsolve"), "SimConfig.adjoint"),
    (dict(save_every=0), "SimConfig.save_every"),
    (dict(save_every=3, t_final=0.01), "SimConfig.save_every"),    # does not divide 10 steps
    (dict(v_max=0.0), "SimConfig.v_max"), (dict(metric_start=10.0), "SimConfig.metric_start"),
    (dict(v_max=(24.0,)), "SimConfig.v_max"), (dict(v_max=(24.0, -1.0)), "SimConfig.v_max"),
    (dict(v_max=[24.0, 15.0]), "SimConfig.v_max"),                 # a list is not hashable
    (dict(control="sampled", control_every=0), "SimConfig.control_every"),
    (dict(control_every=2), "SimConfig.control_every"),            # needs the sampled loop
    (dict(control="sampled", control_every=3, t_final=0.01), "SimConfig.control_every"),
    (dict(pitch_range=(0.7, -0.7)), "SimConfig.pitch_range"),
    (dict(pitch_range=(-0.7, float("inf"))), "SimConfig.pitch_range"),
])
def test_bad_config(kwargs, field):
    with raises(field):
        hj.SimConfig(**kwargs)
    with raises(field):                    # replace() validates as well
        hj.SimConfig().replace(**kwargs)


def test_config_steps_and_hashing():
    assert hj.SimConfig(t_final=1e-3, dt=1e-3).n_steps == 1   # t_final == dt is allowed
    c = hj.SimConfig(t_final=2.5, dt=2.5e-3)
    assert c.n_steps == 1000 and c.r == pytest.approx(15 / 17)
    assert hash(c) == hash(hj.SimConfig(t_final=2.5, dt=2.5e-3)) and c != c.replace(v_max=24.0)


@pytest.mark.parametrize("field, value", [
    ("m", -1.0), ("J_p", 0.0), ("J_y", -0.02), ("l_cm", 0.0), ("g", 0.0), ("D_p", -0.1),
    ("K_pp", np.nan),
])
def test_bad_plant_params(field, value):
    with raises(f"PlantParams.{field}"):
        hj.PlantParams.create(**{field: value})


def test_singular_input_matrix():
    # K_pp K_yy = K_py K_yp makes eq. (23) unsolvable.
    with raises("PlantParams input matrix"):
        hj.PlantParams.create(K_pp=0.002, K_py=0.001, K_yp=0.004, K_yy=0.002)
    with raises("unknown PlantParams field"):
        hj.PlantParams.create(mass=1.0)


def test_validation_skips_tracers():
    """Under jit the values are unknown: the factories must not fail on tracers."""
    @jax.jit
    def f(T):
        return hj.make_gains(T=T, kappa=2.0, l=40.0).T * 2
    np.testing.assert_allclose(f(jnp.full(4, 0.1)), 0.2, rtol=1e-6)
