"""What a command compiles: ``--profile-compiles`` on every command line.

JAX reports every compile through :mod:`jax.monitoring`: the seconds spent
tracing a function to a jaxpr, lowering it to MLIR and in the backend compile
(``/jax/core/compile/*_duration``). The backend compile's event wraps the
persistent cache's lookup, so a program read from the cache
(``/jax/compilation_cache/cache_hits``, just before) is one event of a few
milliseconds: it counts as read, not compiled. :class:`CompileProfile` adds
them up per program name, and :func:`start` prints the table on stderr when
the process exits. The flag (:class:`heli_jax.cli.io.ArgumentParser`) sets
``HELI_JAX_PROFILE_COMPILES=1``, so the worker processes a tool starts print
theirs too.
"""
from __future__ import annotations

import atexit
import collections
import os
import sys
from typing import Any

__all__ = ["ENV_VAR", "FLAG", "CompileProfile", "start", "wanted"]

ENV_VAR = "HELI_JAX_PROFILE_COMPILES"
FLAG = "--profile-compiles"
FLAG_HELP = ("print on stderr, at exit, each program compiled or read from the compile cache, "
             "and the seconds spent tracing, lowering and compiling")
_PREFIX = "/jax/core/compile/"
_STAGES = {"jaxpr_trace_duration": "trace", "jaxpr_to_mlir_module_duration": "lower",
           "backend_compile_duration": "compile"}


def wanted(env) -> bool:
    """Whether ``HELI_JAX_PROFILE_COMPILES`` asks for the profile (1/true/yes/on)."""
    return env.get(ENV_VAR, "").strip().lower() in ("1", "true", "yes", "on")


class CompileProfile:
    """Seconds and counts of the compiles JAX reports while it is listening.

    ``programs[name]`` is ``[compiled, read, backend seconds]``: compiles of
    programs of that name, reads from the persistent cache, and the seconds of
    both; ``seconds[stage]`` the totals of ``trace``, ``lower`` and ``compile``.
    """

    def __init__(self):
        self.programs: dict[str, list] = collections.defaultdict(lambda: [0, 0, 0.0])
        self.seconds: dict[str, float] = collections.defaultdict(float)
        self._hit = False

    def on_event(self, event: str, **kwargs: Any) -> None:
        del kwargs
        if event == "/jax/compilation_cache/cache_hits":
            self._hit = True

    def on_duration(self, event: str, duration: float, **kwargs: Any) -> None:
        stage = _STAGES.get(event[len(_PREFIX):]) if event.startswith(_PREFIX) else None
        if stage is None:
            return
        self.seconds[stage] += duration
        if stage == "compile":
            row = self.programs[str(kwargs.get("fun_name", "?"))]
            row[1 if self._hit else 0] += 1
            row[2] += duration
            self._hit = False

    def listen(self) -> "CompileProfile":
        """Register with :mod:`jax.monitoring` (for the rest of the process)."""
        import jax
        jax.monitoring.register_event_listener(self.on_event)
        jax.monitoring.register_event_duration_secs_listener(self.on_duration)
        return self

    def table(self, top: int = 15) -> str:
        """The summary line and the ``top`` programs by backend seconds, one per line."""
        compiled = sum(r[0] for r in self.programs.values())
        read = sum(r[1] for r in self.programs.values())
        s = self.seconds
        lines = [f"compiles: {compiled} compiled, {read} read from the compile cache; "
                 f"trace {s['trace']:.2f} s, lower {s['lower']:.2f} s, "
                 f"backend {s['compile']:.2f} s"]
        rows = sorted(self.programs.items(), key=lambda kv: -kv[1][2])
        for name, (n, hits, sec) in rows[:top]:
            lines.append(f"  {sec:8.2f} s  {n:3d} compiled {hits:3d} read  {name}")
        if len(rows) > top:
            rest = rows[top:]
            lines.append(f"  {sum(r[2] for _, r in rest):8.2f} s  "
                         f"{sum(r[0] for _, r in rest):3d} compiled "
                         f"{sum(r[1] for _, r in rest):3d} read  ({len(rest)} others)")
        return "\n".join(lines)


def start() -> CompileProfile | None:
    """Listen where ``HELI_JAX_PROFILE_COMPILES`` asks for it, and print the table at exit.

    Returns:
      The profile, or None where not asked for.
    """
    if not wanted(os.environ):
        return None
    profile = CompileProfile().listen()
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)   # python -m NAME
    prog = spec.name if spec is not None else os.path.basename(sys.argv[0] or "python")
    atexit.register(lambda: print(f"[{prog} pid {os.getpid()}] {profile.table()}",
                                  file=sys.stderr, flush=True))
    return profile
