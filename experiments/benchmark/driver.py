"""What a benchmark run measures, in which worker, and in what order (``run_benchmark``).

NumPy runs inside the forward workers, interleaved batch by batch with JAX so
that both see the same machine load; SciPy runs in the driver.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable

from heli_jax.cli.runtime import cpu_env

from . import report
from .baselines import bench_numpy, bench_scipy
from .workers import forward_processes, spawn

SECTIONS = ("forward", "numpy", "scipy", "gradient", "memory", "profile")
DEFAULT_BATCHES = (1, 64, 1024, 4096)
QUICK_BATCHES = (1, 64)


def plan(quick: bool) -> dict:
    """Sizes of the full and the ``--quick`` run.

    ``grad_variants`` are ``(remat, adjoint)`` pairs of :class:`heli_jax.SimConfig`;
    both runs keep ``(True, "autodiff")``, JAX's own ``jax.checkpoint`` remat,
    beside the hand-written adjoint ``(True, "recompute")``.
    """
    from .workload import default_dt
    full = dict(batches=DEFAULT_BATCHES, t_final=10.0, dt=default_dt(), repeats=1,
                numpy_steps=500, scipy_traj=2, scipy_t_final=10.0, grad_batch=256,
                grad_t_final=10.0, grad_save_every=100, grad_repeats=3, tuner_batch=64,
                grad_variants=((False, "autodiff"), (True, "autodiff"), (True, "recompute"),
                               (False, "recompute")),
                mem_batch=256, mem_steps=(5000, 20000), mem_remat=(False, True),
                mem_save_every=100, profile_batch=4096, dtypes=("float32", "float64"))
    if not quick:
        return full
    return dict(full, batches=QUICK_BATCHES, t_final=0.2, repeats=1, numpy_steps=50,
                scipy_traj=1, scipy_t_final=0.2, grad_batch=16, grad_t_final=0.2,
                grad_variants=((True, "autodiff"), (True, "recompute")),
                grad_repeats=1, tuner_batch=16, mem_batch=16, mem_steps=(500, 2000),
                mem_remat=(True,), profile_batch=64, dtypes=("float32",))


def _forward(P: dict, sections: tuple[str, ...], host_devices: int, spawn_fn: Callable,
             res: dict) -> None:
    """The forward rows of every dtype (and the NumPy rows beside them) into ``res``."""
    for dtype in P["dtypes"]:
        task = dict(kind="forward", dtype=dtype, x64=dtype == "float64",
                    batches=list(P["batches"]), layouts=["vmap", "batch_last"],
                    t_final=P["t_final"], repeats=P["repeats"],
                    numpy_steps=P["numpy_steps"] if "numpy" in sections else 0)
        out = spawn_fn(task)
        res["device"] = out["device"]
        res["forward"] += out["forward"]
        res["numpy"] += out["numpy"]
        if out["device"]["platform"] != "cpu":
            continue
        big = [max(P["batches"])]
        if host_devices > 1:
            sharded = dict(task, layouts=["sharded"], numpy_steps=0,
                           batches=[b for b in P["batches"] if b % host_devices == 0 and b > 1])
            res["forward"] += spawn_fn(sharded, host_devices=host_devices)["forward"]
        if (os.cpu_count() or 1) > 1:
            # XLA's default intra-op pool (one thread per core) against the one
            # thread of every other row (heli_jax/cli/runtime.py)
            pool = dict(task, layouts=["batch_last"], numpy_steps=0, batches=big,
                        nproc=os.cpu_count())
            for r in spawn_fn(pool)["forward"]:
                res["forward"].append(dict(r, impl="jax-batch_last_pool",
                                           xla_threads=os.cpu_count()))
            # every core, one worker process each (in-process host devices run
            # slower; see docs/performance.md)
            res["forward"] += forward_processes(dict(task, batches=big), os.cpu_count(),
                                                spawn_fn)
        if "XLA_FLAGS" in cpu_env({}):
            # XLA's default 256-bit vectors against the 512 bits of every other
            # row (heli_jax/cli/runtime.py), on CPUs with AVX-512
            v256 = dict(task, layouts=["batch_last"], numpy_steps=0, batches=big,
                        vector_width=256)
            for r in spawn_fn(v256)["forward"]:
                res["forward"].append(dict(r, impl="jax-batch_last_v256"))


def check_sections(sections: tuple[str, ...]) -> None:
    """Raise ``ValueError`` if ``sections`` is empty or names an unknown section."""
    if not sections:
        raise ValueError(f"--sections is empty; choose from {', '.join(SECTIONS)}")
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown --sections {', '.join(unknown)}; "
                         f"choose from {', '.join(SECTIONS)}")


def run_benchmark(quick: bool = False, host_devices: int = 2, spawn_fn: Callable = spawn,
                  sections: tuple[str, ...] = SECTIONS, sizes: dict | None = None) -> dict:
    """Run the measurements of ``sections`` and return the results as a JSON-ready dict.

    Args:
      quick: use the reduced sizes of :func:`plan`.
      host_devices: host devices of the sharded CPU run (1: none).
      spawn_fn: runs one worker task, ``spawn_fn(task, host_devices=1) -> dict``
        (a fresh subprocess by default; tests pass an in-process runner).
      sections: which measurements to run (at least one of :data:`SECTIONS`).
      sizes: overrides of the :func:`plan` entries.

    Raises:
      ValueError: if ``sections`` is empty or names an unknown section.
    """
    check_sections(sections)
    P = dict(plan(quick), **(sizes or {}))
    res: dict[str, Any] = dict(quick=quick, plan=P, sections=list(sections), forward=[],
                               numpy=[], gradient=[], memory=[],
                               started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                               load_avg_start=list(os.getloadavg()), host=report.host_info())
    t_start = time.perf_counter()
    if "forward" in sections:
        _forward(P, sections, host_devices, spawn_fn, res)
    elif "numpy" in sections:
        for dtype in P["dtypes"]:
            for b in P["batches"]:
                res["numpy"].append(bench_numpy(b, dtype, P["numpy_steps"]))
    if "scipy" in sections:
        res["scipy"] = bench_scipy(P["scipy_traj"], P["scipy_t_final"])
        print(f"  scipy: {res['scipy']['per_traj_s']:.2f} s per trajectory",
              file=sys.stderr, flush=True)
    if "gradient" in sections:
        out = spawn_fn(dict(kind="gradient", dtype="float32", batch=P["grad_batch"],
                            t_final=P["grad_t_final"], save_every=P["grad_save_every"],
                            variants=[list(v) for v in P["grad_variants"]],
                            # best of several: a single 0.2 s forward run is noisy
                            repeats=P["grad_repeats"], tuner_batch=P["tuner_batch"],
                            jacfwd=not quick))
        res["gradient"], res["compile"] = out["gradient"], out["compile"]
        res["jacfwd"] = out.get("jacfwd")
        res.setdefault("device", out["device"])
    if "memory" in sections:
        for n in P["mem_steps"]:
            for remat in P["mem_remat"]:
                out = spawn_fn(dict(kind="memory", n_steps=n, batch=P["mem_batch"],
                                    remat=remat, save_every=P["mem_save_every"]))
                res["memory"].append(out["memory"])
                res.setdefault("device", out["device"])
                print(f"  memory {n} steps remat={remat}: "
                      f"+{out['memory']['run_delta_mb']:.0f} MB", file=sys.stderr, flush=True)
    if "profile" in sections:
        outs = [spawn_fn(dict(kind="profile", dtype=d, x64=d == "float64",
                              batch=P["profile_batch"], t_final=P["t_final"]))
                for d in P["dtypes"]]
        res["profile"] = [o["profile"] for o in outs]
        res.setdefault("device", outs[0]["device"])
    for p in res.get("profile", []):
        row = report.best_row(res["forward"], p["dtype"], p["batch"], ("jax-batch_last",))
        if row and p["ceiling_steps_per_s_one_core"]:
            p["measured_batch_last_steps_per_s"] = row["steps_per_s"]
            for key in ("", "static_", "needed_"):
                p[f"fraction_of_{key}ceiling"] = (row["steps_per_s"]
                                                  / p[f"ceiling_{key}steps_per_s_one_core"])
    res["load_avg_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - t_start
    res["targets"] = report.targets(res)
    return res
