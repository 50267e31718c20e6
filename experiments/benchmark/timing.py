"""How every JAX timing is taken: compile apart, one warm-up call, best of ``repeats``."""
from __future__ import annotations

import math
import time
from typing import Any, Callable


def compile_fn(fn: Callable, *args: Any):
    """``(compiled, seconds)``: ``jit(fn)`` lowered and compiled for ``args``."""
    import jax
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def best_time(compiled: Any, *args: Any, repeats: int = 1, cpu: list | None = None,
              sync: Callable[[], None] | None = None) -> float:
    """Best wall time of ``repeats`` calls after one warm-up call.

    When ``cpu`` is a list, the process CPU time of the best call is appended to
    it (all threads; less sensitive than wall time to other processes' load).
    ``sync`` runs between the warm-up and the timed calls (a barrier, so that
    concurrent workers time the same interval).
    """
    import jax
    jax.block_until_ready(compiled(*args))
    if sync is not None:
        sync()
    best, best_cpu = math.inf, math.inf
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(compiled(*args))
        el, c_el = time.perf_counter() - t0, time.process_time() - c0
        if el < best:
            best, best_cpu = el, c_el
    if cpu is not None:
        cpu.append(best_cpu)
    return best
