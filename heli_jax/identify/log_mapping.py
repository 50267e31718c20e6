"""Which row or column of a lab's log files is which signal: the mapping, written once per setup.

A mapping is a small TOML or JSON file (the format is in ``docs/identify.md``)
with one table per signal:

* ``theta``, ``alpha`` -- the pitch and yaw angles [rad] (required);
* ``V_p``, ``V_y`` -- the pitch and yaw motors' voltages [V] (required);
* ``theta_dot``, ``alpha_dot`` -- the logged rates [rad/s] (optional, both or neither);
* ``t`` -- time [s] (optional: row 0 of every ``.mat`` file, column ``t`` of a CSV);
* ``experiment`` -- a CSV's column of experiment labels (optional).

Each table says where the signal is: ``row`` (a MATLAB/QUARC "To File"
``.mat`` matrix; row 0 is time) with an optional ``file`` (the file's name in
the run) and ``variable`` (the matrix's name in the file), or ``column`` (a
CSV header). And how to read it: the value in SI units is ``sign * scale *
raw + offset`` (``sign`` +1 or -1, ``scale`` > 0, ``offset`` in SI units; the
defaults 1, 1, 0). A top-level ``description`` string is allowed.

:func:`load_mapping` validates a file with one-line errors naming the file and
the signal; :data:`CSV_MAPPING` is the project's own CSV columns.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..cli.io import did_you_mean, load_config_file, one_line
from ..model.params import show

__all__ = ["Signal", "Mapping", "SIGNALS", "REQUIRED", "CSV_MAPPING", "load_mapping",
           "mapping_from_dict"]

SIGNALS = ("t", "theta", "alpha", "V_p", "V_y", "theta_dot", "alpha_dot", "experiment")
REQUIRED = ("theta", "alpha", "V_p", "V_y")
_KEYS = ("file", "variable", "row", "column", "sign", "scale", "offset")
# The names people reach for first, and the signal each means here.
_ALIASES = {"pitch": "theta", "yaw": "alpha", "psi": "alpha", "time": "t", "V_m": "V_p",
            "V_t": "V_y", "pitch_rate": "theta_dot", "yaw_rate": "alpha_dot",
            "psi_dot": "alpha_dot"}


@dataclasses.dataclass(frozen=True)
class Signal:
    """Where one signal is in a log, and how its raw values become SI units.

    Attributes:
      name: the signal (one of :data:`SIGNALS`).
      row: the ``.mat`` matrix's row (``None`` for a CSV); time is row 0.
      column: the CSV header (``None`` for a ``.mat`` file).
      file: ``None`` or the ``.mat`` file's name within the run.
      variable: ``None`` or the matrix's variable name in that file.
      sign: +1 or -1.
      scale: > 0, raw units to SI.
      offset: added after scaling [SI units].
    """

    name: str
    row: int | None = None
    column: str | None = None
    file: str | None = None
    variable: str | None = None
    sign: float = 1.0
    scale: float = 1.0
    offset: float = 0.0

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """``sign * scale * raw + offset`` (float64)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self.sign * self.scale * np.asarray(raw, np.float64) + self.offset

    def place(self) -> str:
        """Where the signal is, for messages (``"measurements.mat row 2"``)."""
        if self.column is not None:
            return f"column {self.column!r}"
        return f"{self.file + ' ' if self.file else ''}row {self.row}"


@dataclasses.dataclass(frozen=True)
class Mapping:
    """A validated mapping: ``kind`` ``"mat"`` (rows) or ``"csv"`` (columns).

    Attributes:
      signals: signal name -> :class:`Signal` (``t`` always present).
      kind: ``"mat"`` or ``"csv"``.
      source: the file it came from, for messages.
    """

    signals: dict
    kind: str
    source: str = "mapping"

    @property
    def label(self) -> str:
        """How messages name the mapping (``"the mapping m.toml"``)."""
        return self.source if self.source.startswith("the ") else f"the mapping {self.source}"

    @property
    def experiment_column(self) -> str | None:
        """The CSV column of experiment labels, or ``None``."""
        sig = self.signals.get("experiment")
        return None if sig is None else sig.column

    def without_rates(self) -> "Mapping":
        """The same mapping with the rates left out (logged rates ignored)."""
        kept = {k: v for k, v in self.signals.items() if k not in ("theta_dot", "alpha_dot")}
        return dataclasses.replace(self, signals=kept)

    def files(self) -> list[str | None]:
        """The distinct ``file`` entries of the signals (``None``: the run's only file).

        Time is row 0 of every file, so it names none.
        """
        out: list[str | None] = []
        for sig in self.signals.values():
            if sig.name != "t" and sig.row is not None and sig.file not in out:
                out.append(sig.file)
        return out


def _fail(source: str, msg: str) -> ValueError:
    where = source if source.startswith("the ") else f"mapping {source}"
    return ValueError(one_line(f"{where}: {msg}"))


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _signal(source: str, name: str, entry: Any) -> Signal:
    """One signal's table, validated."""
    def bad(msg):
        return _fail(source, f"{name}: {msg}")

    if not isinstance(entry, dict):
        raise bad(f"must be a table (row = ... or column = ...), got {show(entry)}")
    unknown = [k for k in entry if k not in _KEYS]
    if unknown:
        hint = did_you_mean(unknown[0], _KEYS)
        raise bad(f"unknown key {unknown[0]!r}{hint}; the keys are {', '.join(_KEYS)}")
    row, column = entry.get("row"), entry.get("column")
    if row is not None and column is not None:
        raise bad("gives both row (a .mat file) and column (a CSV); give one")
    if row is not None:
        if isinstance(row, bool) or not isinstance(row, int) or row < 0:
            raise bad(f"row must be an integer >= 0, got {show(row)}")
        if (row == 0) != (name == "t"):
            raise bad("row 0 is time in the To File layout" if row == 0 else
                      "time is row 0 of every .mat file; give only its scale")
    if column is not None and not (isinstance(column, str) and column.strip()):
        raise bad(f"column must be a non-empty string (a CSV header), got {show(column)}")
    for key in ("file", "variable"):
        v = entry.get(key)
        if v is not None and not (isinstance(v, str) and v.strip()):
            raise bad(f"{key} must be a non-empty string, got {show(v)}")
    if name == "experiment":
        if column is None or len(entry) != 1:
            raise bad("gives only column = \"...\" (a CSV's experiment labels)")
    sign, scale, offset = entry.get("sign", 1), entry.get("scale", 1), entry.get("offset", 0)
    if sign not in (1, -1) or isinstance(sign, bool):
        raise bad(f"sign must be 1 or -1, got {show(sign)}")
    if not (_finite(scale) and scale > 0):
        raise bad(f"scale must be a number > 0 (raw units to SI; a flipped axis is "
                  f"sign = -1), got {show(scale)}")
    if not _finite(offset):
        raise bad(f"offset must be a finite number [SI units], got {show(offset)}")
    if name == "t" and offset != 0:
        raise bad("time takes no offset (only the step matters)")
    return Signal(name=name, row=row, column=column.strip() if column else None,
                  file=entry.get("file"), variable=entry.get("variable"), sign=float(sign),
                  scale=float(scale), offset=float(offset))


def mapping_from_dict(d: Any, source: str = "the mapping") -> Mapping:
    """A validated :class:`Mapping` from the file's table (see the module docstring).

    Raises:
      ValueError: one line, ``"mapping {source}: {signal}: ..."``.
    """
    if not isinstance(d, dict):
        raise _fail(source, f"must be a table of signals, got {show(d)}")
    if "description" in d and not isinstance(d["description"], str):
        raise _fail(source, f"description must be a string, got {show(d['description'])}")
    for key in d:
        if key not in (*SIGNALS, "description"):
            hint = (f" (the {key!r} here is {_ALIASES[key]!r})" if key in _ALIASES else "")
            if not hint:
                hint = did_you_mean(key, SIGNALS)
            raise _fail(source, f"unknown signal {key!r}{hint}; the signals are "
                        f"{', '.join(SIGNALS)}")
    missing = [s for s in REQUIRED if s not in d]
    if missing:
        raise _fail(source, f"{missing[0]} is required (the signals needed: "
                    f"{', '.join(REQUIRED)})")
    if ("theta_dot" in d) != ("alpha_dot" in d):
        raise _fail(source, "theta_dot and alpha_dot go together (give both or neither)")
    signals = {name: _signal(source, name, d[name]) for name in SIGNALS if name in d}
    placed = [s for s in signals.values() if s.name != "experiment" and
              (s.name != "t" or s.row is not None or s.column is not None)]
    kinds = {"mat" if s.row is not None else "csv" if s.column is not None else None
             for s in placed}
    if None in kinds:
        name = next(s.name for s in placed if s.row is None and s.column is None)
        raise _fail(source, f"{name}: says neither row (a .mat file) nor column (a CSV)")
    if len(kinds) != 1:
        raise _fail(source, "mixes rows (.mat files) and columns (CSV); one mapping is for "
                    "one kind of log")
    kind = kinds.pop()
    places: dict = {}
    for s in placed:
        key = (s.file, s.variable, s.row, s.column)
        if s.name != "t" and key in places:
            raise _fail(source, f"{places[key]} and {s.name} both read {s.place()}; each "
                        f"signal has its own row or column")
        places[key] = s.name
    if kind == "mat":
        if "experiment" in signals:
            raise _fail(source, "experiment: a .mat run is one experiment; give each run "
                        "as its own --data")
        t = signals.get("t", Signal("t"))
        signals["t"] = dataclasses.replace(t, row=0)
    else:
        for s in signals.values():
            if s.file is not None or s.variable is not None:
                raise _fail(source, f"{s.name}: file and variable are for .mat rows, not "
                            f"CSV columns")
        signals.setdefault("t", Signal("t", column="t"))
        if signals["t"].column is None:
            signals["t"] = dataclasses.replace(signals["t"], column="t")
    return Mapping(signals=signals, kind=kind, source=source)


def load_mapping(path: str | Path) -> Mapping:
    """A validated :class:`Mapping` from a TOML (``.toml``) or JSON (``.json``) file.

    Raises:
      ValueError: one line naming the file and the signal.
    """
    p = Path(path)
    if p.suffix.lower() not in (".toml", ".json"):
        raise ValueError(one_line(f"mapping {p} must end in .toml or .json, got "
                                  f"{p.suffix or 'no suffix'!r}"))
    if not p.is_file():
        raise ValueError(one_line(f"mapping not found: {p}"))
    try:
        data = load_config_file(str(p))
    except ValueError as e:
        raise _fail(str(p), e) from None
    return mapping_from_dict(data, source=str(p))


CSV_MAPPING = Mapping(
    signals={s: Signal(s, column=s) for s in ("t", "theta", "alpha", "V_p", "V_y")}
    | {"experiment": Signal("experiment", column="experiment")},
    kind="csv", source="the default CSV columns")
