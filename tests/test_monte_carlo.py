"""Monte Carlo studies: reproducibility across chunks and devices, end to end, bad input."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax import monte_carlo as mc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# 1.2 s is past the first settling times (~0.9 s) so the success rate is mixed.
# Euler keeps the compiles (the bulk of this file's time) short; what is tested
# here -- sampling, chunking, sharding, statistics, I/O -- does not depend on it.
SPEC = mc.MCSpec(n=40, seed=3, param_uncertainty=20.0, success_by=1.1)
CONFIG = hj.SimConfig(t_final=1.2, integrator="euler")
ONE = mc.make_mesh(jax.devices()[:1])
CLI_SPEC = ["--n", "40", "--seed", "3", "--param-uncertainty", "20", "--success-by", "1.1",
            "--t-final", "1.2", "--integrator", "euler"]

TWO_DEVICES = textwrap.dedent("""
    import json, jax, numpy as np, heli_jax as hj
    from heli_jax import monte_carlo as mc
    assert len(jax.devices()) == 2, jax.devices()
    spec = mc.MCSpec(n=40, seed=3, param_uncertainty=20.0, success_by=1.1)
    st = mc.evaluate(hj.paper_gains(), spec, hj.SimConfig(t_final=1.2, integrator="euler"),
                     chunk=32)
    print(json.dumps(dict(n_devices=st.n_devices, chunk=st.chunk,
                          stats={f: np.asarray(v, float).tolist()
                                 for f, v in st.stats._asdict().items()},
                          counts=st.env_counts.tolist())))
    """)


@pytest.fixture(scope="module")
def two_devices():
    """The 2-device run, started first so that it overlaps the in-process tests."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", TWO_DEVICES], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield proc
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def study(two_devices):
    return mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=32, mesh=ONE)


# Every sample runs through the same vectorised loop body whatever the chunk or
# the device count (each device runs the same program on a slice padded to a
# multiple of mc.LANES; here every slice is 32 samples), so the per-sample
# numbers agree to the last bit but for the ss_error time-reduction.
SAME_RTOL = dict.fromkeys(mc.SampleStats._fields, 0.0) | {"ss_error": 1e-6}


def _stats_equal(a, b, rtol):
    for f in mc.SampleStats._fields:
        x, y = getattr(a, f), getattr(b, f)
        if np.asarray(x).dtype == bool:
            np.testing.assert_array_equal(x, y, err_msg=f)
        else:
            np.testing.assert_allclose(x, y, rtol=rtol[f], atol=1e-6 if rtol[f] else 0,
                                       err_msg=f)


def _summaries_close(sa, sb, rtol):
    for f in mc.STAT_FIELDS:
        for k in ("mean", "median", "p95", "worst"):
            assert sa[f][k] == pytest.approx(sb[f][k], rel=max(rtol[f], 1e-12), nan_ok=True), \
                (f, k)
    for k in ("success_rate", "n_success", "n_diverged", "n"):
        assert sa[k] == sb[k], k


def test_chunk_size_does_not_change_numbers(study):
    other = mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=64, mesh=ONE)
    assert study.chunk == 32 and len(study.chunk_s) == 2 and len(other.chunk_s) == 1
    _stats_equal(study.stats, other.stats, SAME_RTOL)
    np.testing.assert_array_equal(study.env_counts, other.env_counts)
    assert study.env_counts.sum() == SPEC.n * 2 * len(study.env_t)
    _summaries_close(mc.summarize(study.stats), mc.summarize(other.stats), SAME_RTOL)


def test_two_host_devices_give_the_same_statistics(study, two_devices):
    stdout, stderr = two_devices.communicate(timeout=180)
    assert two_devices.returncode == 0, stderr[-2000:]
    out = json.loads(stdout.strip().splitlines()[-1])
    assert out["n_devices"] == 2 and out["chunk"] == 64
    two = mc.SampleStats(**{f: np.asarray(out["stats"][f], getattr(study.stats, f).dtype)
                            for f in mc.SampleStats._fields})
    _stats_equal(two, study.stats, SAME_RTOL)
    _summaries_close(mc.summarize(two), mc.summarize(study.stats), SAME_RTOL)
    np.testing.assert_array_equal(np.asarray(out["counts"]), study.env_counts)
    assert 0 < study.stats.success.sum() < SPEC.n   # the comparison covers both outcomes


def test_samples_are_a_function_of_the_index_only():
    draw = jax.jit(mc.sample, static_argnums=0)
    big = draw(SPEC, jnp.arange(512))
    d, x0, params = mc.sample_one(SPEC, 7)
    np.testing.assert_array_equal(np.asarray(x0), np.asarray(big.x0[:, 7]))
    for f in hj.PlantParams._fields:
        np.testing.assert_array_equal(np.asarray(getattr(params, f)), np.asarray(
            jnp.broadcast_to(getattr(big.params, f), (512,))[7]))
    table = jax.jit(lambda dd: dd.table(CONFIG.n_steps, CONFIG.dt)[0])
    assert d.hold == big.disturbance.base.hold == SPEC.disturbance_hold
    np.testing.assert_array_equal(np.asarray(table(big.disturbance)[..., 7]),
                                  np.asarray(d.table(CONFIG.n_steps, CONFIG.dt)[0]))
    # Ranges: x(0) in the box, parameters within +-20 %, g untouched, samples differ.
    lo, hi = np.asarray(SPEC.ic_low)[:, None], np.asarray(SPEC.ic_high)[:, None]
    assert np.all((np.asarray(big.x0) >= lo) & (np.asarray(big.x0) <= hi))
    for f in mc.PERTURBED_FIELDS:
        rel = np.asarray(getattr(big.params, f)) / getattr(hj.PlantParams(), f) - 1.0
        assert np.all(np.abs(rel) <= 0.2 + 1e-6) and rel.std() > 0.1, f
    assert float(big.params.g) == np.float32(hj.PlantParams().g)


def test_replay_reproduces_a_sample(study):
    i = int(np.argmax(study.stats.ise))
    traj = mc.replay(hj.paper_gains(), SPEC, i, CONFIG)
    np.testing.assert_allclose(float(traj.metrics.ise), study.stats.ise[i], rtol=1e-5)
    np.testing.assert_allclose(float(traj.metrics.v_peak), study.stats.v_peak[i], rtol=1e-5)
    with pytest.raises(ValueError, match="replay index"):
        mc.replay(hj.paper_gains(), SPEC, SPEC.n, CONFIG)


def test_statistics_and_settling_definitions():
    stats = mc.SampleStats(ise=np.array([1.0, 2.0, 3.0, np.nan]),
                           settling_time=np.array([0.5, np.inf, 1.0, np.inf]),
                           ss_error=np.zeros(4), v_peak=np.ones(4), v_rms=np.ones(4),
                           obs_err=np.ones(4), diverged=np.array([False, False, False, True]),
                           success=np.array([True, False, True, False]))
    s = mc.summarize(stats)
    assert s["ise"]["mean"] == 2.0 and s["ise"]["worst"] == np.inf
    assert s["ise"]["worst_index"] == 3 and s["ise"]["n_nonfinite"] == 1
    assert s["ise"]["median"] == 2.0 and s["success_rate"] == 0.5 and s["n_diverged"] == 1
    assert [r["index"] for r in mc.worst_samples(stats, SPEC, k=2)] == [3, 2]
    # Settling time: an error that leaves the band last at t = 0.3 settles at the next point.
    t = np.arange(6) * 0.1
    e = np.array([1.0, 0.2, 0.01, 0.2, 0.01, 0.0])
    x = np.zeros((6, 4, 1)); x[:, 0, 0] = e
    traj = hj.Trajectory(t=t, x=x, x_hat=None, V=None, ref=np.zeros((6, 2, 1)), psi=None,
                         d=None, metrics=None, diverged_at=None)
    settle, ss = mc._settle_stats(traj, SPEC.replace(band=0.05, ss_fraction=0.4),
                                  hj.SimConfig(t_final=0.5, dt=0.1))
    np.testing.assert_allclose(np.asarray(settle), [0.4])
    np.testing.assert_allclose(np.asarray(ss), [(0.2 + 0.01 + 0.0) / 3], rtol=1e-6)
    # A diverged (NaN) sample never settles.
    x[3, 0, 0] = np.nan
    settle, ss = mc._settle_stats(traj, SPEC.replace(band=0.05, ss_fraction=0.4),
                                  hj.SimConfig(t_final=0.5, dt=0.1))
    assert np.asarray(settle)[0] == 0.4 and np.asarray(ss)[0] == np.inf
    x[:, 0, 0] = np.nan
    settle, _ = mc._settle_stats(traj, SPEC, hj.SimConfig(t_final=0.5, dt=0.1))
    assert np.asarray(settle)[0] == np.inf


def test_sensitivity_matches_finite_differences():
    # Matched model: the mean ISE is smooth in log J_y on the scale of h. With the
    # nominal model inside the observer too, the loop's ISE is rough at scales
    # 1e-4..1e-2 in log J_y (float64, one sample: jax.grad 0.762 equals the central
    # difference at h = 1e-6, 0.762, while h = 1e-2 gives 1.21), so a secant
    # check would test the landscape, not the derivative.
    spec = SPEC.replace(model="true")
    kw = dict(n=8, groups=2, mesh=ONE)
    sens = mc.sensitivity(hj.paper_gains(), spec, CONFIG, **kw)
    assert sens["n"] == 8 and all(np.isfinite(sens[f]["grad"]) for f in hj.PlantParams._fields)
    np.testing.assert_allclose(sens["J_y"]["elasticity"], sens["J_y"]["grad"] / sens["mean_ise"])
    # Central difference of the same mean ISE (same compiled function), in log J_y.
    h = 2e-2
    up = mc.sensitivity(hj.paper_gains(), spec, CONFIG, log_scale={"J_y": h}, **kw)["mean_ise"]
    dn = mc.sensitivity(hj.paper_gains(), spec, CONFIG, log_scale={"J_y": -h}, **kw)["mean_ise"]
    fd = (up - dn) / (2 * h)
    assert abs(fd) > 1e-3, fd
    np.testing.assert_allclose(sens["J_y"]["grad"], fd, rtol=0.1)
    with pytest.raises(ValueError, match="unknown PlantParams field"):
        mc.sensitivity(hj.paper_gains(), spec, CONFIG, log_scale={"mass": 0.1}, **kw)


def test_cli_end_to_end_writes_its_files(study, tmp_path, capsys):
    from experiments import monte_carlo as cli
    gains = tmp_path / "mine.json"
    gains.write_text(json.dumps(mc.gains_to_json(hj.make_gains(T=0.1, kappa=2.0, l=40.0))))
    out = tmp_path / "mc"
    rc = cli.main(CLI_SPEC + ["--chunk", "32", "--gains", "paper", "--gains", str(gains),
                              "--gains", "tuned", "--sens-n", "8", "--sens-groups", "2",
                              "--plots-n", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    for f in ("summary.json", "summary.csv", "worst.csv", "sensitivity.csv", "run.json",
              "samples_paper.npz", "samples_mine.npz", "envelope.png", "histograms.png",
              "comparison.png"):
        assert (out / f).stat().st_size > 0, f
    doc = json.loads((out / "summary.json").read_text())
    tuned = os.path.exists(os.path.join("results", "tuning", "tracking", "gains.json"))
    assert set(doc["results"]) == {"paper", "mine"} | ({"tuned"} if tuned else set())
    assert doc["results"]["paper"]["n"] == 40
    assert doc["run"]["peak_rss_mb"] > 0 and doc["run"]["per_gains"]["paper"]["wall_s"] > 0
    ref = mc.summarize(study.stats)
    assert doc["results"]["paper"]["ise"]["mean"] == pytest.approx(ref["ise"]["mean"], rel=1e-12)
    assert doc["results"]["paper"]["success_rate"] == ref["success_rate"]
    if not tuned:
        assert "no tuned gains" in capsys.readouterr().err
    worst = doc["results"]["paper"]["worst_samples"][0]
    rc = cli.main(CLI_SPEC + ["--gains", "paper", "--replay", str(worst["index"]),
                              "--out", str(out), "--no-plots"])
    assert rc == 0
    rep = json.loads((out / f"replay_{worst['index']}.json").read_text())
    assert rep["gains"]["paper"]["ise"] == pytest.approx(worst["ise"], rel=1e-5)


@pytest.mark.parametrize("argv, match", [
    (["--n", "0"], "MCSpec.n must be an integer >= 1"),
    (["--n", "-3"], "MCSpec.n must be an integer >= 1"),
    (["--param-uncertainty", "-5"], r"param_uncertainty must lie in \[0, 100\)"),
    (["--ic", "1:0", "0:1", "0:1", "0:1"], "range 0 is empty"),
    (["--ic", "1:2", "x", "0:1", "0:1"], "range must be LO:HI"),
    (["--chunk", "0"], "--chunk must be >= 1"),
    (["--t-final", "-1"], "t_final"),
    (["--replay", "99", "--n", "10"], "replay index"),
])
def test_bad_input_is_a_one_line_error_with_exit_code_2(argv, match, capsys):
    from experiments import monte_carlo as cli
    with pytest.raises(SystemExit) as exc:
        cli.main(argv + ["--no-progress"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert pytest.importorskip("re").search(match, err), err


def test_spec_validation_names_the_field():
    with pytest.raises(ValueError, match="MCSpec.case"):
        mc.MCSpec(case="hover")
    with pytest.raises(ValueError, match="MCSpec.ic_low must have 4 entries"):
        mc.MCSpec(ic_low=(0.0, 0.0))
    with pytest.raises(ValueError, match="chunk must be an integer >= 1"):
        mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=0)
