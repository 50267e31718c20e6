"""Result files of every command-line tool: checked output folders, atomic writes, JSON, config files.

* :func:`prepare_output_dir` -- called by every CLI before any simulation: the
  folder exists (or is created) and a file can be written in it. Inside an
  :func:`output_session` (every CLI runs in one, see :mod:`heli_jax.cli.interrupt`)
  the folder is also locked and its outputs are staged: see "Output sessions".
* :func:`atomic_write_bytes` and its users write through a temporary file and
  ``os.replace``, so an interrupted run leaves the old file or the new one,
  never half of one; the file gets the mode the umask gives a new file.
* :func:`to_jsonable` is the one JSON sanitiser: arrays to lists, non-finite
  floats to ``null``.
* :class:`ArgumentParser` -- the tools' flag parser: a bad flag is one line on
  stderr and exit status 2, a flag is never guessed from a prefix, and every
  tool takes ``--no-compile-cache`` and ``--profile-compiles``;
  :func:`one_line` makes any error message one line.

Output sessions
---------------
A command's outputs are written all or nothing. :func:`prepare_output_dir`
takes ``<out>/.lock`` (one run per folder: a second one is refused with one
line naming the first one's pid; the lock of a process that no longer runs is
taken over) and :func:`atomic_write_bytes` writes each file under ``<out>``
into the staging folder ``<out>/.staging`` instead. A command that succeeds
moves the staged files into place (:func:`output_session`); one that fails or
is interrupted leaves the previous results as they were. A staging folder left
by a killed run is removed by the next run, or finished if the kill came
during the moves (a ``COMMIT`` marker lists them). Resume state (checkpoints,
worker files read back during the run) is written in place with
``staged=False``: it must survive an interrupted run.

A file a command reads (:func:`register_input`: config, gains and rig files)
is never replaced by an output: the write is refused with one line (exit 2).
"""
from __future__ import annotations

import argparse
import difflib
import contextlib
import csv
import io
import json
import math
import os
import re
import shutil
import signal
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterable, Iterator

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
    silent ``--iterations``. A value that reads as a number (``-1e-3``) or a
    range of them (``-0.5:0.5``) is a value, never taken for a flag (argparse's
    own test knows plain negative numbers only). ``compile_flags`` (default True) adds
    ``--no-compile-cache`` (:mod:`heli_jax.cli.compile_cache`) and
    ``--profile-compiles`` (:mod:`heli_jax.cli.compile_profile`); a tool that
    measures compiles itself leaves them out.
    """

    def __init__(self, *args: Any, compile_flags: bool = True, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(:[-+]?[\d.eE+-]+)?$")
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


def did_you_mean(word: Any, choices: Any) -> str:
    """`` (did you mean 'x'?)`` for the choice closest to a misspelt ``word``, else ``""``."""
    near = difflib.get_close_matches(str(word), list(choices), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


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


LOCK = ".lock"           # <out>/.lock: the pid of the run writing there
STAGING = ".staging"     # <out>/.staging: a running command's outputs
COMMIT = "COMMIT"        # <out>/.staging/COMMIT: the staged files being moved into place


class _Session:
    """The output folders a running command has opened, and the files it reads."""

    def __init__(self, prog: str):
        self.prog = prog
        self.roots: dict[Path, str] = {}  # locked folders (resolved) -> their part suffix
        self.created: set[Path] = set()   # those this run created (removed again if empty)
        self.inputs: set[Path] = set()  # files read, resolved
        self.commit = False             # set by the command when it succeeded

    def root_of(self, path: Path) -> Path | None:
        path = path.resolve()
        for r in self.roots:
            if path == r or r in path.parents:
                return r
        return None


_session: _Session | None = None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # alive, another user's
        return True
    return True


def _take_lock(root: Path, flag: str, part: str) -> None:
    """Create ``root/.lock<part>`` holding this pid; a live holder's lock is refused."""
    lock = root / (LOCK + part)
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or "0")
            except (OSError, ValueError):
                pid = 0   # unreadable: a run killed while writing its pid
            if pid and pid != os.getpid() and _pid_alive(pid):
                raise OutputError(f"{flag} {str(root)!r} is in use by another run (pid {pid}; "
                                  f"lock file {lock}): wait for it or choose another {flag}")
            lock.unlink(missing_ok=True)   # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        return
    raise OutputError(f"{flag} {str(root)!r}: cannot take the lock file {lock}")


def _move_staged(staging: Path, root: Path) -> None:
    """Move every staged file into place (``os.replace`` each), then drop the staging folder."""
    for src in sorted(staging.rglob("*")):
        if src.is_file() and src != staging / COMMIT:
            dst = root / src.relative_to(staging)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    shutil.rmtree(staging, ignore_errors=True)


def _recover(root: Path, part: str) -> None:
    """Finish the moves of a run killed while committing; drop any other leftover staging."""
    staging = root / (STAGING + part)
    if (staging / COMMIT).is_file():
        _move_staged(staging, root)
    elif staging.exists():
        shutil.rmtree(staging, ignore_errors=True)


def prepare_output_dir(path: str | os.PathLike, flag: str = "--out",
                       writes: Iterable[str] = (), reads: Iterable[Any] = (),
                       part: int | None = None) -> Path:
    """Create ``path`` if needed and check that a file can be written in it.

    In an :func:`output_session` the folder is also locked for this run and its
    outputs are staged (see the module docstring).

    Args:
      path: the output folder.
      flag: the flag that named it, for the messages.
      writes: file names the command will write there, checked now against the
        files it reads (``reads``, and in a session every :func:`register_input`),
        so that a clash is refused before any work.
      reads: the command's input files (None entries are skipped).
      part: this process's index where the processes of one distributed run
        share the folder: each locks and stages its own part (``.lock.p<i>``).

    Raises:
      OutputError: naming ``flag``, if ``path`` is empty, is a file, is not
        writable, is locked by another live run, or holds an input the command
        would overwrite.
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{flag} must be a directory path, got an empty string")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{flag} {str(p)!r} exists and is not a directory")
    existed = p.exists()
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{flag} {str(p)!r} is not writable: {e.strerror or e}") from None
    inputs = {Path(r).resolve() for r in reads if r is not None}
    for name in writes:
        _check_not_input(p / name, flag, inputs)
    s = _session
    if s is not None and s.root_of(p) is None:
        root, suffix = p.resolve(), "" if part is None else f".p{int(part)}"
        _take_lock(root, flag, suffix)
        s.roots[root] = suffix
        if not existed:
            s.created.add(root)
        _recover(root, suffix)
    return p


def register_input(path: str | os.PathLike) -> None:
    """Record that the running command reads ``path``: no output may replace it."""
    if _session is not None:
        _session.inputs.add(Path(path).resolve())


def _check_not_input(path: Path, flag: str = "--out", inputs: set | None = None) -> None:
    inputs = (inputs or set()) | (set() if _session is None else _session.inputs)
    if path.resolve() in inputs:
        raise OutputError(f"refusing to overwrite the input file {str(path)!r} with an output: "
                          f"choose another {flag} (or move the input)")


def staged_path(path: str | os.PathLike) -> Path:
    """Where a write to ``path`` lands now: under ``<out>/.staging`` in a session, else ``path``.

    A command that reads back a file it wrote in this run reads it from here.
    """
    path = Path(path)
    root = None if _session is None else _session.root_of(path)
    if root is None:
        return path
    return root / (STAGING + _session.roots[root]) / path.resolve().relative_to(root)


def as_recorded(text: str | None) -> str | None:
    """``text`` (a path, or a message naming paths) with every staged path of this session
    written as where the file lands once the outputs move in place (relative to the
    working folder where it lies below it): what a results file records of a file that
    the same run wrote and read back (:func:`staged_path`)."""
    if text is None or _session is None:
        return text
    for root, part in _session.roots.items():
        final = os.path.relpath(root) if Path.cwd() in (root, *root.parents) else str(root)
        text = text.replace(str(root / (STAGING + part)), final)
    return text


@contextlib.contextmanager
def output_session(prog: str) -> Iterator[_Session | None]:
    """Run a command's body with staged, locked outputs (see the module docstring).

    The body sets ``session.commit = True`` when it succeeded; the staged files
    are then moved into place, and dropped otherwise (an error, an exception,
    Ctrl-C), with the folder itself if the run created it and left it empty.
    Ctrl-C is ignored during the moves, so that they finish. Yields
    None inside another session of this process (one command run by another):
    the outer one decides.
    """
    global _session
    if _session is not None:
        yield None
        return
    s = _session = _Session(prog)
    try:
        yield s
    except BaseException:
        s.commit = False
        raise
    finally:
        _session = None
        _close(s)


def _close(s: _Session) -> None:
    # A Ctrl-C during the moves is dropped: the command has finished, and the moves take
    # milliseconds (a kill meanwhile is finished by the next run, see _recover).
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if s.commit else None
    try:
        for root, part in s.roots.items():
            staging = root / (STAGING + part)
            if s.commit and staging.exists():
                atomic_write_bytes(staging / COMMIT, b"", staged=False)
                _move_staged(staging, root)
            else:
                shutil.rmtree(staging, ignore_errors=True)
            (root / (LOCK + part)).unlink(missing_ok=True)
            if not s.commit and root in s.created:
                with contextlib.suppress(OSError):   # only if the run left it empty
                    root.rmdir()
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, staged: bool = True) -> None:
    """Write ``data`` to ``path`` via a temporary file and ``os.replace``.

    An interrupted run leaves either the old file or the new one, never half of
    one. The file gets ``0o666 & ~umask``, as ``open`` would give it (``mkstemp``
    alone leaves 0600). In an :func:`output_session` a file under an output
    folder goes to its staging folder (:func:`staged_path`) unless ``staged`` is
    False (resume state, which must outlive an interrupted run).

    Raises:
      OutputError: in a session, if ``path`` is a file the command reads.
    """
    path = Path(path)
    if _session is not None:
        _check_not_input(path, "--out")
        if staged:
            path = staged_path(path)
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


def write_json(path: str | os.PathLike, obj: Any, staged: bool = True) -> None:
    """Atomically write ``obj`` as indented JSON (NaN/inf become null); ``staged``: as
    :func:`atomic_write_bytes`."""
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode(), staged)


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


def _read_input(path: str | os.PathLike, what: str, parse: Any) -> Any:
    """``parse`` of the text of input file ``path`` (a ``what``: "config file"), registered
    as an input (:func:`register_input`); ValueError naming it if missing or unparsable."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{what} not found: {path}")
    register_input(p)
    try:
        return parse(p.read_text())
    except (OSError, ValueError) as e:   # ValueError: JSON's, TOML's and decoding errors
        raise ValueError(f"cannot parse {what} {path}: {e}") from None


def load_config_file(path: str) -> dict:
    """Read a JSON or TOML config file into a flat dict (keys use underscores).

    Raises:
      ValueError: if the file is missing, unreadable, not a flat table, or gives
        a key both with '-' and with '_'.
    """
    def parse(text: str) -> Any:
        if Path(path).suffix.lower() == ".toml":
            return tomllib.loads(text)
        return json.loads(text, object_pairs_hook=_no_duplicate_keys)
    data = _read_input(path, "config file", parse)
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
    from ..model.params import Gains
    data = _read_input(path, "gains file", json.loads)
    try:
        return Gains.from_dict(data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def toml_string(s: str) -> str:
    """``s`` as a TOML basic string: quote, backslash and control characters escaped."""
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def toml_value(v: Any) -> str:
    """``v`` (a string, number or list of them) as a TOML value that reads back equal."""
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)      # ints as ints, floats by repr: they read back bit-identical
