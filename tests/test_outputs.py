"""The output rules every command shares (heli_jax.cli.io sessions, heli_jax.cli.interrupt).

All or nothing, one run per folder, inputs never overwritten, an empty --out
refused in one line, and Ctrl-C at any moment: exit 130, one line on stderr, no
traceback, and the previous results left as they were.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from heli_jax.cli import io as hio

ROOT = Path(__file__).resolve().parents[1]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_outputs_move_into_place_only_when_the_command_succeeds(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("old")
    with pytest.raises(RuntimeError):
        with hio.output_session("t"):
            d = hio.prepare_output_dir(out)
            hio.write_json(d / "summary.json", {"new": 1})
            hio.atomic_write_bytes(d / "figs" / "a.png", b"png")
            assert (out / "summary.json").read_text() == "old"   # staged, not in place
            raise RuntimeError("the run dies")
    assert (out / "summary.json").read_text() == "old"
    assert not (out / "figs").exists() and not (out / hio.STAGING).exists()
    assert not (out / hio.LOCK).exists()
    with hio.output_session("t") as s:
        d = hio.prepare_output_dir(out)
        hio.write_json(d / "summary.json", {"new": 1})
        hio.atomic_write_bytes(d / "figs" / "a.png", b"png")
        s.commit = True
    assert '"new": 1' in (out / "summary.json").read_text()
    assert (out / "figs" / "a.png").read_bytes() == b"png"
    assert sorted(p.name for p in out.iterdir()) == ["figs", "summary.json"]
    with pytest.raises(KeyboardInterrupt):             # a new folder a failed run leaves empty
        with hio.output_session("t"):
            hio.write_json(hio.prepare_output_dir(tmp_path / "new") / "a.json", {})
            raise KeyboardInterrupt
    assert not (tmp_path / "new").exists()


def test_a_file_read_back_from_staging_is_recorded_where_it_lands(tmp_path, monkeypatch):
    out = tmp_path / "study"
    monkeypatch.chdir(tmp_path)
    elsewhere = "/data/rig.toml"                          # a user's file: as given
    with hio.output_session("t") as s:
        d = hio.prepare_output_dir(out)
        hio.atomic_write_bytes(d / "log.csv", b"t,theta\n")
        staged = hio.staged_path(d / "log.csv")
        assert staged.read_bytes() == b"t,theta\n" and hio.STAGING in str(staged)
        assert hio.as_recorded(str(staged)) == str(Path("study") / "log.csv")
        assert hio.as_recorded(f"from {staged} + {elsewhere}") == \
            f"from {Path('study') / 'log.csv'} + {elsewhere}"
        assert hio.as_recorded(None) is None
        s.commit = True
    assert (out / "log.csv").exists()                     # where the record says
    assert hio.as_recorded(str(staged)) == str(staged)    # outside a session: unchanged


def test_resume_state_is_written_in_place_and_outlives_a_failed_run(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with hio.output_session("t"):
            d = hio.prepare_output_dir(tmp_path)
            hio.atomic_write_bytes(d / "checkpoint.npz", b"state", staged=False)
            hio.write_json(d / "gains.json", {})
            raise KeyboardInterrupt
    assert (tmp_path / "checkpoint.npz").read_bytes() == b"state"
    assert not (tmp_path / "gains.json").exists()


def test_a_run_killed_while_moving_its_outputs_is_finished_by_the_next(tmp_path):
    staging = tmp_path / hio.STAGING
    (staging / "sub").mkdir(parents=True)
    (staging / "sub" / "a.json").write_text("new")
    (staging / hio.COMMIT).write_text("")
    with hio.output_session("t"):
        hio.prepare_output_dir(tmp_path)
    assert (tmp_path / "sub" / "a.json").read_text() == "new" and not staging.exists()
    (staging).mkdir()
    (staging / "half.json").write_text("half")     # killed before it committed: dropped
    with hio.output_session("t"):
        hio.prepare_output_dir(tmp_path)
    assert not staging.exists() and not (tmp_path / "half.json").exists()


def test_a_folder_in_use_by_a_live_run_is_refused_and_a_dead_runs_lock_taken_over(tmp_path):
    (tmp_path / hio.LOCK).write_text(f"{os.getppid()}\n")    # a live process
    with hio.output_session("t"):
        with pytest.raises(hio.OutputError, match=r"in use by another run \(pid \d+"):
            hio.prepare_output_dir(tmp_path)
    assert (tmp_path / hio.LOCK).read_text() == f"{os.getppid()}\n"   # theirs, untouched
    (tmp_path / hio.LOCK).write_text(f"{_dead_pid()}\n")
    with hio.output_session("t"):
        hio.prepare_output_dir(tmp_path)
        assert (tmp_path / hio.LOCK).read_text() == f"{os.getpid()}\n"
    assert not (tmp_path / hio.LOCK).exists()
    with hio.output_session("t"):   # the processes of one distributed run: one part each
        hio.prepare_output_dir(tmp_path, part=1)
        (tmp_path / f"{hio.LOCK}.p0").write_text(f"{os.getppid()}\n")
        assert (tmp_path / f"{hio.LOCK}.p1").read_text() == f"{os.getpid()}\n"


def test_an_input_is_never_overwritten_by_an_output(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("# the user's commented rig file\n")
    with pytest.raises(hio.OutputError, match="refusing to overwrite the input file"):
        hio.prepare_output_dir(tmp_path, writes=("rig.toml",), reads=(str(rig), None))
    with pytest.raises(hio.OutputError, match="refusing to overwrite the input file"):
        with hio.output_session("t"):
            hio.load_config_file(str(rig))           # the loaders register what they read
            hio.prepare_output_dir(tmp_path)
            hio.atomic_write_bytes(tmp_path / "rig.toml", b"identified")
    assert rig.read_text() == "# the user's commented rig file\n"


@pytest.mark.parametrize("tool", ["experiments.rig.study", "experiments.rig.energy",
                                  "experiments.identify.study", "experiments.race.study",
                                  "experiments.race.dimension"])
def test_every_command_refuses_an_empty_out_in_one_line(tool, capsys):
    """The tools test_cli_fuzz does not cover (it checks tuning.optimize, tuning.search,
    experiments.monte_carlo, experiments.paper and experiments.benchmark)."""
    import importlib
    mod = importlib.import_module(tool)
    entry = getattr(mod, "cli", None) or mod.main
    assert entry(["--out", ""]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--out must be a directory path" in lines[0], lines


def _interrupt(argv: list[str], after_s: float, cwd: Path) -> subprocess.CompletedProcess:
    p = subprocess.Popen([sys.executable, "-m", *argv], cwd=cwd, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    time.sleep(after_s)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


TINY_TUNE = ["tuning.optimize", "--iterations", "50", "--batch", "2", "--heldout", "2",
             "--test", "2", "--horizon", "0.5", "--eval-horizon", "0.5", "--fd-check", "none",
             "--no-progress"]


def _check_interrupted(r, out: Path) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 130, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and "interrupted" in lines[0], r.stderr[-2000:]
    assert (out / "summary.json").read_text() == "previous"
    assert not (out / hio.STAGING).exists() and not (out / hio.LOCK).exists()


@pytest.mark.parametrize("after_s", [1.0, 4.0])   # importing JAX; compiling or fitting
def test_ctrl_c_at_any_moment_is_exit_130_and_one_line(tmp_path, after_s):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("previous")
    r = _interrupt([*TINY_TUNE, "--out", str(out)], after_s, tmp_path)
    _check_interrupted(r, out)


@pytest.mark.slow
@pytest.mark.parametrize("after_s", [1.5, 2.5, 6.0, 8.0, 10.0, 12.0])
def test_ctrl_c_at_many_moments_of_a_default_tune(tmp_path, after_s):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("previous")
    r = _interrupt(["tuning.optimize", "--case", "tracking", "--no-progress", "--out", str(out)],
                   after_s, tmp_path)
    _check_interrupted(r, out)
