"""Fuzz every validated input: it works, or raises a one-line ValueError naming its field.

Hypothesis draws good and bad values (finite, nan, +-inf, 0, negative, huge,
tiny, integers beyond the float range, bools, strings, None, complex, arrays of
the wrong shape or dtype) for every field of PlantParams, Gains, SimConfig, the
references and the disturbances (``test_fuzz_simulate.py`` does the same for
the arguments of ``simulate``). An oracle written here from the documented
contract decides whether each input is valid, and the library must agree: a
valid input builds a valid object (finite fields of the documented shape, equal
to the input once cast), an invalid one raises ``ValueError`` with a one-line
message that names the field. Any other exception (TypeError, IndexError, a JAX
error) fails the test: it is a missing check in the library.

Nothing here compiles a rollout. Float32; examples are derandomized and the
example database is off, so every run sees the same cases.
"""
from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import heli_jax as hj

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

FUZZ = settings(derandomize=True, database=None, deadline=None, max_examples=100,
                suppress_health_check=[HealthCheck.too_slow])
F32 = np.dtype(jnp.result_type(float))

# ---------------------------------------------------------------------------- values

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 40.0, 1e-320, 1e-50, 1e-30, 3e38, 1e39, 1e300,
           -1e300, math.inf, -math.inf, math.nan, 10 ** 400, -10 ** 400, 2 ** 64, 7, -3, 0]
JUNK = [None, True, False, np.True_, "", "1.0", "abc", b"1", 1j, 1 + 0j, np.complex64(2),
        object(), {}, {"T": 1.0}, set(), Ellipsis, print, np.float32, [1.0, "a"], [True, 2.0],
        [[1.0], [1.0, 2.0]], [None, None], np.array(["1", "2"]), np.array([None, 1.0], object),
        jnp.array([1.0 + 1j, 2.0]), jnp.array([True, False])]
DTYPES = ["float64", "float32", "int32", "int64", "uint8", "bool", "complex64"]

scalars = st.one_of(st.sampled_from(SPECIAL), st.floats(), st.integers(-10 ** 6, 10 ** 6),
                    st.integers(min_value=2 ** 63, max_value=2 ** 70))


@st.composite
def arrays(draw, shapes):
    """NumPy arrays, JAX arrays or nested lists of any dtype and one of ``shapes``."""
    a = draw(hnp.arrays(np.dtype(draw(st.sampled_from(DTYPES))), draw(st.sampled_from(shapes))))
    wrap = draw(st.sampled_from(["numpy", "jax", "list"]))
    if wrap == "list":
        return a.tolist()
    if wrap == "jax":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # int64/float64 -> 32-bit without x64
            return jnp.asarray(a)
    return a


def values(shapes=((), (1,), (2,), (3,), (4,), (2, 2), (0,))):
    return st.one_of(scalars, arrays(shapes), st.sampled_from(JUNK))


def real(v):
    """``v`` as a float64 array if it is a real number or a (nested) list/array of them."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (list, tuple)):
        items = [real(e) for e in v]
        if any(i is None for i in items) or len({i.shape for i in items}) > 1:
            return None
        return np.stack(items) if items else np.zeros((0,))
    if isinstance(v, (int, float, np.integer, np.floating)):
        try:
            return np.asarray(float(v))
        except OverflowError:
            return None
    if isinstance(v, (np.ndarray, jax.Array)) and np.dtype(v.dtype).kind in "iuf":
        return np.asarray(v, np.float64)
    return None


def cast(x, dtype=F32):
    with np.errstate(over="ignore", under="ignore"):
        return np.asarray(x, np.float64).astype(dtype).astype(np.float64)


def is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def finite_number(v, low=-math.inf):
    """A Python int or float (not a bool), finite, > ``low``."""
    try:
        return is_number(v) and math.isfinite(v) and v > low
    except OverflowError:
        return False


def agrees(build, tokens, valid):
    """``build()`` succeeds exactly when the oracle calls the input ``valid``.

    Otherwise it must raise a one-line ValueError naming one of ``tokens``; any
    other exception propagates and fails the test. Returns what was built, or None.
    """
    tokens = (tokens,) if isinstance(tokens, str) else tuple(tokens)
    try:
        got = build()
    except ValueError as err:
        msg = str(err)
        assert "\n" not in msg and any(t in msg for t in tokens), (tokens, msg)
        got = None
    assert (got is not None) == valid, f"valid={valid}, built {got!r}"
    return got

# ---------------------------------------------------------------------------- PlantParams

SIGN = {**{f: "positive" for f in ("J_p", "J_y", "l_cm", "m", "g")},
        **{f: "nonneg" for f in ("D_p", "D_y")}}


def plant_valid(field, x):
    if x is None or x.size == 0 or not np.all(np.isfinite(x)):
        return False
    if SIGN.get(field) == "positive" and not np.all(x > 0):
        return False
    if SIGN.get(field) == "nonneg" and not np.all(x >= 0):
        return False
    k = {f: np.asarray(getattr(hj.PlantParams(), f)) for f in ("K_pp", "K_py", "K_yp", "K_yy")}
    if field in k:
        k[field] = x
    det = k["K_pp"] * k["K_yy"] - k["K_py"] * k["K_yp"]
    scale = np.abs(k["K_pp"] * k["K_yy"]) + np.abs(k["K_py"] * k["K_yp"])
    return not np.any(np.abs(det) <= 1e-9 * scale)


@FUZZ
@given(field=st.sampled_from(hj.PlantParams._fields), value=values())
def test_plant_params_create(field, value):
    x = real(value)
    if x is not None and isinstance(value, (list, tuple)):
        x = cast(x)                                # create() makes lists float arrays
    p = agrees(lambda: hj.PlantParams.create(**{field: value}),
               (f"PlantParams.{field}", "PlantParams input matrix"), plant_valid(field, x))
    if p is not None:
        assert p.validate() is p
        got = getattr(p, field)
        assert not isinstance(got, (list, tuple, bool))
        np.testing.assert_array_equal(np.asarray(got, np.float64), x)


@pytest.mark.parametrize("a, b", [((), (3,)), ((1,), (3,)), ((3,), (3,)), ((2,), (3,))])
def test_plant_params_batches_must_broadcast(a, b):
    agrees(lambda: hj.PlantParams.create(K_pp=np.full(a, 0.0011), K_yy=np.full(b, 0.0022)),
           "PlantParams fields must broadcast", a != (2,))

# ---------------------------------------------------------------------------- Gains

SIZE = {"T": 4, "kappa": 2, "l": 2, "D": 2}
DEFAULT = dict(T=0.08, kappa=2.0, l=40.0, D=2.0)


def gain_valid(field, x):
    if x is None or x.shape not in ((), (SIZE[field],)):
        return False
    x = cast(x)
    return bool(np.all(np.isfinite(x)) and (np.all(x >= 0) if field == "D" else np.all(x > 0)))


@FUZZ
@given(field=st.sampled_from(list(SIZE)), value=values())
def test_make_gains(field, value):
    x = real(value)
    g = agrees(lambda: hj.make_gains(**{**DEFAULT, field: value}), f"Gains.{field}",
               gain_valid(field, x))
    if g is not None:
        assert g.validate() is g
        for name, v in zip(g._fields, g):
            assert v.shape == (SIZE[name],) and v.dtype == F32
        np.testing.assert_array_equal(np.asarray(getattr(g, field)),
                                      np.broadcast_to(cast(x), (SIZE[field],)))


@pytest.mark.parametrize("dtype, valid", [
    (None, True), (jnp.float32, True), ("float32", True), (np.float16, True),
    (jnp.int32, False), (bool, False), (jnp.complex64, False), ("nonsense", False), (3, False)])
def test_make_gains_dtype(dtype, valid):
    agrees(lambda: hj.make_gains(T=0.08, kappa=2.0, l=40.0, dtype=dtype), "dtype", valid)


@FUZZ
@given(field=st.sampled_from(list(SIZE)), value=values())
def test_raw_gains_validate(field, value):
    """Gains built by hand (no factory): validate() is what simulate runs on them."""
    g = hj.paper_gains()._replace(**{field: value})
    x = real(value)
    valid = (isinstance(value, (np.ndarray, jax.Array)) and np.dtype(value.dtype).kind == "f"
             and x.shape == (SIZE[field],) and gain_valid(field, x))
    agrees(g.validate, f"Gains.{field}", valid)


@FUZZ
@given(d=st.one_of(
    st.dictionaries(st.sampled_from(["T", "kappa", "l", "D", "extra"]),
                    st.one_of(scalars, st.lists(scalars, max_size=5), st.sampled_from(JUNK)),
                    max_size=5),
    st.sampled_from(JUNK)))
def test_gains_from_dict(d):
    valid = isinstance(d, dict) and {"T", "kappa", "l"} <= set(d)
    for k in SIZE:
        if valid and k in d:
            v = d[k]
            plain = is_number(v) or (isinstance(v, list) and all(is_number(e) for e in v))
            valid = plain and gain_valid(k, real(v))
    agrees(lambda: hj.Gains.from_dict(d), ("gains", "Gains."), valid)

# ---------------------------------------------------------------------------- SimConfig

FIELDS = {f.name: f.default for f in hj.SimConfig.__dataclass_fields__.values()}
CHOICES = {"integrator": hj.sim.config.INTEGRATORS, "angles": hj.sim.config.ANGLES,
           "control": hj.sim.config.CONTROL_MODES, "adjoint": hj.sim.config.ADJOINTS}
STRINGS = ["rk4", "euler", "measured", "estimated", "continuous", "zoh", "autodiff",
           "recompute", "RK4", "rk45", "", None, 4, ["rk4"]]
bad_numbers = st.sampled_from([0, -1, 0.0, -1e-3, math.nan, math.inf, -math.inf, True, False,
                               None, "0.01", 1j, 10 ** 400, np.float32(0.01), [0.01],
                               np.array(0.01)])
ints = st.one_of(st.integers(-3, 40), st.sampled_from([10 ** 400 + 1, 2 ** 64 + 1, True,
                                                       17.0, "17", None, np.int64(17)]))


@st.composite
def config_kwargs(draw):
    """Good and bad values for a random subset of the fields; t_final often k dt."""
    fields = {"p": ints, "q": ints, "eps_c": st.one_of(st.floats(1e-6, 10.0), bad_numbers),
              "eps_o": st.one_of(st.floats(1e-6, 10.0), bad_numbers),
              "save_every": st.one_of(st.integers(-1, 12), ints),
              "v_max": st.one_of(st.none(), st.floats(0.1, 30.0), bad_numbers),
              "metric_start": st.one_of(st.floats(-1.0, 20.0), bad_numbers),
              "remat": st.sampled_from([True, False, np.True_, 1, 0, "yes", None]),
              **{name: st.sampled_from(STRINGS) for name in CHOICES}}
    kw = {k: draw(v) for k, v in fields.items() if draw(st.booleans())}
    kw["dt"] = dt = draw(st.one_of(st.sampled_from([1e-3, 2.5e-3, 0.01, 0.3, 1, 1e-320, 1e-12]),
                                   st.floats(1e-5, 1.0), bad_numbers))
    if finite_number(dt, 0.0) and draw(st.booleans()):
        k = draw(st.one_of(st.integers(0, 5000), st.sampled_from([2 ** 31, 10 ** 12])))
        kw["t_final"] = (k + draw(st.sampled_from([0.0, 0.0, 0.25, 0.5]))) * dt
    else:
        kw["t_final"] = draw(st.one_of(st.floats(-1.0, 20.0), bad_numbers, st.just(1e300)))
    return kw


def config_errors(kw):
    """The fields the documented contract refuses (an empty set: valid)."""
    c = {**FIELDS, **kw}
    bad = set()

    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)
    for name in ("p", "q"):
        if not is_int(c[name]) or c[name] <= 0 or c[name] % 2 == 0:
            bad.add(f"SimConfig.{name}")
    if not bad and not c["q"] < c["p"] < 2 * c["q"]:
        bad.add("SimConfig.p/q")
    for name in ("eps_c", "eps_o", "dt"):
        if not finite_number(c[name], 0.0):
            bad.add(f"SimConfig.{name}")
    n = None
    if not finite_number(c["t_final"]):
        bad.add("SimConfig.t_final")
    elif "SimConfig.dt" not in bad:
        ratio = c["t_final"] / c["dt"]
        if (c["t_final"] < c["dt"] or not ratio < 2 ** 31
                or abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio)):
            bad.add("SimConfig.t_final")
        else:
            n = round(ratio)
    for name, allowed in CHOICES.items():
        if not (isinstance(c[name], str) and c[name] in allowed):
            bad.add(f"SimConfig.{name}")
    if not is_int(c["save_every"]) or c["save_every"] < 1:
        bad.add("SimConfig.save_every")
    elif n is not None and n % c["save_every"]:
        bad.add("SimConfig.save_every")
    if c["v_max"] is not None and not finite_number(c["v_max"], 0.0):
        bad.add("SimConfig.v_max")
    ms = c["metric_start"]
    if not finite_number(ms) or ms < 0 or (n is not None and ms >= c["t_final"]):
        bad.add("SimConfig.metric_start")
    if not isinstance(c["remat"], (bool, np.bool_)):
        bad.add("SimConfig.remat")
    return bad


@settings(FUZZ, max_examples=250)
@given(kw=config_kwargs())
def test_sim_config(kw):
    bad = config_errors(kw)
    cfg = agrees(lambda: hj.SimConfig(**kw), bad or {"-"}, not bad)
    again = agrees(lambda: hj.SimConfig().replace(**kw), bad or {"-"}, not bad)
    if cfg is not None:
        assert cfg == again and hash(cfg) == hash(again)
        assert 1 <= cfg.n_steps < 2 ** 31 and cfg.n_steps % cfg.save_every == 0
        assert math.isclose(cfg.n_steps * cfg.dt, cfg.t_final, rel_tol=1e-6)
        assert 0 < cfg.r < 1


def test_sim_config_replace_refuses_unknown_fields():
    with pytest.raises(ValueError, match=r"unknown SimConfig field\(s\): \['step'\]"):
        hj.SimConfig().replace(step=1e-3)

# ---------------------------------------------------------------------------- references


def angle_valid(x, shapes):
    return x is not None and x.shape in shapes and bool(np.all(np.isfinite(cast(x))))


@FUZZ
@given(theta=values(), alpha=st.one_of(st.just(2.0), values()))
def test_setpoint(theta, alpha):
    xs = {"theta": real(theta), "alpha": real(alpha)}
    bad = {f"setpoint {k}" for k, x in xs.items() if not angle_valid(x, [()])}
    ref = agrees(lambda: hj.references.setpoint(theta, alpha), bad or {"-"}, not bad)
    if ref is not None:
        assert ref.angles.shape == (2,) and ref.angles.dtype == F32
        np.testing.assert_array_equal(np.asarray(ref.angles), cast([xs["theta"], xs["alpha"]]))
        assert [np.shape(r) for r in ref(0.3)] == [(2,)] * 3


@FUZZ
@given(field=st.sampled_from(["amplitude", "omega", "phase", "offset"]), value=values())
def test_sinusoid(field, value):
    x = real(value)
    ref = agrees(lambda: hj.references.sinusoid(**{field: value}), f"sinusoid {field}",
                 angle_valid(x, [(), (2,)]))
    if ref is not None:
        got = getattr(ref, field)
        assert got.shape == (2,) and got.dtype == F32
        np.testing.assert_array_equal(np.asarray(got), np.broadcast_to(cast(x), (2,)))


def _flow(t):
    return jnp.stack([t, t]) if t > 0 else jnp.zeros(2)     # Python control flow on a tracer


@pytest.mark.parametrize("fn, valid", [
    (lambda t: jnp.stack([jnp.sin(t), jnp.cos(t)]), True), (lambda t: jnp.zeros(2), True),
    (lambda t: jnp.array([1.0, 2.0]) * t ** 2, True),
    ("abc", False), (None, False), (3.0, False), (jnp.zeros(2), False),
    (lambda t: jnp.stack([t, t, t]), False), (lambda t: t, False), (lambda t: (t, t), False),
    (lambda t: "x", False), (lambda: 0.0, False), (lambda t, u: t, False),
    (lambda t: t.foo, False), (_flow, False), (lambda t: np.asarray(t) * np.ones(2), False),
    (lambda t: jnp.zeros(2, jnp.int32), False), (lambda t: jnp.zeros(2, jnp.complex64), False),
    (lambda t: jnp.stack([t, t]) > 0, False)])
def test_from_function(fn, valid):
    ref = agrees(lambda: hj.references.from_function(fn), "reference function", valid)
    if ref is not None:
        assert [r.shape for r in ref(jnp.asarray(0.5))] == [(2,)] * 3

# ---------------------------------------------------------------------------- disturbances

KEYS = [(jax.random.key(0), True), (jax.random.PRNGKey(0), True),
        (jax.random.split(jax.random.key(0), 3), True),
        (jax.random.split(jax.random.PRNGKey(0), 3), True),
        ("a", False), (None, False), (0, False), (np.zeros(2, np.uint32), True),
        (np.zeros(3, np.uint32), False), (jnp.zeros(2), False), (jnp.zeros(2, jnp.int32), False),
        (True, False), (jax.random.key_data(jax.random.key(0)), True)]


@FUZZ
@given(kind=st.sampled_from(["bounded_random", "smooth_random"]), key=st.sampled_from(KEYS),
       bound=st.one_of(st.just(2.0), values(((), (2,), (3,), (1, 2))), st.sampled_from(JUNK)),
       hold=st.one_of(st.just(0.05), scalars, st.sampled_from(JUNK)))
def test_random_disturbances(kind, key, bound, hold):
    key, key_ok = key
    b = real(bound)
    bound_ok = b is not None and b.shape in ((), (2,)) and bool(
        np.all(np.isfinite(cast(b))) and np.all(cast(b) >= 0))
    bad = ({"disturbance key"} if not key_ok else set()) | (
        {"disturbance bound"} if not bound_ok else set()) | (
        {"disturbance hold"} if not finite_number(hold, 0.0) else set())
    d = agrees(lambda: getattr(hj.disturbances, kind)(key, bound, hold), bad or {"-"}, not bad)
    if d is not None:
        assert d.validate() is d and d.hold == float(hold)
        assert d.bound.shape == (2,) and d.bound.dtype == F32


@FUZZ
@given(vals=st.one_of(values(((0, 2), (10, 2), (10, 3), (10,), (3, 2, 1))),
                      st.sampled_from(JUNK)),
       bound=st.one_of(st.none(), st.sampled_from([1e30, 0.0, -1.0, math.nan, "1", True]),
                       values(((), (2,), (3,)))))
def test_disturbance_from_array(vals, bound):
    v = real(vals)
    ok_v = (v is not None and v.ndim == 2 and v.shape[1] == 2 and v.shape[0] >= 1
            and bool(np.all(np.isfinite(cast(v)))))
    b = None if bound is None else real(bound)
    ok_b = bound is None or (b is not None and b.shape in ((), (2,)) and bool(
        np.all(np.isfinite(cast(b))) and np.all(cast(b) >= 0)))
    bad = set() if ok_v else {"disturbance array"}
    if not ok_b:
        bad.add("disturbance bound")
    elif ok_v and bound is not None and np.any(np.abs(cast(v)) > cast(b)):
        bad.add("disturbance array exceeds its bound")
    d = agrees(lambda: hj.disturbances.from_array(vals, bound), bad or {"-"}, not bad)
    if d is not None:
        assert d.validate() is d and d.values.shape == v.shape and d.bound.shape == (2,)
        assert np.all(np.asarray(d.bound) >= np.abs(np.asarray(d.values)).max(axis=0))
