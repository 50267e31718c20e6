"""Fuzz the arguments of simulate and simulate_batch: refused with a one-line ValueError
naming the argument, before any compile of the loop.

Each bad value of one argument (a string, None, a wrong shape or dtype, a user
reference or control law returning the wrong shapes, a batch where one item is
due...) meets good values of all the others, drawn by Hypothesis; the call must
raise ``ValueError`` whose one-line message names the argument, and compile no
rollout (user functions are checked with ``jax.eval_shape``). Any other
exception is a missing check. The last tests take accepted but unusual inputs
(raw uint32 keys in a batch of two, plain functions as reference and law),
traced only; their slow twins run them on a 10-step horizon. Float32;
derandomized, no example database.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import heli_jax as hj

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

FUZZ = settings(derandomize=True, database=None, deadline=None, max_examples=3,
                suppress_health_check=[HealthCheck.too_slow])
SHORT = hj.SimConfig(t_final=0.01)           # 10 steps
X0 = jnp.asarray(hj.PAPER_X0)
REF = hj.references.sinusoid()


def refused(build, token):
    """``build()`` raises a one-line ValueError naming ``token`` (any other error propagates)."""
    with pytest.raises(ValueError) as info:
        build()
    msg = str(info.value)
    assert "\n" not in msg and token in msg, (token, msg)


def _plain_law(y, x_hat, ref, gains, params, config):
    return hj.control(y, x_hat, ref, gains, params, config)


def _ref_fn(t):
    return REF(t)


def _gains(**changes):
    return hj.paper_gains()._replace(**changes)


def _flow_law(y, x_hat, *rest):
    return (y if y[0] > 0 else -y), x_hat               # Python control flow on a tracer


B = 3
Z2, Z4 = jnp.zeros(2), jnp.zeros(4)
KEY = jax.random.key(1)
P, G, D = hj.PlantParams, _gains, hj.disturbances

# Refused by simulate and simulate_batch alike: argument -> [(value, token of the message)].
BAD_ANY = {
    "gains": [("abc", "gains"), (None, "gains"), ({"T": 0.08}, "gains"),
              (tuple(hj.paper_gains()), "gains"), (G(T="abc"), "Gains.T"), (G(T=None), "Gains.T"),
              (G(kappa=[2.0, 2.0]), "Gains.kappa"), (G(l=jnp.array([40.0, jnp.nan])), "Gains.l"),
              (G(D=jnp.array([True, False])), "Gains.D"), (G(T=jnp.full(5, 0.08)), "Gains.T"),
              (G(T=jnp.full(4, 0.08, jnp.complex64)), "Gains.T"),
              (G(T=jnp.full(4, 1, jnp.int32)), "Gains.T"),
              (G(kappa=jnp.array([300.0, 2.0])), "Gains.kappa")],    # unstable observer
    "reference": [(v, "reference") for v in (
        "abc", None, 1.0, lambda t: jnp.zeros(3), lambda t: jnp.zeros(2), lambda t: (Z2, Z2),
        lambda t: (jnp.zeros(3),) * 3, lambda t: [Z2, Z2, "a"], lambda: (Z2,) * 3,
        lambda t: t.foo, lambda t: (Z2.astype(jnp.complex64),) * 3,
        lambda t: (jnp.zeros((2, 1)),) * 3)],
    "disturbance": [("abc", "disturbance"), (2.0, "disturbance"), ({}, "disturbance"),
                    (D.Disturbance(bound=Z2, kind="bogus"), "disturbance kind"),
                    (D.Disturbance(bound="a"), "disturbance bound"),
                    (D.Disturbance(bound=Z2, kind="hold"), "disturbance key"),
                    (D.Disturbance(bound=Z2, key=KEY, kind="hold", hold=-1.0), "disturbance hold"),
                    (D.from_array(np.zeros((9, 2))), "disturbance array"),
                    (D.bounded_random(jax.random.split(KEY, (B, 2))), "disturbance key")],
    "params": [("abc", "params"), ({}, "params"), (P(m="a"), "PlantParams.m"),
               (P(m=None), "PlantParams.m"), (P(m=True), "PlantParams.m"),
               (P(m=[1.0, 1.1, 1.2]), "PlantParams.m"), (P(J_p=-1.0), "PlantParams.J_p"),
               (P(K_pp=1j), "PlantParams.K_pp")],
    "model_params": [(v, "model_params") for v in ("abc", P(g=0.0), P(m=np.ones(2)))],
    "config": [(v, "config") for v in ("abc", {"dt": 1e-3}, hj.SimConfig)],
    "controller": [(v, "controller") for v in (
        "abc", 3, lambda *a: (jnp.zeros(3), Z4), lambda *a: jnp.zeros(2), lambda *a: (Z2, Z2),
        lambda *a: (Z2, Z4, Z4), lambda y: y, lambda *a: a.foo, _flow_law,
        lambda *a: (Z2.astype(jnp.complex64), Z4), lambda *a: ("V", "psi"))],
}
BAD_SIMULATE = {**BAD_ANY, "x0": [(v, "x0") for v in (
    None, "abc", [1.0, 2.0, 3.0], np.zeros((4, 1)), [2.0, np.nan, 3.0, 3.0], [1e39, 0, 0, 0],
    [True] * 4, np.zeros(4, complex), [1, "a", 2, 3], jnp.zeros((B, 4)), {})],
    "x_hat0": [(v, "x_hat0") for v in (
        "abc", np.zeros(2), [0.0, np.inf, 0.0, 0.0], np.zeros(4, bool), object())]}
BAD_SIMULATE["disturbance"] = BAD_ANY["disturbance"] + [
    (D.bounded_random(jax.random.split(KEY, B)), "disturbance key")]     # a batch of keys
BAD_SIMULATE["params"] = BAD_ANY["params"] + [(P(m=np.ones(B)), "PlantParams.m")]
BAD_BATCH = {**BAD_ANY, "x0": [(v, "x0") for v in (
    X0, np.zeros((0, 4)), None, "abc", np.zeros((B, 3)), np.full((B, 4), np.nan),
    np.zeros((B, 4), bool), np.full((B, 4), 1e39))],
    "x_hat0": [(v, "x_hat0") for v in (np.zeros(3), np.zeros((B - 1, 4)), "abc",
                                       np.full(4, np.nan))]}
BAD_BATCH["gains"] = BAD_ANY["gains"] + [
    (G(T=jnp.full((B + 1, 4), 0.08)), "Gains.T"), (G(T=jnp.full((B, 4), -0.08)), "Gains.T"),
    (G(kappa=jnp.full((B, 3), 2.0)), "Gains.kappa"), (G(l=[[40.0, 40.0]] * B), "Gains.l")]
BAD_BATCH["params"] = BAD_ANY["params"] + [(P(m=jnp.ones(B + 1)), "PlantParams.m")]
BAD_BATCH["model_params"] = BAD_ANY["model_params"] + [(P(m=jnp.ones(B + 1)), "model_params")]
BAD_BATCH["disturbance"] = BAD_ANY["disturbance"] + [
    (D.bounded_random(jax.random.split(KEY, B + 1)), "disturbance key")]
BAD_BATCH["controller"] = BAD_ANY["controller"] + [
    (lambda *a: (Z2, Z4), "controller")]          # per-sample shapes, not the batch's


def _cases(bad):
    return [pytest.param(arg, v, tok, id=f"{arg}-{i}") for arg, cases in bad.items()
            for i, (v, tok) in enumerate(cases)]


GOOD_SIMULATE = {
    "gains": [hj.paper_gains(), hj.make_gains(T=0.1, kappa=3.0, l=30.0)],
    "reference": [REF, hj.references.setpoint(), _ref_fn,
                  hj.references.from_function(lambda t: jnp.stack([jnp.sin(t), t]))],
    "x0": [X0, list(hj.PAPER_X0), np.asarray(hj.PAPER_X0), [2, 2, 3, 3]],
    "x_hat0": [None, np.zeros(4), [0, 0, 0, 0]],
    "disturbance": [None, D.zero(), D.bounded_random(KEY), D.from_array(np.zeros((10, 2)))],
    "params": [None, P(), P.create(m=1.2)], "model_params": [None, P.create(J_y=0.03)],
    "config": [SHORT, SHORT.replace(integrator="euler", control="zoh")],
    "controller": [None, _plain_law, jax.tree_util.Partial(_plain_law)],
}
GOOD_BATCH = {
    **GOOD_SIMULATE, "x_hat0": [None, np.zeros(4), np.zeros((B, 4))],
    "gains": [hj.paper_gains(), G(T=jnp.full((B, 4), 0.08), D=jnp.full((B, 2), 1.0))],
    "x0": [jnp.tile(X0, (B, 1)), np.tile(hj.PAPER_X0, (B, 1)).tolist()],
    "disturbance": GOOD_SIMULATE["disturbance"] + [D.bounded_random(jax.random.split(KEY, B))],
    "params": [None, P(m=jnp.linspace(1.0, 1.2, B))]}


def _refuses(fn, good, arg, value, token, count_compiles):
    """``fn`` refuses ``arg=value`` beside any good other arguments, compiling no rollout."""
    @FUZZ
    @given(st.fixed_dictionaries({k: st.sampled_from(v) for k, v in good.items()}))
    def prop(kwargs):
        kwargs = {**kwargs, arg: value}
        gains, ref, x0 = kwargs.pop("gains"), kwargs.pop("reference"), kwargs.pop("x0")
        refused(lambda: fn(gains, ref, x0, **kwargs), token)

    with count_compiles() as compiled:
        prop()
    assert not [n for n in compiled if "rollout" in n], compiled


@pytest.mark.parametrize("arg, value, token", _cases(BAD_SIMULATE))
def test_simulate_refuses(arg, value, token, count_compiles):
    _refuses(hj.simulate, GOOD_SIMULATE, arg, value, token, count_compiles)


@pytest.mark.parametrize("arg, value, token", _cases(BAD_BATCH))
def test_simulate_batch_refuses(arg, value, token, count_compiles):
    _refuses(hj.simulate_batch, GOOD_BATCH, arg, value, token, count_compiles)


def test_checks_pass_under_jit_and_refuse_wrong_traced_shapes(count_compiles):
    """Concrete gains inside an outer jit pass; wrong traced shapes are refused at trace time."""
    sim = lambda g=hj.paper_gains(), r=REF, x=X0, **kw: hj.simulate(g, r, x, config=SHORT, **kw)
    with count_compiles() as compiled:
        out = jax.eval_shape(jax.jit(lambda x: sim(x=x)), X0)
        assert out.x.shape == (SHORT.n_steps + 1, 4)
        with pytest.raises(ValueError, match=r"x0 must be a real array of shape \(4,\)"):
            jax.eval_shape(jax.vmap(lambda x: sim(x=x)), jnp.zeros((2, 5)))
        with pytest.raises(ValueError, match="disturbance key must be one key in simulate"):
            jax.eval_shape(jax.vmap(lambda k: sim(disturbance=hj.disturbances.bounded_random(k))),
                           jax.random.split(KEY, (2, 3)))
        with pytest.raises(ValueError, match="controller must return"):
            jax.jit(lambda s: sim(controller=lambda *a: (s * Z4, Z4)))(1.0)
    assert not [n for n in compiled if "rollout" in n], compiled


def _raw_key_batch(dist, run=jax.eval_shape):
    return run(lambda: hj.simulate_batch(hj.paper_gains(), REF, jnp.tile(X0, (2, 1)),
                                         config=SHORT, disturbance=dist))


def test_raw_keys_in_a_batch_of_two():
    """A raw uint32 key (2,) is one key, even for a batch of 2; raw keys (2, 2) are one per
    sample (traced: either mistake fails to trace)."""
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    for dist in (D.bounded_random(keys[0]), D.bounded_random(keys)):
        assert _raw_key_batch(dist).d.shape == (2, SHORT.n_steps + 1, 2)


@pytest.mark.slow
def test_raw_keys_draw_each_samples_own_knots():
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    per = _raw_key_batch(D.bounded_random(keys), run=lambda f: f())
    for i, k in enumerate(keys):
        knots, hold = D.bounded_random(k).table(SHORT.n_steps, SHORT.dt)
        rows = np.minimum(np.arange(SHORT.n_steps + 1) // hold, knots.shape[0] - 1)
        np.testing.assert_array_equal(per.d[i], np.asarray(knots)[rows])
    assert not np.array_equal(per.d[0], per.d[1])


def test_plain_functions_as_reference_and_law():
    """A plain function is accepted as reference and as control law, lists as states (traced)."""
    out = jax.eval_shape(lambda: hj.simulate(hj.paper_gains(), _ref_fn, [2, 2, 3, 3],
                                             x_hat0=[0, 0, 0, 0], config=SHORT,
                                             controller=_plain_law))
    assert out.x.shape == out.x_hat.shape == (SHORT.n_steps + 1, 4)


@pytest.mark.slow
def test_plain_functions_give_the_built_in_result():
    base = hj.simulate(hj.paper_gains(), REF, X0, config=SHORT)
    plain = hj.simulate(hj.paper_gains(), _ref_fn, [2, 2, 3, 3], x_hat0=[0, 0, 0, 0],
                        config=SHORT, controller=_plain_law)
    np.testing.assert_allclose(plain.x, base.x, rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(plain.V, base.V, rtol=2e-5, atol=2e-5)
