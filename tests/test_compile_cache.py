"""``heli_jax.cli.compile_cache``: where the cache goes, the switches, and that no failure of it
changes a result or raises.

The folder logic is plain Python, checked here in-process. What JAX does with
the folder runs in one fresh interpreter (:data:`_SCRIPT`): this process's JAX
already has the suite's cache open, and a warm in-memory cache would hide
every read from disk.
"""
from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path

import pytest

from heli_jax.cli import compile_cache as cc
from heli_jax.cli import compile_profile as cp
from heli_jax.cli import io as hio
from heli_jax.cli import runtime


def test_folder_is_per_user_and_per_jax_version(tmp_path):
    name = f"jax-{metadata.version('jax')}-{metadata.version('jaxlib')}"
    env = {"XDG_CACHE_HOME": str(tmp_path)}
    assert cc.default_dir(env, "cpu") == tmp_path / "heli-jax" / f"{name}-cpu"
    # no XDG_CACHE_HOME, or a relative one (the XDG specification: ignore it): ~/.cache
    for env in ({"HOME": "/home/u"}, {"HOME": "/home/u", "XDG_CACHE_HOME": "rel"}):
        assert cc.default_dir(env) == Path("/home/u/.cache/heli-jax") / name
    assert cc.default_dir({"HOME": "rel"}) is None           # no usable home: no cache
    # the platform as runtime.default_platform gives it: requested, or cpu
    assert runtime.default_platform({"JAX_PLATFORMS": "cpu"}) == "cpu"
    assert runtime.default_platform({"JAX_PLATFORMS": "cuda,cpu"}) == "cuda"


@pytest.mark.parametrize("value, on", [(None, True), ("1", True), ("", True), ("0", False),
                                       ("false", False), (" OFF ", False), ("no", False)])
def test_the_variable_switches_it_off(tmp_path, value, on):
    env = {"XDG_CACHE_HOME": str(tmp_path)}
    if value is not None:
        env[cc.ENV_VAR] = value
    state = cc.resolve(env)
    assert cc.wanted(env) is on
    assert (state.path is not None) is on and state.writable is on and state.note is None
    assert (tmp_path / "heli-jax").exists() is on


def test_a_folder_that_cannot_be_made_or_written(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a regular file: nothing can be created under it")
    for path in (blocker / "cache", blocker):   # under a file, and a file
        state = cc.resolve({}, user_dir=str(path))
        assert state.path is None and state.note.startswith(f"off: cannot create {path}:")

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(tempfile, "mkstemp", refuse)   # root writes anywhere: pretend
    state = cc.resolve({}, user_dir=str(tmp_path / "ro"))
    assert state.path == str(tmp_path / "ro") and not state.writable
    assert state.note.startswith("read-only: cannot write in")


CLIS = ["tuning.optimize", "tuning.search", "tuning.identify", "experiments.identify.study",
        "experiments.monte_carlo.study", "experiments.paper.study", "experiments.rig.study",
        "experiments.rig.energy", "experiments.race.study", "experiments.race.dimension"]


@pytest.mark.parametrize("name", CLIS)
def test_every_command_line_has_the_flag(name, capsys):
    module = importlib.import_module(name)
    main = getattr(module, "cli", None) or module.main   # paper, rig...: main() is the study
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert cc.FLAG in text and cp.FLAG in text


def test_the_flags_set_the_variables_for_this_process_and_its_workers(monkeypatch):
    monkeypatch.setenv(cc.ENV_VAR, "1")          # both restored after the test
    monkeypatch.setenv(cp.ENV_VAR, "0")
    parser = hio.ArgumentParser(prog="tool")
    parser.add_argument("--n", type=int, default=1)
    assert vars(parser.parse_args(["--n", "2"])) == {"n": 2}
    assert (os.environ[cc.ENV_VAR], os.environ[cp.ENV_VAR]) == ("1", "0")
    assert cc.wanted(os.environ) and not cp.wanted(os.environ)
    assert vars(parser.parse_args([cc.FLAG, cp.FLAG])) == {"n": 1}   # nothing in the namespace
    assert not cc.wanted(os.environ) and cp.wanted(os.environ)


def test_the_parser_and_the_flag_checks_import_no_jax():
    # What a tool's --help and its flag checks run before main() starts JAX (heli_jax's
    # names load on first use): the parser, the runner, the tuner's options.
    code = ("import sys, heli_jax.cli.interrupt, tuning.optimize, tuning.search, "
            "experiments.monte_carlo.study as mc; tuning.optimize.build_parser(); "
            "tuning.search.build_parser(); mc.build_parser(); "
            "print(sorted(m for m in ('jax', 'jaxlib', 'heli_jax.sim', 'heli_jax.model') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1]).stdout
    assert out.strip() == "[]", out


def test_the_benchmark_has_no_flag(capsys):
    from experiments.benchmark import cli
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = capsys.readouterr().out
    assert cc.FLAG not in text and cp.FLAG not in text


# One process: a jitted function compiled, then compiled again after
# jax.clear_caches() (so that the persistent cache is asked), with the cache
# written, read, corrupted, read-only, on a full disk, and off. Prints JSON.
_SCRIPT = r"""
import json, os, pathlib, sys, tempfile
import jax, jax.numpy as jnp, numpy as np
from heli_jax.cli import compile_cache as cc
from heli_jax.cli import compile_profile as cp

events = []
jax.monitoring.register_event_listener(lambda e, **k: events.append(e.rsplit("/", 1)[-1]))

def f(x):
    return jnp.cumsum(jnp.sin(x) * 3.0) / (1.0 + x)

def call():
    events.clear()
    jax.clear_caches()
    y = np.asarray(jax.jit(f)(jnp.arange(16.0, dtype=jnp.float32)))
    return {"y": y.tobytes().hex(), "hits": events.count("cache_hits"),
            "writes": events.count("cache_misses"),
            "asked": events.count("compile_requests_use_cache")}

out = {"path": cc.configure()}
folder = pathlib.Path(out["path"])
entries = lambda: sorted(p.name for p in folder.glob("*-cache"))
out["cold"] = call()
out["entries"] = entries()
out["warm"] = call()

def refuse(*args, **kwargs):
    raise PermissionError(13, "Permission denied")
tempfile.mkstemp, mkstemp = refuse, tempfile.mkstemp       # a read-only folder
out["ro_path"] = cc.configure()
out["ro_min_time"] = jax.config.jax_persistent_cache_min_compile_time_secs
out["ro"] = call()                                         # read from the folder
for p in folder.glob("*-cache"):
    p.unlink()
out["ro_empty"] = call()                                   # nothing written
out["ro_entries"] = entries()
tempfile.mkstemp = mkstemp
cc.configure()                                             # writable again

def full_disk(self, data):          # half a file, then ENOSPC: as a full disk does
    with open(self, "wb") as fh:
        fh.write(data[: len(data) // 2])
    raise OSError(28, "No space left on device")
pathlib.Path.write_bytes, write = full_disk, pathlib.Path.write_bytes
out["full"] = call()
pathlib.Path.write_bytes = write
out["after_full"] = call()                                 # reads the half files
for p in folder.glob("*-cache"):                           # truncated: as by a crash
    p.unlink()
out["rewritten"] = call()
for p in folder.glob("*-cache"):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
out["corrupt"] = call()

os.environ[cc.ENV_VAR] = "0"
out["off_path"] = cc.configure()
out["off"] = call()
print(json.dumps(out))
"""


def test_cache_written_read_and_harmless_when_broken(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", cc.ENV_VAR)}
    env.update(XDG_CACHE_HOME=str(tmp_path), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["path"] == str(cc.default_dir(env))        # no platform: configure() alone
    assert Path(out["path"]).stat().st_mode & 0o077 == 0          # the user's alone
    cold, warm = out["cold"], out["warm"]
    assert cold["hits"] == 0 and cold["writes"] >= 1 and out["entries"]
    assert warm["hits"] == cold["asked"] and warm["writes"] == 0   # every program read back
    for case in ("warm", "ro", "ro_empty", "full", "after_full", "rewritten", "corrupt", "off"):
        assert out[case]["y"] == cold["y"], case                    # bit for bit
    # read-only: the folder is read, nothing is written, one line says so
    assert out["ro_path"] == out["path"] and out["ro_min_time"] == float("inf")
    assert out["ro"]["hits"] == cold["asked"]
    assert out["ro_empty"]["writes"] == 0 and out["ro_entries"] == []
    assert "heli-jax: compile cache read-only: cannot write in" in proc.stderr
    # a full disk, then the half files it left, a truncated entry: a warning and a compile
    assert "Error writing persistent compilation cache entry" in proc.stderr
    assert "Error reading persistent compilation cache entry" in proc.stderr
    for case in ("after_full", "corrupt"):
        assert out[case]["hits"] == 0 and out[case]["asked"] == cold["asked"], case
    # off: JAX is not even asked
    assert out["off_path"] is None and out["off"]["asked"] == 0


def test_the_profile_counts_compiles_and_reads():
    """Events as JAX sends them: a cache hit comes just before its backend event."""
    prof = cp.CompileProfile()
    prof.on_duration("/jax/core/compile/jaxpr_trace_duration", 0.25, fun_name="step")
    prof.on_duration("/jax/core/compile/backend_compile_duration", 2.0, fun_name="jit_step")
    prof.on_event("/jax/compilation_cache/cache_hits")
    prof.on_duration("/jax/core/compile/backend_compile_duration", 0.01, fun_name="jit_step")
    prof.on_duration("/jax/core/compile/backend_compile_duration", 0.5, fun_name="jit_eval")
    prof.on_duration("/jax/compilation_cache/cache_retrieval_time_sec", 9.0)   # not a stage
    assert dict(prof.programs) == {"jit_step": [1, 1, 2.01], "jit_eval": [1, 0, 0.5]}
    assert prof.seconds == {"trace": 0.25, "compile": 2.51}
    lines = prof.table(top=1).splitlines()
    assert lines[0] == ("compiles: 2 compiled, 1 read from the compile cache; "
                        "trace 0.25 s, lower 0.00 s, backend 2.51 s")
    assert lines[1].split() == ["2.01", "s", "1", "compiled", "1", "read", "jit_step"]
    assert "(1 others)" in lines[2]
