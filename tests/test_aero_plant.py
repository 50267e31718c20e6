"""The Aero plant family (heli_jax.model.aero): with no term it is eq. (1) bit for bit; each
term against a NumPy implementation written here from the module's equations; it runs under
the TSC and the NSO on its rigid model, in simulate and simulate_batch, and differentiates."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.model import aero
from heli_jax.model.aero import TERMS, AeroCoeffs, AeroPlant

COEFFS = dict(k_sin=0.09, k_cos=-0.02, o_p=0.004, o_y=-0.003, c_p=0.002, c_y=0.003,
              s_p=0.001, s_y=0.004, v_s=0.05, eps=0.01, tau_p=0.17, tau_y=0.12,
              r_pp=0.003, r_py=-0.002, r_yp=0.0025, r_yy=-0.0015, beta_p=0.02, beta_y=-0.01)


def numpy_vf(x, V, d, p, k, terms):
    """The module docstring's equations, one sample, written out in NumPy."""
    th, thd, al, ald = x[:4]
    ml2 = p.m * p.l_cm ** 2
    a1, b1 = p.J_p + ml2, p.J_y + ml2 * np.cos(th) ** 2
    if "lag" in terms:
        w = np.array(x[4:6], float)
        wd = (np.asarray(V) - w) / np.array([k["tau_p"], k["tau_y"]])
    else:
        w, wd = np.asarray(V, float), np.zeros(2)
    if "thrust_map" in terms:
        w = w + np.array([k["beta_p"], k["beta_y"]]) * w * np.abs(w)
    tilt = np.cos(th) if "tilt" in terms else 1.0
    tau_p = (-p.m * p.g * p.l_cm * np.cos(th) - p.D_p * thd
             - ml2 * ald ** 2 * np.sin(th) * np.cos(th) + p.K_pp * w[0] + p.K_py * w[1])
    tau_y = (-p.D_y * ald + 2 * ml2 * ald * thd * np.sin(th) * np.cos(th)
             + tilt * (p.K_yp * w[0] + p.K_yy * w[1]))
    if "gravity" in terms:
        tau_p += -k["k_sin"] * np.sin(th) - k["k_cos"] * np.cos(th)
    if "offsets" in terms:
        tau_p, tau_y = tau_p + k["o_p"], tau_y + k["o_y"]
    for axis, v in ((0, thd), (1, ald)):
        level = 0.0
        if "coulomb" in terms:
            level += (k["c_p"], k["c_y"])[axis]
        if "stribeck" in terms:
            level += (k["s_p"], k["s_y"])[axis] * np.exp(-(v / k["v_s"]) ** 2)
        friction = level * np.tanh(v / k["eps"])
        if axis == 0:
            tau_p -= friction
        else:
            tau_y -= friction
    if "reaction" in terms:
        tau_p += k["r_pp"] * wd[0] + k["r_py"] * wd[1]
        tau_y += k["r_yp"] * wd[0] + k["r_yy"] * wd[1]
    out = [thd, tau_p / a1 + d[0], ald, tau_y / b1 + d[1]]
    return np.array(out + (list(wd) if "lag" in terms else []))


def _samples(n_state, n=7, seed=0):
    rng = np.random.default_rng(seed)
    scale = np.array([0.8, 2.0, 3.0, 2.0, 10, 10][:n_state])[:, None]
    x = rng.uniform(-1.0, 1.0, (n_state, n)) * scale
    x[1, 0] = x[3, 0] = 0.003                 # inside the friction's smoothing band
    V = rng.uniform(-20, 20, (2, n))
    d = rng.normal(0, 0.3, (2, n))
    return x, V, d


def test_no_terms_is_eq1_bit_for_bit():
    for dtype in (np.float32, np.float64):
        with jax.enable_x64(dtype == np.float64):
            x, V, d = (jnp.asarray(a, dtype) for a in _samples(4))
            p = hj.PlantParams()
            plant = AeroPlant(p)
            assert plant.n_state == 4
            np.testing.assert_array_equal(np.asarray(plant.vector_field(x, V, d)),
                                          np.asarray(p.vector_field(x, V, d)))
            # Coefficients of terms not named change nothing.
            other = AeroPlant(p, AeroCoeffs(**COEFFS))
            np.testing.assert_array_equal(np.asarray(other.vector_field(x, V, d)),
                                          np.asarray(p.vector_field(x, V, d)))
            m, mp = plant.rigid_model(), p
            f, g = m.drift(x), mp.drift(x)
            for a, b in zip(f, g):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            np.testing.assert_array_equal(np.asarray(m.solve_voltages(f[0], f[1], f[2])),
                                          np.asarray(mp.solve_voltages(g[0], g[1], g[2])))


@pytest.mark.parametrize("terms", [(t,) for t in TERMS if t != "reaction"]
                         + [("lag", "reaction"), TERMS])
def test_each_term_matches_numpy(terms):
    with jax.enable_x64(True):
        plant = AeroPlant.create(terms, base=hj.get_rig("quanser_2dof").params, **COEFFS)
        x, V, d = _samples(plant.n_state)
        got = np.asarray(plant.vector_field(jnp.asarray(x), jnp.asarray(V), jnp.asarray(d)))
        want = np.stack([numpy_vf(x[:, i], V[:, i], d[:, i], plant.base, COEFFS, set(terms))
                         for i in range(x.shape[1])], 1)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_rigid_model_inverts_what_it_predicts_and_drops_the_rest():
    with jax.enable_x64(True):
        plant = AeroPlant.create(TERMS, base=hj.get_rig("quanser_2dof").params, **COEFFS)
        model = plant.rigid_model()
        assert model.terms == frozenset({"gravity", "offsets", "tilt"})
        x, V, d = _samples(4)
        f2, f4, ctx = model.drift(jnp.asarray(x))
        V = jnp.asarray(V)
        u2, u4 = model.input_accel(V, ctx)
        np.testing.assert_allclose(np.asarray(model.solve_voltages(u2, u4, ctx)), np.asarray(V),
                                   rtol=1e-10)
        # The model's accelerations are the plant's with friction, lag and maps left out.
        rigid = AeroPlant(plant.base, plant.coeffs, frozenset({"gravity", "offsets", "tilt"}))
        xd = np.asarray(rigid.vector_field(jnp.asarray(x), V, jnp.zeros((2, 7))))
        np.testing.assert_allclose(np.asarray(f2 + u2), xd[1], rtol=1e-12)
        np.testing.assert_allclose(np.asarray(f4 + u4), xd[3], rtol=1e-12)


def test_refuses_unknown_terms_and_bad_coefficients():
    for build, message in ((lambda: AeroPlant.create(["wind"]), "terms must be a frozenset"),
                           (lambda: AeroPlant.create(["reaction"]), "needs 'lag'"),
                           (lambda: AeroPlant.create(["lag"], tau_p=0.0), "tau_p must be > 0"),
                           (lambda: AeroPlant.create(["coulomb"], c_y=-1.0), "c_y must be >= 0"),
                           (lambda: AeroPlant.from_dict({"terms": ["lag"], "coeffs": {"o_p": 1}}),
                            "belong to no named term")):
        with pytest.raises(ValueError, match=message):
            build()
    p = AeroPlant.create(["lag", "gravity"], k_sin=0.1)
    assert AeroPlant.from_dict(p.to_dict()) == p


def test_a_plant_file_round_trips_and_bad_files_fail_in_one_line(tmp_path):
    plant = AeroPlant.create(TERMS, base=hj.get_rig("quanser_2dof").params, **COEFFS)
    path = tmp_path / "aero.toml"
    path.write_text(aero.dumps(plant, source="a test"))
    back = aero.load(path)
    assert back.terms == plant.terms and back.to_dict() == plant.to_dict()
    for text, message in (("terms = [\"lag\"\n[coeffs]\n", "aero.toml"),
                          ("terms = [\"lag\"]\n[coeffs]\nk_sin = 1.0\n", "no named term"),
                          ("terms = [\"lag\"]\nwind = 2\n", "keys terms, params, coeffs")):
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as err:
            aero.load(path)
        assert "\n" not in str(err.value)


AERO = AeroPlant.create(TERMS, base=hj.get_rig("quanser_2dof").params,
                        **{**COEFFS, "tau_p": 0.03, "tau_y": 0.03})
CFG = hj.SimConfig(t_final=0.3, save_every=15)


def test_runs_under_the_tsc_and_nso_on_its_rigid_model_in_simulate_and_batch():
    ref, g = hj.references.setpoint(0.2, 0.3), hj.paper_gains()
    x0 = jnp.zeros(6)
    tr = hj.simulate(g, ref, x0, config=CFG, params=AERO, model_params=AERO.rigid_model())
    assert tr.x.shape == (21, 6) and tr.x_hat.shape == (21, 4) and not bool(tr.diverged)
    assert np.all(np.isfinite(np.asarray(tr.x)))
    batch = hj.simulate_batch(g, ref, jnp.stack([x0, x0.at[0].set(0.1)]), config=CFG,
                              params=AERO, model_params=AERO.rigid_model())
    assert batch.x.shape == (2, 21, 6)
    np.testing.assert_allclose(np.asarray(batch.x[0]), np.asarray(tr.x), rtol=2e-5, atol=2e-6)


def test_ise_gradient_with_respect_to_a_coefficient_matches_central_differences():
    with jax.enable_x64(True):
        g64, ref = hj.paper_gains(jnp.float64), hj.references.setpoint(0.2, 0.3)
        x0 = jnp.zeros(6, jnp.float64)
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), AERO)

        def ise(k_sin):
            p = AeroPlant(plant.base, plant.coeffs._replace(k_sin=k_sin), plant.terms)
            return hj.simulate(g64, ref, x0, config=CFG, params=p,
                               model_params=p.rigid_model()).metrics.ise
        k, h = 0.09, 1e-5
        fd = (ise(k + h) - ise(k - h)) / (2 * h)
        np.testing.assert_allclose(float(jax.grad(ise)(jnp.float64(k))), float(fd), rtol=1e-5)
