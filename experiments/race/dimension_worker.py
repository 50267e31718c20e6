"""One (knots, method) cell of the dimension study: its seeds in turn, in one process that compiles once.

    python -m experiments.race.dimension_worker SPEC.json OUT.json

Started by :mod:`experiments.race.dimension`, one process per number of
knots ``K`` and method, as :mod:`experiments.race.worker` is per method: the
same held-out set and fingerprint (:func:`experiments.race.worker.fixed_sets`),
the same clock (from the start of :func:`main`, JAX's import counted; compiles
ahead of time and timed, held-out evaluations timed), the same incumbent (the
best held-out candidate so far, starting from the paper's gains) and the same
evaluation rule (every ``eval_interval_s`` and once at the end of the budget).
The tuned law is :class:`tuning.scheduled.ScheduledTSC` with ``K`` knots,
``n = 4 K + 4`` parameters.

Methods: ``cmaes`` (pycma through :class:`tuning.gradient_free.CMAES`, on the
flat ``n``-vector and its box; the incumbent is the distribution mean) and
``adam`` (:func:`tuning.scheduled.make_adam_step`, the race's Adam on a fresh
batch per step with the race's learning-rate schedule).
"""
from __future__ import annotations

import json
import os
import sys
import time

METHODS = ("cmaes", "adam")


def _program(spec, problem, refs, weights, clock):
    """``(step() factory, compiled program)``: the method's one compile, shared by the seeds."""
    import jax
    import jax.numpy as jnp
    from tuning import problem as tp, scheduled as ts

    k = spec["knots"]
    theta0 = ts.initial(k, problem)
    key = jax.random.fold_in(jax.random.key(0), 0)
    if spec["method"] == "adam":
        return clock.compile(ts.make_adam_step(problem, spec["batch"]), theta0,
                             tp.init_opt_state(theta0, 0.0), key, refs, weights)
    dtype = jnp.result_type(float)
    return clock.compile(ts.make_population_cost(problem, k, spec["popsize"], spec["batch"]),
                         jnp.zeros((spec["popsize"], ts.dimension(k)), dtype), key, refs,
                         weights)


def popsize(knots: int) -> int:
    """pycma's default population for ``n = 4 K + 4`` (``4 + floor(3 ln n)``)."""
    import cma
    from tuning import scheduled as ts
    return int(cma.CMAOptions().eval("popsize", loc={"N": ts.dimension(knots)}))


def _stepper(spec, seed, program, problem, opts, refs, weights):
    """``advance() -> (candidate Theta, rollouts)`` of the method, for ``seed``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tuning import gradient_free as gf, problem as tp, scheduled as ts

    k, b = spec["knots"], spec["batch"]
    k_train = jax.random.fold_in(jax.random.key(seed), 0)
    theta0 = ts.initial(k, problem)
    if spec["method"] == "adam":
        from tuning.run import schedule
        sched = schedule(opts)
        state = {"theta": theta0, "opt": tp.init_opt_state(theta0, sched(0)), "it": 0}

        def advance():
            it = state["it"]
            opt = tp.set_learning_rate(state["opt"], sched(it))
            state["theta"], state["opt"], c = program(state["theta"], opt,
                                                      jax.random.fold_in(k_train, it), refs,
                                                      weights)
            state["it"] = it + 1
            jax.block_until_ready(c)
            return state["theta"], b
        return advance

    v0 = np.asarray(ts.flatten(theta0), float)
    es = gf.CMAES(v0, problem, spec["popsize"], spec["sigma0"], seed,
                  bounds=ts.log_bounds(k, problem))
    dtype = jnp.result_type(float)
    gen = {"n": 0}

    def advance():
        vs = es.ask()
        c = np.asarray(program(jnp.asarray(vs, dtype), jax.random.fold_in(k_train, gen["n"]),
                               refs, weights))
        es.tell(c)
        gen["n"] += 1
        return ts.unflatten(jnp.asarray(es.incumbent(), dtype), k), spec["popsize"] * b
    return advance


def run(spec: dict, t0: float) -> list[dict]:
    """The runs ``spec`` describes (one per seed), timed as :func:`experiments.race.worker.run`."""
    import jax
    import jax.numpy as jnp
    from heli_jax.evaluation import cost
    from tuning import problem as tp, scheduled as ts
    from .worker import _Clock, budgeted_run, fingerprint, fixed_sets

    clock = _Clock(t0)
    problem, opts, held, _ = fixed_sets(spec)
    dtype = jnp.result_type(float)
    refs = cost.CostRefs(*(jnp.asarray(v, dtype) for v in spec["train_refs"]))
    held_refs = cost.CostRefs(*spec["heldout_refs"])
    weights = tp.cost_weights(opts, dtype)
    program = _program(spec, problem, refs, weights, clock)
    theta0 = ts.initial(spec["knots"], problem)
    evaluate = clock.compile(ts.make_evaluate(problem), theta0, held)
    tp.summarize(evaluate(theta0, held), held_refs, weights, problem)
    setup_s, compile_s = clock.now(), clock.compile_s
    dev = jax.devices()[0]
    out = []
    for seed in spec["seeds"]:
        load_start = os.getloadavg()
        advance = _stepper(spec, seed, program, problem, opts, refs, weights)
        t_seed = time.time()
        rows, it, rollouts, eval_s = budgeted_run(
            advance, lambda theta: tp.summarize(evaluate(theta, held), held_refs, weights,
                                                problem), spec, setup_s, compile_s)
        out.append({"case": spec["case"], "rig": spec["rig"], "method": spec["method"],
                    "knots": spec["knots"], "n": ts.dimension(spec["knots"]), "seed": seed,
                    "budget_s": spec["budget_s"], "popsize": spec.get("popsize"),
                    "batch": spec["batch"],
                    "wall_s": setup_s + time.time() - t_seed, "setup_s": setup_s,
                    "compile_s": compile_s, "eval_s": eval_s, "iterations": it,
                    "rollouts": rollouts, "heldout_fingerprint": fingerprint(held),
                    "paper_heldout": spec["paper_heldout"], "trace": rows, "load_start": load_start,
                    "load_end": os.getloadavg(), "device": f"{dev.platform}:{dev.device_kind}"})
    return out


def main(argv: list[str] | None = None) -> int:
    """``dimension_worker SPEC.json OUT.json``: run, then write ``OUT.json`` atomically."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m experiments.race.dimension_worker SPEC.json OUT.json", file=sys.stderr)
        return 2
    t0 = time.time()
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    spec = json.loads(open(argv[0]).read())
    out = run(spec, t0)
    from heli_jax.cli.io import write_json
    write_json(argv[1], {"runs": out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
