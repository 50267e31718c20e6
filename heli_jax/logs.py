"""The rig log format: reading, validating and writing CSV logs of applied voltages and angles.

A log is a CSV file with a header row and, in SI units, the columns

* ``t`` -- time [s], strictly increasing with a uniform step within an experiment;
* ``V_p``, ``V_y`` -- the voltages applied to the pitch and yaw motors [V];
* ``theta``, ``alpha`` -- the measured pitch and yaw angles [rad];
* ``experiment`` (optional) -- a label per row: consecutive rows with the same
  label are one experiment (a log may hold several; each label is one block).

Row ``k`` says: at time ``t_k`` the encoders read ``(theta_k, alpha_k)``, and
the voltages ``(V_p, V_y)_k`` were applied (held) from ``t_k`` to ``t_{k+1}``:
the zero-order hold of a digital loop. Other columns are ignored. Every
experiment has the same step (it is the step the fit integrates with).

:func:`read_log` refuses bad data with one line that names the file, the line
(the header is line 1) and the column: a missing column, a value that is not a
finite number, time that is not strictly increasing or not uniform, a voltage
beyond the rig's limits, or fewer samples than the method needs. It reads
only; nothing is written, so a bad log leaves every output untouched.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from .io import atomic_write_bytes, one_line

__all__ = ["Log", "LogError", "COLUMNS", "read_log", "write_log", "UNIFORM_TOL"]

COLUMNS = ("t", "V_p", "V_y", "theta", "alpha")
UNIFORM_TOL = 1e-3   # a step may differ from the experiment's first one by 0.1 % of it


class LogError(ValueError):
    """A log that cannot be used: one line naming the file, the line and the column."""


@dataclasses.dataclass(frozen=True)
class Log:
    """A validated log (NumPy float64 arrays, rows in file order).

    Attributes:
      t: (N,) time [s].
      V: (N, 2) applied voltages ``(V_p, V_y)`` [V], held over ``[t_k, t_k+1)``.
      y: (N, 2) measured angles ``(theta, alpha)`` [rad].
      experiment: (N,) int index into ``names`` of each row's experiment.
      names: the experiment labels, in order of appearance.
      dt: the sampling step [s], common to every experiment.
      source: where the log came from (a path), for messages.
    """

    t: np.ndarray
    V: np.ndarray
    y: np.ndarray
    experiment: np.ndarray
    names: tuple
    dt: float
    source: str = "log"

    @property
    def n_samples(self) -> int:
        """Number of rows."""
        return int(self.t.shape[0])

    def blocks(self) -> list[tuple[int, int]]:
        """``(start, stop)`` row ranges of the experiments, in order."""
        edges = np.flatnonzero(np.diff(self.experiment)) + 1
        starts = np.concatenate([[0], edges])
        stops = np.concatenate([edges, [self.n_samples]])
        return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _fail(source: str, msg: str) -> LogError:
    return LogError(one_line(f"{source}: {msg}"))


def _parse(source: str, text: str) -> tuple[dict, list[int]]:
    """The required columns as float arrays (plus the labels) and each row's line number."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise _fail(source, "is empty (no header row)") from None
    except csv.Error as e:
        raise _fail(source, f"line 1: not CSV ({e})") from None
    header = [h.strip() for h in header]
    for c in COLUMNS:
        if c not in header:
            raise _fail(source, f"missing column {c!r} (the header has "
                        f"{', '.join(map(repr, header)) or 'nothing'}; needed: "
                        f"{', '.join(COLUMNS)})")
    twice = sorted({h for h in header if header.count(h) > 1 and h in (*COLUMNS, "experiment")})
    if twice:
        raise _fail(source, f"line 1: column {twice[0]!r} appears more than once")
    idx = {c: header.index(c) for c in COLUMNS}
    exp_col = header.index("experiment") if "experiment" in header else None
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    labels: list[str] = []
    lines: list[int] = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not f.strip() for f in row):
                continue                        # a blank line
            if len(row) < len(header):
                raise _fail(source, f"line {line}: {len(row)} fields, the header has "
                            f"{len(header)}")
            for c, i in idx.items():
                field = row[i].strip()
                try:
                    v = float(field)
                except ValueError:
                    raise _fail(source, f"line {line}, column {c}: not a number: "
                                f"{field[:30]!r}") from None
                if not math.isfinite(v):
                    raise _fail(source, f"line {line}, column {c}: {field} is not finite")
                cols[c].append(v)
            labels.append(row[exp_col].strip() if exp_col is not None else "")
            lines.append(line)
    except csv.Error as e:
        raise _fail(source, f"line {reader.line_num}: not CSV ({e})") from None
    out = {c: np.asarray(v, np.float64) for c, v in cols.items()}
    out["labels"] = labels
    return out, lines


def _experiments(source: str, labels: list[str], lines: list[int]):
    """Each row's experiment index and the labels; each label must be one block of rows."""
    names: list[str] = []
    index = np.empty(len(labels), np.int64)
    for k, lab in enumerate(labels):
        if not names or lab != names[-1]:
            if lab in names:
                raise _fail(source, f"line {lines[k]}, column experiment: {lab!r} appeared "
                            f"before; each experiment must be one block of consecutive rows")
            names.append(lab)
        index[k] = len(names) - 1
    return index, tuple(names)


def _check_time(source: str, t: np.ndarray, experiment: np.ndarray, lines: list[int]) -> float:
    """The common step; raise naming the line if time is not increasing or not uniform."""
    dt = None
    for e in range(int(experiment.max()) + 1 if experiment.size else 0):
        rows = np.flatnonzero(experiment == e)
        if rows.size < 2:
            continue
        steps = np.diff(t[rows])
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            k = rows[bad[0] + 1]
            raise _fail(source, f"line {lines[k]}, column t: time {t[k]:.9g} s is not after "
                        f"{t[k - 1]:.9g} s (time must increase strictly)")
        dt = float(steps[0]) if dt is None else dt
        off = np.flatnonzero(np.abs(steps - dt) > UNIFORM_TOL * dt)
        if off.size:
            k = rows[off[0] + 1]
            raise _fail(source, f"line {lines[k]}, column t: step {steps[off[0]]:.9g} s differs "
                        f"from the log's step {dt:.9g} s (time must be uniform)")
    if dt is None:
        raise _fail(source, "needs at least two samples in one experiment to know its step")
    return dt


def read_log(path: str | Path, *, v_max: tuple | None = None, min_samples: int = 2) -> Log:
    """Read and validate a CSV log (see the module docstring for the format).

    Args:
      path: the CSV file.
      v_max: ``None`` or the rig's limits ``(v_p, v_y)`` [V]; a voltage beyond
        them is an error.
      min_samples: the fewest rows of one experiment the method can use; a
        shorter experiment is an error.

    Returns:
      The :class:`Log`.

    Raises:
      LogError: one line naming the file, the line and the column.
    """
    source = str(path)
    p = Path(path)
    if not p.is_file():
        raise _fail(source, "not found (or not a file)")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise _fail(source, f"cannot be read: {e}") from None
    cols, lines = _parse(source, text)
    if not lines:
        raise _fail(source, f"has a header but no data rows (the method needs at least "
                    f"{min_samples} samples)")
    experiment, names = _experiments(source, cols["labels"], lines)
    dt = _check_time(source, cols["t"], experiment, lines)
    V = np.stack([cols["V_p"], cols["V_y"]], axis=1)
    if v_max is not None:
        for j, c in enumerate(("V_p", "V_y")):
            over = np.flatnonzero(np.abs(V[:, j]) > v_max[j] * (1 + 1e-9))
            if over.size:
                k = over[0]
                raise _fail(source, f"line {lines[k]}, column {c}: {V[k, j]:.6g} V is beyond "
                            f"the rig's limit +-{v_max[j]:g} V")
    for e, name in enumerate(names):
        rows = np.flatnonzero(experiment == e)
        if rows.size < min_samples:
            what = f"experiment {name!r}" if name else "the log"
            raise _fail(source, f"line {lines[rows[0]]}: {what} has {rows.size} samples, "
                        f"fewer than the {min_samples} the method needs")
    return Log(t=cols["t"], V=V, y=np.stack([cols["theta"], cols["alpha"]], axis=1),
               experiment=experiment, names=names, dt=dt, source=source)


def write_log(path: str | Path, t: Any, V: Any, y: Any, experiment: Any = None) -> None:
    """Write a log atomically in the format :func:`read_log` reads (floats by ``repr``).

    Args:
      path: the CSV file.
      t: (N,) time [s]; V: (N, 2) voltages [V]; y: (N, 2) angles [rad].
      experiment: ``None`` or (N,) labels (an ``experiment`` column).
    """
    t, V, y = np.asarray(t, float), np.asarray(V, float), np.asarray(y, float)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(COLUMNS) + ([] if experiment is None else ["experiment"]))
    for k in range(t.shape[0]):
        row = [repr(float(v)) for v in (t[k], V[k, 0], V[k, 1], y[k, 0], y[k, 1])]
        w.writerow(row + ([] if experiment is None else [str(experiment[k])]))
    atomic_write_bytes(path, buf.getvalue().encode())
