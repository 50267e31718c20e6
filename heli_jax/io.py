"""Result files of every command-line tool: checked output folders, atomic writes, JSON, config files.

* :func:`prepare_output_dir` -- called by every CLI before any simulation: the
  folder exists (or is created) and a file can be written in it.
* :func:`atomic_write_bytes` and its users write through a temporary file and
  ``os.replace``, so an interrupted run leaves the old file or the new one,
  never half of one; the file gets the mode the umask gives a new file.
* :func:`to_jsonable` is the one JSON sanitiser: arrays to lists, non-finite
  floats to ``null``.
* :class:`ArgumentParser` -- the tools' flag parser: a bad flag is one line on
  stderr and exit status 2, a flag is never guessed from a prefix, and every
  tool takes ``--no-compile-cache`` and ``--profile-compiles``;
  :func:`one_line` makes any error message one line.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np


class OutputError(ValueError):
    """An output path that cannot be written (reported as one line, exit code 2)."""


class SetEnv(argparse.Action):
    """A flag without a value that sets an environment variable (``const``: its name and
    value) for this process and the workers it starts; the namespace gets no attribute."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest=argparse.SUPPRESS, nargs=0,
                         default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        name, value = self.const
        os.environ[name] = value


def compile_flag_specs() -> tuple[tuple[str, str, str, str], ...]:
    """``(flag, variable, value, help)`` of ``--no-compile-cache`` and ``--profile-compiles``."""
    from . import compile_cache as cc, compile_profile as cp
    return ((cc.FLAG, cc.ENV_VAR, "0", cc.FLAG_HELP), (cp.FLAG, cp.ENV_VAR, "1", cp.FLAG_HELP))


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line (``prog: error: ...``), exit 2.

    ``allow_abbrev`` defaults to False: ``--iter`` is an unknown flag, not a
    silent ``--iterations``. ``compile_flags`` (default True) adds
    ``--no-compile-cache`` (:mod:`heli_jax.compile_cache`) and
    ``--profile-compiles`` (:mod:`heli_jax.compile_profile`); a tool that
    measures compiles itself leaves them out.
    """

    def __init__(self, *args: Any, compile_flags: bool = True, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        if compile_flags:
            for flag, env, value, help_ in compile_flag_specs():
                self.add_argument(flag, action=SetEnv, const=(env, value), help=help_)

    def _get_values(self, action, arg_strings):
        # Python 3.11's argparse reads ``--n=--`` as ``[]`` (it drops the "--"), a list
        # where one value belongs: refuse it as the missing value it is
        if action.nargs is None and action.option_strings and arg_strings == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected one argument")
        return super()._get_values(action, arg_strings)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def one_line(message: Any) -> str:
    """``message`` with every run of whitespace, line breaks included, made one space.

    A tool's error is one line on stderr even where it quotes a value or a path
    that holds a line break.
    """
    return " ".join(str(message).split())


def _no_duplicate_keys(pairs: list) -> dict:
    keys = [k for k, _ in pairs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ValueError(f"gives {', '.join(map(repr, twice))} more than once")
    return dict(pairs)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def prepare_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Create ``path`` if needed and check that a file can be written in it.

    Raises:
      OutputError: naming ``flag``, if ``path`` is empty, is a file, or is not writable.
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{flag} must be a directory path, got an empty string")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{flag} {str(p)!r} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{flag} {str(p)!r} is not writable: {e.strerror or e}") from None
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and ``os.replace``.

    An interrupted run leaves either the old file or the new one, never half of
    one. The file gets ``0o666 & ~umask``, as ``open`` would give it (``mkstemp``
    alone leaves 0600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def to_jsonable(obj: Any) -> Any:
    """Nested dicts, lists, tuples, arrays and scalars as plain JSON values.

    Arrays become (nested) lists, NumPy scalars Python ones, and non-finite
    floats ``None``: JSON has no NaN or inf, and ``null`` is explicit.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)) or hasattr(obj, "__array__"):
        return to_jsonable(np.asarray(obj).tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Atomically write ``obj`` as indented JSON (NaN/inf become null)."""
    atomic_write_bytes(path, (json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n").encode())


def write_csv(path: str | os.PathLike, rows: Iterable[dict], fields: list[str]) -> None:
    """Atomically write ``rows`` (dicts) as CSV with header ``fields``."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_bytes(path, buf.getvalue().encode())


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 120) -> None:
    """Atomically save a matplotlib figure as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def load_config_file(path: str) -> dict:
    """Read a JSON or TOML config file into a flat dict (keys use underscores).

    Raises:
      ValueError: if the file is missing, unreadable, not a flat table, or gives
        a key both with '-' and with '_'.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"config file not found: {path}")
    try:
        if p.suffix.lower() == ".toml":
            data = tomllib.loads(p.read_text())
        else:
            data = json.loads(p.read_text(), object_pairs_hook=_no_duplicate_keys)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError, OSError,
            ValueError) as e:
        raise ValueError(f"cannot parse config file {path}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a table of settings")
    out: dict = {}
    for k, v in data.items():
        key = k.replace("-", "_")
        if key in out:
            raise ValueError(f"config file {path} gives {key!r} twice (with '-' and with '_')")
        out[key] = v
    return out


def load_gains(path: str | os.PathLike) -> Any:
    """:class:`heli_jax.Gains` from a JSON file with keys ``T``, ``kappa``, ``l`` (and ``D``).

    Other keys (a tuner's ``gains.json`` also records its case and settings) are ignored.

    Raises:
      ValueError: naming the file and the missing or invalid entry, or if it is
        missing or not JSON.
    """
    from .params import Gains
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"gains file not found: {path}")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot parse gains file {path}: {e}") from None
    try:
        return Gains.from_dict(data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
