"""The CSV log format: a good log reads back, every bad log is one line naming line and column;
files as spreadsheets save them (BOM, CRLF, ';' and decimal commas, UTF-16) read the same;
a mapping renames, flips and scales columns; several logs join into one."""
from __future__ import annotations

import numpy as np
import pytest

from heli_jax.identify.log_mapping import mapping_from_dict
from heli_jax.identify.logs import LogError, join_logs, read_log, write_log


def _good(n=50, dt=1e-3):
    t = np.arange(n) * dt
    V = np.stack([np.sin(t), np.cos(t)], axis=1)
    y = np.stack([0.1 * t, -0.2 * t], axis=1)
    return t, V, y


def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(map(str, r)) + "\n"
                                                      for r in rows))
    return path


def test_round_trip_with_experiments_and_extra_columns(tmp_path):
    t, V, y = _good(40)
    exp = ["a"] * 20 + ["b"] * 20
    write_log(tmp_path / "log.csv", t, V, y, exp)
    log = read_log(tmp_path / "log.csv")
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.V, V)
    np.testing.assert_array_equal(log.y, y)
    assert log.names == ("a", "b") and log.blocks() == [(0, 20), (20, 40)]
    assert log.dt == pytest.approx(1e-3)
    rows = [[k * 0.01, 1.0, 2.0, 0.0, 0.0, "junk"] for k in range(5)]
    log = read_log(_write(tmp_path / "x.csv", ["t", "V_p", "V_y", "theta", "alpha", "note"],
                          rows))
    assert log.n_samples == 5 and log.names == ("",)


HEADER = ["t", "V_p", "V_y", "theta", "alpha"]


def _rows(n=6):
    return [[k * 0.01, 1.0, 2.0, 0.0, 0.0] for k in range(n)]


def _bad(kind):
    rows = _rows()
    header = list(HEADER)
    if kind == "missing":
        header, rows = header[:-1], [r[:-1] for r in rows]
    elif kind == "nan":
        rows[3][3] = "nan"
    elif kind == "inf":
        rows[2][1] = "inf"
    elif kind == "text":
        rows[4][4] = "abc"
    elif kind == "non-monotone":
        rows[3][0] = rows[2][0]
    elif kind == "non-uniform":
        rows[4][0] += 0.003
    elif kind == "short":
        rows = rows[:3]
    return header, rows


@pytest.mark.parametrize("kind, match", [
    ("missing", "missing column 'alpha'"),
    ("nan", "line 5, column theta: nan is not finite"),
    ("inf", "line 4, column V_p: inf is not finite"),
    ("text", "line 6, column alpha: not a number"),
    ("non-monotone", "line 5, column t: .* not after"),
    ("non-uniform", "line 6, column t: step .* uniform"),
    ("short", "has 3 samples, fewer than the 5"),
])
def test_bad_data_one_line(tmp_path, kind, match):
    header, rows = _bad(kind)
    path = _write(tmp_path / "log.csv", header, rows)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(LogError, match=match) as e:
        read_log(path, min_samples=5)
    assert "\n" not in str(e.value) and str(path) in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == before      # nothing written


def test_experiment_label_must_be_one_block(tmp_path):
    rows = [r + [lab] for r, lab in zip(_rows(), "aabbaa")]
    path = _write(tmp_path / "log.csv", HEADER + ["experiment"], rows)
    with pytest.raises(LogError, match="line 6, column experiment: 'a' appeared before"):
        read_log(path)


def _text(t, V, y):
    lines = ["t,V_p,V_y,theta,alpha"]
    lines += [",".join(repr(float(v)) for v in (t[k], *V[k], *y[k])) for k in range(t.size)]
    return lines


@pytest.mark.parametrize("encoding, newline, delim", [
    ("utf-8-sig", "\r\n", ","),            # Excel's "CSV UTF-8"
    ("utf-8-sig", "\n", ","),
    ("utf-8", "\r\n", ","),
    ("utf-16", "\r\n", "\t"),             # Excel's "Unicode text"
    ("cp1252", "\r\n", ";"),               # a German Excel: ';' and decimal commas
])
def test_spreadsheet_files_read_like_any_other(tmp_path, encoding, newline, delim):
    t, V, y = _good(30)
    write_log(tmp_path / "plain.csv", t, V, y)
    plain = read_log(tmp_path / "plain.csv")
    lines = _text(t, V, y)
    if delim != ",":
        lines = [ln.replace(",", delim) for ln in lines]
        if delim == ";":
            lines = [ln.replace(".", ",") for ln in lines]
    lines[0] += delim + "note \u00b0"                   # a non-ASCII extra column
    path = tmp_path / "sheet.csv"
    path.write_bytes((newline.join(lines) + newline).encode(encoding))
    log = read_log(path)
    for a, b in ((log.t, plain.t), (log.V, plain.V), (log.y, plain.y)):
        np.testing.assert_array_equal(a, b)
    assert log.dt == plain.dt and log.names == plain.names


def test_bom_header_with_quotes_and_a_bad_value_still_names_the_column(tmp_path):
    path = tmp_path / "log.csv"
    path.write_bytes(b'\xef\xbb\xbf"t","V_p","V_y","theta","alpha"\r\n0,1,2,0,0\r\n'
                     b'0.001,1,x,0,0\r\n')
    with pytest.raises(LogError, match="line 3, column V_y: not a number: 'x'"):
        read_log(path)


def test_mapping_renames_flips_and_scales_csv_columns(tmp_path):
    t, V, y = _good(40)
    exp = ["a"] * 20 + ["b"] * 20
    rows = [[1e3 * t[k], -V[k, 0], V[k, 1], y[k, 0] / np.deg2rad(1.0), y[k, 1], 5.0, -2.0,
             exp[k]] for k in range(t.size)]
    path = _write(tmp_path / "lab.csv", ["time_ms", "Vm", "Vt", "pitch_deg", "yaw", "pd", "yd",
                                         "run"], rows)
    mapping = mapping_from_dict({
        "t": {"column": "time_ms", "scale": 1e-3},
        "V_p": {"column": "Vm", "sign": -1}, "V_y": {"column": "Vt"},
        "theta": {"column": "pitch_deg", "scale": np.deg2rad(1.0)},
        "alpha": {"column": "yaw", "offset": 0.5},
        "theta_dot": {"column": "pd"}, "alpha_dot": {"column": "yd", "sign": -1},
        "experiment": {"column": "run"}})
    log = read_log(path, mapping=mapping)
    np.testing.assert_allclose(log.t, t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log.V, V, rtol=1e-12)
    np.testing.assert_allclose(log.y, y + [0.0, 0.5], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(log.rates, np.tile([5.0, 2.0], (40, 1)))
    assert log.names == ("a", "b") and log.dt == pytest.approx(1e-3)
    del mapping.signals["experiment"]                   # a mapped column must be there
    bad = mapping_from_dict({**{k: {"column": v.column} for k, v in mapping.signals.items()},
                             "experiment": {"column": "session"}})
    with pytest.raises(LogError, match="missing column 'session'"):
        read_log(path, mapping=bad)


def test_join_keeps_runs_apart_and_refuses_another_step(tmp_path):
    t, V, y = _good(30)
    write_log(tmp_path / "a.csv", t, V, y)
    write_log(tmp_path / "b.csv", t, V, y, ["x"] * 10 + ["y"] * 20)
    write_log(tmp_path / "c.csv", 2 * t, V, y)
    a, b, c = (read_log(tmp_path / f"{n}.csv") for n in "abc")
    log = join_logs([a, b, a])
    assert log.names == (a.source, f"{b.source}:x", f"{b.source}:y", a.source + "'")
    assert log.blocks() == [(0, 30), (30, 40), (40, 60), (60, 90)]
    np.testing.assert_array_equal(log.y, np.concatenate([y, y, y]))
    with pytest.raises(LogError, match="c.csv: its step 0.002 s differs from .*a.csv's 0.001"):
        join_logs([a, c])
