"""QUARC "To File" .mat runs: files written by scipy.io.savemat read back through a mapping
(rows, sign, scale), several files join into one run, and every broken file or mapping is one
line naming the file and the signal (a seeded fuzz pass included)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from heli_jax.identify.log_mapping import load_mapping, mapping_from_dict
from heli_jax.identify.log_mat import read_mat_run
from heli_jax.identify.log_sources import read_logs, read_run
from heli_jax.identify.logs import LogError

N, DT = 400, 0.002


def _signals():
    t = np.arange(N) * DT
    theta = 0.3 * np.sin(2 * t)
    alpha = 1.5 * t
    return t, theta, alpha, 2 * np.cos(2 * t), 1.5 + 0 * t, 5 + 4 * np.sin(3 * t), 6 * np.cos(t)


def _run(folder, variable="ans"):
    """A closed-loop-like run in two files: angles and rates; voltages (in volts)."""
    t, th, al, thd, ald, vp, vy = _signals()
    folder.mkdir(exist_ok=True)
    scipy.io.savemat(folder / "measurements.mat", {variable: np.stack([t, th, al, thd, ald])})
    scipy.io.savemat(folder / "real_control.mat", {"real_control": np.stack([t, vp, vy])})
    return folder


CLOSED = {
    "theta": {"file": "measurements.mat", "row": 1},
    "alpha": {"file": "measurements.mat", "row": 2},
    "theta_dot": {"file": "measurements.mat", "row": 3},
    "alpha_dot": {"file": "measurements.mat", "row": 4},
    "V_p": {"file": "real_control.mat", "row": 1},
    "V_y": {"file": "real_control.mat", "row": 2},
}


def test_savemat_files_join_into_one_run(tmp_path):
    run = _run(tmp_path / "pd")
    t, th, al, thd, ald, vp, vy = _signals()
    log = read_run(str(run), mapping_from_dict(CLOSED))
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.y, np.stack([th, al], 1))
    np.testing.assert_array_equal(log.V, np.stack([vp, vy], 1))
    np.testing.assert_array_equal(log.rates, np.stack([thd, ald], 1))
    assert log.dt == pytest.approx(DT) and log.names == ("",) and log.source == str(run)
    listed = ",".join(str(run / f) for f in ("real_control.mat", "measurements.mat"))
    again = read_run(listed, mapping_from_dict(CLOSED))
    np.testing.assert_array_equal(again.y, log.y)
    assert read_run(str(run), mapping_from_dict(CLOSED), ignore_rates=True).rates is None


def test_mapping_rows_sign_scale_offset_and_file_suffix(tmp_path):
    run = _run(tmp_path / "r")
    t, th, al, *_ = _signals()
    m = {**CLOSED, "theta": {"file": "measurements", "row": 2, "sign": -1, "scale": 2.0},
         "alpha": {"file": "measurements.mat", "row": 1, "offset": 0.25},
         "t": {"scale": 1e3}}
    m.pop("theta_dot"), m.pop("alpha_dot")
    log = read_run(str(run), mapping_from_dict(m))
    np.testing.assert_allclose(log.y, np.stack([-2 * al, th + 0.25], 1), rtol=1e-15)
    np.testing.assert_allclose(log.t, 1e3 * t) and log.rates is None
    assert log.dt == pytest.approx(1e3 * DT)


def test_single_file_needs_no_file_names_and_picks_the_variable(tmp_path):
    t, th, al, thd, ald, vp, vy = _signals()
    path = tmp_path / "all.mat"
    scipy.io.savemat(path, {"all": np.stack([t, th, al, vp, vy]), "other": np.eye(3)})
    m = mapping_from_dict({"theta": {"row": 1}, "alpha": {"row": 2}, "V_p": {"row": 3},
                           "V_y": {"row": 4}})
    log = read_run(str(path), m)                    # the variable named like the file
    np.testing.assert_array_equal(log.V, np.stack([vp, vy], 1))
    scipy.io.savemat(path, {"a": np.stack([t, th, al, vp, vy]), "b": np.eye(3)})
    with pytest.raises(LogError, match="holds 2 variables .*variable ="):
        read_run(str(path), m)
    m2 = mapping_from_dict({k: {"row": r, "variable": "a"} for k, r in
                            (("theta", 1), ("alpha", 2), ("V_p", 3), ("V_y", 4))})
    np.testing.assert_array_equal(read_run(str(path), m2).y, np.stack([th, al], 1))


def _bad_files(tmp_path):
    """(name, how to break the run, the expected message)."""
    t = np.arange(N) * DT
    ok = np.stack([t, t, t, t, t])
    return [
        ("mismatched time", lambda d: scipy.io.savemat(d / "real_control.mat", {
            "x": np.stack([t[:-5], t[:-5], t[:-5]])}),
         "real_control.mat and .*measurements.mat do not share a time base: 395 samples"),
        ("shifted time", lambda d: scipy.io.savemat(d / "real_control.mat", {
            "x": np.stack([t + 0.5, t, t])}), "do not share a time base: sample 0"),
        ("truncated", lambda d: (d / "measurements.mat").write_bytes(
            (d / "measurements.mat").read_bytes()[:300]), "not a readable MATLAB .mat file"),
        ("not matlab", lambda d: (d / "measurements.mat").write_text("t,theta\n0,0\n"),
         "not a readable MATLAB .mat file"),
        ("empty", lambda d: (d / "measurements.mat").write_bytes(b""),
         "not a readable MATLAB .mat file"),
        ("transposed", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": ok.T}),
         "row 0 \\(time\\), sample 1 .*transposed"),
        ("one row", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": t[None]}),
         "has shape \\(1, 400\\)"),
        ("3-D", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": np.zeros((5, 4, 3))}),
         "has shape \\(5, 4, 3\\)"),
        ("too few rows", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": ok[:3]}),
         "theta_dot is row 3, but the matrix has rows 0 ... 2"),
        ("struct", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": {"time": t}}),
         "is a struct or cell array, not a numeric matrix"),
        ("text", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": "abc"}),
         "not a numeric matrix"),
        ("complex", lambda d: scipy.io.savemat(d / "measurements.mat", {"ans": ok + 1j}),
         "not a numeric matrix"),
        ("non-monotone", lambda d: [scipy.io.savemat(d / f, {"ans": np.stack(
            [np.r_[t[:9], t[7], t[10:]]] * r)}) for f, r in (("measurements.mat", 5),
                                                           ("real_control.mat", 3))],
         "row 0 \\(time\\), sample 9: time 0.014 s is not after 0.016"),
        ("non-uniform", lambda d: [scipy.io.savemat(d / f, {"ans": np.stack(
            [t ** 1.01] * r)}) for f, r in (("measurements.mat", 5), ("real_control.mat", 3))],
         "time must be uniform"),
        ("nan in a signal", lambda d: scipy.io.savemat(d / "real_control.mat", {
            "ans": np.stack([t, t, np.where(t > 0.5, np.nan, t)])}),
         "real_control.mat: row 2 \\(V_y\\), sample 251 \\(t = 0.502 s\\): nan is not finite"),
        ("inf in time", lambda d: scipy.io.savemat(d / "measurements.mat", {
            "ans": np.stack([np.where(t > 0.1, np.inf, t)] + [t] * 4)}),
         "row 0 \\(time\\), sample 51: inf is not finite"),
        ("a file missing", lambda d: (d / "real_control.mat").unlink(),
         "has no file 'real_control.mat' \\(named by the mapping for V_p\\); the run "
         "has measurements.mat"),
        ("v7.3", lambda d: (d / "measurements.mat").write_bytes(
            b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(116) + b"\0" * 8 + b"\x00\x02IM"
            + b"\0" * 400), "v7.3 \\(HDF5\\)|not a readable"),
    ]


@pytest.mark.parametrize("case", range(18))
def test_broken_files_one_line_naming_file_and_signal(tmp_path, case):
    name, breaker, match = _bad_files(tmp_path)[case]
    run = _run(tmp_path / "run")
    breaker(run)
    with pytest.raises(LogError, match=match) as e:
        read_run(str(run), mapping_from_dict(CLOSED))
    assert "\n" not in str(e.value) and str(run) in str(e.value), name


def test_too_short_and_wrong_kind(tmp_path):
    run = _run(tmp_path / "run")
    with pytest.raises(LogError, match="has 400 samples, fewer than the 1000"):
        read_run(str(run), mapping_from_dict(CLOSED), min_samples=1000)
    csv_map = mapping_from_dict({k: {"column": k} for k in ("theta", "alpha", "V_p", "V_y")})
    with pytest.raises(LogError, match="names CSV columns; a .mat log needs rows"):
        read_mat_run([run / "measurements.mat"], csv_map)
    with pytest.raises(LogError, match="a .mat log needs --mapping"):
        read_run(str(run))
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="is a folder with no .mat file"):
        read_run(str(tmp_path / "empty"), mapping_from_dict(CLOSED))


@pytest.mark.parametrize("entry, match", [
    ({"pitch": {"row": 1}}, "unknown signal 'pitch' \\(the 'pitch' here is 'theta'\\)"),
    ({"theta": {"row": 1, "colum": "x"}}, "theta: unknown key 'colum' \\(did you mean 'column'"),
    ({"theta": {"row": -1}}, "theta: row must be an integer >= 0"),
    ({"theta": {"row": 1.0}}, "theta: row must be an integer"),
    ({"theta": {"row": 0}}, "theta: row 0 is time"),
    ({"t": {"row": 2}}, "t: time is row 0"),
    ({"theta": {"row": 1, "column": "x"}}, "gives both row"),
    ({"theta": {"row": 1, "sign": 2}}, "sign must be 1 or -1"),
    ({"theta": {"row": 1, "sign": True}}, "sign must be 1 or -1"),
    ({"theta": {"row": 1, "scale": -1}}, "scale must be a number > 0"),
    ({"theta": {"row": 1, "scale": float("nan")}}, "scale must be a number > 0"),
    ({"theta": {"row": 1, "offset": "x"}}, "offset must be a finite number"),
    ({"theta": {}}, "theta: says neither row"),
    ({"theta": 3}, "theta: must be a table"),
    ({"theta": {"column": "th"}}, "mixes rows"),
    ({"theta_dot": {"row": 3}}, "theta_dot and alpha_dot go together"),
    ({"experiment": {"column": "run"}}, "experiment: a .mat run is one experiment"),
    ({"t": {"scale": 1, "offset": 2}}, "time takes no offset"),
])
def test_bad_mappings_one_line(entry, match):
    base = {"theta": {"row": 1}, "alpha": {"row": 2}, "V_p": {"row": 3}, "V_y": {"row": 4}}
    with pytest.raises(ValueError, match=match) as e:
        mapping_from_dict({**base, **entry}, source="m.toml")
    assert str(e.value).startswith("mapping m.toml: ") and "\n" not in str(e.value)


def test_mapping_files_and_the_count_of_mappings(tmp_path):
    (tmp_path / "m.toml").write_text('theta = {row = 1}\nalpha = {row = 2}\nV_p = {row = 3}\n')
    with pytest.raises(ValueError, match="mapping .*m.toml: V_y is required"):
        load_mapping(tmp_path / "m.toml")
    (tmp_path / "m.toml").write_text("theta = {row = 1\n")
    with pytest.raises(ValueError, match="mapping .*m.toml: cannot parse"):
        load_mapping(tmp_path / "m.toml")
    with pytest.raises(ValueError, match="must end in .toml or .json"):
        load_mapping(tmp_path / "m.yaml")
    with pytest.raises(ValueError, match="--mapping is given 2 times for 3 --data"):
        read_logs(["a", "b", "c"], ["m1.toml", "m2.toml"])


def test_fuzz_mappings_and_bytes_never_escape_as_anything_but_one_line(tmp_path):
    """Random mappings over a good run, and random damage to its files: a Log or one line."""
    rng = np.random.default_rng(20261220)
    run = _run(tmp_path / "run")
    good = {p.name: p.read_bytes() for p in run.iterdir()}
    keys = ["file", "row", "column", "sign", "scale", "offset", "variable", "bogus"]
    values = [1, 2, 5, 0, -1, 1.5, "measurements.mat", "real_control.mat", "nope.mat", None,
              True, [1], {"a": 1}, float("inf"), "", "ans"]
    outcomes = {"log": 0, "error": 0}
    for _ in range(150):
        for name, data in good.items():
            damaged = bytearray(data)
            action = rng.integers(4)
            if action == 1:                     # flip bytes
                for k in rng.integers(0, len(damaged), size=rng.integers(1, 20)):
                    damaged[k] = rng.integers(256)
            elif action == 2:                   # truncate
                damaged = damaged[: rng.integers(0, len(damaged))]
            (run / name).write_bytes(bytes(damaged))
        m = {k: dict(v) for k, v in CLOSED.items()}
        for _ in range(rng.integers(0, 4)):
            sig = list(m)[rng.integers(len(m))]
            key = keys[rng.integers(len(keys))]
            m[sig][key] = values[rng.integers(len(values))]
            if rng.random() < 0.1:
                m.pop(sig)
        try:
            mapping = mapping_from_dict({k: {kk: vv for kk, vv in v.items() if vv is not None}
                                         for k, v in m.items()})
            read_run(str(run), mapping)
            outcomes["log"] += 1
        except ValueError as e:                 # LogError is a ValueError
            assert "\n" not in str(e) and str(e)
            outcomes["error"] += 1
    assert outcomes["log"] > 5 and outcomes["error"] > 50, outcomes


def test_the_documented_mappings_load():
    """docs/identify.md's TOML examples are valid; the Aero one is the shipped file."""
    import pathlib
    import re
    import tomllib
    root = pathlib.Path(__file__).resolve().parents[1]
    blocks = re.findall(r"```toml\n(.*?)```", (root / "docs" / "identify.md").read_text(),
                        re.S)
    assert len(blocks) == 2
    maps = [mapping_from_dict(tomllib.loads(b)) for b in blocks]
    assert maps[0].kind == "mat" and maps[1].kind == "csv"
    shipped = load_mapping(root / "mappings" / "quanser_aero_closed_loop.toml")
    assert maps[0].signals == shipped.signals
    assert maps[1].signals["V_y"].sign == -1 and maps[1].experiment_column == "run"


def test_run_specs_as_people_type_them(tmp_path):
    run = _run(tmp_path / "run")
    m = mapping_from_dict(CLOSED)
    spec = f"{run / 'measurements.mat'}, {run / 'real_control.mat'},"
    assert read_run(spec, m).n_samples == N
    with pytest.raises(LogError, match="--data must name a log"):
        read_run("  ", m)
    with pytest.raises(ValueError, match="names .* twice; each run is given once"):
        read_logs([str(run), str(run) + "/"], [])
    with pytest.raises(ValueError, match="theta and alpha both read measurements.mat row 1"):
        mapping_from_dict({**CLOSED, "alpha": CLOSED["theta"]})
    t = np.arange(N) * DT
    scipy.io.savemat(run / "real_control.mat", {"ans": np.stack([t, 1e3 * t, t])})
    big = {**CLOSED, "V_p": {"file": "real_control.mat", "row": 1, "scale": 1e308}}
    with pytest.raises(LogError, match="row 1 \\(V_p\\), sample 1, times the mapping's scale"):
        read_run(str(run), mapping_from_dict(big))
