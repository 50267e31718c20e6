"""Identification: the combinations, noise-free recovery, unexcited flags, the CLI and its rig file.

One short synthetic log (two experiments of 1 s, 0.25 s windows) is
identified once through the command line; the tests read its outputs. The
unexcited case (no yaw voltage) has the same shapes, so it reuses the compiled
fit. The fit compiles one forward-mode Jacobian (tens of seconds on a loaded
two-core machine), so those tests are marked slow; the default suite keeps
fast versions: the algebra of the combinations, the equation-error start on
the same noise-free data, the rig file through the tuner's options, and every
bad-data case.
"""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.identify import identification as idf
from heli_jax.sim.integrators import rk4
from heli_jax.identify.logs import read_log, write_log
from tuning import identify as cli

DT = 1e-3
SEG = 1000                     # samples per experiment
QUANSER = hj.get_rig("quanser_2dof")
TRUE = QUANSER.params._replace(J_p=0.046, J_y=0.037, l_cm=0.017, m=1.53, D_p=0.64, D_y=0.37,
                               K_pp=0.18, K_py=0.0082, K_yp=0.0175, K_yy=0.079)


def _voltages(n, phase, yaw=True):
    t = np.arange(n) * DT
    vp = 1.6 + 3.0 * np.sin(5.0 * t + phase) + 1.5 * np.sin(13.0 * t)
    vy = (8.0 * np.sin(3.0 * t + phase) + 4.0 * np.sin(11.0 * t + 1.0)) if yaw else 0 * t
    return np.stack([vp, vy], axis=1)


def _open_loop(params, V, x0):
    """The plant driven by ``V`` (n, 2) held per step: RK4 at DT, written out here."""
    def body(x, v):
        step = rk4(lambda t, xx: (hj.plant_vf(xx, v, jnp.zeros(2), params), None), DT)
        return step(0.0, x)[0], jnp.stack([x[0], x[2]])
    with jax.enable_x64(True):
        _, y = jax.lax.scan(body, jnp.asarray(x0, jnp.float64), jnp.asarray(V, jnp.float64))
        return np.asarray(y)


def _log(path, yaw=True):
    Vs, ys = [], []
    for i, x0 in enumerate(((-0.3, 0.0, 0.0, 0.5), (0.1, 0.2, 1.0, -1.0))):
        V = _voltages(SEG, 0.7 * i, yaw)
        Vs.append(V)
        ys.append(_open_loop(TRUE, V, x0))
    t = np.concatenate([np.arange(SEG) * DT, 10.0 + np.arange(SEG) * DT])
    write_log(path, t, np.concatenate(Vs), np.concatenate(ys), ["a"] * SEG + ["b"] * SEG)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident")
    log = _log(d / "log.csv")
    assert cli.main(["--data", str(log), "--rig", "quanser_2dof", "--out", str(d / "out"),
                     "--window", "0.25", "--no-progress"]) == 0
    return d / "out"


def test_combinations_map_back_exactly():
    c = idf.combinations(TRUE)
    p = idf.to_params(c, TRUE.m, TRUE.g)
    np.testing.assert_allclose(np.array(p), np.array(TRUE), rtol=1e-12)
    np.testing.assert_allclose(idf.from_internal(idf.to_internal(c)), c, rtol=1e-12)
    # The scale that motion cannot tell: every inertia, damping and gain times 3.
    scaled = TRUE._replace(**{k: 3 * getattr(TRUE, k) for k in
                              ("J_p", "J_y", "m", "D_p", "D_y", "K_pp", "K_py", "K_yp", "K_yy")})
    np.testing.assert_allclose(idf.combinations(scaled), c, rtol=1e-12)


@pytest.mark.slow
def test_noise_free_log_recovers_the_truth(run):
    rep = json.loads((run / "identify.json").read_text())
    truth = idf.combinations(TRUE)
    for i, name in enumerate(idf.NAMES):
        entry = rep["combinations"][name]
        assert entry["identified"], name
        assert entry["value"] == pytest.approx(truth[i], rel=1e-6), name
    assert rep["warnings"] == []
    assert rep["solver"]["converged"]
    # Held-out windows start from smoothed states (no fit): their error is the smoothing's.
    res = rep["residuals"]
    assert max(res["fit_rms_rad"]) < 1e-9
    assert max(res["heldout_rms_rad"]) < 0.01 * min(res["heldout_rms_initial_rad"])
    # The scale is the initial guess's mass, so l_cm comes out as identified.
    assert rep["params"]["m"] == QUANSER.params.m
    assert rep["params"]["l_cm"] == pytest.approx(TRUE.l_cm, rel=1e-6)
    assert (run / "heldout.png").stat().st_size > 0


@pytest.mark.slow
def test_rig_file_round_trips_into_the_tuner(run):
    from tuning.options import TuneOptions
    rig = hj.load_rig(run / "rig.toml")
    opts = TuneOptions.create(rig_file=str(run / "rig.toml"))
    assert opts.case == "rig-tracking" and opts.rig_spec == rig
    assert rig.v_max == QUANSER.v_max and rig.control_rate == QUANSER.control_rate
    np.testing.assert_allclose(idf.combinations(rig.params), idf.combinations(TRUE), rtol=1e-6)
    assert "fixed by m" in rig.source


@pytest.mark.slow
def test_unexcited_combination_is_flagged_not_reported(tmp_path):
    from heli_jax.identify.rig_identify import identify
    log = read_log(_log(tmp_path / "log.csv", yaw=False))
    res = identify(log, QUANSER, idf.IdentifyOptions(window=0.25))
    rep = res.report
    c0 = idf.combinations(QUANSER.params)
    for name in ("b_py", "b_yy"):               # no yaw voltage: nothing tells them
        entry = rep["combinations"][name]
        assert not entry["identified"] and entry["std"] is None
        assert entry["value"] == pytest.approx(c0[idf.NAMES.index(name)], rel=1e-12)
        assert any(w.startswith(name) and "not identified" in w for w in rep["warnings"])
    assert rep["combinations"]["G"]["identified"]
    # Same shapes as the module's run (when it ran): one compile of the fit, no retrace.
    assert idf.linearise._cache_size() == 1
    held = res.rig.source.split("not excited, not identified: ")[1].split(", ")
    assert {"b_py", "b_yy"} <= set(held)


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory):
    return _log(tmp_path_factory.mktemp("clean") / "log.csv")


def test_equation_error_start_on_noise_free_data(clean_log, tmp_path):
    log = read_log(clean_log)
    truth, guess = idf.combinations(TRUE), idf.combinations(QUANSER.params)
    c = idf.equation_error(log, guess)
    pitch = [idf.NAMES.index(n) for n in ("G", "d_p", "b_pp", "b_py")]
    np.testing.assert_allclose(c[pitch], truth[pitch], rtol=5e-2)   # a start, not the fit
    # No yaw voltage: nothing tells b_py or b_yy, and the start keeps the guess.
    quiet = read_log(_log(tmp_path / "quiet.csv", yaw=False))
    c = idf.equation_error(quiet, guess)
    for n in ("b_py", "b_yy"):
        assert c[idf.NAMES.index(n)] == guess[idf.NAMES.index(n)]


def test_mapped_rig_file_loads_into_the_tuner(tmp_path):
    from tuning.options import TuneOptions
    params = idf.to_params(idf.combinations(TRUE), QUANSER.params.m, QUANSER.params.g)
    rig = hj.Rig(name="x_identified", source="test", units=QUANSER.units,
                 params=type(params)(*map(float, params)), v_max=QUANSER.v_max,
                 encoder_counts=QUANSER.encoder_counts, pitch_range=QUANSER.pitch_range,
                 control_rate=QUANSER.control_rate)
    hj.save_rig(rig, tmp_path / "rig.toml")
    assert TuneOptions.create(rig_file=str(tmp_path / "rig.toml")).rig_spec == rig


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("theta", "pitch", 1), "missing column 'theta'"),
    (lambda s: s.replace("\n0.002,", "\n0.0025,", 1), "line 4, column t"),
    (lambda s: s.replace("\n0.001,", "\n0.001,nan_", 1), "line 3, column V_p"),
])
def test_cli_bad_log_one_line_nothing_written(tmp_path, capsys, edit, match):
    path = tmp_path / "log.csv"
    n = 3000                                    # refused before any fit: any values serve
    write_log(path, np.arange(n) * DT, np.ones((n, 2)), np.zeros((n, 2)))
    path.write_text(edit(path.read_text()))
    out = tmp_path / "out"
    assert cli.main(["--data", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tuning.identify: error:") and "\n" not in err
    assert match.split(" ")[0] in err and not out.exists()


def test_cli_too_short_log(tmp_path, capsys):
    t = np.arange(200) * DT
    write_log(tmp_path / "log.csv", t, np.ones((200, 2)), np.zeros((200, 2)))
    assert cli.main(["--data", str(tmp_path / "log.csv"), "--out", str(tmp_path / "o"),
                     "--no-progress"]) == 2
    assert "the fit needs at least 2" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_reweighting_follows_the_channels_residual_levels():
    from heli_jax.identify.rig_identify import reweighted_sigma
    W, L = 3, 40
    fit_mask = np.array([True, True, False])
    w = np.ones((W, L))
    w[1, 30:] = 0.0                             # padding does not count
    rng = np.random.default_rng(0)
    r = np.stack([2.0 * rng.standard_normal((W, L)), rng.standard_normal((W, L))], axis=-1)
    r[2] *= 100.0                               # a held-out window does not count
    r[1, 30:] = 50.0
    windows = idf.Windows(V=None, y=None, w=w, fit=fit_mask, start=None, x0=None)
    res = idf.FitResult(z=None, X0=None, lin=idf.Linearisation(r, *[None] * 6), iterations=0,
                        cost_history=[], converged=True)
    sigma = np.array([1e-3, 2e-3])
    got = reweighted_sigma(res, windows, sigma)
    rms = np.sqrt([np.sum(r[fit_mask][..., j] ** 2 * w[fit_mask]) / w[fit_mask].sum()
                   for j in range(2)])
    np.testing.assert_allclose(got, sigma * rms / np.sqrt(np.mean(rms ** 2)), rtol=1e-12)
    assert got[0] / sigma[0] > 1.5 * got[1] / sigma[1]        # the noisier channel weighs less
    # A channel 1e6 times quieter moves by the clip at most; a zero residual keeps sigma.
    r[..., 1] *= 1e-6
    got = reweighted_sigma(res, windows, sigma)
    assert got[1] / sigma[1] == pytest.approx(1 / idf.REWEIGHT_CLIP)
    r[...] = 0.0
    np.testing.assert_array_equal(reweighted_sigma(res, windows, sigma), sigma)
    with pytest.raises(ValueError, match="reweight"):
        idf.IdentifyOptions(reweight=1)


def test_demonstration_spins_the_yaw_under_a_pitch_swing():
    from experiments.identify import study as demo
    t = np.linspace(0.0, demo.SEGMENT, 4001)
    rig = hj.get_rig("quanser_2dof")
    kinds = [e[0] for e in demo.EXPERIMENTS]
    assert len(kinds) * demo.SEGMENT == 60.0 and "multisine" in kinds
    for i, (kind, *args) in enumerate(demo.EXPERIMENTS):
        ref = np.asarray(jax.vmap(demo.experiment_reference(i))(jnp.asarray(t)))   # (n, 2)
        th, al = ref[:, 0], ref[:, 1]
        # The reference keeps a margin inside the stops for the loop's tracking error.
        assert rig.pitch_range[0] + 0.05 < th.min() and th.max() < rig.pitch_range[1] - 0.05
        if kind == "spin":
            late = t > 5 * demo.SPIN["ramp_tau"]
            rate = np.gradient(al, t)[late]
            # A sustained spin in its direction, and the pitch swings over most of the range.
            assert np.all(np.sign(args[0]) * rate > 0.5 * demo.SPIN["rate"])
            assert np.mean(rate) == pytest.approx(args[0] * demo.SPIN["rate"], rel=0.05)
            assert th.max() - th.min() > 0.8
