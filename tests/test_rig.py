"""Tests of heli_jax.model.rig: the presets, rig files (TOML and JSON) and the SimConfig a rig gives."""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.model import rig as rg

ROOT = pathlib.Path(__file__).resolve().parents[1]
QUANSER = rg.RIGS["quanser_2dof"]
PAPER = rg.RIGS["paper"]


# A rig with awkward strings and floats: quotes, backslashes, a line break, a tab,
# non-ASCII, DEL; floats that only repr writes back exactly.
ODD = rg.Rig(name="odd-rig.v2", source='a "quoted" \\ path\nsecond line\tand µ°\x7f',
             units="volts ✓", params=hj.PlantParams(J_p=0.1 + 0.2, l_cm=1e-300, K_yp=-0.0),
             v_max=(1e-5, 12.5), encoder_counts=(rg.MIN_ENCODER_COUNTS, 2 ** 40),
             pitch_range=(-math.pi, 0.1),
             control_rate=333.0)


def test_presets_and_get_rig():
    assert set(rg.RIGS) == {"paper", "quanser_2dof", "quanser_aero"}
    assert rg.get_rig("paper") is PAPER and rg.get_rig("quanser_2dof") is QUANSER
    assert PAPER.params == hj.PlantParams()
    assert (PAPER.v_max, PAPER.encoder_counts, PAPER.pitch_range, PAPER.control_rate) == (None,) * 4
    assert QUANSER.v_max == (24.0, 15.0)
    assert QUANSER.encoder_counts == (4096, 8192)
    assert QUANSER.pitch_range == (-0.70, 0.70)
    assert QUANSER.control_rate == 1000.0
    assert QUANSER.params == hj.PlantParams(J_p=0.0384, J_y=0.0432, l_cm=0.186, m=1.3872,
                                            D_p=0.800, D_y=0.318, K_pp=0.204, K_py=0.0068,
                                            K_yp=0.0219, K_yy=0.072)
    assert "MOTOR volt" in QUANSER.units and "4.8" in QUANSER.units   # the convention, stated
    with pytest.raises(ValueError, match=r"^unknown rig 'trms'; choose from paper, quanser_2dof, quanser_aero$"):
        rg.get_rig("trms")
    assert hj.get_rig is rg.get_rig and hj.Rig is rg.Rig


def test_rigs_are_hashable_and_normalised():
    r = rg.Rig(name="x", source="s", units="u", v_max=[24, 15], encoder_counts=[100, 200],
               pitch_range=[-1, 1], control_rate=500)
    assert r.v_max == (24.0, 15.0) and isinstance(r.v_max[0], float)
    assert r.encoder_counts == (100, 200) and r.pitch_range == (-1.0, 1.0)
    assert r.control_rate == 500.0 and isinstance(r.control_rate, float)
    assert {r: 1, QUANSER: 2, PAPER: 3}[r] == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.v_max = None
    scalars = hj.PlantParams(J_p=np.float32(0.0384), m=jnp.asarray(1.5), K_pp=np.array(0.2))
    p = rg.Rig(name="x", source="s", units="u", params=scalars).params
    assert all(type(v) is float for v in p) and p.m == 1.5 and p.K_pp == 0.2


@pytest.mark.parametrize("kwargs, field", [
    (dict(v_max=(24.0,)), r"Rig\.v_max must be a pair"),
    (dict(encoder_counts=(4096.5, 8192)), r"Rig\.encoder_counts must be a pair"),
    (dict(pitch_range=(1.0, -1.0)), r"Rig\.pitch_range must be a pair"),
    (dict(control_rate=float("nan")), r"Rig\.control_rate must be a number"),
    (dict(name="a b"), r"Rig\.name must be"),
    (dict(params=hj.PlantParams(J_p=np.array([0.1, 0.2]))), r"Rig\.params\.J_p .*not a batch"),
    (dict(params=hj.PlantParams(J_y=True)), r"Rig\.params\.J_y must be a finite number"),
    (dict(params=hj.PlantParams(g=float("inf"))), r"Rig\.params\.g must be a finite number"),
    (dict(params=hj.PlantParams(m=-1.0)), r"Rig\.params: PlantParams\.m must be > 0"),
    (dict(params={"J_p": 1.0}), r"Rig\.params must be a PlantParams"),
])
def test_constructor_refuses_bad_fields(kwargs, field):
    base = dict(name="x", source="s", units="u")
    with pytest.raises(ValueError, match="^" + field):
        rg.Rig(**{**base, **kwargs})


def test_encoder_step():
    assert QUANSER.encoder_step == (2 * math.pi / 4096, 2 * math.pi / 8192)
    assert QUANSER.encoder_step[0] == pytest.approx(1.534e-3, rel=1e-3)  # rigs.md's 1.53 mrad
    assert PAPER.encoder_step is None


def test_config_fields():
    c = QUANSER.config()
    assert c.v_max == (24.0, 15.0) and c.v_limits == (24.0, 15.0)
    assert c.control == "sampled" and c.control_every == 1 and c.control_period == 1e-3
    assert c.encoder_step == (2 * math.pi / 4096, 2 * math.pi / 8192)
    assert c.pitch_range == (-0.7, 0.7)
    fine = QUANSER.config(hj.SimConfig(dt=5e-4, t_final=2.0, save_every=4))
    assert fine.control_every == 2 and fine.control_period == pytest.approx(1e-3)
    assert (fine.dt, fine.t_final, fine.save_every) == (5e-4, 2.0, 4)   # the rest is base's
    off = QUANSER.config(encoders=False)
    assert off.encoder_step is None and off.control == "sampled" and off.v_max == (24.0, 15.0)
    hash(c)


def test_paper_config_is_the_base_unchanged():
    base = hj.SimConfig(t_final=2.0, save_every=10, control="zoh", v_max=30.0)
    assert PAPER.config(base) is base
    assert PAPER.config(base, encoders=False) is base
    assert PAPER.config() == hj.SimConfig()


def test_config_encoders_without_a_rate_read_every_step():
    r = dataclasses.replace(QUANSER, control_rate=None)
    c = r.config(hj.SimConfig(t_final=1.0))
    assert (c.control, c.control_every, c.encoder_step) == ("sampled", 1, QUANSER.encoder_step)
    assert r.config(hj.SimConfig(), encoders=False).control == "continuous"


@pytest.mark.parametrize("dt, t_final, match", [
    (3e-4, 0.3, r"the control period 1/1000 Hz is not a whole number of steps dt=0.0003"),
    (2e-3, 1.0, r"the control period 1/1000 Hz is not a whole number of steps dt=0.002"),
    (5e-4, 0.0125, r"SimConfig\.control_every=2 must divide the number of steps 25"),
])
def test_config_refuses_a_period_off_the_grid(dt, t_final, match):
    with pytest.raises(ValueError, match=r"^rig quanser_2dof: " + match) as e:
        QUANSER.config(hj.SimConfig(dt=dt, t_final=t_final))
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("rig", [PAPER, QUANSER, ODD], ids=["paper", "quanser", "odd"])
def test_dict_round_trip(rig):
    d = rig.to_dict()
    assert json.loads(json.dumps(d)) == d                   # plain JSON values
    assert rg.Rig.from_dict(d) == rig
    assert rg.Rig.from_dict(json.loads(json.dumps(d))) == rig


@pytest.mark.parametrize("suffix", [".toml", ".json"])
@pytest.mark.parametrize("rig", [PAPER, QUANSER, ODD], ids=["paper", "quanser", "odd"])
def test_file_round_trip(tmp_path, rig, suffix):
    path = tmp_path / f"r{suffix}"
    rg.save_rig(rig, path)
    back = rg.load_rig(path)
    assert back == rig
    for a, b in zip(back.params, rig.params):        # bit-identical, signed zero included
        assert math.copysign(1, a) == math.copysign(1, b) and a == b
    rg.save_rig(back, path)
    assert rg.load_rig(str(path)) == rig
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left


def test_toml_file_is_flat_and_skips_absent_hardware(tmp_path):
    rg.save_rig(PAPER, tmp_path / "p.toml")
    text = (tmp_path / "p.toml").read_text()
    assert "v_max" not in text and "control_rate" not in text and "[params]" in text
    rg.save_rig(QUANSER, tmp_path / "q.toml")
    assert "v_max = [24.0, 15.0]\n" in (tmp_path / "q.toml").read_text()


def test_the_quanser_file_equals_the_preset():
    assert rg.load_rig(ROOT / "rigs" / "quanser_2dof.toml") == QUANSER


def test_base_supplies_what_the_file_leaves_out(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "quanser_2dof"\nname = "mine"\nsource = "id"\nunits = "motor V"\n'
                    'control_rate = 500\n[params]\nl_cm = 0.016\n')
    r = rg.load_rig(path)
    assert r.params == QUANSER.params._replace(l_cm=0.016)
    assert (r.v_max, r.encoder_counts, r.pitch_range) == (QUANSER.v_max, QUANSER.encoder_counts,
                                                          QUANSER.pitch_range)
    assert r.control_rate == 500.0 and r.config().control_every == 2
    path.write_text('name = "mine"\nsource = "s"\nunits = "u"\n[params]\nm = 2\n')
    r = rg.load_rig(path)                               # base "paper": Table 1, no hardware
    assert r.params == hj.PlantParams(m=2.0) and r.v_max is None and r.config() == hj.SimConfig()
    d = dict(QUANSER.to_dict(), base="quanser_2dof", name="no_stops", pitch_range=None)
    assert rg.Rig.from_dict(d).pitch_range is None     # JSON null: absent


HEAD = 'name = "my_rig"\nsource = "s"\nunits = "u"\n'
BAD_TOML = [
    ("v_max = [24]", r"v_max must be a pair of numbers > 0 \[V\], got \[24\]$"),
    ("v_max = [24, 0]", r"v_max must be a pair of numbers > 0"),
    ("v_max = [24, -15]", r"v_max must be a pair"),
    ("v_max = [true, 15]", r"v_max must be a pair"),
    ("v_max = [nan, 15]", r"v_max must be a pair"),
    ("v_max = [24, inf]", r"v_max must be a pair"),
    ('v_max = "24"', r"v_max must be a pair"),
    ("v_max = 24", r"v_max must be a pair"),
    ("encoder_counts = [4096.0, 8192]", r"encoder_counts must be a pair of integers > 0"),
    ("encoder_counts = [0, 8192]", r"encoder_counts must be a pair of integers > 0"),
    ("encoder_counts = [1, 1]", r"encoder_counts must be at least 64 counts/rev on each axis"),
    ("encoder_counts = [4096, 8192, 1]", r"encoder_counts must be a pair"),
    ("pitch_range = [0.7, -0.7]", r"pitch_range must be a pair of numbers \(low, high\) with low < high"),
    ("pitch_range = [0.7, 0.7]", r"pitch_range must be a pair"),
    ("pitch_range = [-inf, 0.7]", r"pitch_range must be a pair"),
    ("control_rate = 0", r"control_rate must be a number > 0 \[Hz\], got 0$"),
    ("control_rate = -1000.0", r"control_rate must be a number > 0"),
    ("control_rate = true", r"control_rate must be a number > 0"),
    ("control_rate = nan", r"control_rate must be a number > 0"),
    ("control_rate = inf", r"control_rate must be a number > 0"),
    ("control_rate = [1000]", r"control_rate must be a number > 0"),
    ('base = "trms"', r"base must be one of 'paper', 'quanser_2dof', 'quanser_aero', got 'trms'"),
    ("v_maxx = [24, 15]", r"unknown field 'v_maxx' \(did you mean 'v_max'\?\)"),
    ("[params]\nJ_p = -0.1", r"params: PlantParams\.J_p must be > 0"),
    ("[params]\nD_y = -1", r"params: PlantParams\.D_y must be >= 0"),
    ("[params]\nJ_p = true", r"params\.J_p must be a finite number, got True"),
    ("[params]\nl_cm = nan", r"params\.l_cm must be a finite number"),
    ('[params]\nm = "1.4"', r"params\.m must be a finite number"),
    ("[params]\nK_ppp = 0.1", r"unknown field params\.K_ppp \(did you mean 'K_pp'\?\)"),
    ("[params]\nK_pp = 1\nK_py = 1\nK_yp = 1\nK_yy = 1", r"params: PlantParams input matrix .* singular"),
    ("params = 3", r"params must be a table of PlantParams fields, got 3"),
    ("v_max = [24, 15]\nv_max = [24, 15]", r"cannot parse .*(overwrite|twice)"),
    ("v-max = [24, 15]\nv_max = [24, 15]", r"gives 'v_max' twice"),
]


@pytest.mark.parametrize("body, match", BAD_TOML, ids=[b for b, _ in BAD_TOML])
def test_bad_toml_files_give_one_line_errors(tmp_path, body, match):
    path = tmp_path / "my.toml"
    path.write_text(HEAD + body + "\n")
    with pytest.raises(ValueError, match=r"^rig file \S*my\.toml: .*" + match) as e:
        rg.load_rig(path)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("head, match", [
    ('source = "s"\nunits = "u"\n', r"name is required"),
    ('name = "my_rig"\nunits = "u"\n', r"source is required"),
    ('name = ""\nsource = "s"\nunits = "u"\n', r"name must be a non-empty string"),
    ('name = "my/rig"\nsource = "s"\nunits = "u"\n', r"name must be a non-empty string"),
    ('name = "my_rig"\nsource = " "\nunits = "u"\n', r"source must be a non-empty string"),
    ('name = "my_rig"\nsource = "s"\nunits = 3\n', r"units must be a non-empty string, got 3"),
])
def test_bad_required_fields(tmp_path, head, match):
    path = tmp_path / "my.toml"
    path.write_text(head)
    with pytest.raises(ValueError, match=r"^rig file \S*my\.toml: " + match):
        rg.load_rig(path)


BAD_JSON = [
    ('"v_max": [24, 15], "v_max": [24, 15]', r"gives 'v_max' more than once"),
    ('"params": {"m": 1, "m": 2}', r"gives 'm' more than once"),
    ('"control_rate": NaN', r"control_rate must be a number > 0, got nan|control_rate must"),
    ('"control_rate": 1e400', r"control_rate must be a number > 0"),
    ('"v_max": [1' + "0" * 400 + ', 15]', r"v_max must be a pair of numbers > 0"),
    ('"encoder_counts": [4096, 8192.0]', r"encoder_counts must be a pair of integers"),
    ('"pitch_range": {"low": -1, "high": 1}', r"pitch_range must be a pair"),
    ('"params": [1, 2]', r"params must be a table"),
    ('"params": {"g": null}', r"params\.g must be a finite number, got None"),
]


@pytest.mark.parametrize("body, match", BAD_JSON, ids=[b[:30] for b, _ in BAD_JSON])
def test_bad_json_files_give_one_line_errors(tmp_path, body, match):
    path = tmp_path / "my.json"
    path.write_text('{"name": "my_rig", "source": "s", "units": "u", ' + body + "}")
    with pytest.raises(ValueError, match=r"^rig file \S*my\.json: .*(" + match + ")") as e:
        rg.load_rig(path)
    assert "\n" not in str(e.value)


def test_bad_paths(tmp_path):
    with pytest.raises(ValueError, match=r"^rig file not found: \S*nope\.toml$"):
        rg.load_rig(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match=r"must end in \.toml or \.json, got '\.yaml'"):
        rg.load_rig(tmp_path / "r.yaml")
    with pytest.raises(ValueError, match=r"must end in \.toml or \.json"):
        rg.save_rig(QUANSER, tmp_path / "r.txt")
    with pytest.raises(ValueError, match=r"save_rig needs a Rig"):
        rg.save_rig(QUANSER.to_dict(), tmp_path / "r.toml")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"^rig file \S*list\.json: .*table"):
        rg.load_rig(tmp_path / "list.json")
    with pytest.raises(ValueError, match=r"^rig: must be a table of rig fields"):
        rg.Rig.from_dict([("name", "x")])


def test_quanser_holds_level_within_its_limits():
    """Gravity at theta = 0 is m g l_cm = 2.53 N m: about 12.4 V on the pitch motor alone."""
    p = QUANSER.params
    assert p.m * p.g * p.l_cm / p.K_pp == pytest.approx(12.4, abs=0.05)
    # With the cross-couplings, the voltages that make both accelerations zero at rest:
    det = p.K_pp * p.K_yy - p.K_py * p.K_yp
    tau = p.m * p.g * p.l_cm
    V = np.array([p.K_yy * tau / det, -p.K_yp * tau / det])
    with jax.enable_x64(True):
        xdot = hj.plant_vf(jnp.zeros(4), jnp.asarray(V), jnp.zeros(2), p)
    np.testing.assert_allclose(np.asarray(xdot), 0.0, atol=1e-12)
    assert np.all(np.abs(V) < np.array(QUANSER.v_max))       # about (12.5, -3.8) V
    # The paper's Table 1 plant needs over 20 V per rotor for the same (rigs.md: about 23 V).
    q = PAPER.params
    det_q = q.K_pp * q.K_yy - q.K_py * q.K_yp
    tau_q = q.m * q.g * q.l_cm
    assert min(abs(q.K_yy * tau_q / det_q), abs(q.K_yp * tau_q / det_q)) > 20.0
