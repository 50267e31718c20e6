"""How the command-line tools set up XLA's CPU backend.

XLA:CPU runs independent pieces of a loop body on an intra-op thread pool.
For this closed loop the pieces are small (a few microseconds each at batch
4096), so handing them between threads costs more than it gains: measured by
``python -m experiments.benchmark`` (batch 4096, float32), one thread runs the
loop at 15.2 M trajectory-steps/s, while the default pool (both cores) reaches
11.0 M steps/s of wall time at 1.6 cores busy. The pool's size comes from the ``NPROC``
environment variable when the backend starts; :func:`single_threaded_cpu`
sets it to 1 unless the user already chose.

Library code never calls this: importing :mod:`heli_jax` changes nothing.
"""
from __future__ import annotations

import os

__all__ = ["single_threaded_cpu"]


def single_threaded_cpu() -> bool:
    """Give XLA:CPU one intra-op thread (``NPROC=1``) unless ``NPROC`` is set.

    Must run before JAX starts its backends (the first computation or
    ``jax.devices()``); importing jax is fine. Returns True if it set ``NPROC``;
    does nothing if the backends are already running (a tool called from a
    process that has computed before, as in the tests).
    """
    if "NPROC" in os.environ:
        return False
    try:
        from jax._src import xla_bridge
        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a JAX without the private hook: assume not started
        started = False
    if started:
        return False
    os.environ["NPROC"] = "1"
    return True
