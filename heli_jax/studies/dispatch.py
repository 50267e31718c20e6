"""Device dispatch: one plain jitted program per device, over every process of a run.

A batched job (a Monte Carlo chunk, a sensitivity group) is split into equal
contiguous slices, one per device of a 1-D mesh (:func:`make_mesh`). Each
process calls the same jitted function on each of its own devices, without
waiting, so the devices run at once (:func:`run_slices`); the per-sample
results come back to the host and are concatenated across processes in
process order (:func:`gather`, :func:`sum_over_processes`). This is not one
SPMD program: on XLA:CPU the closed loop partitioned over two forced host
devices runs about 3x slower than on one (``experiments.benchmark``'s sharded
rows), while separate per-device programs run in parallel. The same code
serves one CPU, forced host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``), one or several GPUs,
and several hosts after :func:`initialize`.

:func:`initialize` wraps :func:`jax.distributed.initialize`: it checks the
settings first (a ``ValueError`` naming the bad one) and turns a peer that
never arrives into a one-line message and exit status 1 after ``timeout_s``,
where JAX itself would abort with a C++ stack trace (or wait 300 s first).
"""
from __future__ import annotations

import collections
import concurrent.futures
import os
import sys
import threading
from typing import Any, Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

__all__ = ["make_mesh", "device_order", "run_slices", "gather", "sum_over_processes",
           "check_distributed", "initialize", "INIT_TIMEOUT_S"]

INIT_TIMEOUT_S = 120  # default wait for every process of a distributed run [s]
# JAX's own deadline comes this much later, so that the clear message comes first
_JAX_GRACE_S = 30


def make_mesh(devices: Sequence[Any] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"batch"`` over ``devices`` (all of ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",))


def device_order(mesh: Mesh) -> list:
    """The mesh's devices grouped by process, so each process owns one contiguous block.

    Raises:
      ValueError: if some process holds no device of the mesh, or the processes
        hold different numbers of them.
    """
    devices = sorted(mesh.devices.flat, key=lambda d: (d.process_index, d.id))
    per_process = collections.Counter(d.process_index for d in devices)
    if set(per_process) != set(range(jax.process_count())) or len(set(per_process.values())) > 1:
        raise ValueError("every process needs the same number (>= 1) of devices in the mesh, "
                         f"got {dict(per_process)}")
    return devices


def run_slices(fn: Callable, devices: list, start: int, per: int, end: int,
               args: tuple) -> list:
    """``fn(*args, index, mask)`` on each of this process's devices, for its slice.

    Device ``j`` of ``devices`` (in :func:`device_order`) takes the sample
    indices ``start + j per`` up to ``start + (j + 1) per`` (uint32), and
    ``mask`` is ``index < end``: indices past ``end`` are padding. The calls
    return without waiting for the results, so the devices run at once; the
    outputs stay on their devices.

    Returns:
      This process's outputs, in device order.
    """
    mine = [(j, d) for j, d in enumerate(devices) if d.process_index == jax.process_index()]

    def call(jd):
        j, d = jd
        idx = np.arange(start + j * per, start + (j + 1) * per, dtype=np.uint32)
        return fn(*jax.device_put((*args, idx, idx < end), d))

    if len(mine) == 1:
        return [call(mine[0])]
    # one thread per device: the first call compiles the program for each device,
    # and the compiles then overlap in part
    with concurrent.futures.ThreadPoolExecutor(len(mine)) as pool:
        return list(pool.map(call, mine))


def gather(local: np.ndarray) -> np.ndarray:
    """This process's block of a per-sample array, concatenated over processes in order."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(local, tiled=True))
    return local


def sum_over_processes(local: np.ndarray) -> np.ndarray:
    """The elementwise sum of ``local`` over all processes."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(local)).sum(axis=0)
    return local


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def check_distributed(coordinator: str | None, num_processes: int | None,
                      process_id: int | None, timeout_s: float = INIT_TIMEOUT_S) -> None:
    """Check the settings of :func:`initialize` without starting anything.

    Either all three of ``coordinator`` (``HOST:PORT``), ``num_processes``
    (>= 1) and ``process_id`` (in ``[0, num_processes)``) are given, or none
    (JAX then detects the cluster: SLURM, Open MPI, ...).

    Raises:
      ValueError: naming the setting and its value.
    """
    given = {"coordinator": coordinator, "num_processes": num_processes,
             "process_id": process_id}
    missing = [k for k, v in given.items() if v is None]
    if 0 < len(missing) < 3:
        raise ValueError(f"distributed settings: give coordinator, num_processes and "
                         f"process_id together (missing {', '.join(missing)}), or none of "
                         "them to detect the cluster")
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float, np.number)) \
            or not 0 < timeout_s < 1e6:
        raise ValueError(f"distributed init timeout must be a number of seconds in (0, 1e6), "
                         f"got {timeout_s!r}")
    if not missing:
        host, sep, port = str(coordinator).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"coordinator must be HOST:PORT with a port in 1..65535, "
                             f"got {coordinator!r}")
        if not _is_int(num_processes) or num_processes < 1:
            raise ValueError(f"num_processes must be an integer >= 1, got {num_processes!r}")
        if not _is_int(process_id) or not 0 <= process_id < num_processes:
            raise ValueError(f"process_id must be an integer in [0, {num_processes}), "
                             f"got {process_id!r}")


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, timeout_s: float = INIT_TIMEOUT_S) -> None:
    """:func:`jax.distributed.initialize`, with checked settings and a clear timeout.

    Call it before anything touches a JAX backend. On CPU, cross-process
    collectives use gloo. If the coordinator cannot be reached or not every
    process has registered within ``timeout_s`` seconds, the process writes
    one line naming the coordinator and the timeout to stderr and exits with
    status 1 (JAX's own deadline, ``timeout_s`` + 30 s, would abort it with a
    stack trace; a process cannot go on either way).

    Raises:
      ValueError: from :func:`check_distributed`, before anything starts.
    """
    check_distributed(coordinator, num_processes, process_id, timeout_s)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    where = f"coordinator {coordinator}" if coordinator else "the detected coordinator"
    who = f"process {process_id} of {num_processes}" if num_processes else "this process"

    def give_up():
        sys.stderr.write(f"error: distributed start timed out after {timeout_s:g} s: "
                         f"{who} could not meet every other process at {where}; start "
                         "the same command on every host, or raise --init-timeout\n")
        sys.stderr.flush()
        os._exit(1)

    # The wait happens inside C++ (the GIL released), so a timer thread can still
    # end the process: JAX offers no way to interrupt it.
    watchdog = threading.Timer(float(timeout_s), give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id,
                                   initialization_timeout=int(timeout_s) + _JAX_GRACE_S)
    finally:
        watchdog.cancel()
