"""How the command-line tools set up XLA's CPU backend.

Two settings, both measured by ``python -m experiments.benchmark`` (batch 4096):

* **One intra-op thread** (``NPROC=1``). XLA:CPU runs independent pieces of a
  loop body on a thread pool. For this closed loop the pieces are small (a few
  microseconds each at batch 4096), so handing them between threads costs more
  CPU than it saves: in float32 one thread ran the loop at 16.6 M
  trajectory-steps/s, the default pool at 12.0 M of wall time, 7.6 M per
  CPU-second.
* **512-bit vectors** (``--xla_cpu_prefer_vector_width=512`` in ``XLA_FLAGS``)
  where the CPU has AVX-512. XLA's default is 256 bits; the step is plain
  elementwise arithmetic, so wider vectors do more of it per instruction:
  1.09x in float32 and 1.43x in float64 at batch 4096.

Both are read when JAX starts its backends; :func:`configure_cpu` sets each
unless the user already chose it, and only where the CPU is the platform JAX
will compute on (:func:`cpu_is_platform`): on a machine with a GPU or TPU the
settings would only slow down the host side. Library code never calls this:
importing :mod:`heli_jax` changes nothing.

Every command line calls :func:`configure` once, after parsing its flags and
before any computation: these settings, and the persistent compilation cache
(:mod:`heli_jax.cli.compile_cache`).
"""
from __future__ import annotations

import importlib.util
import os
import pkgutil
import sys
from collections.abc import Mapping
from importlib import metadata

__all__ = ["configure", "configure_cpu", "cpu_env", "cpu_is_platform", "default_platform"]

VECTOR_FLAG = "--xla_cpu_prefer_vector_width=512"


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:  # not Linux: leave XLA's default
        return False


def cpu_env(env: Mapping[str, str]) -> dict[str, str]:
    """The variables :func:`configure_cpu` would change in ``env``, with their new values."""
    out = {}
    if "NPROC" not in env:
        out["NPROC"] = "1"
    flags = env.get("XLA_FLAGS", "")
    if "xla_cpu_prefer_vector_width" not in flags and _has_avx512():
        out["XLA_FLAGS"] = f"{flags} {VECTOR_FLAG}".strip()
    return out


def _accelerator_installed() -> bool:
    """Whether a JAX backend other than the CPU is installed.

    Looked for where JAX looks for one, without importing it: a PJRT plugin
    (a module of the ``jax_plugins`` namespace package or a ``jax_plugins``
    entry point: CUDA, ROCm, Metal...) or ``libtpu``.
    """
    if metadata.entry_points(group="jax_plugins"):
        return True
    spec = importlib.util.find_spec("jax_plugins")
    if spec is not None and spec.submodule_search_locations is not None and any(
            pkgutil.iter_modules(list(spec.submodule_search_locations))):
        return True
    return importlib.util.find_spec("libtpu") is not None


def _requested_platforms() -> str:
    """The platforms the user asked for: ``jax.config.jax_platforms`` once jax is
    imported (it reads ``JAX_PLATFORMS`` then), else ``JAX_PLATFORMS``."""
    jax = sys.modules.get("jax")
    if jax is not None and hasattr(jax, "config"):
        return jax.config.jax_platforms or ""
    return os.environ.get("JAX_PLATFORMS", "")


def cpu_is_platform(env: Mapping[str, str] | None = None) -> bool:
    """Whether JAX's default backend will be the CPU.

    True if the requested platforms list ``cpu`` first; where none are
    requested, if no accelerator backend is installed.

    Args:
      env: read ``JAX_PLATFORMS`` from this mapping (a worker's environment);
        ``None`` for this process (``jax.config.jax_platforms`` once jax is imported).
    """
    platforms = _requested_platforms() if env is None else env.get("JAX_PLATFORMS", "")
    requested = [p.strip() for p in platforms.split(",") if p.strip()]
    if requested:
        return requested[0] == "cpu"
    return not _accelerator_installed()


def _backends_started() -> bool:
    """Whether JAX has created a backend in this process.

    ``jax.extend.backend.get_backend`` is cached, and every computation and
    ``jax.devices()`` goes through it, so its cache is empty until then. Without
    jax imported nothing has started; a JAX without the cache: assume not started.
    """
    if "jax" not in sys.modules:
        return False
    try:
        from jax.extend import backend
        return backend.get_backend.cache_info().currsize > 0
    except (ImportError, AttributeError):
        return False


def configure_cpu() -> dict[str, str]:
    """One intra-op thread and, with AVX-512, 512-bit vectors for XLA:CPU.

    Acts only where the CPU is the platform (:func:`cpu_is_platform`). Must run
    before JAX starts its backends (the first computation or
    ``jax.devices()``); importing jax is fine. Returns the environment
    variables it set (empty if none): it leaves ``NPROC`` and the vector width
    alone where the user chose them, and does nothing if the backends are
    already running (a tool called from a process that has computed before,
    as in the tests) or another platform is the default.
    """
    if _backends_started() or not cpu_is_platform():
        return {}
    changes = cpu_env(os.environ)
    os.environ.update(changes)
    return changes


def default_platform(env: Mapping[str, str] | None = None) -> str | None:
    """The platform JAX will compute on, as far as is known before it starts.

    ``cpu`` where :func:`cpu_is_platform`, else the first platform requested,
    else None (an accelerator plugin is installed: JAX picks it when it starts).
    """
    if cpu_is_platform(env):
        return "cpu"
    platforms = _requested_platforms() if env is None else env.get("JAX_PLATFORMS", "")
    requested = [p.strip() for p in platforms.split(",") if p.strip()]
    return requested[0] if requested else None


def configure() -> str | None:
    """What every command line sets up before it computes: :func:`configure_cpu`, then
    the persistent compilation cache (:func:`heli_jax.cli.compile_cache.configure`), in a
    folder of the platform's (:func:`default_platform`).

    Starts the compile profile where ``--profile-compiles`` asked for it
    (:func:`heli_jax.cli.compile_profile.start`).

    Returns:
      The compilation cache's folder, or None where it is off.
    """
    from . import compile_cache, compile_profile
    configure_cpu()
    compile_profile.start()
    return compile_cache.configure(platform=default_platform())
