"""The changed-rig study's pieces: the physics of the changes, the lab law, and a short
synthetic re-identification from one closed-loop log that must beat the nominal plant.

No real log is needed: the law's gains are fixed here (close to those
:func:`heli_jax.identify.lab_laws.fit_law` finds on the published PID log)."""
from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np
import pytest

from heli_jax.identify import aero_fit, changed_rig, lab_laws
from heli_jax.laws.pid import lab_pid
from heli_jax.model import aero
from heli_jax.studies import aero_changed

ROOT = Path(__file__).resolve().parents[1]
with jax.enable_x64(True):    # the fit's precision; a context, so no other test inherits it
    NOMINAL = aero.load(ROOT / "results/rig/quanser_aero/identified_plant.toml")


@pytest.fixture(autouse=True)
def _float64():
    with jax.enable_x64(True):
        yield
PID = dict(K=[[-12.4, -40.7, 42.9, 42.2], [2.9, -31.4, -50.7, -14.8]],
           K_i=[[-16.3, 20.8], [1.8, -23.8]], offset=[14.1, 3.9])


def test_added_mass_is_the_physics_of_a_point_mass():
    m, d = 0.01, 0.15
    p = changed_rig.added_mass(NOMINAL, m, d, theta0=0.0)
    jp, jy = changed_rig.J_P + m * d ** 2, changed_rig.J_Y + m * d ** 2
    assert float(p.base.K_pp) == pytest.approx(float(NOMINAL.base.K_pp) * changed_rig.J_P / jp)
    assert float(p.base.K_yy) == pytest.approx(float(NOMINAL.base.K_yy) * changed_rig.J_Y / jy)
    # Its weight: the torque m g d cos(theta), per unit of the new pitch inertia.
    extra = float(p.coeffs.k_cos) - float(NOMINAL.coeffs.k_cos) * changed_rig.J_P / jp
    assert extra == pytest.approx(m * changed_rig.G * d / jp)
    assert float(p.coeffs.tau_p) == float(NOMINAL.coeffs.tau_p)
    with pytest.raises(ValueError, match="mass > 0"):
        changed_rig.added_mass(NOMINAL, -1.0, d)


def test_added_friction_adds_to_the_yaw_row_only():
    p = changed_rig.added_friction(NOMINAL, 0.0044, 0.0022)
    assert float(p.coeffs.c_y) == pytest.approx(float(NOMINAL.coeffs.c_y) + 0.0044 / 0.022)
    assert float(p.base.D_y) == pytest.approx(float(NOMINAL.base.D_y) + 0.1)
    assert float(p.base.D_p) == float(NOMINAL.base.D_p)
    with pytest.raises(ValueError, match="axis"):
        changed_rig.added_friction(NOMINAL, 0.1, 0.1, axis="roll")


def test_law_fit_recovers_the_gains_of_a_logged_pid():
    rng = np.random.default_rng(0)
    n, dt, k0 = 3000, 0.002, 500
    t = np.arange(n) * dt
    ref = np.where(t[:, None] >= t[k0], [0.5, 0.8], 0.0)
    y = np.cumsum(rng.normal(0, 1e-3, (n, 2)), 0)
    rates = rng.normal(0, 0.1, (n, 2))
    e = y - ref
    xi = np.concatenate([np.zeros((1, 2)), np.cumsum(np.where(t[:, None] >= t[k0], e, 0), 0)[:-1]
                         * dt])
    K, K_i, c = np.array(PID["K"]), np.array(PID["K_i"]), np.array(PID["offset"])
    z = np.column_stack([e[:, 0], rates[:, 0], e[:, 1], rates[:, 1]])
    V = c + z @ K.T + xi @ K_i.T
    fit = lab_laws.fit_law({"t": t, "y": y, "rates": rates, "V": V, "ref": ref}, integral=True)
    np.testing.assert_allclose(fit.K, K, atol=1e-8)
    np.testing.assert_allclose(fit.K_i, K_i, atol=1e-8)
    np.testing.assert_allclose(fit.offset, c, atol=1e-8)
    assert fit.t_on == pytest.approx(1.0) and np.all(fit.r2 > 1 - 1e-12)


@pytest.mark.slow
def test_reidentified_changed_rig_beats_the_nominal_on_held_out_data():
    """An added mass, 8-s logs from a step at 1 s, 1-s windows: re-identified from the PID
    log alone, starting from the nominal plant, the gravity torque where the beam
    holds comes back, and the PD log (held out) is predicted better than by the
    nominal plant."""
    truth = changed_rig.added_mass(NOMINAL, 0.010, 0.15)
    laws = {"pid": lab_pid(t_on=1.0, **PID),
            "pd": lab_pid(PID["K"], None, PID["offset"], t_on=1.0)}
    out = aero_changed.run_condition(NOMINAL, truth, laws, jax.random.key(0), t_final=8.0,
                                     window=1.0, max_nfev=(8, 12), horizons=(1.0,),
                                     prior=aero_fit.DEFAULT_PRIOR, scale_rotors=True,
                                     train=("pid",), compare=("reidentified", "nominal"))
    (split,) = out["splits"]
    reid = split["fits"]["reidentified"]["pd"]["1"]
    nominal = split["fits"]["nominal"]["pd"]["1"]
    assert reid[0] > nominal[0] + 20 and reid[1] > nominal[1] - 1.0

    def gravity(v, th=aero_changed.REFERENCE[0]):   # the pitch torque the rotors hold
        return v["k_sin"] * math.sin(th) + v["k_cos"] * math.cos(th) - v["o_p"]
    g_nom, g_true = gravity(aero_fit.values_of(NOMINAL)), gravity(aero_fit.values_of(truth))
    share = (gravity(split["values"]) - g_nom) / (g_true - g_nom)
    assert 0.5 < share < 1.5


def test_a_csv_log_is_a_run_of_the_fit(tmp_path):
    """``tuning.identify_aero --data LOG.csv`` reads the study's logs: the run is the same
    as the one the study fits."""
    from heli_jax.identify.logs import write_log
    t = np.arange(200) * 0.002
    log = {"t": t, "V": np.column_stack([np.sin(t), np.cos(t)]),
           "y": np.column_stack([0.1 * t, 0.2 * t ** 2])}
    write_log(tmp_path / "a.csv", log["t"], log["V"], log["y"])
    (run,) = aero_fit.load_runs([str(tmp_path / "a.csv")]).values()
    ref = changed_rig.run_of("a", log)
    np.testing.assert_array_equal(run.y, ref.y)
    np.testing.assert_array_equal(run.V, ref.V)
    np.testing.assert_allclose(run.rates, ref.rates, atol=1e-12)
    with pytest.raises(FileNotFoundError, match="neither a log"):
        aero_fit.load_runs([str(tmp_path / "missing.csv")])
