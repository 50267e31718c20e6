"""The persistent compilation cache of the command-line tools.

JAX can keep every compiled XLA program on disk and read it back in a later
process instead of compiling it again (``jax_compilation_cache_dir``). Entries
are found by JAX's own cache key, a hash of the program, the devices, the
compile options, the XLA flags and the jaxlib version, so a changed program,
flag or JAX never reads a stale entry. Most of a short run of this closed loop
is compiling (the default tune: about two thirds of its wall time), so a second
run of a command costs a fraction of the first (docs/performance.md).

Every command line turns the cache on through :func:`configure` (by way of
:func:`heli_jax.cli.runtime.configure`); library code never does, so importing
:mod:`heli_jax` changes nothing.

* **Where.** ``$XDG_CACHE_HOME/heli-jax/jax-<jax>-<jaxlib>[-cpu]``
  (``~/.cache`` without ``XDG_CACHE_HOME``), created ``0700``: JAX runs what it
  finds there, so the folder is its user's alone. One folder per JAX version,
  so an upgrade leaves the old entries together, to be deleted. A
  ``JAX_COMPILATION_CACHE_DIR`` the user set wins.
* **Off.** ``--no-compile-cache`` on every command line
  (:class:`heli_jax.cli.io.ArgumentParser`), or ``HELI_JAX_COMPILE_CACHE=0``. The flag sets that variable, so the worker
  processes a tool starts (the tuner race's, say) inherit the setting.
* **What is kept.** Every program, of any size and compile time
  (:data:`MIN_COMPILE_TIME_S`); a user's
  ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` wins.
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

import math
import os
import sys
import tempfile
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

__all__ = ["ENV_VAR", "FLAG", "MIN_COMPILE_TIME_S", "CacheState", "configure", "default_dir",
           "folder_name", "resolve", "wanted"]

ENV_VAR = "HELI_JAX_COMPILE_CACHE"
FLAG = "--no-compile-cache"
FLAG_HELP = (f"compile every program afresh, without the persistent compilation cache "
             f"(also {ENV_VAR}=0; see the README)")
OFF_VALUES = ("0", "false", "no", "off")

# Every program, however quick to compile (JAX's default keeps those of 1 s or
# more). JAX hashes each program for its key and looks it up whatever this
# threshold, so a program left out is compiled again on every run: the default
# tune's 53 small eager programs (an add, a convert) took about 1 CPU-s of a
# warm run at 0.5 s, and cost 0.2 MB of cache at 0 (docs/performance.md).
MIN_COMPILE_TIME_S = 0.0
_MIN_TIME_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"


def wanted(env: Mapping[str, str]) -> bool:
    """Whether ``env`` leaves the cache on: ``HELI_JAX_COMPILE_CACHE`` unset, or not 0/false/no/off."""
    return env.get(ENV_VAR, "").strip().lower() not in OFF_VALUES


def folder_name(platform: str | None = None) -> str:
    """``jax-<jax version>-<jaxlib version>[-<platform>]``: never shared between JAX versions.

    Args:
      platform: the platform JAX computes on, where known
        (:func:`heli_jax.cli.runtime.default_platform`).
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
