"""Benchmark of the closed loop: JAX against NumPy and SciPy, gradients, memory, compile, profile.

    python -m experiments.benchmark            # full run, writes results/benchmark.json
    python -m experiments.benchmark --quick    # reduced run, a smoke test

Measured, all in one run (every timing warmed up, ``block_until_ready``, compile
timed apart), on the workload of :mod:`.workload`:

* forward throughput [trajectory-steps/s] at several batch sizes, float32 and
  float64, as ``jit(vmap(simulate))``, as the batch-last :func:`heli_jax.sim.rollout`,
  and batch-last sharded over host devices (CPU only); on CPU also batch-last
  with one worker process per core (barrier-aligned, aggregate throughput),
  with XLA's default thread pool, and with XLA's default 256-bit vectors
  (every other worker is set up as :mod:`heli_jax.cli.runtime` does);
* the same equations in NumPy (:mod:`.numpy_reference`, vectorised RK4) and
  SciPy ``solve_ivp`` (RK45, rtol 1e-6) one trajectory at a time (:mod:`.baselines`);
* gradient cost: ``value_and_grad`` of the tuner's cost over the forward time,
  for JAX's autodiff of the scan, JAX's ``jax.checkpoint`` remat, and the
  hand-written ``SimConfig(adjoint="recompute")`` (:mod:`.jax_runs`);
* reverse-mode peak RSS through a long horizon with and without remat (:mod:`.memory`);
* compile time of ``simulate`` and of a tuner step (jitted value_and_grad + adam);
* a profile of the step (:mod:`.op_profile`): ops per trajectory-step of the
  compiled loop, each op's elementwise rate from a microbenchmark, hence a ceiling.

JAX runs in worker subprocesses (:mod:`.workers`); :mod:`.driver` orders the
work, :mod:`.report` evaluates the targets and writes the JSON and the tables
(printed, never asserted), :mod:`.cli` is the command line.
"""
from .cli import main
from .driver import SECTIONS, plan, run_benchmark
from .numpy_reference import NumpyClosedLoop, numpy_loop
from .op_profile import loop_arith, step_op_counts
from .report import markdown, write_results
from .workers import run_worker
from .workload import workload

__all__ = ["main", "SECTIONS", "plan", "run_benchmark", "NumpyClosedLoop", "numpy_loop",
           "loop_arith", "step_op_counts", "markdown", "write_results", "run_worker",
           "workload"]
