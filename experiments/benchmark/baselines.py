"""Timings of the baselines: the NumPy re-implementation (vectorised) and SciPy's ``solve_ivp``.

Both run in the driver process, on the same inputs as the JAX rows (the
workload's initial states and disturbance table).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from .numpy_reference import numpy_loop
from .workload import workload


def bench_numpy(batch: int, dtype: str, n_steps: int, seed: int = 0) -> dict:
    """Throughput of :class:`.numpy_reference.NumpyClosedLoop` over ``n_steps``.

    The cost of a step does not depend on the horizon, so a few hundred steps
    give the rate. The initial states are the workload's (drawn in float32 in
    either precision, so they are the same values).
    """
    w = workload(batch, "float32", 10.0, seed)
    loop = numpy_loop(w, dtype)
    x0 = np.asarray(w["x0"], dtype)
    loop.run(x0, np.zeros_like(x0), 5)  # warm-up
    c0, t0 = time.process_time(), time.perf_counter()
    loop.run(x0, np.zeros_like(x0), n_steps)
    el, c_el = time.perf_counter() - t0, time.process_time() - c0
    return dict(impl="numpy", dtype=dtype, batch=batch, n_steps=n_steps, compile_s=0.0,
                run_s=el, steps_per_s=batch * n_steps / el, cpu_s=c_el,
                steps_per_cpu_s=batch * n_steps / c_el, load_avg=os.getloadavg()[0])


def bench_scipy(n_traj: int, t_final: float, rtol: float = 1e-6, atol: float = 1e-8,
                seed: int = 0) -> dict:
    """SciPy ``solve_ivp`` (RK45) on the NumPy vector field, one trajectory at a time.

    The solver is restarted at each knot of the piecewise-constant disturbance,
    so that it never steps across a jump. ``steps_per_s`` is the equivalent
    throughput: the workload's fixed steps (``t_final / dt``) per second.
    """
    from scipy.integrate import solve_ivp

    w = workload(n_traj, "float32", t_final, seed)
    loop = numpy_loop(w, np.float64)
    cfg = w["config"]
    x0s = np.asarray(w["x0"], np.float64)
    seg = loop.hold * cfg.dt

    def rhs(t, z, d):
        xd, hd, *_ = loop.vector_field(t, z[:4, None], z[4:, None], d)
        return np.concatenate([xd[:, 0], hd[:, 0]])

    n_seg = int(math.ceil(t_final / seg - 1e-9))
    nfev, per = 0, []
    for j in range(n_traj):
        z = np.concatenate([x0s[:, j], np.zeros(4)])
        t0 = time.perf_counter()
        for i in range(n_seg):
            a, b = i * seg, min((i + 1) * seg, t_final)
            sol = solve_ivp(rhs, (a, b), z, method="RK45", rtol=rtol, atol=atol,
                            args=(loop.disturbance(i * loop.hold),))
            z = sol.y[:, -1]
            nfev += sol.nfev
        per.append(time.perf_counter() - t0)
    per_traj = float(np.mean(per))
    return dict(impl="scipy-solve_ivp-RK45", rtol=rtol, atol=atol, n_traj=n_traj,
                t_final=t_final, per_traj_s=per_traj, nfev_per_traj=nfev / n_traj,
                steps_per_s=cfg.n_steps / per_traj,
                per_traj_s_10s=per_traj * 10.0 / t_final)
