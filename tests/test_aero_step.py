"""The Aero's step: the aero-step case, the tuner on the quanser_aero rig, and the comparison
of experiments.rig.aero (measured rows only with the published logs, else skipped)."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import metrics as hm
from heli_jax.evaluation import scenarios
from heli_jax.identify import aero_data
from heli_jax.model.rigid import RigidVectorField, designable
from tuning import optimize, options
from tuning import problem as tp
from tuning.samples import sample_batch, start_state

from experiments.rig import aero as ex

AERO = hj.get_rig("quanser_aero")
RIGS_DIR = pathlib.Path(__file__).resolve().parents[1] / "rigs"
DATA = aero_data.find()


def test_the_aero_step_case():
    sc = scenarios.get("aero-step")
    assert sc.rig and sc.kind == "setpoint" and sc.ref_args == (0.524, 0.785)
    assert sc.x0 == (0.0, 0.0, 0.0, 0.0) and 10.0 <= sc.horizon <= 15.0
    assert sc.design_pitch == 0.524
    assert all(lo <= v <= hi for lo, v, hi in zip(sc.ic_low, sc.x0, sc.ic_high))
    np.testing.assert_allclose(np.asarray(sc.reference()(3.0)[0]), [0.524, 0.785], rtol=1e-6)
    same = lambda a, b: all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))
    assert same(sc.start(), hj.make_gains(T=0.6, kappa=2.0, l=10.0, D=0.5))
    assert sc.start_label == "hand gains"
    assert same(scenarios.get("tracking").start(), hj.paper_gains())
    # The 2-DOF Helicopter's rig cases stay what its rig study runs.
    assert "aero-step" in scenarios.CASES and "aero-step" not in scenarios.RIG_CASES
    assert options.AERO_CASES == scenarios.AERO_CASES


def test_tuner_options_on_the_aero():
    o = optimize.resolve_options(["--rig", "quanser_aero"])
    assert o.case == "aero-step" and o.rig_spec is AERO
    f = optimize.resolve_options(["--rig-file", str(RIGS_DIR / "quanser_aero.toml")])
    assert f.case == "aero-step" and f.rig_spec == AERO
    assert optimize.resolve_options(["--rig-file", str(RIGS_DIR / "quanser_2dof.toml")]).case == \
        "rig-tracking"
    assert o.out_dir == "results/rig/quanser_aero/aero-step"
    assert o.eval_horizon == scenarios.get("aero-step").horizon
    assert o.dist_bound == scenarios.get("aero-step").dist_bound
    for k, v in options.AERO_DEFAULTS.items():
        assert getattr(o, k) == v
    with pytest.raises(options.UsageError, match="has its own"):
        optimize.resolve_options(["--rig", "quanser_aero", "--coulomb", "aero"])


def test_robust_samples_perturb_the_identified_aero_in_its_own_terms():
    """--param-spread / --lag-range on the Aero: every identified quantity times its own
    factor in 1 +- s, the lags drawn in the range, the terms kept, the rigid model in the law,
    the rotors at rest; sample j is the same in any batch (drawn from its own key)."""
    import jax
    from heli_jax.model.aero import FITTED_BASE, fitted_coeffs
    from tuning import samples
    o = optimize.resolve_options(["--rig", "quanser_aero", "--param-spread", "0.2",
                                  "--lag-range", "0.1,0.25"])
    problem = tp.Problem.from_options(o)
    assert problem.lag_bounds == (0.1, 0.25) and not samples.hold_rotors(problem)
    n, nominal = 64, AERO.plant()
    b = sample_batch(jax.random.key(1), n, problem)
    assert b.params.terms == nominal.terms
    names = [(b.params.base, nominal.base, k) for k in FITTED_BASE] + \
        [(b.params.coeffs, nominal.coeffs, k) for k in fitted_coeffs(nominal.terms)]
    assert len(names) == 6 + 10
    for got, nom, k in names:
        f = np.asarray(getattr(got, k)) / float(getattr(nom, k)) if float(getattr(nom, k)) \
            else np.ones(n)                                   # D_y = 0 in the fit
        assert f.shape == (n,) and np.all(np.abs(f - 1) <= 0.2 + 1e-6), k
        assert float(getattr(nom, k)) == 0 or np.std(f) > 0.05, k
    for k in ("tau_p", "tau_y"):
        v = np.asarray(getattr(b.params.coeffs, k))
        assert np.all((v >= 0.1) & (v <= 0.25)) and np.ptp(v) > 0.1
    same = lambda v, nom: np.testing.assert_array_equal(np.asarray(v), np.asarray(
        nom, np.asarray(v).dtype))
    for k in ("J_p", "J_y", "m", "l_cm", "g"):
        same(getattr(b.params.base, k), getattr(nominal.base, k))
    same(b.params.coeffs.eps, nominal.coeffs.eps)
    small = sample_batch(jax.random.key(1), 3, problem)
    np.testing.assert_array_equal(np.asarray(small.params.base.K_pp),
                                  np.asarray(b.params.base.K_pp)[:3])
    plant_, model = samples.plants(b, problem)
    assert plant_ is b.params and model == AERO.model()
    x = np.asarray(start_state(b.x0, b.params, samples.hold_rotors(problem)))
    assert x.shape == (n, 6) and np.all(x[:, 4:] == 0)


def test_samples_carry_the_rotor_states_and_the_rigid_model():
    problem = tp.Problem(case="aero-step", rig=AERO, horizon=0.1, eval_horizon=0.1)
    import jax
    b = sample_batch(jax.random.key(0), 3, problem)
    assert b.x0.shape == (3, 4)
    x = np.asarray(start_state(b.x0, AERO.plant()))
    assert x.shape == (3, 6) and np.all(x[:, 4:] == 0.0) and np.all(x[:, :4] == b.x0)
    assert start_state(b.x0, AERO.params) is b.x0
    sc = problem.scenario
    assert np.all((np.asarray(b.x0[:, :4]) >= np.asarray(sc.ic_low) - 1e-7)
                  & (np.asarray(b.x0[:, :4]) <= np.asarray(sc.ic_high) + 1e-7))
    m = tp.batch_metrics(hj.paper_gains(), b, problem, problem.eval_config)
    assert np.all(np.isfinite(np.asarray(m.ise)))


def test_lqr_i_is_designed_on_the_rigid_model_about_the_target():
    problem = tp.Problem(case="aero-step", rig=AERO)
    law = tp.lab_controller(problem)
    want = hj.lqr_i.lqr_i(RigidVectorField(AERO.model()), theta=0.524)
    np.testing.assert_array_equal(np.asarray(law.K), np.asarray(want.K))
    assert designable(AERO.params) is AERO.params          # eq. (1): its own vector field
    # The wrapper's vector field is eq. (4) of the model: the plant's with no other term.
    rigid = hj.model.aero.AeroPlant(AERO.params, AERO.coeffs, AERO.model().terms)
    x, V, d = np.array([0.3, 0.1, 0.2, -0.1]), np.array([5.0, 3.0]), np.array([0.01, 0.0])
    np.testing.assert_allclose(np.asarray(RigidVectorField(AERO.model()).vector_field(x, V, d)),
                               np.asarray(rigid.vector_field(x, V, d)), rtol=1e-6)


def test_metrics_of_a_known_signal():
    t = np.arange(0.0, 4.0 + 1e-9, 0.002)
    e = np.stack([np.where(t < 1.0, 0.1, 0.0), np.zeros_like(t)], axis=1)
    V = np.stack([np.where(np.arange(t.size) % 2, 1.0, -1.0), np.full(t.size, 3.0)], axis=1)
    r = ex.metrics(t, e, V, e[:, 0])
    assert r["settling_time"][0] == pytest.approx(1.0, abs=0.003) and r["settling_time"][1] == 0.0
    assert r["holds"] and r["ise"] == pytest.approx(0.01, rel=0.01)
    assert r["rms_voltage"] == pytest.approx([1.0, 3.0])
    assert r["chattering"][0] == pytest.approx(1000.0, rel=0.01)   # 2 V every 2 ms
    assert r["chattering"][1] == 0.0
    late = ex.metrics(t, e[::-1], V, e[:, 0])
    assert late["settling_time"][0] == math.inf and not late["holds"]


def test_the_comparison_command_on_a_short_horizon(tmp_path, capsys):
    code = ex.cli(["--out", str(tmp_path), "--t-final", "2.5", "--no-plots", "--no-data"])
    assert code == 0
    res = json.loads((tmp_path / "comparison.json").read_text())
    assert set(res["rows"]) == {"hand", "lqr_i"}                 # no tuned gains there
    assert any("no tuned gains" in n for n in res["notes"])
    assert any("measured rows left out" in n for n in res["notes"])
    assert all(r["kind"] == "simulated" for r in res["rows"].values())
    assert "| hand TSC + NSO | simulated |" in capsys.readouterr().out
    assert (tmp_path / "comparison.md").is_file()
    assert ex.cli(["--rig", "paper", "--out", str(tmp_path / "p")]) == 2
    # The 2-DOF rig study and the eq. (1) identification refuse a rig with Aero terms.
    from experiments.rig import study
    assert study.cli(["--rig", "quanser_aero", "--out", str(tmp_path / "s")]) == 2
    assert "Aero plant terms" in capsys.readouterr().err
    from tuning import identify
    log = tmp_path / "log.csv"
    hj.io.write_csv(log, [{"t": 0.002 * i, "V_p": 0.0, "V_y": 0.0, "theta": 0.0, "alpha": 0.0}
                          for i in range(20)], ["t", "V_p", "V_y", "theta", "alpha"])
    assert identify.main(["--data", str(log), "--rig", "quanser_aero",
                          "--out", str(tmp_path / "i")]) == 2
    assert "tuning.identify_aero" in capsys.readouterr().err


@pytest.mark.skipif(DATA is None, reason=aero_data.where_to_get())
def test_measured_rows_from_the_logs():
    for run in ex.LOGGED:
        (t, e, V, theta), step = ex.measured(DATA, run, AERO.v_max, 3.0)
        assert step["at_s"] == 5.0
        np.testing.assert_allclose(step["to"], [math.pi / 6, math.pi / 4])
        assert t[0] == 0.0 and t[-1] == pytest.approx(3.0) and e.shape == V.shape == (t.size, 2)
        assert np.max(np.abs(V)) <= 24.0
        np.testing.assert_allclose(e[0], -np.asarray(step["to"]), atol=0.01)  # from rest at 0
        r = ex.metrics(t, e, V, theta)
        assert r["ise"] == pytest.approx(float(np.sum(hm.ise(t, e))))
