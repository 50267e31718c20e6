"""The rig log: one validated record of applied voltages and measured angles, and its CSV format.

A :class:`Log` holds, in SI units, time ``t`` [s], the voltages ``V =
(V_p, V_y)`` [V] and the angles ``y = (theta, alpha)`` [rad], optionally the
logged rates ``(theta_dot, alpha_dot)`` [rad/s], cut into experiments. Row
``k`` says: at time ``t_k`` the encoders read ``(theta_k, alpha_k)``, and the
voltages ``(V_p, V_y)_k`` were applied (held) from ``t_k`` to ``t_{k+1}``: the
zero-order hold of a digital loop. Every experiment has the same uniform step
(it is the step the fit integrates with).

The CSV format (:func:`read_log`, :func:`write_log`) has a header row and the
columns

* ``t`` -- time [s], strictly increasing with a uniform step within an experiment;
* ``V_p``, ``V_y`` -- the voltages applied to the pitch and yaw motors [V];
* ``theta``, ``alpha`` -- the measured pitch and yaw angles [rad];
* ``experiment`` (optional) -- a label per row: consecutive rows with the same
  label are one experiment (a log may hold several; each label is one block).

Other columns are ignored; a :class:`~heli_jax.identify.log_mapping.Mapping` names other
columns, with sign, scale and offset. Files as spreadsheets save them read the
same: a UTF-8 or UTF-16 byte-order mark, CRLF line ends, ``;`` or tab
delimiters with decimal commas, Windows-1252 text.

:func:`read_log` refuses bad data with one line that names the file, the line
(the header is line 1) and the column: a missing column, a value that is not a
finite number, time that is not strictly increasing or not uniform, or fewer
samples than the method needs. It reads only; nothing is written, so a bad
log leaves every output untouched. The MATLAB ``.mat`` reader is
:mod:`heli_jax.identify.log_mat`; the checks against a rig are :mod:`heli_jax.identify.log_checks`.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..cli.io import atomic_write_bytes, one_line
from .log_mapping import CSV_MAPPING, Mapping

__all__ = ["Log", "LogError", "COLUMNS", "read_log", "write_log", "join_logs", "check_time",
           "check_finite", "UNIFORM_TOL"]

COLUMNS = ("t", "V_p", "V_y", "theta", "alpha")
UNIFORM_TOL = 1e-3   # a step may differ from the experiment's first one by 0.1 % of it


class LogError(ValueError):
    """A log that cannot be used: one line naming the file, the place and the signal."""


@dataclasses.dataclass(frozen=True)
class Log:
    """A validated log (NumPy float64 arrays, rows in file order).

    Attributes:
      t: (N,) time [s], increasing within each experiment.
      V: (N, 2) applied voltages ``(V_p, V_y)`` [V], held over ``[t_k, t_k+1)``.
      y: (N, 2) measured angles ``(theta, alpha)`` [rad].
      experiment: (N,) int index into ``names`` of each row's experiment.
      names: the experiment labels, in order of appearance.
      dt: the sampling step [s], common to every experiment.
      source: where the log came from (paths), for messages.
      rates: ``None`` or (N, 2) logged rates ``(theta_dot, alpha_dot)`` [rad/s].
      notes: what reading or checking changed (clipped voltages...), one line each.
    """

    t: np.ndarray
    V: np.ndarray
    y: np.ndarray
    experiment: np.ndarray
    names: tuple
    dt: float
    source: str = "log"
    rates: np.ndarray | None = None
    notes: tuple = ()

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


def fail(source: str, msg: str) -> LogError:
    """The one-line :class:`LogError` ``"{source}: {msg}"``."""
    return LogError(one_line(f"{source}: {msg}"))


def check_finite(source: str, values: np.ndarray, where: Callable[[int], str]) -> None:
    """Raise naming ``where(k)`` for the first sample ``k`` that is NaN or infinite."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise fail(source, f"{where(int(bad[0]))}: {values[bad[0]]} is not finite")


def check_time(source: str, t: np.ndarray, experiment: np.ndarray,
               where: Callable[[int], str]) -> float:
    """The common step of every experiment of ``t``.

    Raises:
      LogError: naming ``where(k)`` (the place of sample ``k``) if time is not
        strictly increasing or not uniform within an experiment, or if no
        experiment has two samples.
    """
    dt = None
    for e in range(int(experiment.max()) + 1 if experiment.size else 0):
        rows = np.flatnonzero(experiment == e)
        if rows.size < 2:
            continue
        steps = np.diff(t[rows])
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            k = rows[bad[0] + 1]
            raise fail(source, f"{where(k)}: time {t[k]:.9g} s is not after "
                       f"{t[k - 1]:.9g} s (time must increase strictly)")
        dt = float(steps[0]) if dt is None else dt
        off = np.flatnonzero(np.abs(steps - dt) > UNIFORM_TOL * dt)
        if off.size:
            k = rows[off[0] + 1]
            raise fail(source, f"{where(k)}: step {steps[off[0]]:.9g} s differs from the "
                       f"log's step {dt:.9g} s (time must be uniform)")
    if dt is None:
        raise fail(source, "needs at least two samples in one experiment to know its step")
    return dt


def check_length(log: Log, min_samples: int, where: Callable[[int], str]) -> None:
    """Raise if an experiment of ``log`` has fewer than ``min_samples`` rows."""
    for (a, b), name in zip(log.blocks(), log.names):
        if b - a < min_samples:
            what = f"experiment {name!r}" if name else "the log"
            raise fail(log.source, f"{where(a)}: {what} has {b - a} samples, fewer than the "
                       f"{min_samples} the method needs")


def experiments(source: str, labels: list[str], where: Callable[[int], str]):
    """Each row's experiment index and the labels; each label must be one block of rows."""
    names: list[str] = []
    index = np.empty(len(labels), np.int64)
    for k, lab in enumerate(labels):
        if not names or lab != names[-1]:
            if lab in names:
                raise fail(source, f"{where(k)}: {lab!r} appeared before; each experiment "
                           f"must be one block of consecutive rows")
            names.append(lab)
        index[k] = len(names) - 1
    return index, tuple(names)


def _decode(source: str, data: bytes) -> str:
    """The text of a file as spreadsheets save it: BOMs, UTF-8, UTF-16, Windows-1252."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        codecs = ("utf-16",)
    else:
        codecs = ("utf-8-sig", "cp1252")    # Excel's plain "CSV" is Windows-1252
    for codec in codecs:
        try:
            return data.decode(codec)
        except UnicodeDecodeError:
            continue
    raise fail(source, f"cannot be read as text ({' or '.join(codecs)})")


def _delimiter(text: str) -> str:
    """``,``, ``;`` or tab: the one the header line uses most (``,`` if none)."""
    header = text.split("\n", 1)[0]
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] else ","


def _number(field: str, decimal_comma: bool) -> float:
    try:
        return float(field)
    except ValueError:
        if decimal_comma and field.count(",") == 1:     # "0,002" from a German spreadsheet
            return float(field.replace(",", "."))
        raise


def parse_csv(source: str, data: bytes, columns: dict[str, str], label: str | None,
              label_required: bool = False) -> tuple[dict, list[str], list[int]]:
    """The columns of a CSV file as float arrays, each row's label and line number.

    Args:
      source: the file, for messages.
      data: the file's bytes.
      columns: signal -> header name of each column to read.
      label: ``None`` or the header name of the experiment labels.
      label_required: whether the labels' column must be there (else optional).

    Returns:
      ``(signal -> (N,) array, labels, line numbers)``.
    """
    text = _decode(source, data)
    delim = _delimiter(text)
    reader = csv.reader(io.StringIO(text, newline=None), delimiter=delim)
    try:
        header = next(reader)
    except StopIteration:
        raise fail(source, "is empty (no header row)") from None
    except csv.Error as e:
        raise fail(source, f"line 1: not CSV ({e})") from None
    header = [h.strip() for h in header]
    for c in [*columns.values(), *([label] if label and label_required else [])]:
        if c not in header:
            raise fail(source, f"missing column {c!r} (the header has "
                       f"{', '.join(map(repr, header)) or 'nothing'}; needed: "
                       f"{', '.join(columns.values())})")
    wanted = [*columns.values(), *([label] if label else [])]
    twice = sorted({h for h in header if header.count(h) > 1 and h in wanted})
    if twice:
        raise fail(source, f"line 1: column {twice[0]!r} appears more than once")
    idx = {s: header.index(c) for s, c in columns.items()}
    names = {s: c if c == s else f"{c} ({s})" for s, c in columns.items()}
    exp_col = header.index(label) if label and label in header else None
    need = max([*idx.values(), exp_col or 0]) + 1
    cols: dict[str, list] = {s: [] for s in columns}
    labels: list[str] = []
    lines: list[int] = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not f.strip() for f in row):
                continue                        # a blank line
            if len(row) < need:
                raise fail(source, f"line {line}: {len(row)} fields, the header has "
                           f"{len(header)}")
            for s, i in idx.items():
                field = row[i].strip()
                try:
                    v = _number(field, delim != ",")
                except ValueError:
                    raise fail(source, f"line {line}, column {names[s]}: not a number: "
                               f"{field[:30]!r}") from None
                if not math.isfinite(v):
                    raise fail(source, f"line {line}, column {names[s]}: {field} is not "
                               f"finite")
                cols[s].append(v)
            labels.append(row[exp_col].strip() if exp_col is not None else "")
            lines.append(line)
    except csv.Error as e:
        raise fail(source, f"line {reader.line_num}: not CSV ({e})") from None
    return {s: np.asarray(v, np.float64) for s, v in cols.items()}, labels, lines


def read_log(path: str | Path, *, mapping: Mapping | None = None, min_samples: int = 2) -> Log:
    """Read and validate a CSV log (see the module docstring for the format).

    Args:
      path: the CSV file.
      mapping: ``None`` (the columns of :data:`COLUMNS`) or a
        :class:`~heli_jax.identify.log_mapping.Mapping` naming the columns, with their
        signs, scales and offsets, and optional rate columns.
      min_samples: the fewest rows of one experiment the method can use; a
        shorter experiment is an error.

    Returns:
      The :class:`Log`, in SI units after the mapping.

    Raises:
      LogError: one line naming the file, the line and the column.
    """
    mapping = CSV_MAPPING if mapping is None else mapping
    source = str(path)
    p = Path(path)
    if not p.is_file():
        raise fail(source, "not found (or not a file)")
    if mapping.kind != "csv":
        raise fail(source, f"is read as CSV, but {mapping.label} names .mat "
                   f"rows; a CSV log needs columns (column = \"...\")")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise fail(source, f"cannot be read: {e.strerror or e}") from None
    signals = {s: sig for s, sig in mapping.signals.items() if s != "experiment"}
    cols, labels, lines = parse_csv(source, data, {s: sig.column for s, sig in signals.items()},
                                    mapping.experiment_column, mapping is not CSV_MAPPING)
    if not lines:
        raise fail(source, f"has a header but no data rows (the method needs at least "
                   f"{min_samples} samples)")
    values = {s: sig.apply(cols[s]) for s, sig in signals.items()}
    for s, sig in signals.items():
        check_finite(source, values[s], lambda k: f"line {lines[k]}, column {sig.column} "
                     f"({s}) after the mapping's scale")

    def where_t(k):
        return f"line {lines[k]}, column {signals['t'].column}"
    experiment, names = experiments(source, labels, lambda k: f"line {lines[k]}, column "
                                    f"{mapping.experiment_column}")
    dt = check_time(source, values["t"], experiment, where_t)
    rates = None
    if "theta_dot" in values:
        rates = np.stack([values["theta_dot"], values["alpha_dot"]], axis=1)
    log = Log(t=values["t"], V=np.stack([values["V_p"], values["V_y"]], axis=1),
              y=np.stack([values["theta"], values["alpha"]], axis=1), experiment=experiment,
              names=names, dt=dt, source=source, rates=rates)
    check_length(log, min_samples, lambda k: f"line {lines[k]}")
    return log


def join_logs(logs: list[Log]) -> Log:
    """Several logs as one, each experiment kept apart (one identification, several runs).

    The experiments are named ``"{log's source}"`` (a log with one unnamed
    experiment) or ``"{source}:{label}"``. Rates are kept only if every log
    has them (a note says when some are dropped); notes are kept.

    Raises:
      LogError: naming both files, if two logs have different steps.
    """
    if not logs:
        raise LogError("no log given")
    if len(logs) == 1:
        return logs[0]
    first = logs[0]
    for log in logs[1:]:
        if abs(log.dt - first.dt) > UNIFORM_TOL * first.dt:
            raise LogError(one_line(
                f"{log.source}: its step {log.dt:.9g} s differs from {first.source}'s "
                f"{first.dt:.9g} s; the logs of one identification share one step"))
    names: list[str] = []
    experiment = []
    for log in logs:
        experiment.append(log.experiment + len(names))
        for label in log.names:
            name = log.source if len(log.names) == 1 and not label else f"{log.source}:{label}"
            while name in names:                # the same file given twice
                name += "'"
            names.append(name)
    notes = tuple(n for log in logs for n in log.notes)
    rates = None
    with_rates = [log.rates is not None for log in logs]
    if all(with_rates):
        rates = np.concatenate([log.rates for log in logs])
    elif any(with_rates):
        none = ", ".join(log.source for log in logs if log.rates is None)
        notes += (f"logged rates dropped: {none} logged none",)
    return Log(t=np.concatenate([log.t for log in logs]),
               V=np.concatenate([log.V for log in logs]),
               y=np.concatenate([log.y for log in logs]),
               experiment=np.concatenate(experiment).astype(np.int64), names=tuple(names),
               dt=first.dt, source=" + ".join(log.source for log in logs), rates=rates,
               notes=notes)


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
