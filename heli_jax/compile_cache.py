"""The persistent compilation cache of the command-line tools.

JAX can keep every compiled XLA program on disk and read it back in a later
process instead of compiling it again (``jax_compilation_cache_dir``). Entries
are found by JAX's own cache key, a hash of the program, the devices, the
compile options, the XLA flags and the jaxlib version, so a changed program,
flag or JAX never reads a stale entry. Most of a short run of this closed loop
is compiling (the default tune: about two thirds of its wall time), so a second
run of a command costs a fraction of the first (docs/performance.md).

Every command line turns the cache on through :func:`configure` (by way of
:func:`heli_jax.runtime.configure`); library code never does, so importing
:mod:`heli_jax` changes nothing.

* **Where.** ``$XDG_CACHE_HOME/heli-jax/jax-<jax>-<jaxlib>[-cpu]``
  (``~/.cache`` without ``XDG_CACHE_HOME``), created ``0700``: JAX runs what it
  finds there, so the folder is its user's alone. One folder per JAX version,
  so an upgrade leaves the old entries together, to be deleted. A
  ``JAX_COMPILATION_CACHE_DIR`` the user set wins.
* **Off.** ``--no-compile-cache`` on every command line (:class:`NoCompileCache`),
  or ``HELI_JAX_COMPILE_CACHE=0``. The flag sets that variable, so the worker
  processes a tool starts (the tuner race's, say) inherit the setting.
* **What is kept.** Programs that took at least :data:`MIN_COMPILE_TIME_S` to
  compile, of any size; a user's ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``
  wins.
* **When it fails.** A folder that cannot be created: no cache, and one line on
  stderr. A read-only folder: read, never written (the threshold is set to
  infinity, so JAX does not warn at every compile). A full disk, or an entry
  that does not decompress (zlib's checksum catches a truncated file or flipped
  bits): JAX warns and compiles the program, nothing raises, and the results
  are those of a fresh compile. Such an entry stays until the folder is deleted
  (JAX never overwrites an entry), so it costs a recompile and a warning on
  every run until then.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["ENV_VAR", "FLAG", "MIN_COMPILE_TIME_S", "CacheState", "NoCompileCache",
           "add_flag", "configure", "default_dir", "folder_name", "resolve", "wanted"]

ENV_VAR = "HELI_JAX_COMPILE_CACHE"
FLAG = "--no-compile-cache"
FLAG_HELP = (f"compile every program afresh, without the persistent compilation cache "
             f"(also {ENV_VAR}=0; see the README)")
OFF_VALUES = ("0", "false", "no", "off")

# Measured on the default tune (docs/performance.md): every program of 0.5 s or
# more is a few XLA programs, and the tiny ones (an iota, a convert) compile in
# milliseconds, about what reading them back costs.
MIN_COMPILE_TIME_S = 0.5
_MIN_TIME_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"


class NoCompileCache(argparse.Action):
    """``--no-compile-cache``: sets ``HELI_JAX_COMPILE_CACHE=0`` in this process's environment.

    Through the environment, so that :func:`configure` in this process and in
    the workers it starts both see it; the namespace gets no attribute.
    """

    def __init__(self, option_strings, dest, **kwargs):
        kwargs.pop("nargs", None)
        super().__init__(option_strings, dest=argparse.SUPPRESS, nargs=0,
                         default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        del parser, namespace, values, option_string
        os.environ[ENV_VAR] = "0"


def add_flag(parser: argparse.ArgumentParser) -> None:
    """Add ``--no-compile-cache`` (:class:`NoCompileCache`) to ``parser``."""
    parser.add_argument(FLAG, action=NoCompileCache, help=FLAG_HELP)


def wanted(env: Mapping[str, str]) -> bool:
    """Whether ``env`` leaves the cache on: ``HELI_JAX_COMPILE_CACHE`` unset, or not 0/false/no/off."""
    return env.get(ENV_VAR, "").strip().lower() not in OFF_VALUES


def folder_name(platform: str | None = None) -> str:
    """``jax-<jax version>-<jaxlib version>[-<platform>]``: never shared between JAX versions.

    Args:
      platform: the platform JAX computes on, where known
        (:func:`heli_jax.runtime.default_platform`).
    """
    suffix = f"-{platform}" if platform else ""
    return f"jax-{metadata.version('jax')}-{metadata.version('jaxlib')}{suffix}"


def default_dir(env: Mapping[str, str], platform: str | None = None) -> Path | None:
    """``$XDG_CACHE_HOME/heli-jax/<folder_name>``, ``~/.cache`` without it (or with a relative
    one, which the XDG specification says to ignore); None without a home folder."""
    base = env.get("XDG_CACHE_HOME", "")
    if not os.path.isabs(base):
        home = env.get("HOME") or os.path.expanduser("~")
        if not os.path.isabs(home):
            return None
        base = os.path.join(home, ".cache")
    return Path(base) / "heli-jax" / folder_name(platform)


def _min_compile_time(env: Mapping[str, str]) -> float:
    """The user's ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``, else :data:`MIN_COMPILE_TIME_S`."""
    try:
        return float(env[_MIN_TIME_ENV])
    except (KeyError, ValueError):   # JAX itself refuses a bad value at import
        return MIN_COMPILE_TIME_S


class CacheState(NamedTuple):
    """What :func:`configure` sets: the folder (None: no cache), whether entries are
    written, and why the cache is off or read-only (None if neither, or asked off)."""

    path: str | None
    writable: bool
    note: str | None


def _usable(path: Path) -> CacheState:
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        return CacheState(None, False, f"off: cannot create {path}: {e.strerror or e}")
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        return CacheState(str(path), False,
                          f"read-only: cannot write in {path}: {e.strerror or e}")
    return CacheState(str(path), True, None)


def resolve(env: Mapping[str, str], user_dir: str | None = None,
            platform: str | None = None) -> CacheState:
    """The cache this environment asks for, with its folder created.

    Args:
      env: the environment (``HELI_JAX_COMPILE_CACHE``, ``XDG_CACHE_HOME``, ``HOME``).
      user_dir: a folder already chosen (``JAX_COMPILATION_CACHE_DIR``, read by JAX
        into ``jax.config``), used instead of :func:`default_dir`.
      platform: as for :func:`folder_name`.
    """
    if not wanted(env):
        return CacheState(None, False, None)
    path = Path(user_dir) if user_dir else default_dir(env, platform)
    if path is None:
        return CacheState(None, False, "off: no home folder to keep it in")
    return _usable(path)


def configure(enabled: bool | None = None, platform: str | None = None) -> str | None:
    """Turn JAX's persistent compilation cache on or off for this process.

    Call it once JAX's import is allowed (it imports jax, but starts no
    backend). A later call that changes the folder or turns the cache off takes
    effect at the next compile. Prints the :class:`CacheState` note, if any, as
    one line on stderr.

    Args:
      enabled: True or False to choose; None (the command lines): on unless
        ``HELI_JAX_COMPILE_CACHE`` says off.
      platform: as for :func:`folder_name`.

    Returns:
      The cache folder, or None where the cache is off.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    env = dict(os.environ)
    if enabled is not None:
        env[ENV_VAR] = "1" if enabled else "0"
    state = resolve(env, jax.config.jax_compilation_cache_dir, platform)
    if state.note:
        print(f"heli-jax: compile cache {state.note}", file=sys.stderr)
    settings: dict[str, Any] = {"jax_enable_compilation_cache": state.path is not None}
    if state.path is not None:
        settings["jax_compilation_cache_dir"] = state.path
        settings["jax_persistent_cache_min_compile_time_secs"] = (
            _min_compile_time(env) if state.writable else math.inf)
    current = {name: getattr(jax.config, name) for name in settings}
    if current != settings:
        for name, value in settings.items():
            jax.config.update(name, value)
        # JAX opens its cache once, at the first compile; reopen it with these settings
        compilation_cache.reset_cache()
    return state.path
