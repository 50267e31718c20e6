"""heli_jax.studies.monte_carlo: the same numbers across chunks, devices and resumes; sensitivity, replay, the CLI."""
from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from experiments.monte_carlo import report as rep
from heli_jax.studies import dispatch
from heli_jax.studies import monte_carlo as mc
from heli_jax.studies.mc_checkpoint import Checkpoint, ResumeMismatch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# 1.2 s is past the first settling times (~0.9 s) so the success rate is mixed.
# Euler keeps the compiles (the bulk of this file's time) short; what is tested
# here -- sampling, chunking, sharding, statistics, I/O -- does not depend on it.
SPEC = mc.MCSpec(n=40, seed=3, param_uncertainty=20.0, success_by=1.1)
CONFIG = hj.SimConfig(t_final=1.2, integrator="euler")
ONE = dispatch.make_mesh(jax.devices()[:1])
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
    """The 2-device run, started first so that it overlaps the in-process tests.

    It keeps the suite's XLA flags (the same fusion emitter as the one-device
    run it is compared with, and its shorter compiles) and adds the device count.
    """
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(),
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


@pytest.mark.slow  # a second compile; the two-device run below checks chunk 64 vs 32 too
def test_chunk_size_does_not_change_numbers(study):
    other = mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=64, mesh=ONE)
    assert study.chunk == 32 and len(study.chunk_s) == 2 and len(other.chunk_s) == 1
    _stats_equal(study.stats, other.stats, SAME_RTOL)
    np.testing.assert_array_equal(study.env_counts, other.env_counts)
    assert study.env_counts.sum() == SPEC.n * 2 * len(study.env_t)
    _summaries_close(rep.summarize(study.stats), rep.summarize(other.stats), SAME_RTOL)


def test_two_host_devices_give_the_same_statistics(study, two_devices):
    stdout, stderr = two_devices.communicate(timeout=180)
    assert two_devices.returncode == 0, stderr[-2000:]
    out = json.loads(stdout.strip().splitlines()[-1])
    assert out["n_devices"] == 2 and out["chunk"] == 64
    two = mc.SampleStats(**{f: np.asarray(out["stats"][f], getattr(study.stats, f).dtype)
                            for f in mc.SampleStats._fields})
    _stats_equal(two, study.stats, SAME_RTOL)
    _summaries_close(rep.summarize(two), rep.summarize(study.stats), SAME_RTOL)
    np.testing.assert_array_equal(np.asarray(out["counts"]), study.env_counts)
    assert 0 < study.stats.success.sum() < SPEC.n   # the comparison covers both outcomes


class _Interrupt:
    """A Checkpoint whose save raises KeyboardInterrupt (a Ctrl-C) after chunk ``after``."""

    def __init__(self, ckpt, after=1):
        self.ckpt, self.after = ckpt, after

    def resume(self, settings):
        return self.ckpt.resume(settings)

    def save(self, progress):
        self.ckpt.save(progress)
        if progress.next_chunk == self.after:
            raise KeyboardInterrupt


def test_interrupted_study_resumes_bit_for_bit(study, tmp_path):
    # Same spec, config and chunk as the fixture (2 chunks of 32): one compile.
    run = lambda ckpt: mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=32, mesh=ONE,
                                   checkpoint=ckpt)
    with pytest.raises(KeyboardInterrupt):
        run(_Interrupt(Checkpoint(tmp_path, "paper")))
    with np.load(tmp_path / "paper.state.npz") as z:
        assert int(z["next_chunk"]) == 1 and int(z["done"]) == 32
    assert (tmp_path / "paper.samples.bin").stat().st_size == 32 * 99  # 12 f8 + 3 b1
    done = []
    resumed = mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=32, mesh=ONE,
                          checkpoint=Checkpoint(tmp_path, "paper", resume=True),
                          progress=done.append)
    assert resumed.first_chunk == 1 and done == [32, 8] and len(resumed.chunk_s) == 2
    _stats_equal(resumed.stats, study.stats, dict.fromkeys(mc.SampleStats._fields, 0.0))
    np.testing.assert_array_equal(resumed.env_counts, study.env_counts)
    # Resuming a finished study runs nothing and returns the same numbers.
    again = mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=32, mesh=ONE,
                        checkpoint=Checkpoint(tmp_path, "paper", resume=True))
    assert again.first_chunk == 2
    np.testing.assert_array_equal(again.env_counts, study.env_counts)
    np.testing.assert_array_equal(again.stats.ise, study.stats.ise)
    # Anything that changes the numbers must match; without resume=True it starts over.
    for kw, match in (({"spec": SPEC.replace(seed=4)}, r"spec\.seed \(saved 3, now 4\)"),
                      ({"chunk": 64}, r"chunk \(saved 32, now 64\)"),
                      ({"gains": hj.make_gains(T=0.1, kappa=2.0, l=40.0)}, r"gains\.T"),
                      ({"config": CONFIG.replace(t_final=1.0)}, r"config\.t_final")):
        args = dict(gains=hj.paper_gains(), spec=SPEC, config=CONFIG, chunk=32) | kw
        with pytest.raises(ResumeMismatch, match=match):
            mc.evaluate(args["gains"], args["spec"], args["config"], chunk=args["chunk"],
                        mesh=ONE, checkpoint=Checkpoint(tmp_path, "paper", resume=True))
    ckpt = Checkpoint(tmp_path, "paper")
    assert ckpt.resume(mc._settings(hj.paper_gains(), SPEC, CONFIG, 32, 32, 0.01, None)) is None


def test_cli_resumes_after_ctrl_c_with_identical_files(tmp_path, capsys, monkeypatch):
    from experiments.monte_carlo import study as cli
    flags = CLI_SPEC + ["--chunk", "32", "--gains", "paper", "--sens-n", "0", "--no-plots",
                        "--no-progress", "--worst-k", "3"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert cli.main(flags + ["--out", str(full)]) == 0
    real = Checkpoint.save

    def save_then_ctrl_c(self, progress):
        real(self, progress)
        if progress.next_chunk == 1:
            raise KeyboardInterrupt
    monkeypatch.setattr(Checkpoint, "save", save_then_ctrl_c)
    assert cli.main(flags + ["--out", str(part)]) == 130
    assert "--resume" in capsys.readouterr().err.splitlines()[-1]
    assert not (part / "samples_paper.npz").exists()
    monkeypatch.setattr(Checkpoint, "save", real)
    with pytest.raises(SystemExit) as exc:     # other settings: one line, exit 2
        cli.main(flags + ["--out", str(part), "--resume", "--band", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and "spec.band (saved 0.05, now 0.1)" in err[-1]
    assert sum("error" in line for line in err) == 1, err
    assert cli.main(flags + ["--out", str(part), "--resume"]) == 0
    assert not (part / "resume").exists()      # removed once the outputs are written
    a, b = np.load(full / "samples_paper.npz"), np.load(part / "samples_paper.npz")
    assert set(a.files) == set(mc.SampleStats._fields)
    for f in a.files:
        assert a[f].tobytes() == b[f].tobytes(), f
    for f in ("summary.csv", "worst.csv"):
        assert (full / f).read_bytes() == (part / f).read_bytes(), f
    run = json.loads((part / "run.json").read_text())   # wall time and peak memory
    assert run["total_wall_s"] > 0 and run["peak_rss_mb"] > 0
    assert run["per_gains"]["paper"]["wall_s"] > 0 and run["per_gains"]["paper"]["peak_rss_mb"] > 0
    ja, jb = (json.loads((d / "summary.json").read_text()) for d in (full, part))
    assert ja.pop("run")["per_gains"]["paper"]["resumed_at_chunk"] == 0
    assert jb.pop("run")["per_gains"]["paper"]["resumed_at_chunk"] == 1
    assert ja == jb


def test_replay_reproduces_a_sample(study):
    i = int(np.argmax(study.stats.ise))
    traj = mc.replay(hj.paper_gains(), SPEC, i, CONFIG)
    np.testing.assert_allclose(float(traj.metrics.ise), study.stats.ise[i], rtol=1e-5)
    np.testing.assert_allclose(float(traj.metrics.v_peak), study.stats.v_peak[i], rtol=1e-5)
    # v_rms is heli_jax.evaluation.metrics.rms_voltage of the sample's effort: RMS |V| per channel
    np.testing.assert_allclose(study.stats.v_rms[i], float(hj.metrics.rms_voltage(
        traj.metrics.effort, CONFIG.t_final)), rtol=1e-5)
    # The chattering family: heli_jax.evaluation.metrics' on the same saved grid and window.
    t0 = (1 - SPEC.ss_fraction) * CONFIG.t_final
    fam = hj.metrics.chattering_family(np.asarray(traj.t), np.asarray(traj.V), t0)
    for k, f in (("chattering", "chattering"), ("slew_rms", "slew_rms"),
                 ("high_band_share", "high_band")):
        np.testing.assert_allclose([getattr(study.stats, f"{f}_{c}")[i] for c in "py"], fam[k],
                                   rtol=1e-4, atol=1e-6, err_msg=k)
    assert np.all((study.stats.high_band_p >= 0) & (study.stats.high_band_p <= 1))
    with pytest.raises(ValueError, match="replay index"):
        mc.replay(hj.paper_gains(), SPEC, SPEC.n, CONFIG)


def test_statistics_and_settling_definitions():
    stats = mc.SampleStats(ise=np.array([1.0, 2.0, 3.0, np.nan]),
                           settling_time=np.array([0.5, np.inf, 1.0, np.inf]),
                           ss_error=np.zeros(4), v_peak=np.ones(4), v_rms=np.ones(4),
                           obs_err=np.ones(4), diverged=np.array([False, False, False, True]),
                           left_range=np.array([False, True, False, False]),
                           success=np.array([True, False, True, False]),
                           **{f: np.full(4, 0.5) for f in mc.CHATTER_FIELDS})
    s = rep.summarize(stats)
    assert s["ise"]["mean"] == 2.0 and s["ise"]["worst"] == np.inf
    assert s["ise"]["worst_index"] == 3 and s["ise"]["n_nonfinite"] == 1
    assert s["ise"]["median"] == 2.0 and s["success_rate"] == 0.5 and s["n_diverged"] == 1
    assert s["n_left_range"] == 1
    # failures first (diverged or out of range), then by ISE
    assert [r["index"] for r in rep.worst_samples(stats, k=3)] == [3, 1, 2]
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


# Matched model: the mean ISE is smooth in log J_y on the scale of h. With the
# nominal model inside the observer too, the loop's ISE is rough at scales
# 1e-4..1e-2 in log J_y (float64, one sample: jax.grad 0.762 equals the central
# difference at h = 1e-6, 0.762, while h = 1e-2 gives 1.21), so a secant
# check would test the landscape, not the derivative.
SENS_SPEC = SPEC.replace(model="true")
SENS_KW = dict(n=8, groups=2, mesh=ONE)


@pytest.fixture(scope="module")
def sens():
    return mc.sensitivity(hj.paper_gains(), SENS_SPEC, CONFIG, **SENS_KW)


def test_sensitivity_matches_finite_differences(sens):
    gains = hj.paper_gains()
    assert sens["n"] == 8 and sens["groups"] == 2
    np.testing.assert_allclose(sens["J_y"]["elasticity"], sens["J_y"]["grad"] / sens["mean_ise"])
    for f in hj.PlantParams._fields:  # the mean over all samples is the groups' mean
        assert sens[f]["grad"] == pytest.approx(np.mean(sens[f]["per_group"]), rel=1e-5,
                                                abs=1e-9), f
    # Central difference of the same mean ISE (same compiled function), in log J_y.
    h = 2e-2
    up = mc.sensitivity(gains, SENS_SPEC, CONFIG, log_scale={"J_y": h}, **SENS_KW)["mean_ise"]
    dn = mc.sensitivity(gains, SENS_SPEC, CONFIG, log_scale={"J_y": -h}, **SENS_KW)["mean_ise"]
    fd = (up - dn) / (2 * h)
    assert abs(fd) > 1e-3, fd
    np.testing.assert_allclose(sens["J_y"]["grad"], fd, rtol=0.1)
    with pytest.raises(ValueError, match="unknown PlantParams field"):
        mc.sensitivity(gains, SENS_SPEC, CONFIG, log_scale={"mass": 0.1}, **SENS_KW)


@pytest.mark.slow
def test_sensitivity_matches_an_independent_gradient(sens):
    # The gradient of the mean ISE of samples 0..7, written here from the sampler
    # and the plain rollout (default adjoint, no checkpoints, no groups); float32
    # rounding of two different reverse passes over 1200 steps differs by ~2e-4.
    gains = hj.paper_gains()

    def mean_ise(log_scale):
        s = mc.sample(SENS_SPEC, jnp.arange(8))
        params = hj.PlantParams(*(p * jnp.exp(l) for p, l in zip(s.params, log_scale)))
        traj = hj.rollout(gains, mc.reference_for(SENS_SPEC.case), s.x0, jnp.zeros_like(s.x0),
                          s.disturbance, params, CONFIG)
        return jnp.mean(traj.metrics.ise)
    want = jax.jit(jax.grad(mean_ise))(
        hj.PlantParams(*(jnp.zeros(()) for _ in hj.PlantParams._fields)))
    for f in hj.PlantParams._fields:
        np.testing.assert_allclose(sens[f]["grad"], float(getattr(want, f)), rtol=1e-3,
                                   atol=1e-6, err_msg=f)


def test_sensitivity_refuses_samples_the_study_does_not_have():
    # Asking for more samples than N used to average empty groups in as zeros.
    with pytest.raises(ValueError, match="the study has only N=40"):
        mc.sensitivity(hj.paper_gains(), SPEC, CONFIG, n=256, groups=4, mesh=ONE)
    with pytest.raises(ValueError, match="the study has only N=40"):
        mc.sensitivity(hj.paper_gains(), SPEC, CONFIG, n=8, offset=36, mesh=ONE)
    with pytest.raises(ValueError, match="groups must be <= n=2"):
        mc.sensitivity(hj.paper_gains(), SPEC, CONFIG, n=2, groups=4, mesh=ONE)


@pytest.mark.slow
def test_cli_end_to_end_writes_its_files(study, tmp_path, capsys):
    from experiments.monte_carlo import study as cli
    gains = tmp_path / "mine.json"
    hj.io.write_json(gains, hj.make_gains(T=0.1, kappa=2.0, l=40.0).to_dict())
    out = tmp_path / "mc"
    # The default --sens-n 256 exceeds N = 40: the sensitivity uses the 40 samples
    # (with a note) in the default 4 groups, never empty ones.
    rc = cli.main(CLI_SPEC + ["--chunk", "32", "--gains", "paper", "--gains", str(gains),
                              "--gains", "tuned", "--plots-n", "2", "--out", str(out),
                              "--no-progress"])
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
    assert doc["labels"]["v_rms"] == "RMS |V| per channel"
    ref = rep.summarize(study.stats)
    assert doc["results"]["paper"]["ise"]["mean"] == pytest.approx(ref["ise"]["mean"], rel=1e-12)
    assert doc["results"]["paper"]["success_rate"] == ref["success_rate"]
    err = capsys.readouterr().err
    assert "--sens-n 256 > N=40" in err
    if not tuned:
        assert "no tuned gains" in err
    sens = doc["results"]["paper"]["sensitivity"]
    assert doc["results"]["paper"]["n_diverged"] == 0
    assert sens["n"] == 40 and sens["groups"] == 4 and sens["n_requested"] == 256
    for f in hj.PlantParams._fields:
        per_group = np.asarray(sens[f]["per_group"])
        assert per_group.shape == (4,) and np.all(per_group != 0), (f, per_group)
        # equal groups of 10 finite samples: the mean gradient is the groups' mean
        assert sens[f]["grad"] == pytest.approx(per_group.mean(), rel=1e-5, abs=1e-9), f


def test_replay_command_names_every_setting_of_the_sample():
    # The fast half of the check below: the hint parses back to the same spec and
    # config (the replay of the sample itself is the slow test).
    from experiments.monte_carlo import study as cli
    spec = mc.MCSpec(n=32, seed=11, case="regulation", param_uncertainty=0.15 + 1e-9,
                     model="true", ic_low=(-0.5, 1.5, 2.5, 2.5),
                     ic_high=(0.5, 2.5, 3.5, 1 / 3 + 3), disturbance_bound=1.5)
    config = hj.SimConfig(t_final=0.6, dt=0.002, integrator="euler", v_max=24.0)
    hint = shlex.split(cli.replay_command(spec, config, 7, "paper"))
    assert hint[:3] == ["python", "-m", "experiments.monte_carlo"]
    args = cli.build_parser().parse_args(hint[3:])
    assert args.replay == 7 and args.gains == ["paper"]
    assert cli.spec_and_config(args) == (spec, config)


@pytest.mark.slow
def test_worst_csv_replay_command_reproduces_the_sample(tmp_path):
    # A study whose every sample-changing flag is off its default, with a box
    # reaching below zero; the hint in worst.csv must replay its samples alone.
    from experiments.monte_carlo import study as cli
    import csv
    out = tmp_path / "mc"
    flags = ["--n", "32", "--seed", "11", "--case", "regulation", "--param-uncertainty", "15",
             "--model", "true", "--ic", "-0.5:0.5", "1.5:2.5", "2.5:3.5", "2.5:3.5",
             "--disturbance-bound", "1.5", "--t-final", "0.6", "--dt", "0.002",
             "--integrator", "euler", "--v-max", "24"]
    rc = cli.main(flags + ["--gains", "paper", "--sens-n", "0", "--no-plots", "--worst-k", "1",
                           "--out", str(out), "--no-progress"])
    assert rc == 0
    rows = list(csv.DictReader((out / "worst.csv").open()))
    assert len(rows) == 1
    hint = shlex.split(rows[0]["replay"])
    assert hint[:3] == ["python", "-m", "experiments.monte_carlo"]
    index = int(rows[0]["index"])
    rc = cli.main(hint[3:] + ["--out", str(out), "--no-plots"])
    assert rc == 0
    stored = np.load(out / "samples_paper.npz")["ise"][index]
    replayed = json.loads((out / f"replay_{index}.json").read_text())["gains"]["paper"]["ise"]
    np.testing.assert_allclose(replayed, stored, rtol=1e-5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_distributed_run_whose_peer_never_comes_fails_clearly(tmp_path):
    cmd = [sys.executable, "-m", "experiments.monte_carlo", "--distributed", "--coordinator",
           f"localhost:{_free_port()}", "--num-processes", "2", "--process-id", "0",
           "--init-timeout", "2", "--n", "8", "--sens-n", "0", "--no-plots", "--no-progress",
           "--out", str(tmp_path)]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "timed out after 2 s" in lines[0], proc.stderr[-2000:]
    assert "process 0 of 2" in lines[0] and "--init-timeout" in lines[0]


@pytest.mark.parametrize("argv, match", [
    (["--n", "0"], "MCSpec.n must be an integer >= 1"),
    (["--n", "-3"], "MCSpec.n must be an integer >= 1"),
    (["--param-uncertainty", "-5"], r"param_uncertainty must lie in \[0, 100\)"),
    (["--ic", "1:0", "0:1", "0:1", "0:1"], "range 0 is empty"),
    (["--ic", "1:2", "x", "0:1", "0:1"], "range must be LO:HI"),
    (["--chunk", "0"], "--chunk must be >= 1"),
    (["--t-final", "-1"], "t_final"),
    (["--replay", "99", "--n", "10"], "replay index"),
    (["--seed", "-1"], r"--seed must be an integer in \[0, 2\^32\)"),
    (["--seed", str(2 ** 32)], r"--seed must be an integer in \[0, 2\^32\)"),
    (["--case", "hover"], "unknown case 'hover'"),
    (["--process-id", "0"], "--process-id needs --distributed"),
    (["--distributed", "--coordinator", "localhost:1234"],
     "give coordinator, num_processes and process_id together"),
    (["--distributed", "--coordinator", "localhost", "--num-processes", "2",
      "--process-id", "0"], "coordinator must be HOST:PORT"),
    (["--distributed", "--coordinator", "localhost:99999", "--num-processes", "2",
      "--process-id", "0"], "coordinator must be HOST:PORT"),
    (["--distributed", "--coordinator", "localhost:1234", "--num-processes", "0",
      "--process-id", "0"], "num_processes must be an integer >= 1"),
    (["--distributed", "--coordinator", "localhost:1234", "--num-processes", "2",
      "--process-id", "2"], r"process_id must be an integer in \[0, 2\)"),
    (["--distributed", "--init-timeout", "0"], "init.timeout must be"),
])
def test_bad_input_is_a_one_line_error_with_exit_code_2(argv, match, capsys, tmp_path):
    from experiments.monte_carlo import study as cli
    with pytest.raises(SystemExit) as exc:
        cli.main(argv + ["--no-progress", "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert pytest.importorskip("re").search(match, err), err


def test_bad_output_folder_is_refused_before_anything_runs(tmp_path, capsys):
    from experiments.monte_carlo import study as cli
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SystemExit) as exc:
        cli.main(["--n", "8", "--out", str(blocker), "--no-progress"])
    assert exc.value.code == 2
    assert "--out" in capsys.readouterr().err and blocker.read_text() == "x"
