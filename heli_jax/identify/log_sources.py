"""From what a user names on the command line to checked logs: one way in for every tool.

A *run* is one recording. ``--data`` names it as

* a CSV file (any suffix but ``.mat``), read with the mapping's columns or the
  project's own (:data:`~heli_jax.identify.logs.COLUMNS`);
* a ``.mat`` file, a folder of ``.mat`` files, or ``.mat`` files joined by
  commas (``a.mat,b.mat``): one run whose files share a time base, read
  with the mapping's rows (:mod:`heli_jax.identify.log_mat`).

``--mapping`` is given once for every run, or once per run in order
(``docs/identify.md`` has the format). Several runs feed one identification:
:func:`~heli_jax.identify.logs.join_logs` keeps each as its own experiment.
:func:`read_logs` reads and validates every run; :func:`check_logs` checks
each against the rig (:mod:`heli_jax.identify.log_checks`). :func:`add_log_arguments`
and :func:`allow_from_args` give a tool these flags.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from .log_checks import FLAGS, Allow, check_log
from .log_mapping import Mapping, load_mapping
from .log_mat import read_mat_run
from .logs import Log, LogError, fail, read_log

__all__ = ["read_run", "read_logs", "check_logs", "add_log_arguments", "allow_from_args"]

_ALLOW_HELP = {
    "angles": "accept angles beyond the rig's pitch range, or a free axis faster than "
              "20 rad/s (degrees are the usual cause)",
    "step": "accept a sample step far from the rig's loop period (milliseconds are the "
            "usual cause)",
    "voltage": "clip voltages beyond 3x the rig's limits instead of refusing the log",
    "rates": "accept logged rates that disagree with the angles' derivative",
    "still": "accept a log with constant voltages or angles that do not move",
}


def _mat_paths(spec: str) -> tuple[list[Path], bool] | None:
    """The ``.mat`` files of a run spec, and whether the user listed them; ``None``: a CSV."""
    if not spec.strip():
        raise LogError("--data must name a log (a file or a folder), got an empty string")
    p = Path(spec)
    if p.is_dir():
        try:
            files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".mat" and f.is_file())
            runs = [] if files else sorted(d.name for d in p.iterdir()
                                           if d.is_dir() and any(d.glob("*.mat")))
        except OSError as e:
            raise fail(spec, f"cannot be listed: {e.strerror or e}") from None
        if not files:
            hint = (f"; its folders {', '.join(runs)} hold runs: give each as its own --data"
                    if runs else "; give a CSV log by its file name")
            raise fail(spec, f"is a folder with no .mat file (a folder is one run of .mat "
                       f"files{hint})")
        return files, False
    if p.is_file():
        return ([p], True) if p.suffix.lower() == ".mat" else None
    parts = [s.strip() for s in spec.split(",") if s.strip()]
    if len(parts) > 1:
        for s in parts:
            if not Path(s).is_file():
                raise fail(s, f"not found (or not a file), in --data {spec!r}")
            if Path(s).suffix.lower() != ".mat":
                raise fail(s, "only .mat files join into one run (a CSV log is one file)")
        names = [Path(s).name for s in parts]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise fail(spec, f"names {twice[0]!r} twice; the files of one run have distinct "
                       f"names (the mapping's file entries)")
        return [Path(s) for s in parts], True
    if p.suffix.lower() == ".mat":
        raise fail(spec, "not found (or not a file)")
    return None


def read_run(spec: str, mapping: Mapping | None = None, *, min_samples: int = 2,
             ignore_rates: bool = False) -> Log:
    """One run (see the module docstring), validated, in SI units.

    Args:
      spec: a CSV file, a ``.mat`` file, a folder of ``.mat`` files or
        comma-joined ``.mat`` files.
      mapping: ``None`` (the project's CSV columns) or a :class:`Mapping`.
      min_samples: the fewest samples the method can use.
      ignore_rates: leave logged rates out, even if the mapping names them.

    Raises:
      LogError: one line naming the file and the signal.
    """
    if mapping is not None and ignore_rates:
        mapping = mapping.without_rates()
    if spec.strip(" ,") != spec and not Path(spec).exists():
        spec = spec.strip(" ,")                 # "a.mat," from a shell loop
    mats = _mat_paths(spec)
    if mats is None:
        return read_log(spec, mapping=mapping, min_samples=min_samples)
    paths, listed = mats
    if mapping is None:
        raise fail(spec, "a .mat log needs --mapping FILE: which row of which file is which "
                   "signal (docs/identify.md)")
    log = read_mat_run(paths, mapping, source=spec, min_samples=min_samples)
    if listed and len(paths) > 1:
        used = {f if f.endswith(".mat") else f + ".mat" for f in mapping.files() if f}
        unused = [p.name for p in paths if p.name not in used]
        if unused:
            log = dataclasses.replace(log, notes=log.notes + (
                f"{spec}: ignored {', '.join(unused)} (the mapping names no signal in it)",))
    return log


def read_logs(specs: list[str], mappings: list[str] | None = None, *, min_samples: int = 2,
              ignore_rates: bool = False) -> list[Log]:
    """Every run named by ``specs``, each with its mapping file.

    Args:
      specs: the runs (``--data``, in order).
      mappings: ``None``/empty (the project's CSV columns), one mapping file for
        every run, or one per run.

    Raises:
      LogError or ValueError: one line naming the file and the signal.
    """
    mappings = list(mappings or [])
    if len(mappings) not in (0, 1, len(specs)):
        raise ValueError(f"--mapping is given {len(mappings)} times for {len(specs)} --data; "
                         f"give it once (for every log) or once per --data")
    seen = [str(Path(s).resolve()) if s.strip() else s for s in specs]
    twice = [s for k, s in enumerate(specs) if seen[k] in seen[:k]]
    if twice:
        raise ValueError(f"--data names {twice[0]!r} twice; each run is given once")
    loaded = {m: load_mapping(m) for m in mappings}
    chosen = [loaded[mappings[0]]] * len(specs) if len(mappings) == 1 else (
        [loaded[m] for m in mappings] if mappings else [None] * len(specs))
    return [read_run(s, m, min_samples=min_samples, ignore_rates=ignore_rates)
            for s, m in zip(specs, chosen)]


def check_logs(logs: list[Log], rig, allow: Allow = Allow()) -> list[Log]:
    """Each run checked against ``rig`` (:func:`~heli_jax.identify.log_checks.check_log`)."""
    return [check_log(log, rig, allow) for log in logs]


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``--data`` (repeatable), ``--mapping``, ``--ignore-rates`` and the ``--allow-*`` flags."""
    parser.add_argument("--data", action="append", required=True, metavar="LOG",
                        help="a log: a CSV file, or a .mat file, a folder of .mat files or "
                        ".mat files joined by commas (one run); repeat for several runs")
    parser.add_argument("--mapping", action="append", default=None, metavar="FILE",
                        help="which row or column is which signal, with sign and scale "
                        "(TOML/JSON, see docs/identify.md); once for every --data or once "
                        "per --data; default: the CSV columns t, V_p, V_y, theta, alpha")
    parser.add_argument("--ignore-rates", action="store_true",
                        help="leave out the logged rates that the mapping names")
    for name, flag in FLAGS.items():
        parser.add_argument(flag, action="store_true", help=_ALLOW_HELP[name])


def allow_from_args(args: argparse.Namespace) -> Allow:
    """The :class:`Allow` of the parsed ``--allow-*`` flags."""
    return Allow(**{name: getattr(args, "allow_" + name) for name in FLAGS})

