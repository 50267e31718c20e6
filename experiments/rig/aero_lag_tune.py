"""Gains of the TSC + NSO tuned with ``hj.simulate`` and optax on sampled, lagged Aero plants.

    python -m experiments.rig.aero_lag_tune --chatter-budget 800   # the Aero's tuned gains
    python -m experiments.rig.aero_lag_tune --compensation         # through the lag compensation

The loop, the step and the plants are those of :mod:`experiments.rig.aero_lag` (a
batch of ``--batch`` plants from ``--seed``, not the Monte Carlo's seed). The cost of one
plant is ``log(ISE_after + s ISE_0) + w log(slew)``: the tracking ISE from
``--metric-start`` on (what is left after the step's transient: offsets and limit
cycles), and the RMS slew of the delivered voltages over the same window (the
loop's :class:`heli_jax.Metrics`), each relative to its value at the start gains,
plus the chattering budget of :mod:`heli_jax.evaluation.cost` (``--chatter-budget``,
the hinge ``W_CHATTER relu(S / B^2 - 1)^2`` on each channel's mean squared slew ``S`` of
the held voltages over the same window, per plant: the definition of
``python -m tuning.optimize --chatter-budget``), averaged over the batch. The
logarithm makes each plant's gradient relative to its own cost, so that one plant's
exploding sensitivity (a terminal law near its manifold, a limit cycle) does not set
the step, and every plant's offset counts alike (what a hold rate counts; the batch
mean ISE of :mod:`tuning.optimize` is weighted towards the plants with the largest
errors); optax clips the global norm too. The gains are tuned in log space
(``T``, ``kappa``, ``l``, ``D``), from the hand gains; the step with the lowest loss is
kept.
"""
from __future__ import annotations

import math
import shlex
import sys
import time

import numpy as np

from .aero_lag import ENCODER_COUNTS, GAIN_SETS, PLANT, STEP, TUNED, perturbed


def main(argv: list | None = None) -> int:
    from heli_jax.cli import io
    p = io.ArgumentParser(prog="python -m experiments.rig.aero_lag_tune",
                          description=__doc__.split("\n")[0], compile_flags=False)
    p.add_argument("--batch", type=int, default=48, help="plants per step (default 48)")
    p.add_argument("--steps", type=int, default=60, help="Adam steps (default 60)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam step in log gains (0.05)")
    p.add_argument("--seed", type=int, default=100, help="seed of the plants (default 100)")
    p.add_argument("--t-final", type=float, default=4.0, help="horizon [s] (default 4)")
    p.add_argument("--metric-start", type=float, default=2.0,
                   help="the cost's window starts here [s] (default 2)")
    p.add_argument("--slew-weight", type=float, default=0.0, help="w (default 0)")
    p.add_argument("--chatter-budget", default="off", metavar="B",
                   help="RMS dV/dt budget per channel [V/s], one number or 'P,Y' (default off)")
    p.add_argument("--compensation", action="store_true",
                   help="tune through the lag compensation (default the plain TSC)")
    p.add_argument("--tau-f", type=float, default=0.03, help="compensation low-pass [s]")
    p.add_argument("--out", default=TUNED,
                   help="the tuned gains (JSON, io.load_gains reads it; default the Aero's "
                        "tuned gains, which experiments.rig.aero and .aero_lag read)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    if a.batch < 1 or a.steps < 1 or not 0 <= a.metric_start < a.t_final:
        p.error("need --batch, --steps >= 1 and 0 <= --metric-start < --t-final")
    try:
        budget = (math.inf, math.inf) if a.chatter_budget == "off" else tuple(
            float(v) for v in a.chatter_budget.split(",")) * (2 if "," not in a.chatter_budget
                                                               else 1)
        if len(budget) != 2 or not all(v > 0 for v in budget):
            raise ValueError
    except ValueError:
        p.error(f"--chatter-budget: one number > 0, 'P,Y' or off, got {a.chatter_budget!r}")
    import jax
    import jax.numpy as jnp
    import optax
    from tqdm import tqdm
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from heli_jax.laws.lag import lag_compensated
    from heli_jax.model import aero
    plant = aero.load(PLANT)
    model = plant.rigid_model()
    enc = tuple(2 * math.pi / c for c in ENCODER_COUNTS)
    config = hj.SimConfig(control="sampled", control_every=2, encoder_step=enc, v_max=24.0,
                          dt=1e-3, t_final=a.t_final,
                          save_every=round(a.t_final / 1e-3), metric_start=a.metric_start,
                          adjoint="recompute")
    ref = hj.references.setpoint(*STEP)
    plants = perturbed(plant, jax.random.key(a.seed), a.batch, 0.2, (0.1, 0.25))
    law = lag_compensated(0.1, a.tau_f) if a.compensation else None
    weights = cost.CostWeights(chatter_budget=jnp.asarray(budget, jnp.float32))
    start = hj.make_gains(**GAIN_SETS["hand"])
    x0 = jnp.zeros((a.batch, plant.n_state))
    window = a.t_final - a.metric_start

    def terms(log_g):
        g = jax.tree_util.tree_map(jnp.exp, log_g)
        tr = hj.simulate_batch(g, ref, x0, params=plants, model_params=model, config=config,
                               controller=law)
        m = tr.metrics
        over = jnp.sum(jnp.square(cost.chatter_excess(m, weights, window)), axis=0)
        return m.ise, jnp.sqrt((m.slew_p + m.slew_y) / window), cost.W_CHATTER * over

    log0 = jax.tree_util.tree_map(jnp.log, start)
    ise0, slew0, _ = (np.asarray(v) for v in jax.jit(terms)(log0))
    floor = 1e-3 * float(np.median(ise0))

    @jax.jit
    def loss(log_g):
        ise, slew, over = terms(log_g)
        c = jnp.log((ise + floor) / np.median(ise0)) + over
        if a.slew_weight:                  # off: no log(0) of a run that never slews
            c = c + a.slew_weight * jnp.log(slew / np.median(slew0))
        return jnp.mean(c), (jnp.median(ise), jnp.median(slew))

    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(a.lr))
    state = opt.init(log0)
    step = jax.jit(jax.value_and_grad(loss, has_aux=True))
    log_g, best, history, t0 = log0, (np.inf, log0), [], time.perf_counter()
    for i in tqdm(range(a.steps + 1), desc="aero lag tune", disable=a.no_progress,
                  file=sys.stderr):
        (value, (ise_med, slew_med)), grad = step(log_g)
        ok = bool(np.isfinite(float(value))) and all(
            bool(np.all(np.isfinite(v))) for v in jax.tree_util.tree_leaves(grad))
        history.append(dict(step=i, loss=float(value), ise_median=float(ise_med),
                            slew_median=float(slew_med), finite=ok))
        if ok and float(value) < best[0]:
            best = (float(value), log_g)
        if i == a.steps or not ok:
            break
        updates, state = opt.update(grad, state, log_g)
        log_g = optax.apply_updates(log_g, updates)
    gains = jax.tree_util.tree_map(lambda v: np.exp(np.asarray(v)), best[1])
    out = dict(hj.Gains(*gains).to_dict(), compensation=None if law is None else dict(
        tau=0.1, tau_f=a.tau_f), chatter_budget=None if a.chatter_budget == "off" else
        list(budget), start="hand", command="python -m experiments.rig.aero_lag_tune "
        + shlex.join(sys.argv[1:] if argv is None else argv), loss=best[0], history=history,
        wall_s=round(time.perf_counter() - t0, 1))
    io.write_json(a.out, out, staged=False)
    shown = ", ".join(f"{k} {np.round(v, 4).tolist()}" for k, v in out.items()
                      if k in hj.Gains._fields)
    print(f"{a.out}: loss {history[0]['loss']:.3f} -> {best[0]:.3f}; gains {shown}")
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "experiments.rig.aero_lag_tune")
