"""MATLAB/QUARC "To File" logs: ``.mat`` matrices whose row 0 is time, joined into one run.

A Simulink "To File" block (QUARC's included) saves one matrix per file in the
"Array" format: row 0 is time [s], each further row one signal, one column per
sample. A run is often spread over several such files (the angles in one, the
voltages in another) that share one time base. :func:`read_mat_run` reads the
files a :class:`~heli_jax.identify.log_mapping.Mapping` names, checks that they share
the time base, and builds one :class:`~heli_jax.identify.logs.Log` in SI units.

Every problem is one line naming the file and the signal: a file that is not
a readable ``.mat`` (truncated, MATLAB v7.3/HDF5, not MATLAB at all), a
variable that is missing, not numeric or not a matrix, a row the matrix does
not have, a NaN or infinite value, time that is not strictly increasing or
not uniform, or files whose time bases differ. ``scipy.io.loadmat`` reads the
files.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .log_mapping import Mapping
from ..cli.io import one_line
from .logs import Log, LogError, check_finite, check_length, check_time, fail

__all__ = ["load_matrix", "read_mat_run"]


def _pick(path: str, names: list[str], variable: str | None) -> str:
    """The variable that holds the To File matrix."""
    if variable is not None:
        if variable not in names:
            raise fail(path, f"has no variable {variable!r} (it has "
                       f"{', '.join(map(repr, names)) or 'none'})")
        return variable
    if len(names) == 1:
        return names[0]
    for guess in ("ans", Path(path).stem):      # MATLAB's default and the file's own name
        if guess in names:
            return guess
    raise fail(path, f"holds {len(names)} variables ({', '.join(map(repr, names)) or 'none'}); "
               f"name the one with the log (variable = \"...\" in the mapping)")


def load_matrix(path: str | Path, variable: str | None = None) -> np.ndarray:
    """The To File matrix of a ``.mat`` file: (rows, samples) float64, row 0 time.

    Args:
      path: the file.
      variable: ``None`` (the file's one variable, else ``ans`` or the file's
        own name) or the variable's name.

    Raises:
      LogError: one line naming the file.
    """
    import scipy.io
    src = str(path)
    if not Path(path).is_file():
        raise fail(src, "not found (or not a file)")
    try:
        data = scipy.io.loadmat(src)
    except NotImplementedError:
        raise fail(src, "is a MATLAB v7.3 (HDF5) file; save it as v7 (save(name, '-v7')) "
                   "or v5") from None
    except Exception as e:          # noqa: BLE001  a broken file can fail inside any parser step
        raise fail(src, f"is not a readable MATLAB .mat file ({type(e).__name__}: "
                   f"{str(e)[:120]})") from None
    names = [k for k in data if not k.startswith("__")]
    name = _pick(src, names, variable)
    m = data[name]
    if not isinstance(m, np.ndarray) or m.dtype.kind not in "biuf":
        what = ("a struct or cell array" if isinstance(m, np.ndarray) and m.dtype.kind in "OV"
                else f"of type {getattr(m, 'dtype', type(m).__name__)}")
        raise fail(src, f"variable {name!r} is {what}, not a numeric matrix (a To File block "
                   f"saves one with Save format 'Array')")
    if m.ndim != 2 or m.shape[0] < 2 or m.shape[1] < 2:
        raise fail(src, f"variable {name!r} has shape {m.shape}; the To File layout is a "
                   f"matrix of time (row 0) and at least one signal, one column per sample")
    return np.asarray(m, np.float64)


def _time(path: str, m: np.ndarray, scale: float) -> np.ndarray:
    """Row 0 of ``m`` in seconds, checked finite, increasing and uniform."""
    t = m[0] * scale
    check_finite(path, t, lambda k: f"row 0 (time), sample {k}")

    def where(k):
        hint = ""
        if k == 1 and m.shape[1] < m.shape[0] and np.all(np.diff(m[:, 0]) > 0):
            hint = (" (the matrix looks transposed: time in column 0; the To File layout has "
                    "it in row 0)")
        return f"row 0 (time), sample {k}{hint}"
    check_time(path, t, np.zeros(t.size, np.int64), where)
    return t


def _same_base(a: str, ta: np.ndarray, b: str, tb: np.ndarray, dt: float) -> None:
    if ta.size != tb.size:
        raise LogError(one_line(f"{a} and {b} do not share a time base: {ta.size} samples "
                   f"({ta[0]:.6g} ... {ta[-1]:.6g} s) against {tb.size} "
                   f"({tb[0]:.6g} ... {tb[-1]:.6g} s); one run's files come from one model"))
    off = np.flatnonzero(np.abs(ta - tb) > 1e-3 * dt)
    if off.size:
        k = int(off[0])
        raise LogError(one_line(f"{a} and {b} do not share a time base: sample {k} is at "
                                f"{ta[k]:.9g} s against {tb[k]:.9g} s"))


def _resolve(run: str, paths: list[Path], mapping: Mapping) -> dict:
    """The mapping's file names -> the run's paths."""
    by_name = {p.name: p for p in paths}
    out = {}
    for f in mapping.files():
        if f is None:
            if len(paths) != 1:
                sig = next(s.name for s in mapping.signals.values() if s.row is not None and
                           s.file is None)
                raise fail(run, f"{mapping.label} gives no file for {sig} and "
                           f"the run has {len(paths)} files; name it (file = \"...\")")
            out[None] = paths[0]
            continue
        hit = by_name.get(f) or by_name.get(f + ".mat")
        if hit is None:
            sig = next(s.name for s in mapping.signals.values() if s.file == f)
            raise fail(run, f"has no file {f!r} (named by {mapping.label} for {sig}); the "
                       f"run has {', '.join(sorted(by_name)) or 'no .mat file'}")
        out[f] = hit
    return out


def read_mat_run(paths: list[Path], mapping: Mapping, *, source: str | None = None,
                 min_samples: int = 2) -> Log:
    """One run from the ``.mat`` files ``paths`` that share a time base.

    Args:
      paths: the run's files (the mapping's ``file`` entries name them).
      mapping: a ``"mat"`` :class:`~heli_jax.identify.log_mapping.Mapping`.
      source: how messages name the run (default: the paths, joined by ``,``).
      min_samples: the fewest samples the method can use.

    Returns:
      The :class:`~heli_jax.identify.logs.Log` (one experiment, in SI units).

    Raises:
      LogError: one line naming the file and the signal.
    """
    run = source or ",".join(map(str, paths))
    if mapping.kind != "mat":
        raise fail(run, f"is a .mat run, but {mapping.label} names CSV columns; "
                   f"a .mat log needs rows (row = ...)")
    files = _resolve(run, list(paths), mapping)
    t_scale = mapping.signals["t"].scale
    mats, times = {}, {}
    for f, p in files.items():
        variables = {s.variable for s in mapping.signals.values() if s.name != "t" and
                     s.file == f}
        if len(variables) > 1:
            raise fail(str(p), f"{mapping.label} names two variables of it "
                       f"({', '.join(sorted(repr(v) for v in variables))})")
        mats[f] = load_matrix(p, variables.pop())
        times[f] = _time(str(p), mats[f], t_scale)
    first = next(iter(files))
    t = times[first]
    dt = float(t[1] - t[0])
    for f in files:
        _same_base(str(files[f]), times[f], str(files[first]), t, dt)
    values = {}
    for name, sig in mapping.signals.items():
        if name == "t":
            continue
        m, path = mats[sig.file], str(files[sig.file])
        if sig.row >= m.shape[0]:
            raise fail(path, f"the mapping's {name} is row {sig.row}, but the matrix has rows "
                       f"0 ... {m.shape[0] - 1} (time and {m.shape[0] - 1} signal(s))")
        check_finite(path, m[sig.row], lambda k: f"row {sig.row} ({name}), sample {k} "
                     f"(t = {t[k]:.6g} s)")
        values[name] = sig.apply(m[sig.row])
        check_finite(path, values[name], lambda k: f"row {sig.row} ({name}), sample {k}, "
                     f"times the mapping's scale {sig.scale:g}")
    rates = None
    if "theta_dot" in values:
        rates = np.stack([values["theta_dot"], values["alpha_dot"]], axis=1)
    log = Log(t=t, V=np.stack([values["V_p"], values["V_y"]], axis=1),
              y=np.stack([values["theta"], values["alpha"]], axis=1),
              experiment=np.zeros(t.size, np.int64), names=("",), dt=check_time(
                  run, t, np.zeros(t.size, np.int64), lambda k: f"sample {k}"),
              source=run, rates=rates)
    check_length(log, min_samples, lambda k: f"sample {k}")
    return log
