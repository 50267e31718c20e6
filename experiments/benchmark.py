"""Benchmark of the closed loop: JAX against NumPy and SciPy, gradients, memory, compile.

    python -m experiments.benchmark            # full run, writes results/benchmark.json
    python -m experiments.benchmark --quick    # reduced run (< ~1 min), a smoke test

The workload is the full closed loop of the library (plant eq. 4, TSC eqs. 5-13/32,
NSO eq. 25), RK4 at dt = 1e-3, the paper's gains, Case 2 reference (sin t, cos t),
a bounded random disturbance (one table shared by the batch) and initial states
spread uniformly +-0.5 around Section 4's x(0) = (2, 2, 3, 3).

Measured, all in one run (every timing warmed up, ``block_until_ready``, compile
timed separately with ``jit(...).lower(...).compile()``):

* forward throughput [trajectory-steps/s] at several batch sizes, float32 and
  float64, as ``jit(vmap(simulate))``, as the batch-last :func:`heli_jax.rollout`,
  and batch-last sharded over host devices (a subprocess with
  ``XLA_FLAGS=--xla_force_host_platform_device_count=N``, CPU only); on CPU also
  batch-last with one worker process per core (barrier-aligned, aggregate
  throughput), with XLA's default thread pool, and with XLA's default 256-bit
  vectors (every other worker is set up as :mod:`heli_jax.runtime` does);
* the same equations batch-vectorised in NumPy (RK4), written below as an
  independent re-implementation (the comparison baseline), and SciPy
  ``solve_ivp`` (RK45, rtol 1e-6) one trajectory at a time on a small sample;
* gradient cost: ``value_and_grad`` of the tracking cost over the forward time;
* reverse-mode peak RSS through a long horizon with and without checkpointing
  (``SimConfig(remat=True, save_every=...)``), each in a fresh subprocess;
* compile time of ``simulate`` and of a tuner step (jitted value_and_grad + adam);
* a profile of the step: transcendental and arithmetic ops per trajectory-step
  counted in the compiled HLO loop body, the machine's elementwise throughput of
  each op measured by a microbenchmark, hence a ceiling for the step.

JAX measurements run in subprocesses (float64 needs ``jax_enable_x64`` from the
start, host devices need ``XLA_FLAGS`` before JAX is imported, and a fresh process
gives a clean peak RSS). The targets of issue 6 are printed, never asserted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

import numpy as np

from heli_jax.runtime import cpu_env  # no JAX import: safe before the workers start

DEFAULT_BATCHES = (1, 64, 1024, 4096)
QUICK_BATCHES = (1, 64)
X0_SPREAD = 0.5  # initial states uniform in PAPER_X0 +- X0_SPREAD
R_TERMINAL = 15.0 / 17.0  # the paper's q/p
RHO_EFFORT = 1e-6  # effort weight of the fallback cost (when heli_jax.cost is absent)


# --------------------------------------------------------------------------------------
# The workload
# --------------------------------------------------------------------------------------

def initial_states(batch: int, seed: int) -> np.ndarray:
    """Initial plant states, shape (4, batch), uniform around Section 4's x(0)."""
    rng = np.random.default_rng(seed)
    x0 = np.asarray((2.0, 2.0, 3.0, 3.0))[:, None]
    return x0 + rng.uniform(-X0_SPREAD, X0_SPREAD, size=(4, batch))


def workload(batch: int, dtype: str, t_final: float, seed: int = 0, **config: Any):
    """The benchmark's closed loop as heli_jax inputs.

    Returns:
      dict with ``gains``, ``reference``, ``x0`` (4, batch), ``x_hat0``,
      ``disturbance``, ``params``, ``config`` (a :class:`heli_jax.SimConfig`).
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj

    dt = jnp.dtype(dtype)
    cfg = hj.SimConfig(t_final=t_final, **config)
    x0 = jnp.asarray(initial_states(batch, seed), dt)
    return dict(gains=hj.paper_gains(dtype=dt), reference=hj.references.sinusoid(),
                x0=x0, x_hat0=jnp.zeros_like(x0),
                disturbance=hj.disturbances.bounded_random(jax.random.key(seed)),
                params=hj.PlantParams(), config=cfg)


def disturbance_table(w: dict) -> tuple[np.ndarray, int]:
    """The knots of the workload's disturbance (input data shared with the baselines)."""
    knots, hold = w["disturbance"].table(w["config"].n_steps, w["config"].dt)
    return np.asarray(knots, dtype=float), hold


# --------------------------------------------------------------------------------------
# Independent NumPy re-implementation (comparison baseline)
# --------------------------------------------------------------------------------------

class NumpyClosedLoop:
    """The closed loop written again in NumPy, batch-last, from the design note.

    Plant eqs. (1)-(4), TSC eqs. (5)-(13)/(32) with sat, NSO eq. (25), sinusoidal
    reference, disturbance held over each step, RK4 with the control law evaluated
    at every stage. Written independently of heli_jax (only the Table 1 values
    and the gains are shared), vectorised over a trailing batch axis, with the
    obvious savings a careful NumPy author would make (sin/cos once per stage,
    one log per power law), so the comparison is fair to NumPy.
    """

    def __init__(self, gains: dict, params: Any, config: Any, reference: dict,
                 knots: np.ndarray, hold_steps: int, dtype: Any = np.float64):
        if config.integrator != "rk4" or config.control != "continuous" or \
                config.angles != "measured" or config.v_max is not None:
            raise ValueError("NumpyClosedLoop implements the default config only "
                             "(rk4, continuous, measured angles, no saturation)")
        self.dtype = np.dtype(dtype)
        f = lambda v: np.asarray(v, self.dtype)  # noqa: E731
        self.T, self.kappa, self.l, self.D = (f(gains[k]) for k in ("T", "kappa", "l", "D"))
        p = params
        self.ml2 = float(p.m * p.l_cm ** 2)
        self.a1 = float(p.J_p + self.ml2)
        self.mgl = float(p.m * p.g * p.l_cm)
        self.p = p
        self.det = float(p.K_pp * p.K_yy - p.K_py * p.K_yp)
        self.r = config.q / config.p
        self.eps_c, self.eps_o, self.dt = config.eps_c, config.eps_o, config.dt
        self.ref = {k: f(v)[:, None] for k, v in reference.items()}
        self.knots = f(knots)
        self.hold = hold_steps
        self.floor = 1e-12  # |psi/T| floor, as in heli_jax (W' is infinite at 0)

    def _power_law(self, psi, T, with_derivative):
        a = np.maximum(np.abs(psi) / T, self.floor)
        la = np.log(a)
        w = -np.sign(psi) * np.exp(self.r * la)
        if not with_derivative:
            return w, None
        return w, -(self.r / T) * np.exp((self.r - 1.0) * la)

    def _drift(self, s, c, dth, dal):
        sc = s * c
        b1 = self.p.J_y + self.ml2 * c * c
        f2 = (-self.mgl * c - self.p.D_p * dth - self.ml2 * dal * dal * sc) / self.a1
        f4 = (-self.p.D_y * dal + 2.0 * self.ml2 * dal * dth * sc) / b1
        return f2, f4, b1

    def reference(self, t):
        """(r, r_dot, r_ddot), each (2, 1): offset + A sin(omega t + phase)."""
        arg = self.ref["omega"] * t + self.ref["phase"]
        s, c = np.sin(arg), np.cos(arg)
        A, w = self.ref["amplitude"], self.ref["omega"]
        return self.ref["offset"] + A * s, A * w * c, -A * w * w * s

    def vector_field(self, t, x, xh, d):
        """``(x_dot, xh_dot, V, psi, r)`` for state ``x``, estimate ``xh`` (4, B)."""
        r, rd, rdd = self.reference(t)
        th, al = x[0], x[2]
        dth, dal = xh[1], xh[3]
        T = self.T
        psi1, psi3 = th - r[0], al - r[1]
        w1, dw1 = self._power_law(psi1, T[0], True)
        w3, dw3 = self._power_law(psi3, T[2], True)
        psi2 = dth - (w1 + rd[0])
        psi4 = dal - (w3 + rd[1])
        w2, _ = self._power_law(psi2, T[1], False)
        w4, _ = self._power_law(psi4, T[3], False)
        s, c = np.sin(th), np.cos(th)
        f2, f4, b1 = self._drift(s, c, dth, dal)
        u2 = (w2 - f2 + dw1 * (dth - rd[0]) + rdd[0] - psi1
              - self.D[0] * np.clip(psi2 / self.eps_c, -1.0, 1.0))
        u4 = (w4 - f4 + dw3 * (dal - rd[1]) + rdd[1] - psi3
              - self.D[1] * np.clip(psi4 / self.eps_c, -1.0, 1.0))
        p = self.p
        r1, r2 = self.a1 * u2, b1 * u4
        Vp = (p.K_yy * r1 - p.K_py * r2) / self.det
        Vy = (p.K_pp * r2 - p.K_yp * r1) / self.det
        # plant at the true state (theta's sin/cos are the controller's)
        g2, g4, b1x = self._drift(s, c, x[1], x[3])
        x_dot = np.stack([x[1], g2 + (p.K_pp * Vp + p.K_py * Vy) / self.a1 + d[0],
                          x[3], g4 + (p.K_yp * Vp + p.K_yy * Vy) / b1x + d[1]])
        # observer at the estimate
        s1 = self.kappa[0] * np.clip((th - xh[0]) / self.eps_o, -1.0, 1.0)
        s3 = self.kappa[1] * np.clip((al - xh[2]) / self.eps_o, -1.0, 1.0)
        h2, h4, b1h = self._drift(np.sin(xh[0]), np.cos(xh[0]), xh[1], xh[3])
        xh_dot = np.stack([xh[1] + s1,
                           h2 + (p.K_pp * Vp + p.K_py * Vy) / self.a1 + self.l[0] * s1,
                           xh[3] + s3,
                           h4 + (p.K_yp * Vp + p.K_yy * Vy) / b1h + self.l[1] * s3])
        return x_dot, xh_dot, np.stack([Vp, Vy]), np.stack([psi1, psi2, psi3, psi4]), r

    def disturbance(self, k: int):
        return self.knots[min(k // self.hold, self.knots.shape[0] - 1)][:, None]

    def run(self, x0: np.ndarray, xh0: np.ndarray, n_steps: int) -> dict:
        """RK4 over ``n_steps``; final states and online metrics (left Riemann sums)."""
        x = np.asarray(x0, self.dtype)
        xh = np.asarray(xh0, self.dtype)
        dt = self.dt
        batch = x.shape[1:]
        ise, effort = np.zeros(batch, self.dtype), np.zeros(batch, self.dtype)
        for k in range(n_steps):
            t = k * dt
            d = self.disturbance(k)
            k1x, k1h, V, _, r = self.vector_field(t, x, xh, d)
            ise += dt * ((x[0] - r[0]) ** 2 + (x[2] - r[1]) ** 2)
            effort += dt * (V[0] ** 2 + V[1] ** 2)
            k2x, k2h, *_ = self.vector_field(t + 0.5 * dt, x + 0.5 * dt * k1x,
                                             xh + 0.5 * dt * k1h, d)
            k3x, k3h, *_ = self.vector_field(t + 0.5 * dt, x + 0.5 * dt * k2x,
                                             xh + 0.5 * dt * k2h, d)
            k4x, k4h, *_ = self.vector_field(t + dt, x + dt * k3x, xh + dt * k3h, d)
            x = x + (dt / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            xh = xh + (dt / 6.0) * (k1h + 2.0 * k2h + 2.0 * k3h + k4h)
        return dict(x=x, x_hat=xh, ise=ise, effort=effort)


def numpy_loop(w: dict, dtype: Any) -> NumpyClosedLoop:
    """A :class:`NumpyClosedLoop` for the heli_jax workload ``w``."""
    knots, hold = disturbance_table(w)
    g = {k: np.asarray(v) for k, v in w["gains"]._asdict().items()}
    ref = {k: np.asarray(getattr(w["reference"], k))
           for k in ("amplitude", "omega", "phase", "offset")}
    return NumpyClosedLoop(g, w["params"], w["config"], ref, knots, hold, dtype)


def bench_numpy(batch: int, dtype: str, n_steps: int, seed: int = 0) -> dict:
    """NumPy throughput over ``n_steps`` (steps are independent of the horizon)."""
    w = workload(batch, "float32", 10.0, seed)
    loop = numpy_loop(w, dtype)
    x0 = initial_states(batch, seed)
    loop.run(x0, np.zeros_like(x0), 5)  # warm-up
    c0, t0 = time.process_time(), time.perf_counter()
    loop.run(x0, np.zeros_like(x0), n_steps)
    el, c_el = time.perf_counter() - t0, time.process_time() - c0
    return dict(impl="numpy", dtype=dtype, batch=batch, n_steps=n_steps, compile_s=0.0,
                run_s=el, steps_per_s=batch * n_steps / el, cpu_s=c_el,
                steps_per_cpu_s=batch * n_steps / c_el, load_avg=os.getloadavg()[0])


def bench_scipy(n_traj: int, t_final: float, rtol: float = 1e-6, atol: float = 1e-8,
                seed: int = 0) -> dict:
    """SciPy ``solve_ivp`` (RK45), one trajectory at a time, restarted at each knot
    of the piecewise-constant disturbance (so the solver never steps across a jump).
    """
    from scipy.integrate import solve_ivp

    w = workload(n_traj, "float32", t_final, seed)
    loop = numpy_loop(w, np.float64)
    cfg = w["config"]
    x0s = initial_states(n_traj, seed)
    seg = loop.hold * cfg.dt

    def rhs(t, z, d):
        xd, hd, *_ = loop.vector_field(t, z[:4, None], z[4:, None], d)
        return np.concatenate([xd[:, 0], hd[:, 0]])

    n_seg = int(math.ceil(t_final / seg - 1e-9))
    nfev, per = 0, []
    finals = []
    for j in range(n_traj):
        z = np.concatenate([x0s[:, j], np.zeros(4)])
        t0 = time.perf_counter()
        for i in range(n_seg):
            a, b = i * seg, min((i + 1) * seg, t_final)
            d = loop.disturbance(i * loop.hold)
            sol = solve_ivp(rhs, (a, b), z, method="RK45", rtol=rtol, atol=atol, args=(d,))
            z = sol.y[:, -1]
            nfev += sol.nfev
        per.append(time.perf_counter() - t0)
        finals.append(z)
    per_traj = float(np.mean(per))
    return dict(impl="scipy-solve_ivp-RK45", rtol=rtol, atol=atol, n_traj=n_traj,
                t_final=t_final, per_traj_s=per_traj, nfev_per_traj=nfev / n_traj,
                steps_per_s=cfg.n_steps / per_traj,
                per_traj_s_10s=per_traj * 10.0 / t_final)


# --------------------------------------------------------------------------------------
# JAX measurements (run inside a worker process)
# --------------------------------------------------------------------------------------

def _compile(fn: Callable, *args: Any):
    import jax
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _time(compiled: Any, *args: Any, repeats: int = 1, cpu: list | None = None,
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


def jax_forward(batch: int, dtype: str, layout: str, t_final: float = 10.0,
                repeats: int = 1, seed: int = 0,
                sync: Callable[[], None] | None = None) -> dict:
    """Forward throughput of the heli_jax closed loop.

    ``layout``: ``"vmap"`` (``jit(vmap(simulate))``, batch first, as users write it),
    ``"batch_last"`` (:func:`heli_jax.rollout` with trailing batch axes) or
    ``"sharded"`` (batch_last with the batch split over all local devices).
    Only the metrics are kept (``save_every = n_steps``), as in tuning and Monte Carlo.
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj

    n = int(round(t_final / 1e-3))
    w = workload(batch, dtype, t_final, seed, save_every=n)
    cfg = w["config"]
    if layout == "vmap":
        def fn(gains, x0):
            sim = lambda x: hj.simulate(gains, w["reference"], x,  # noqa: E731
                                        disturbance=w["disturbance"], config=cfg)
            return jax.vmap(sim)(x0).metrics
        args = (w["gains"], w["x0"].T)
    elif layout in ("batch_last", "sharded"):
        def fn(gains, x0, params):
            return hj.rollout(gains, w["reference"], x0, jnp.zeros_like(x0),
                              w["disturbance"], params, cfg).metrics
        x0 = w["x0"]
        if layout == "sharded":
            from jax.sharding import Mesh, NamedSharding, PartitionSpec
            devices = jax.devices()
            if len(devices) < 2 or batch % len(devices):
                return {}
            mesh = Mesh(np.asarray(devices), ("batch",))
            x0 = jax.device_put(x0, NamedSharding(mesh, PartitionSpec(None, "batch")))
        args = (w["gains"], x0, w["params"])
    else:
        raise ValueError(f"unknown layout {layout!r}")
    compiled, c_s = _compile(fn, *args)
    cpu: list = []
    run_s = _time(compiled, *args, repeats=repeats, cpu=cpu, sync=sync)
    out = compiled(*args)
    return dict(impl=f"jax-{layout}", dtype=dtype, batch=batch, n_steps=n,
                devices=len(jax.devices()) if layout == "sharded" else 1,
                compile_s=c_s, run_s=run_s, steps_per_s=batch * n / run_s,
                cpu_s=cpu[0], steps_per_cpu_s=batch * n / cpu[0],
                load_avg=os.getloadavg()[0],
                ise_mean=float(jnp.mean(out.ise)))


def tracking_cost(batch: int, dtype: str, t_final: float, seed: int = 0, **config: Any):
    """``(cost_fn(gains), gains, name)``: the tuner's cost over a batch.

    With :mod:`heli_jax.cost` present: the mean over the batch of its
    ``sample_cost`` (ISE and mean squared voltage, each normalised by the paper
    gains' batch means on this batch, default ``CostWeights``). Otherwise the
    fallback ``mean(ise) + RHO_EFFORT * mean(effort)`` of the online metrics.
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj

    w = workload(batch, dtype, t_final, seed, **config)

    def metrics(gains):
        return hj.rollout(gains, w["reference"], w["x0"], w["x_hat0"], w["disturbance"],
                          w["params"], w["config"]).metrics

    try:
        from heli_jax import cost as hj_cost
    except ImportError:
        hj_cost = None
    if hj_cost is None:
        def cost(gains):
            m = metrics(gains)
            return jnp.mean(m.ise) + RHO_EFFORT * jnp.mean(m.effort)
        return cost, w["gains"], f"mean(ise) + {RHO_EFFORT:g} * mean(effort) (fallback)"
    m0 = jax.jit(metrics)(w["gains"])  # calibration: the paper gains on this batch
    refs = hj_cost.CostRefs(ise=jnp.mean(m0.ise), msv=jnp.mean(m0.effort) / t_final,
                            obs_err=jnp.mean(m0.obs_err))
    weights = hj_cost.CostWeights()

    def cost(gains):
        return jnp.mean(hj_cost.sample_cost(metrics(gains), refs, weights, t_final))
    return cost, w["gains"], (f"mean of heli_jax.cost.sample_cost (rho={weights.rho}, "
                              "refs = paper gains' batch means)")


def jax_gradient(batch: int, dtype: str, t_final: float, remat: bool,
                 save_every: int, repeats: int = 1, adjoint: str = "autodiff") -> dict:
    """``value_and_grad`` time of the tracking cost over its forward time.

    ``adjoint`` is :class:`heli_jax.SimConfig`'s: ``"recompute"`` is what the
    tuner runs (older versions without the option fall back to the default).
    """
    import jax

    import heli_jax as hj

    extra = (dict(adjoint=adjoint) if "adjoint" in hj.SimConfig.__dataclass_fields__
             else {})
    adjoint = extra.get("adjoint", "autodiff")
    cost, gains, name = tracking_cost(batch, dtype, t_final, save_every=save_every,
                                      remat=remat, **extra)
    fwd, fwd_c = _compile(cost, gains)
    vg, vg_c = _compile(jax.value_and_grad(cost), gains)
    fwd_s = _time(fwd, gains, repeats=repeats)
    vg_s = _time(vg, gains, repeats=repeats)
    _, g = vg(gains)
    finite = bool(all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(g)))
    # Elementwise ops per trajectory-step in the compiled loops (each op once),
    # summed over the loops of value_and_grad (forward, recompute, backward):
    # how much more arithmetic the compiled gradient does than the forward pass.
    compiled = (("forward", fwd), ("value_and_grad", vg))
    ops = {k: step_op_counts(c.as_text(), batch, per_piece=False) for k, c in compiled}
    arith = {k: sum(n for op, n in c.items() if op in _ARITH) for k, c in ops.items()}
    loops = {k: loop_arith(c.as_text(), batch) for k, c in compiled}
    fusions = {k: [r["fusions"] for r in v] for k, v in loops.items()}
    transc = {k: sum(n for op, n in c.items() if op in _TRANSCENDENTAL) for k, c in ops.items()}
    return dict(cost=name, dtype=dtype, batch=batch, n_steps=int(round(t_final / 1e-3)),
                remat=remat, adjoint=adjoint, save_every=save_every, forward_s=fwd_s, value_and_grad_s=vg_s,
                ratio=vg_s / fwd_s, forward_compile_s=fwd_c, value_and_grad_compile_s=vg_c,
                grad_finite=finite, arith_ops_per_traj_step=arith, loop_fusions=fusions,
                loops=loops,
                transcendental_ops_per_traj_step=transc,
                arith_ratio=arith["value_and_grad"] / max(arith["forward"], 1.0))


def jax_compile_times(dtype: str, t_final: float, tuner_batch: int) -> dict:
    """Compile time of ``simulate`` (one trajectory, default config) and a tuner step."""
    import jax
    import jax.numpy as jnp
    import optax

    import heli_jax as hj

    w = workload(1, dtype, t_final, 0)
    sim = lambda g, x0: hj.simulate(g, w["reference"], x0,  # noqa: E731
                                    disturbance=w["disturbance"], config=w["config"])
    _, sim_c = _compile(sim, w["gains"], w["x0"][:, 0])

    n = w["config"].n_steps
    cost, gains, name = tracking_cost(tuner_batch, dtype, t_final, save_every=n)
    opt = optax.adam(1e-2)

    def tuner_step(log_gains, opt_state):
        # the tuner works on log-gains so that they stay positive
        loss, grads = jax.value_and_grad(lambda lg: cost(jax.tree.map(jnp.exp, lg)))(log_gains)
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(log_gains, updates), opt_state, loss
    lg = jax.tree.map(jnp.log, gains)
    step, step_c = _compile(tuner_step, lg, opt.init(lg))
    return dict(dtype=dtype, simulate_compile_s=sim_c, tuner_step_compile_s=step_c,
                tuner_batch=tuner_batch, n_steps=n, cost=name)


# --- profile: op counts of the compiled step, and the machine's elementwise rates ---

_TRANSCENDENTAL = ("exponential", "log", "sine", "cosine", "divide", "sqrt", "rsqrt",
                   "power", "tanh", "exponential-minus-one", "log-plus-one", "atan2")
_ARITH = ("add", "subtract", "multiply", "maximum", "minimum", "abs", "negate", "sign",
          "select", "compare", "clamp", "and", "or", "not", "is-finite", "convert")


def _hlo_computations(text: str) -> dict[str, list[str]]:
    comps, name = {}, None
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
        if m and not line.startswith(" "):
            name = m.group(1)
            comps[name] = []
        elif name is not None and line.startswith(" "):
            comps[name].append(line)
    return comps


_LINE = re.compile(r"\s*(ROOT )?%?([\w.\-]+) = (\w+)\[([\d,]*)\]\S* ([\w\-]+)\((.*)")


def _parse(lines: list[str]) -> tuple[dict, str | None]:
    """``{name: (op, dims, operands, callees)}`` of one computation, and its root."""
    nodes, root = {}, None
    for line in lines:
        m = _LINE.match(line)
        if not m:
            continue
        is_root, name, _, dims, op, rest = m.groups()
        args = rest.split(")", 1)[0]
        operands = re.findall(r"%([\w.\-]+)", args)
        callees = re.findall(r"(?:calls|to_apply|body|condition)=%?([\w.\-]+)", rest)
        nodes[name] = (op, [int(v) for v in dims.split(",") if v], operands, callees)
        if is_root:
            root = name
    return nodes, root


def _inner_loops(hlo_text: str) -> tuple[dict, list[str]]:
    """Parsed computations, and the innermost loop bodies (bodies without a while)."""
    comps = _hlo_computations(hlo_text)
    parsed = {name: _parse(lines) for name, lines in comps.items()}
    bodies = set(re.findall(r"\bwhile\(.*?body=%?([\w.\-]+)", hlo_text))
    inner = sorted(b for b in bodies if b in parsed
                   and not any(op == "while" for op, *_ in parsed[b][0].values()))
    return parsed, inner


def loop_arith(hlo_text: str, batch: int) -> list[dict]:
    """Fusions and elementwise arithmetic per trajectory-step of each innermost loop.

    Largest fusion count first. Each fusion is one pass over the batch that
    writes its outputs to memory; the forward step is a few dozen, and the
    reverse pass's count is what makes gradients expensive on XLA:CPU. Splits
    a gradient's arithmetic into its loops: the forward sweep, the recomputed forward of a
    remat block, and the reverse loop (which, with ``adjoint="recompute"``,
    holds the step's recomputation and its transposed products).
    """
    parsed, inner = _inner_loops(hlo_text)
    rows = []
    for b in inner:
        ops = _body_op_counts(parsed, b, batch, per_piece=False)
        rows.append(dict(fusions=sum(op == "fusion" for op, *_ in parsed[b][0].values()),
                         arith_ops=sum(n for op, n in ops.items() if op in _ARITH),
                         transcendental_ops=sum(n for op, n in ops.items()
                                                if op in _TRANSCENDENTAL)))
    return sorted(rows, key=lambda r: -r["fusions"])


def step_op_counts(hlo_text: str, batch: int, per_piece: bool = True) -> dict:
    """Executed elementwise ops per trajectory-step in the innermost loop of compiled HLO.

    XLA emits a loop fusion elementally: for each output element it evaluates
    every op the element depends on. A fusion whose root concatenates k pieces
    (a ``jnp.stack`` of components) therefore evaluates the producers shared by
    the pieces once per piece. This counts exactly that: for each output piece
    of each fusion, the ops of batch shape it reaches, times the piece's
    elements per trajectory. Ops on scalars are per-step overhead (hoisted out
    of the element loop) and are not counted. With ``per_piece=False`` every op of
    a fusion counts once (its static count: what one evaluation per element of
    each op costs, if the code generator shares producers between pieces).
    """
    parsed, inner = _inner_loops(hlo_text)
    counts: dict[str, float] = {}
    for body in inner:
        for op, n in _body_op_counts(parsed, body, batch, per_piece).items():
            counts[op] = counts.get(op, 0) + n
    return counts


def _body_op_counts(parsed: dict, body: str, batch: int, per_piece: bool) -> dict:
    """:func:`step_op_counts` of one loop body."""
    counts: dict[str, float] = {}

    def add(op: str, n: float) -> None:
        if op in _TRANSCENDENTAL + _ARITH:
            counts[op] = counts.get(op, 0) + n

    def reach(nodes: dict, start: str) -> set:
        seen, stack = set(), [start]
        while stack:
            v = stack.pop()
            if v in seen or v not in nodes:
                continue
            seen.add(v)
            stack.extend(nodes[v][2])
        return seen

    def fusion(comp: str) -> None:
        nodes, root = parsed[comp]
        if not per_piece:
            for op, dims, _, _ in nodes.values():
                if batch in dims:
                    add(op, math.prod(dims) / batch)
            return
        pieces, r = [root], root
        while r in nodes and nodes[r][0] in ("bitcast", "copy", "reshape"):
            r = nodes[r][2][0]
        if r in nodes and nodes[r][0] in ("concatenate", "tuple"):
            pieces = nodes[r][2] if nodes[r][0] == "concatenate" else [r]
        for piece in pieces:
            dims = nodes[piece][1]
            per_traj = math.prod(dims) / batch if batch in dims else 0
            for v in reach(nodes, piece):
                op, vd = nodes[v][0], nodes[v][1]
                if batch in vd:
                    add(op, per_traj)

    for op, dims, _, callees in parsed[body][0].values():
        if op == "fusion" and callees and callees[0] in parsed:
            fusion(callees[0])
        elif batch in dims:
            add(op, math.prod(dims) / batch)
    return counts


def elementwise_rates(dtype: str, n: int = 4096, loops: int = 256, repeats: int = 5) -> dict:
    """Elementwise throughput of this device [evaluations/s] per op, one device.

    Each loop iteration evaluates ``sum_j op(v * a_j + b_j)`` for 16 constants
    ``j``: 16 independent evaluations per element (throughput-bound, like the
    many independent ops of the closed-loop step, not latency-bound), over ``n``
    cache-resident elements, repeated ``loops`` times by a ``fori_loop`` so
    that call overhead vanishes. The three flops around each evaluation are
    timed separately (``"flop"``: the same with the identity) and subtracted.
    """
    import jax
    import jax.numpy as jnp

    from heli_jax import power, trig

    x = jnp.linspace(0.1, 1.0, n, dtype=jnp.dtype(dtype))
    ops = {"flop": lambda v: v, "exponential": jnp.exp, "log": jnp.log, "sine": jnp.sin,
           "cosine": jnp.cos, "divide": lambda v: 1.0 / v,
           # pairs (sin x, cos x) per evaluation: XLA's two calls against heli_jax.trig
           "jnp_sin_cos_pair": lambda v: jnp.sin(v) + jnp.cos(v),
           "trig_sincos_pair": lambda v: sum(trig.sincos(v)),
           # the terminal law's |psi/T|^r: XLA's log and exp against heli_jax.power
           "jnp_pow": lambda v: jnp.exp(R_TERMINAL * jnp.log(v)),
           "power_rpow": lambda v: power.rpow(v, R_TERMINAL)}
    per_eval = {}
    for name, op in ops.items():
        def terms(v, op=op):
            def body(_, v):
                acc = sum(op(v * (1.0 + 0.01 * j) + 0.5 + 0.1 * j) for j in range(16))
                return acc * (1.0 / 64.0) + 0.25  # stays in (0.25, 2): no overflow
            return jax.lax.fori_loop(0, loops, body, v)
        compiled, _ = _compile(terms, x)
        per_eval[name] = _time(compiled, x, repeats=repeats) / (16 * n * loops)
    t_flop = per_eval["flop"] / 3.0
    rates = {"flop": 1.0 / t_flop}
    for name, t in per_eval.items():
        if name != "flop":
            rates[name] = 1.0 / max(t - 3.0 * t_flop, 0.25 * t)
    return rates


def profile_step(dtype: str, batch: int, t_final: float = 1.0) -> dict:
    """Op counts of one trajectory-step (compiled HLO) and the resulting ceiling."""
    import jax.numpy as jnp

    import heli_jax as hj

    n = int(round(t_final / 1e-3))
    w = workload(batch, dtype, t_final, 0, save_every=n)
    fn = lambda g, x0, p: hj.rollout(g, w["reference"], x0, jnp.zeros_like(x0),  # noqa: E731
                                     w["disturbance"], p, w["config"]).metrics
    compiled, _ = _compile(fn, w["gains"], w["x0"], w["params"])
    hlo = compiled.as_text()
    counts = step_op_counts(hlo, batch)
    static = step_op_counts(hlo, batch, per_piece=False)
    rates = elementwise_rates(dtype)

    def seconds(c: dict) -> float:
        # seconds per trajectory-step if every op ran at its microbenchmarked rate
        # and nothing else (loads, stores, loop control) cost anything; other ops
        # (sign, clamp, select...) at the flop rate
        return sum(n / rates.get(op, rates["flop"]) for op, n in c.items())

    # What the equations themselves need per step (4 RK4 stages), counted from
    # the code: in float32 per stage one log and one exp per power law (4 laws;
    # W' reuses W's power), the rest as compiled. sin and cos (heli_jax.trig,
    # one pair per stage for theta, one for theta_hat) and the float64 power
    # (heli_jax.power) are polynomials, part of the arithmetic.
    needed = dict(static, log=16, exponential=16) if dtype == "float32" else dict(static)
    transc = ("exponential", "log", "sine", "cosine")
    return dict(dtype=dtype, batch=batch, ops_per_traj_step=counts,
                ops_per_traj_step_static=static, ops_per_traj_step_needed=needed,
                transcendentals_per_traj_step=sum(counts.get(o, 0) for o in transc),
                transcendentals_per_traj_step_static=sum(static.get(o, 0) for o in transc),
                transcendentals_per_traj_step_needed=sum(needed.get(o, 0) for o in transc),
                divides_per_traj_step=counts.get("divide", 0),
                arith_per_traj_step=sum(c for op, c in counts.items() if op in _ARITH),
                elementwise_rates_per_s=rates,
                time_share_needed={op: n / rates.get(op, rates["flop"]) / seconds(needed)
                                   for op, n in needed.items()},
                ceiling_steps_per_s_one_core=1.0 / seconds(counts),
                ceiling_static_steps_per_s_one_core=1.0 / seconds(static),
                ceiling_needed_steps_per_s_one_core=1.0 / seconds(needed))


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

    cost, gains, name = tracking_cost(batch, dtype, n_steps * 1e-3, save_every=save_every,
                                      remat=remat)
    vg, c_s = _compile(jax.value_and_grad(cost), gains)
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


# --------------------------------------------------------------------------------------
# Workers and driver
# --------------------------------------------------------------------------------------

def run_worker(task: dict) -> dict:
    """Run one JAX task in this process; ``task["kind"]`` selects it."""
    import jax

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
                r = jax_forward(b, task["dtype"], layout, task["t_final"], task["repeats"],
                                sync=sync)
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
        out = dict(gradient=[jax_gradient(task["batch"], task["dtype"], task["t_final"],
                                          remat, task["save_every"], task["repeats"], adjoint)
                             for remat, adjoint in task["variants"]],
                   compile=jax_compile_times(task["dtype"], task["t_final"],
                                             task["tuner_batch"]))
    elif kind == "profile":
        out = dict(profile=profile_step(task["dtype"], task["batch"], task["t_final"]))
    elif kind == "memory":
        out = dict(memory=peak_rss_gradient(task["n_steps"], task["batch"], task["remat"],
                                            task["save_every"]))
    else:
        raise ValueError(f"unknown worker kind {kind!r}")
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
    import concurrent.futures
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
                         devices=1, processes=n_proc, compile_s=max(r["compile_s"] for r in parts),
                         run_s=wall, steps_per_s=b * n / wall, cpu_s=cpu,
                         steps_per_cpu_s=b * n / cpu, load_avg=os.getloadavg()[0],
                         ise_mean=float(np.mean([r["ise_mean"] for r in parts]))))
    return rows


def spawn(task: dict, host_devices: int = 1, timeout: float = 1800) -> dict:
    """Run :func:`run_worker` in a fresh Python process and return its result."""
    env = dict(os.environ)
    # one intra-op thread and, with AVX-512, 512-bit vectors, as the command-line
    # tools use (heli_jax/runtime.py), unless the caller chose them
    env.update(cpu_env(env))
    if task.get("vector_width"):
        # a row with another vector width (XLA's default is 256 bits)
        flags = [f for f in env.get("XLA_FLAGS", "").split()
                 if "xla_cpu_prefer_vector_width" not in f]
        env["XLA_FLAGS"] = " ".join(flags + [f"--xla_cpu_prefer_vector_width="
                                             f"{task['vector_width']}"])
    if task.get("nproc"):
        env["NPROC"] = str(task["nproc"])
    if host_devices > 1:
        flags = env.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={host_devices}"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.NamedTemporaryFile("r", suffix=".json") as f:
        cmd = [sys.executable, "-m", "experiments.benchmark", "--worker", json.dumps(task),
               "--out", f.name]
        proc = subprocess.run(cmd, env=env, cwd=root, timeout=timeout)
        if proc.returncode:
            raise RuntimeError(f"benchmark worker {task['kind']} failed "
                               f"(exit {proc.returncode})")
        return json.load(open(f.name))


def plan(quick: bool) -> dict:
    """Sizes of the full and the ``--quick`` run."""
    full = dict(batches=DEFAULT_BATCHES, t_final=10.0, repeats=1, numpy_steps=500,
                scipy_traj=2, scipy_t_final=10.0, grad_batch=256, grad_t_final=10.0,
                grad_save_every=100, grad_repeats=3, tuner_batch=64,
                grad_variants=((False, "autodiff"), (True, "autodiff"), (True, "recompute"),
                               (False, "recompute")),
                mem_batch=256, mem_steps=(5000, 20000), mem_remat=(False, True),
                mem_save_every=100, profile_batch=4096, dtypes=("float32", "float64"))
    if not quick:
        return full
    return dict(full, batches=QUICK_BATCHES, t_final=0.2, repeats=1, numpy_steps=50,
                scipy_traj=1, scipy_t_final=0.2, grad_batch=16, grad_t_final=0.2,
                grad_variants=((True, "recompute"),), grad_repeats=1, tuner_batch=16,
                mem_batch=16, mem_steps=(500, 2000),
                mem_remat=(True,), profile_batch=64, dtypes=("float32",))


SECTIONS = ("forward", "numpy", "scipy", "gradient", "memory", "profile")


def run_benchmark(quick: bool = False, host_devices: int = 2, spawn_fn: Callable = spawn,
                  sections: tuple[str, ...] = SECTIONS, sizes: dict | None = None) -> dict:
    """Run the measurements of ``sections`` and return the results as a JSON-ready dict.

    Args:
      quick: use the reduced sizes of :func:`plan`.
      host_devices: host devices of the sharded CPU run (1: none).
      spawn_fn: runs one worker task, ``spawn_fn(task, host_devices=1) -> dict``
        (a fresh subprocess by default; tests pass an in-process runner).
      sections: which measurements to run.
      sizes: overrides of the :func:`plan` entries.
    """
    P = dict(plan(quick), **(sizes or {}))
    res: dict[str, Any] = dict(quick=quick, plan=P, forward=[], numpy=[], gradient=[],
                               memory=[], started=time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                time.gmtime()),
                               load_avg_start=list(os.getloadavg()))
    t_start = time.perf_counter()
    cpu = platform.processor() or platform.machine()
    res["host"] = dict(cpu=_cpu_name() or cpu, cpu_count=os.cpu_count(),
                       python=platform.python_version(), numpy=np.__version__,
                       xla_cpu_threads_NPROC=os.environ.get("NPROC", "1"),
                       worker_xla_flags=dict(os.environ, **cpu_env(os.environ)).get(
                           "XLA_FLAGS", ""))
    if "forward" in sections:
        for dtype in P["dtypes"]:
            # NumPy runs inside the same worker, interleaved batch by batch with JAX
            task = dict(kind="forward", dtype=dtype, x64=dtype == "float64",
                        batches=list(P["batches"]), layouts=["vmap", "batch_last"],
                        t_final=P["t_final"], repeats=P["repeats"],
                        numpy_steps=P["numpy_steps"] if "numpy" in sections else 0)
            out = spawn_fn(task)
            res["device"] = out["device"]
            res["forward"] += out["forward"]
            res["numpy"] += out["numpy"]
            if out["device"]["platform"] == "cpu" and host_devices > 1:
                task = dict(task, layouts=["sharded"], numpy_steps=0,
                            batches=[b for b in P["batches"] if b % host_devices == 0 and b > 1])
                res["forward"] += spawn_fn(task, host_devices=host_devices)["forward"]
            if out["device"]["platform"] == "cpu" and (os.cpu_count() or 1) > 1:
                # XLA's default intra-op pool (one thread per core) against the one
                # thread of every other row (heli_jax/runtime.py)
                pool = dict(task, layouts=["batch_last"], numpy_steps=0,
                            batches=[max(P["batches"])], nproc=os.cpu_count())
                for r in spawn_fn(pool)["forward"]:
                    res["forward"].append(dict(r, impl="jax-batch_last_pool",
                                               xla_threads=os.cpu_count()))
                # every core, one worker process each (in-process host devices run
                # slower; see the README)
                res["forward"] += forward_processes(
                    dict(task, batches=[max(P["batches"])]), os.cpu_count(), spawn_fn)
            if out["device"]["platform"] == "cpu" and "XLA_FLAGS" in cpu_env({}):
                # XLA's default 256-bit vectors against the 512 bits of every other
                # row (heli_jax/runtime.py), on CPUs with AVX-512
                v256 = dict(task, layouts=["batch_last"], numpy_steps=0,
                            batches=[max(P["batches"])], vector_width=256)
                for r in spawn_fn(v256)["forward"]:
                    res["forward"].append(dict(r, impl="jax-batch_last_v256"))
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
                            repeats=P["grad_repeats"], tuner_batch=P["tuner_batch"]))
        res["gradient"], res["compile"] = out["gradient"], out["compile"]
        res.setdefault("device", out["device"])
    if "memory" in sections:
        for n in P["mem_steps"]:
            for remat in P["mem_remat"]:
                out = spawn_fn(dict(kind="memory", n_steps=n, batch=P["mem_batch"],
                                    remat=remat, save_every=P["mem_save_every"]))
                res["memory"].append(out["memory"])
                print(f"  memory {n} steps remat={remat}: "
                      f"+{out['memory']['run_delta_mb']:.0f} MB", file=sys.stderr, flush=True)
    if "profile" in sections:
        res["profile"] = [spawn_fn(dict(kind="profile", dtype=d, x64=d == "float64",
                                        batch=P["profile_batch"],
                                        t_final=P["t_final"]))["profile"]
                          for d in P["dtypes"]]
    for p in res.get("profile", []):
        row = _best(res["forward"], p["dtype"], p["batch"], ("jax-batch_last",))
        if row and p["ceiling_steps_per_s_one_core"]:
            p["measured_batch_last_steps_per_s"] = row["steps_per_s"]
            for key in ("", "static_", "needed_"):
                p[f"fraction_of_{key}ceiling"] = (row["steps_per_s"]
                                                  / p[f"ceiling_{key}steps_per_s_one_core"])
    res["load_avg_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - t_start
    res["targets"] = targets(res)
    return res


def _cpu_name() -> str | None:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _best(rows: list[dict], dtype: str, batch: int, impls: tuple[str, ...]) -> dict | None:
    cand = [r for r in rows if r["dtype"] == dtype and r["batch"] == batch and r["impl"] in impls]
    return max(cand, key=lambda r: r["steps_per_s"]) if cand else None


def targets(res: dict) -> dict:
    """The issue's targets, evaluated on the results (printed, never asserted)."""
    out: dict[str, Any] = {}
    # one process; the one-process-per-core row is reported on its own below
    jax_impls = ("jax-batch_last", "jax-batch_last_pool", "jax-batch_last_v256", "jax-sharded",
                 "jax-vmap")
    bmax = max((r["batch"] for r in res["forward"]), default=None)
    if bmax is not None and res["numpy"]:
        for dtype in sorted({r["dtype"] for r in res["forward"]}):
            j = _best(res["forward"], dtype, bmax, jax_impls)
            n = _best(res["numpy"], dtype, bmax, ("numpy",))
            if j and n:
                out[f"speedup_vs_numpy_{dtype}_batch{bmax}"] = dict(
                    value=j["steps_per_s"] / n["steps_per_s"], target=3.0, best=j["impl"])
                jp = _best(res["forward"], dtype, bmax, ("jax-batch_last_procs",))
                if jp:
                    out[f"speedup_vs_numpy_{dtype}_batch{bmax}_all_cores"] = dict(
                        value=jp["steps_per_s"] / n["steps_per_s"], target=3.0,
                        best=f"{jp['impl']} ({jp['processes']} processes; NumPy on one)")
                jc = max((r for r in res["forward"] if r["dtype"] == dtype
                          and r["batch"] == bmax and "steps_per_cpu_s" in r),
                         key=lambda r: r["steps_per_cpu_s"], default=None)
                if jc and "steps_per_cpu_s" in n:
                    out[f"speedup_vs_numpy_{dtype}_batch{bmax}_per_cpu_s"] = dict(
                        value=jc["steps_per_cpu_s"] / n["steps_per_cpu_s"], target=3.0,
                        best=jc["impl"])
    if bmax is not None and res.get("scipy"):
        # SciPy runs one trajectory on one core: JAX on one thread of one core too
        one_core = ("jax-batch_last", "jax-vmap")
        j = _best(res["forward"], "float64", bmax, one_core) or \
            _best(res["forward"], "float32", bmax, one_core)
        if j:
            out["speedup_vs_scipy_per_trajectory"] = dict(
                value=j["steps_per_s"] / res["scipy"]["steps_per_s"], target=1000.0,
                jax=f"{j['impl']} {j['dtype']} batch {j['batch']}")
    for g in res["gradient"]:
        adj = g.get("adjoint", "autodiff")
        out[f"value_and_grad_over_forward_remat_{g['remat']}"
            + ("" if adj == "autodiff" else f"_{adj}")] = dict(value=g["ratio"], target=3.0)
    mem = [m for m in res["memory"] if m["remat"]]
    if len(mem) >= 2:
        a, b = sorted(mem, key=lambda m: m["n_steps"])[:: len(mem) - 1]
        growth = (b["run_delta_mb"] + 1.0) / (a["run_delta_mb"] + 1.0)
        out["remat_memory_growth_vs_horizon_growth"] = dict(
            value=growth, horizon_growth=b["n_steps"] / a["n_steps"],
            sublinear=growth < b["n_steps"] / a["n_steps"])
    if res.get("compile"):
        out["tuner_step_compile_s"] = dict(value=res["compile"]["tuner_step_compile_s"],
                                           target=15.0)
    for k, v in out.items():
        if "target" in v:
            better_low = k.startswith("value_and_grad") or k.endswith("compile_s")
            v["met"] = v["value"] <= v["target"] if better_low else v["value"] >= v["target"]
    return out


def _fusion_cell(f: dict | None) -> str:
    """``fwd / a + b + c``: the per-step loops' fusion counts (loops of 1-step bodies only)."""
    if not f:
        return "-"
    return (" + ".join(map(str, f["forward"][:1])) + " / "
            + " + ".join(map(str, f["value_and_grad"][:3])))


def _arith_cell(ratio: float | None, loops: dict | None) -> str:
    """``total (a + b + ...)``: value_and_grad's arithmetic per trajectory-step over the
    forward's, and that of each of its loops that does arithmetic (over 5 % of the forward's)."""
    if ratio is None:
        return "-"
    if not loops or not loops.get("forward"):
        return f"{ratio:.1f}"
    fwd = max(r["arith_ops"] for r in loops["forward"])
    parts = [r["arith_ops"] / fwd for r in loops["value_and_grad"] if r["arith_ops"] > 0.05 * fwd]
    return f"{ratio:.2f} (" + " + ".join(f"{v:.2f}" for v in parts) + ")"


def markdown(res: dict) -> str:
    """The results as markdown tables (forward throughput, then the rest)."""
    dev = res.get("device", {})
    lines = [f"Device: {dev.get('platform')} / {dev.get('device_kind')} "
             f"({res['host']['cpu']}, {res['host']['cpu_count']} cores); load average "
             f"{res['load_avg_start'][0]:.2f} at start, {res['load_avg_end'][0]:.2f} at end"
             f"{' (--quick)' if res['quick'] else ''}. Workers' XLA_FLAGS: "
             f"`{res['host'].get('worker_xla_flags') or '(none)'}`.", "",
             "Forward throughput, million trajectory-steps/s (RK4, dt = 1e-3; JAX over "
             f"{res['plan']['t_final']:g} s, NumPy over {res['plan']['numpy_steps']} steps):", ""]
    impls = ["jax-vmap", "jax-batch_last", "jax-batch_last_procs", "jax-batch_last_pool",
             "jax-batch_last_v256", "jax-sharded", "numpy"]
    names = {"jax-vmap": "JAX jit(vmap(simulate))", "jax-batch_last": "JAX rollout, batch-last",
             "jax-batch_last_procs": "JAX rollout, batch-last, one process per core",
             "jax-batch_last_pool": "JAX rollout, batch-last, XLA's default thread pool",
             "jax-batch_last_v256": "JAX rollout, batch-last, XLA's default 256-bit vectors",
             "jax-sharded": "JAX rollout, batch-last, sharded", "numpy": "NumPy, vectorised"}
    rows = res["forward"] + res["numpy"]
    batches = sorted({r["batch"] for r in rows})

    def table(key: str) -> list[str]:
        out = ["| implementation | dtype | " + " | ".join(f"B={b}" for b in batches) + " |",
               "| --- | --- | " + " | ".join("---:" for _ in batches) + " |"]
        for dtype in sorted({r["dtype"] for r in rows}):
            for impl in impls:
                cells = []
                for b in batches:
                    r = [x for x in rows if x["impl"] == impl and x["dtype"] == dtype
                         and x["batch"] == b and key in x]
                    cells.append(f"{r[0][key] / 1e6:.3f}" if r else "-")
                if any(c != "-" for c in cells):
                    label = names[impl]
                    if impl == "jax-sharded":
                        devs = {x["devices"] for x in rows if x["impl"] == impl}
                        label += f" over {max(devs)} host devices"
                    if impl == "jax-batch_last_procs":
                        procs = {x["processes"] for x in rows if x["impl"] == impl}
                        label += f" ({max(procs)})"
                    out.append(f"| {label} | {dtype} | " + " | ".join(cells) + " |")
        return out

    lines += table("steps_per_s")
    lines += ["", "The same per second of process CPU time (all threads; less sensitive to "
              "other processes' load than wall time):", ""] + table("steps_per_cpu_s")
    if res.get("scipy"):
        s = res["scipy"]
        lines += ["", f"SciPy solve_ivp (RK45, rtol {s['rtol']:g}, atol {s['atol']:g}), "
                  f"{s['n_traj']} trajectories of {s['t_final']:g} s: {s['per_traj_s']:.2f} s "
                  f"per trajectory ({s['nfev_per_traj']:.0f} RHS evaluations), "
                  f"{s['steps_per_s'] / 1e3:.2f} k equivalent steps/s."]
    if res["gradient"]:
        lines += ["", "| gradient (float32) | batch | steps | forward [s] | value_and_grad [s] "
                  "| ratio | compiled arithmetic / fwd: vg (its step loops) "
                  "| fusions per step, fwd / vg loops "
                  "| compile fwd / vg [s] |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for g in res["gradient"]:
            ar = g.get("arith_ratio")
            lines.append(f"| remat={g['remat']}, adjoint={g.get('adjoint', 'autodiff')}, "
                         f"save_every={g['save_every']} | {g['batch']} | "
                         f"{g['n_steps']} | {g['forward_s']:.3f} | {g['value_and_grad_s']:.3f} | "
                         f"{g['ratio']:.2f} | " + _arith_cell(ar, g.get("loops"))
                         + " | " + _fusion_cell(g.get("loop_fusions"))
                         + f" | {g['forward_compile_s']:.1f} / "
                         f"{g['value_and_grad_compile_s']:.1f} |")
        lines.append(f"\nCost: {res['gradient'][0]['cost']}.")
    if res["memory"]:
        lines += ["", "| reverse-mode memory (float32) | steps | batch | RSS before [MB] | "
                  "peak in value_and_grad [MB] | growth [MB] |",
                  "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for m in res["memory"]:
            lines.append(f"| remat={m['remat']}, save_every={m['save_every']} | {m['n_steps']} | "
                         f"{m['batch']} | {m['rss_before_mb']:.0f} | {m['run_peak_mb']:.0f} | "
                         f"{m['run_delta_mb']:.0f} |")
    if res.get("compile"):
        c = res["compile"]
        lines += ["", f"Compile: simulate {c['simulate_compile_s']:.2f} s; tuner step "
                  f"(value_and_grad + adam, batch {c['tuner_batch']}, {c['n_steps']} steps) "
                  f"{c['tuner_step_compile_s']:.2f} s."]
    for p in res.get("profile", []):
        lines += ["", f"Profile ({p['dtype']}, batch {p['batch']}), per trajectory-step "
                  "(4 RK4 stages) and the one-core ceiling at the microbenchmarked rates:", "",
                  "| op count | exp+log+sin+cos | sin+cos | ceiling [M steps/s] | "
                  "batch-last measured / ceiling |", "| --- | ---: | ---: | ---: | ---: |"]
        for label, key, c in (("as the equations need", "needed_", p["ops_per_traj_step_needed"]),
                              ("compiled, each op once", "static_", p["ops_per_traj_step_static"]),
                              ("compiled, stacked pieces re-evaluated", "", p["ops_per_traj_step"])):
            tr = sum(c.get(o, 0) for o in ("exponential", "log", "sine", "cosine"))
            sc = c.get("sine", 0) + c.get("cosine", 0)
            frac = p.get(f"fraction_of_{key}ceiling")
            lines.append(f"| {label} | {tr:.0f} | {sc:.0f} | "
                         f"{p[f'ceiling_{key}steps_per_s_one_core'] / 1e6:.2f} | "
                         + (f"{frac:.0%}" if frac is not None else "-") + " |")
        r = p["elementwise_rates_per_s"]
        lines.append("\nRates [G/s]: " + ", ".join(f"{k} {v / 1e9:.2f}" for k, v in r.items())
                     + ". Time shares of the needed ops: "
                     + ", ".join(f"{k} {v:.0%}" for k, v in sorted(
                         p["time_share_needed"].items(), key=lambda kv: -kv[1])[:5]) + ".")
    if res.get("targets"):
        lines += ["", "| target | value | goal | met |", "| --- | ---: | ---: | --- |"]
        for k, v in res["targets"].items():
            goal = v.get("target", v.get("horizon_growth"))
            met = v.get("met", v.get("sublinear"))
            lines.append(f"| {k} | {v['value']:.2f} | {goal:g} | {met} |")
    return "\n".join(lines)


def write_results(res: dict, path: str) -> None:
    """Write ``res`` as JSON to ``path`` (creating its folder)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(res, f, indent=1, allow_nan=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.benchmark",
        description="Benchmark the heli_jax closed loop against NumPy and SciPy; "
                    "gradient cost, reverse-mode memory, compile times. Writes JSON and "
                    "prints a markdown table.")
    parser.add_argument("--quick", action="store_true",
                        help="reduced sizes (short horizons, small batches, float32 only) "
                             "for a smoke test; its time is mostly compiles (minutes on "
                             "a loaded 2-core CPU)")
    parser.add_argument("--out", default="results/benchmark.json",
                        help="where to write the JSON results (default: %(default)s)")
    parser.add_argument("--host-devices", type=int, default=2,
                        help="host devices for the sharded CPU run (1 disables it; "
                             "default: %(default)s)")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help="comma-separated measurements to run, from "
                             f"{', '.join(SECTIONS)} (default: all)")
    parser.add_argument("--worker", default=None, metavar="TASK_JSON",
                        help="internal: run one JAX task (a JSON dict) in this process and "
                             "write its result to --out; used by the driver's subprocesses")
    args = parser.parse_args(argv)
    if args.host_devices < 1:
        print("error: --host-devices must be >= 1", file=sys.stderr)
        return 2
    if args.worker is not None:
        try:
            task = json.loads(args.worker)
        except json.JSONDecodeError as e:
            print(f"error: --worker is not valid JSON: {e}", file=sys.stderr)
            return 2
        result = run_worker(task)
        with open(args.out, "w") as f:
            json.dump(result, f)
        return 0
    sections = tuple(v.strip() for v in args.sections.split(",") if v.strip())
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        print(f"error: unknown --sections {sorted(unknown)}; choose from {SECTIONS}",
              file=sys.stderr)
        return 2
    res = run_benchmark(quick=args.quick, host_devices=args.host_devices, sections=sections)
    write_results(res, args.out)
    print(markdown(res))
    print(f"\nwrote {args.out} ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
