"""Worker processes: one JAX task each, in a fresh interpreter set up as the command-line tools are.

JAX measurements run in subprocesses because float64 needs ``jax_enable_x64``
from the start, host devices and vector widths need ``XLA_FLAGS`` before JAX
starts, and a fresh process gives a clean peak RSS. A task is a JSON dict whose
``"kind"`` selects :func:`run_worker`'s job; the driver starts it as
``python -m experiments.benchmark --worker TASK_JSON --out RESULT.json``.
"""
from __future__ import annotations

import concurrent.futures
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Callable

import numpy as np

from heli_jax.cli.runtime import cpu_env, cpu_is_platform

# The keys each kind of task must carry (others are optional).
TASK_KEYS = {
    "forward": ("dtype", "batches", "layouts", "t_final", "repeats"),
    "gradient": ("dtype", "batch", "t_final", "save_every", "variants", "repeats",
                 "tuner_batch"),
    "profile": ("dtype", "batch", "t_final"),
    "memory": ("n_steps", "batch", "remat", "save_every"),
}


def _pos_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


# What each key's value must be: (test, description).
_VALUES = {
    "dtype": (lambda v: v in ("float32", "float64"), "'float32' or 'float64'"),
    "batch": (_pos_int, "an integer >= 1"),
    "batches": (lambda v: isinstance(v, list) and bool(v) and all(map(_pos_int, v)),
                "a non-empty list of integers >= 1"),
    "layouts": (lambda v: isinstance(v, list) and bool(v)
                and all(x in ("vmap", "batch_last", "sharded") for x in v),
                "a non-empty list of 'vmap', 'batch_last', 'sharded'"),
    "t_final": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
                and 0 < v < float("inf"), "a finite number > 0"),
    "repeats": (_pos_int, "an integer >= 1"),
    "save_every": (_pos_int, "an integer >= 1"),
    "variants": (lambda v: isinstance(v, list) and bool(v) and all(
        isinstance(x, list) and len(x) == 2 and isinstance(x[0], bool)
        and x[1] in ("autodiff", "recompute") for x in v),
        "a non-empty list of [remat, adjoint] pairs"),
    "tuner_batch": (_pos_int, "an integer >= 1"),
    "n_steps": (_pos_int, "an integer >= 1"),
    "remat": (lambda v: isinstance(v, bool), "true or false"),
}
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def task_error(task: object) -> str | None:
    """Why ``task`` is not a valid worker task (one line), or ``None`` if it is."""
    if not isinstance(task, dict):
        return f"--worker must be a JSON object, got {type(task).__name__}"
    kind = task.get("kind")
    if not isinstance(kind, str) or kind not in TASK_KEYS:
        return f"--worker kind must be one of {', '.join(TASK_KEYS)}, got {kind!r}"
    missing = [k for k in TASK_KEYS[kind] if k not in task]
    if missing:
        return f"--worker task of kind {kind!r} lacks {', '.join(missing)}"
    for k in TASK_KEYS[kind]:
        ok, what = _VALUES[k]
        if not ok(task[k]):
            return f"--worker {k} must be {what}, got {task[k]!r}"
    return None


def run_worker(task: dict) -> dict:
    """Run one JAX task in this process; ``task["kind"]`` selects it (see :data:`TASK_KEYS`)."""
    import jax

    from . import jax_runs, memory, op_profile
    from .baselines import bench_numpy

    if task.get("x64"):
        jax.config.update("jax_enable_x64", True)
    kind = task["kind"]
    dev = jax.devices()[0]
    info = dict(platform=dev.platform, device_kind=dev.device_kind,
                n_devices=len(jax.devices()))
    if kind == "forward":
        rows, numpy_rows = [], []
        sync = None
        if task.get("barrier"):
            sync = lambda: _barrier(**task["barrier"])  # noqa: E731
        for b in task["batches"]:
            for layout in task["layouts"]:
                r = jax_runs.jax_forward(b, task["dtype"], layout, task["t_final"],
                                         task["repeats"], sync=sync)
                if r:
                    rows.append(r)
                    print(f"  {r['impl']:<16} {r['dtype']} batch {b:>5}: "
                          f"{r['steps_per_s'] / 1e6:8.3f} M steps/s "
                          f"(compile {r['compile_s']:.1f} s)", file=sys.stderr, flush=True)
            if task.get("numpy_steps"):
                # right after JAX at the same batch, so both see the same machine load
                r = bench_numpy(b, task["dtype"], task["numpy_steps"])
                numpy_rows.append(r)
                print(f"  numpy            {r['dtype']} batch {b:>5}: "
                      f"{r['steps_per_s'] / 1e6:8.3f} M steps/s", file=sys.stderr, flush=True)
        out = dict(forward=rows, numpy=numpy_rows)
    elif kind == "gradient":
        out = dict(gradient=[jax_runs.jax_gradient(task["batch"], task["dtype"],
                                                   task["t_final"], remat, task["save_every"],
                                                   task["repeats"], adjoint)
                             for remat, adjoint in task["variants"]],
                   compile=jax_runs.jax_compile_times(task["dtype"], task["t_final"],
                                                      task["tuner_batch"]))
        if task.get("jacfwd"):   # the full run only: two more compiles
            out["jacfwd"] = jax_runs.jax_jacfwd(task["batch"], task["dtype"], task["t_final"],
                                                task["save_every"], task["repeats"])
    elif kind == "profile":
        out = dict(profile=op_profile.profile_step(task["dtype"], task["batch"],
                                                   task["t_final"]))
    elif kind == "memory":
        out = dict(memory=memory.peak_rss_gradient(task["n_steps"], task["batch"],
                                                   task["remat"], task["save_every"]))
    else:
        raise ValueError(task_error(task))
    out["device"] = info
    return out


def _barrier(path: str, rank: int, n: int, timeout: float = 900.0) -> None:
    """Wait until ``n`` workers have reached this point (files in ``path``)."""
    open(os.path.join(path, f"ready{rank}"), "w").close()
    t0 = time.monotonic()
    while sum(os.path.exists(os.path.join(path, f"ready{i}")) for i in range(n)) < n:
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"benchmark barrier: {n} workers did not all arrive")
        time.sleep(0.01)


def forward_processes(task: dict, n_proc: int, spawn_fn: Callable) -> list[dict]:
    """One batch-last worker process per core, started together; aggregate rows.

    Each of the ``n_proc`` workers runs ``batch / n_proc`` trajectories; a
    barrier after compile and warm-up aligns their timed runs, and the row's
    throughput is all trajectory-steps over the slowest worker's wall time.
    """
    rows = []
    for b in task["batches"]:
        if b % n_proc:
            continue
        with tempfile.TemporaryDirectory() as path:
            tasks = [dict(task, layouts=["batch_last"], batches=[b // n_proc], numpy_steps=0,
                          barrier=dict(path=path, rank=i, n=n_proc)) for i in range(n_proc)]
            with concurrent.futures.ThreadPoolExecutor(n_proc) as pool:
                outs = list(pool.map(spawn_fn, tasks))
        parts = [o["forward"][0] for o in outs]
        wall = max(r["run_s"] for r in parts)
        cpu = sum(r["cpu_s"] for r in parts)
        n = parts[0]["n_steps"]
        rows.append(dict(impl="jax-batch_last_procs", dtype=task["dtype"], batch=b, n_steps=n,
                         dt=parts[0]["dt"], devices=1, processes=n_proc,
                         compile_s=max(r["compile_s"] for r in parts),
                         run_s=wall, steps_per_s=b * n / wall, cpu_s=cpu,
                         steps_per_cpu_s=b * n / cpu, load_avg=os.getloadavg()[0],
                         ise_mean=float(np.mean([r["ise_mean"] for r in parts]))))
    return rows


def worker_env(task: dict, host_devices: int = 1, env: dict | None = None) -> dict:
    """The environment of a worker for ``task``.

    Where the CPU is the platform, one intra-op thread and, with AVX-512,
    512-bit vectors, as the command-line tools set them (:mod:`heli_jax.cli.runtime`),
    unless the caller chose them; then the task's own ``vector_width`` and
    ``nproc`` (rows that vary one of the two) and the host device count of a
    sharded run.
    """
    env = dict(os.environ if env is None else env)
    if cpu_is_platform(env):
        env.update(cpu_env(env))
    if task.get("vector_width"):
        flags = [f for f in env.get("XLA_FLAGS", "").split()
                 if "xla_cpu_prefer_vector_width" not in f]
        env["XLA_FLAGS"] = " ".join(flags + [f"--xla_cpu_prefer_vector_width="
                                             f"{task['vector_width']}"])
    if task.get("nproc"):
        env["NPROC"] = str(task["nproc"])
    if host_devices > 1:
        flags = env.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={host_devices}"
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def spawn(task: dict, host_devices: int = 1, timeout: float = 1800) -> dict:
    """Run :func:`run_worker` on ``task`` in a fresh Python process and return its result."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "result.json")
        cmd = [sys.executable, "-m", "experiments.benchmark", "--worker", json.dumps(task),
               "--out", out]
        proc = subprocess.run(cmd, env=worker_env(task, host_devices), cwd=ROOT,
                              timeout=timeout)
        if proc.returncode:
            raise RuntimeError(f"benchmark worker {task['kind']} failed "
                               f"(exit {proc.returncode})")
        with open(out) as f:
            return json.load(f)
