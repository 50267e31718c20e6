"""JAX timings, each run inside a worker process: forward throughput, gradient cost, compile times.

Every timing is warmed up and ends in ``block_until_ready``; compile time is
measured apart, with ``jit(...).lower(...).compile()``.
"""
from __future__ import annotations

import os
from typing import Callable

import numpy as np

from . import op_profile
from .timing import best_time, compile_fn
from .workload import default_dt, tracking_cost, workload

# Reverse-mode variants of the time loop, (SimConfig.remat, SimConfig.adjoint),
# and their labels. remat=True wraps each saved block in jax.checkpoint: JAX's
# own remat of the scan, the one-line alternative that the hand-written adjoint
# (heli_jax/sim/adjoint.py) must keep beating; both rows run on every benchmark so
# that each JAX upgrade re-checks the margin.
GRADIENT_LABELS = {
    (False, "autodiff"): "JAX autodiff of the scan",
    (True, "autodiff"): "jax.checkpoint per block (JAX's remat)",
    (True, "recompute"): "heli_jax.sim.adjoint recompute, in jax.checkpoint blocks",
    (False, "recompute"): "heli_jax.sim.adjoint recompute",
}


def jax_forward(batch: int, dtype: str, layout: str, t_final: float = 10.0,
                repeats: int = 1, seed: int = 0,
                sync: Callable[[], None] | None = None) -> dict:
    """Forward throughput of the heli_jax closed loop.

    Args:
      layout: ``"vmap"`` (``jit(vmap(simulate))``, batch first, as users write
        it), ``"batch_last"`` (:func:`heli_jax.sim.rollout` with trailing batch
        axes) or ``"sharded"`` (batch_last with the batch split over all local
        devices; ``{}`` if there are fewer than 2 or they do not divide it).

    Only the metrics are kept (``save_every = n_steps``), as in tuning and Monte Carlo.
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj

    w = workload(batch, dtype, t_final, seed)
    cfg = w["config"] = w["config"].replace(save_every=w["config"].n_steps)
    n = cfg.n_steps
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
    compiled, c_s = compile_fn(fn, *args)
    cpu: list = []
    run_s = best_time(compiled, *args, repeats=repeats, cpu=cpu, sync=sync)
    out = compiled(*args)
    return dict(impl=f"jax-{layout}", dtype=dtype, batch=batch, n_steps=n, dt=cfg.dt,
                devices=len(jax.devices()) if layout == "sharded" else 1,
                compile_s=c_s, run_s=run_s, steps_per_s=batch * n / run_s,
                cpu_s=cpu[0], steps_per_cpu_s=batch * n / cpu[0],
                load_avg=os.getloadavg()[0],
                ise_mean=float(jnp.mean(out.ise)))


def jax_gradient(batch: int, dtype: str, t_final: float, remat: bool,
                 save_every: int, repeats: int = 1, adjoint: str = "autodiff") -> dict:
    """``value_and_grad`` time of the tracking cost over its forward time.

    ``remat`` and ``adjoint`` are :class:`heli_jax.SimConfig`'s (see
    :data:`GRADIENT_LABELS`); ``adjoint="recompute"`` is what the tuner runs.
    """
    import jax

    cost, gains, name = tracking_cost(batch, dtype, t_final, save_every=save_every,
                                      remat=remat, adjoint=adjoint)
    fwd, fwd_c = compile_fn(cost, gains)
    vg, vg_c = compile_fn(jax.value_and_grad(cost), gains)
    fwd_s = best_time(fwd, gains, repeats=repeats)
    vg_s = best_time(vg, gains, repeats=repeats)
    _, g = vg(gains)
    finite = bool(all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(g)))
    compiled = (("forward", fwd), ("value_and_grad", vg))
    # Elementwise ops per trajectory-step in the compiled loops (each op once),
    # summed over the loops of value_and_grad (forward, recompute, backward):
    # how much more arithmetic the compiled gradient does than the forward
    # pass, and its split by loop with each loop's fusion count. These come from
    # the HLO text: XLA's cost analysis gives only whole-program totals, which
    # also count the code around the loops; they are recorded beside them.
    ops = {k: op_profile.step_op_counts(c.as_text(), batch, per_piece=False)
           for k, c in compiled}
    arith = {k: sum(n for op, n in c.items() if op in op_profile.ARITH) for k, c in ops.items()}
    transc = {k: sum(n for op, n in c.items() if op in op_profile.TRANSCENDENTAL)
              for k, c in ops.items()}
    loops = {k: op_profile.loop_arith(c.as_text(), batch) for k, c in compiled}
    cost_analysis = {k: op_profile.cost_counts(c, batch) for k, c in compiled}
    return dict(cost=name, dtype=dtype, batch=batch, n_steps=int(round(t_final / default_dt())),
                label=GRADIENT_LABELS[(remat, adjoint)],
                remat=remat, adjoint=adjoint, save_every=save_every, forward_s=fwd_s,
                value_and_grad_s=vg_s, ratio=vg_s / fwd_s, forward_compile_s=fwd_c,
                value_and_grad_compile_s=vg_c, grad_finite=finite,
                arith_ops_per_traj_step=arith, transcendental_ops_per_traj_step=transc,
                loop_fusions={k: [r["fusions"] for r in v] for k, v in loops.items()},
                loops=loops, arith_ratio=arith["value_and_grad"] / max(arith["forward"], 1.0),
                cost_analysis=cost_analysis,
                cost_analysis_flops_ratio=(cost_analysis["value_and_grad"]["flops"]
                                           / max(cost_analysis["forward"]["flops"], 1.0)))


def jax_jacfwd(batch: int, dtype: str, t_final: float, save_every: int,
               repeats: int = 1) -> dict:
    """Forward-mode Jacobian of the tracking cost over all 10 log-gains, over the forward time.

    What the default tuner (Levenberg-Marquardt, :mod:`tuning.lm`) pays per
    step for its derivatives: ``jax.jacfwd``, one tangent per gain, vmapped
    over one shared primal pass (plain scan, no remat: forward mode needs no tape).
    """
    import jax
    import jax.numpy as jnp

    cost, gains, name = tracking_cost(batch, dtype, t_final, save_every=save_every)
    log_cost = lambda lg: cost(jax.tree.map(jnp.exp, lg))  # noqa: E731
    lg = jax.tree.map(jnp.log, gains)
    fwd, fwd_c = compile_fn(log_cost, lg)
    jf, jf_c = compile_fn(jax.jacfwd(log_cost), lg)
    fwd_s = best_time(fwd, lg, repeats=repeats)
    jf_s = best_time(jf, lg, repeats=repeats)
    n = sum(int(np.size(x)) for x in jax.tree.leaves(lg))
    return dict(cost=name, dtype=dtype, batch=batch, tangents=n,
                n_steps=int(round(t_final / default_dt())), save_every=save_every,
                forward_s=fwd_s, jacfwd_s=jf_s, ratio=jf_s / fwd_s,
                ratio_per_tangent=jf_s / fwd_s / n, forward_compile_s=fwd_c,
                jacfwd_compile_s=jf_c, load_avg=os.getloadavg()[0])


def jax_compile_times(dtype: str, t_final: float, tuner_batch: int) -> dict:
    """Compile time of ``simulate`` (one trajectory, default config) and of a tuner step."""
    import jax
    import jax.numpy as jnp
    import optax

    import heli_jax as hj

    w = workload(1, dtype, t_final, 0)
    sim = lambda g, x0: hj.simulate(g, w["reference"], x0,  # noqa: E731
                                    disturbance=w["disturbance"], config=w["config"])
    _, sim_c = compile_fn(sim, w["gains"], w["x0"][:, 0])

    n = w["config"].n_steps
    cost, gains, name = tracking_cost(tuner_batch, dtype, t_final, save_every=n)
    opt = optax.adam(1e-2)

    def tuner_step(log_gains, opt_state):
        # the tuner works on log-gains so that they stay positive
        loss, grads = jax.value_and_grad(lambda lg: cost(jax.tree.map(jnp.exp, lg)))(log_gains)
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(log_gains, updates), opt_state, loss
    lg = jax.tree.map(jnp.log, gains)
    _, step_c = compile_fn(tuner_step, lg, opt.init(lg))
    return dict(dtype=dtype, simulate_compile_s=sim_c, tuner_step_compile_s=step_c,
                tuner_batch=tuner_batch, n_steps=n, cost=name)
