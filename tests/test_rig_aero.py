"""Tests of the quanser_aero rig: the preset, its rig file, and Aero plant terms in rig files."""
from __future__ import annotations

import math
import pathlib

import pytest

import heli_jax as hj
from heli_jax.model import aero
from heli_jax.model import rig as rg

ROOT = pathlib.Path(__file__).resolve().parents[1]
AERO = rg.RIGS["quanser_aero"]
HEAD = 'name = "my_aero"\nsource = "s"\nunits = "u"\n'


def test_preset_hardware_and_plant():
    assert rg.get_rig("quanser_aero") is AERO
    assert AERO.v_max == (24.0, 24.0)
    assert AERO.encoder_counts == (2048, 4096)
    assert AERO.control_rate == 500.0
    assert AERO.pitch_range is None                     # no source gives one
    assert "tuning.identify_aero" in AERO.source and "orbital-stabilization-quanser-aero" in AERO.source
    plant = AERO.plant()
    assert isinstance(plant, aero.AeroPlant) and plant.n_state == 6
    assert plant.terms == frozenset(AERO.terms)
    assert AERO.model() == plant.rigid_model()
    cfg = AERO.config(hj.SimConfig(dt=1e-3))
    assert (cfg.control, cfg.control_every, cfg.v_max, cfg.pitch_range) == \
        ("sampled", 2, (24.0, 24.0), None)
    assert cfg.encoder_step == (2 * math.pi / 2048, 2 * math.pi / 4096)
    # An eq. (1) rig keeps its PlantParams as plant and model.
    q = rg.RIGS["quanser_2dof"]
    assert q.terms == () and q.plant() is q.params and q.model() is q.params


def test_preset_is_the_rig_file_and_the_fitted_plant():
    """The preset's values are those of rigs/quanser_aero.toml and of the fit's plant file."""
    assert rg.load_rig(ROOT / "rigs" / "quanser_aero.toml") == AERO
    fitted = aero.load(ROOT / "results" / "rig" / "quanser_aero" / "identified_plant.toml")
    assert fitted == AERO.plant()


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_and_load_round_trip(tmp_path, suffix):
    rg.save_rig(AERO, tmp_path / f"a{suffix}")
    assert rg.load_rig(tmp_path / f"a{suffix}") == AERO


def test_base_and_overrides(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "quanser_aero"\n' + HEAD + "[coeffs]\ntau_p = 0.2\n")
    mine = rg.load_rig(path)
    assert mine.coeffs.tau_p == 0.2 and mine.coeffs.k_sin == AERO.coeffs.k_sin
    assert mine.terms == AERO.terms and mine.v_max == AERO.v_max
    # Dropping a term drops its coefficients; the rest are the base's.
    path.write_text('base = "quanser_aero"\n' + HEAD + 'terms = ["gravity"]\n')
    g = rg.load_rig(path)
    assert g.terms == ("gravity",) and g.coeffs.k_cos == AERO.coeffs.k_cos
    assert g.coeffs.tau_p == aero.AeroCoeffs().tau_p
    assert g.plant().n_state == 4


BAD = [
    ('terms = ["gravty"]', r"unknown Aero term\(s\) \['gravty'\]"),
    ('terms = "gravity"', r"terms must be a list of names"),
    ('terms = ["gravity"]\n[coeffs]\ntau_p = 0.1', r"coefficient\(s\) \['tau_p'\] belong to no named term"),
    ('terms = ["lag"]\n[coeffs]\ntau_p = -0.1', r"AeroCoeffs\.tau_p must be > 0"),
    ('terms = ["coulomb"]\n[coeffs]\nc_y = -1', r"AeroCoeffs\.c_y must be >= 0"),
    ('terms = ["lag"]\n[coeffs]\ntau_p = true', r"coeffs\.tau_p must be a finite number, got True"),
    ('terms = ["lag"]\n[coeffs]\ntau_p = nan', r"coeffs\.tau_p must be a finite number"),
    ('terms = ["reaction"]', r"'reaction' needs 'lag'"),
    ('terms = ["lag"]\ncoeffs = 3', r"coeffs must be a table of Aero coefficients, got 3"),
    ('[coeffs]\nk_sin = 1.0', r"coefficient\(s\) \['k_sin'\] belong to no named term"),
    ('termz = ["lag"]', r"unknown field 'termz' \(did you mean 'terms'\?\)"),
]


@pytest.mark.parametrize("body, match", BAD, ids=[b for b, _ in BAD])
def test_bad_aero_terms_give_one_line_errors(tmp_path, body, match):
    path = tmp_path / "my.toml"
    path.write_text(HEAD + body + "\n")
    with pytest.raises(ValueError, match=r"^rig file \S*my\.toml: .*" + match) as e:
        rg.load_rig(path)
    assert "\n" not in str(e.value)


def test_constructor_checks_terms():
    with pytest.raises(ValueError, match=r"^Rig: AeroPlant term 'reaction' needs 'lag'"):
        rg.Rig(name="x", source="s", units="u", terms=("reaction",))
    with pytest.raises(ValueError, match=r"^Rig\.coeffs are set but no Aero term is named"):
        rg.Rig(name="x", source="s", units="u", coeffs=aero.AeroCoeffs(k_sin=1.0))
    r = rg.Rig(name="x", source="s", units="u", terms=["lag", "gravity"],
               coeffs=aero.AeroCoeffs(k_sin=1))
    assert r.terms == ("gravity", "lag") and type(r.coeffs.k_sin) is float
    assert hash(r) == hash(rg.Rig(name="x", source="s", units="u", terms=("gravity", "lag"),
                                  coeffs=aero.AeroCoeffs(k_sin=1.0)))
