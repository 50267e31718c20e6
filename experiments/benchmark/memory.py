"""Reverse-mode memory: the peak resident set of one ``value_and_grad``, read from /proc.

Run in a fresh worker process per measurement, so that the peak belongs to it.
"""
from __future__ import annotations

import resource
import time

from .timing import compile_fn
from .workload import default_dt, tracking_cost


def _status_mb(field: str) -> float | None:
    """``VmRSS``/``VmHWM`` of this process from /proc [MB], None where unavailable."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_gradient(n_steps: int, batch: int, remat: bool, save_every: int,
                      dtype: str = "float32") -> dict:
    """Peak RSS of one ``value_and_grad`` of the tracking cost (fresh process only).

    The peak-RSS mark is reset after compiling, so ``run_peak_mb - rss_before_mb``
    is the memory the reverse pass itself needed (residuals of the scan).
    """
    import jax

    cost, gains, name = tracking_cost(batch, dtype, n_steps * default_dt(),
                                      save_every=save_every, remat=remat)
    vg, c_s = compile_fn(jax.value_and_grad(cost), gains)
    before = _status_mb("VmRSS")
    reset = _reset_peak_rss()
    t0 = time.perf_counter()
    jax.block_until_ready(vg(gains))
    run_s = time.perf_counter() - t0
    peak = _status_mb("VmHWM") if reset else None
    if peak is None:  # no /proc: the process's lifetime peak
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    before = before if before is not None else 0.0
    return dict(n_steps=n_steps, batch=batch, remat=remat, save_every=save_every,
                dtype=dtype, run_peak_mb=peak, rss_before_mb=before,
                run_delta_mb=max(peak - before, 0.0), peak_reset=reset,
                process_peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                compile_s=c_s, run_s=run_s, cost=name)
