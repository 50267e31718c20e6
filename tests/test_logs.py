"""The CSV log format: a good log reads back, every bad log is one line naming line and column."""
from __future__ import annotations

import numpy as np
import pytest

from heli_jax.logs import LogError, read_log, write_log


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
    elif kind == "voltage":
        rows[5][2] = 30.0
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
    ("voltage", "line 7, column V_y: 30 V is beyond the rig's limit"),
    ("short", "has 3 samples, fewer than the 5"),
])
def test_bad_data_one_line(tmp_path, kind, match):
    header, rows = _bad(kind)
    path = _write(tmp_path / "log.csv", header, rows)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(LogError, match=match) as e:
        read_log(path, v_max=(24.0, 15.0), min_samples=5)
    assert "\n" not in str(e.value) and str(path) in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == before      # nothing written


def test_experiment_label_must_be_one_block(tmp_path):
    rows = [r + [lab] for r, lab in zip(_rows(), "aabbaa")]
    path = _write(tmp_path / "log.csv", HEADER + ["experiment"], rows)
    with pytest.raises(LogError, match="line 6, column experiment: 'a' appeared before"):
        read_log(path)
