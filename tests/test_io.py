"""heli_jax.cli.io: checked output folders, atomic writes with the umask's mode, strict JSON, config and gains files."""
from __future__ import annotations

import contextlib
import json
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.cli import io


@contextlib.contextmanager
def umask(mask):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_atomic_write_gives_the_mode_a_new_file_gets(tmp_path, mask):
    with umask(mask):
        io.atomic_write_bytes(tmp_path / "sub" / "a.bin", b"hello")
        with open(tmp_path / "plain", "wb"):
            pass
    st = os.stat(tmp_path / "sub" / "a.bin")
    assert st.st_mode & 0o777 == 0o666 & ~mask == os.stat(tmp_path / "plain").st_mode & 0o777
    assert (tmp_path / "sub" / "a.bin").read_bytes() == b"hello"


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "x.json"
    io.atomic_write_bytes(path, b"old")
    io.atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new" and os.listdir(tmp_path) == ["x.json"]
    with pytest.raises(TypeError):
        io.atomic_write_bytes(path, object())  # the write fails: the old file stays
    assert path.read_bytes() == b"new" and os.listdir(tmp_path) == ["x.json"]


def test_prepare_output_dir_creates_and_refuses(tmp_path):
    p = io.prepare_output_dir(tmp_path / "a" / "b")
    assert p.is_dir() and os.listdir(p) == []     # the write probe is removed
    for bad in ("", "   ", None):
        with pytest.raises(io.OutputError, match="--out must be a directory path"):
            io.prepare_output_dir(bad)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(io.OutputError, match=r"--results '.*file' exists and is not a directory"):
        io.prepare_output_dir(f, flag="--results")
    # A folder below a file cannot be created, even by root.
    with pytest.raises(io.OutputError, match="is not writable"):
        io.prepare_output_dir(f / "sub")
    assert issubclass(io.OutputError, ValueError)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root can write into a read-only folder")
def test_prepare_output_dir_refuses_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(io.OutputError, match="is not writable"):
            io.prepare_output_dir(ro)
    finally:
        ro.chmod(0o755)


def test_to_jsonable_is_strict_json():
    obj = {"a": np.array([1.0, np.nan, np.inf]), "b": (np.float32(0.5), -math.inf),
           "c": {1: jnp.arange(3)}, "d": np.int64(7), "e": [None, "s", True]}
    got = io.to_jsonable(obj)
    assert got == {"a": [1.0, None, None], "b": [0.5, None], "c": {"1": [0, 1, 2]}, "d": 7,
                   "e": [None, "s", True]}
    assert type(got["d"]) is int and type(got["b"][0]) is float
    json.dumps(got, allow_nan=False)


def test_write_json_csv_and_figure(tmp_path):
    io.write_json(tmp_path / "m.json", {"x": float("nan"), "y": np.arange(2.0)})
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text) == {"x": None, "y": [0.0, 1.0]} and "NaN" not in text
    io.write_csv(tmp_path / "r.csv", [{"a": 1, "b": 2.5, "zz": 0}, {"a": 3, "b": None}], ["a", "b"])
    assert (tmp_path / "r.csv").read_text().splitlines() == ["a,b", "1,2.5", "3,"]
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(1, 1))
    ax.plot([0, 1])
    io.save_figure(fig, tmp_path / "f.png", dpi=20)
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_load_config_file(tmp_path):
    (tmp_path / "c.toml").write_text('n-steps = 3\nlr = 0.05\ncase = "tracking"\n')
    assert io.load_config_file(str(tmp_path / "c.toml")) == {"n_steps": 3, "lr": 0.05,
                                                             "case": "tracking"}
    (tmp_path / "c.json").write_text('{"batch-size": 8}')
    assert io.load_config_file(str(tmp_path / "c.json")) == {"batch_size": 8}
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="must hold a table of settings"):
        io.load_config_file(str(tmp_path / "list.json"))
    (tmp_path / "bad.toml").write_text("= 3")
    with pytest.raises(ValueError, match="cannot parse config file"):
        io.load_config_file(str(tmp_path / "bad.toml"))
    with pytest.raises(ValueError, match="config file not found"):
        io.load_config_file(str(tmp_path / "missing.toml"))


def test_load_gains_round_trip_and_errors_name_the_field(tmp_path):
    g = hj.make_gains(T=[0.08, 0.1, 0.12, 0.3], kappa=[2.0, 3.5], l=[40.0, 55.0], D=[2.0, 0.5])
    path = tmp_path / "gains.json"
    io.write_json(path, {**g.to_dict(), "case": "tracking", "seed": 0})   # extra keys ignored
    back = io.load_gains(path)
    for a, b in zip(g, back):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    cases = [({"T": 0.08, "l": 40.0}, "gains lack kappa"),
             ({"T": [0.08, -1, 0.08, 0.08], "kappa": 2.0, "l": 40.0}, "Gains.T must be > 0"),
             ({"T": 0.08, "kappa": "two", "l": 40.0}, "Gains.kappa must be a number"),
             ({"T": 0.08, "kappa": 2.0, "l": [40.0] * 3}, "Gains.l must have shape (2,)")]
    for data, message in cases:
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError) as info:
            io.load_gains(path)
        assert str(info.value).startswith(f"{path}: ") and message in str(info.value)
        assert "\n" not in str(info.value)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="cannot parse gains file"):
        io.load_gains(path)
    with pytest.raises(ValueError, match="gains file not found"):
        io.load_gains(tmp_path / "none.json")
