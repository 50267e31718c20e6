"""One method's runs of the tuner race: its seeds in turn, in one process that compiles once.

    python -m experiments.race.worker SPEC.json OUT.json

Started by :mod:`experiments.race.study`, one process per method and case.
The process sets up and compiles once (timed), then runs each seed for the
same compute budget: on a loaded two-core machine a compile takes minutes,
and a budget that counted it again for every seed would leave the methods no
time to run. ``SPEC.json`` names the case, rig, method, seeds, budget and the
normalisation constants the race computed once for all runs; the held-out set is drawn from the race's fixed
key (:data:`HELDOUT_SEED`), the same for every method and seed, and its
fingerprint is written out so that the race can check it.

The clock starts when :func:`main` starts (JAX's import is counted). Every
compile is ahead of time (``lower().compile()``) and timed (``compile_s``), as
is every held-out evaluation (``eval_s``); a trace row's ``t`` is the
whole-process time (setup and compiles included, see :func:`run`). The
incumbent is the best held-out candidate so far, starting from the paper's
gains; a candidate is evaluated whenever ``eval_interval_s`` has passed since
the last evaluation, and once at the end of the budget.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time

HELDOUT_SEED = 0     # the race's held-out and calibration sets: those of a tuner run's seed 0


def _options(spec: dict):
    """The tuner's options of the run (a tuner method's own defaults: Adam's schedule length)."""
    from tuning.options import METHODS, TuneOptions
    method = {"method": spec["method"]} if spec.get("method") in METHODS else {}
    return TuneOptions.create(case=spec["case"], rig=spec["rig"], **method,
                              **spec.get("settings", {}))


def fixed_sets(spec: dict):
    """``(problem, opts, held-out batch, calibration key)``: the same for every method and seed."""
    import jax
    from tuning import problem as tp
    opts = _options(spec)
    problem = tp.Problem.from_options(opts)
    root = jax.random.key(HELDOUT_SEED)
    held = tp.sample_batch(jax.random.fold_in(root, 1), opts.heldout, problem)
    return problem, opts, held, jax.random.fold_in(root, 3)


def fingerprint(held) -> str:
    """SHA-256 of the held-out initial states and disturbance keys."""
    import jax
    import numpy as np
    h = hashlib.sha256(np.asarray(held.x0).tobytes())
    h.update(np.asarray(jax.random.key_data(held.keys)).tobytes())
    return h.hexdigest()


class _Clock:
    """Wall time since the process started, and the time spent compiling."""

    def __init__(self, t0: float):
        self.t0, self.compile_s = t0, 0.0

    def now(self) -> float:
        return time.time() - self.t0

    def compile(self, fn, *args):
        t = time.time()
        out = fn.lower(*args).compile()
        self.compile_s += time.time() - t
        return out


def _compiled(spec, problem, opts, refs, weights, clock):
    """The method's one compiled program (compiled once, timed; shared by the seeds)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from tuning import gradient_free as gf, methods

    theta0 = cost.to_log(hj.paper_gains(), problem.box)
    key = jax.random.fold_in(jax.random.key(0), 0)
    if spec["method"] in methods.METHODS:
        m = methods.get(spec["method"])
        return clock.compile(m.make_step(problem, spec["batch"]), theta0,
                             m.init_state(theta0, 0.0), m.batch_key(key, 0), refs, weights)
    dtype = np.asarray(theta0.T).dtype
    k = spec["popsize"]
    return clock.compile(gf.make_population_cost(problem, k, spec["batch"]),
                         jnp.zeros((k, 10), dtype), key, refs, weights)


def _stepper(spec, seed, program, problem, opts, refs, weights):
    """``step() -> (candidate log-gains, rollouts)`` of the method, for ``seed``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from tuning import gradient_free as gf, methods, population as tpop

    method = spec["method"]
    k_train = jax.random.fold_in(jax.random.key(seed), 0)
    theta0 = cost.to_log(hj.paper_gains(), problem.box)
    b = spec["batch"]
    if method in methods.METHODS:
        m = methods.get(method)
        from tuning.run import schedule
        sched = schedule(opts)
        state = {"theta": theta0, "opt": m.init_state(theta0, sched(0)), "it": 0}
        n = m.rollouts_per_step(b)

        def advance():
            it = state["it"]
            opt = m.prepare(state["opt"], sched(it))
            state["theta"], state["opt"], so = program(state["theta"], opt,
                                                       m.batch_key(k_train, it), refs, weights)
            state["it"] = it + 1
            jax.block_until_ready(so.cost)
            return state["theta"], n
        return advance

    k = spec["popsize"]
    v0 = np.asarray(tpop.flatten(theta0), float)
    es = (gf.CMAES(v0, problem, k, spec["sigma0"], seed) if method == "cmaes"
          else gf.RandomSearch(v0, problem, k, seed))
    dtype = np.asarray(theta0.T).dtype
    gen = {"n": 0}

    def advance():
        vs = es.ask()
        c = np.asarray(program(jnp.asarray(vs, dtype), jax.random.fold_in(k_train, gen["n"]),
                               refs, weights))
        es.tell(c)
        gen["n"] += 1
        return tpop.unflatten(jnp.asarray(es.incumbent(), dtype)), k * b
    return advance


def budgeted_run(advance, heldout, spec: dict, setup_s: float, compile_s: float):
    """One seed's run for ``spec["budget_s"]`` of compute: ``(rows, iterations, rollouts, eval_s)``.

    ``advance() -> (candidate, rollouts)`` takes one step of the method;
    ``heldout(candidate) -> summary`` (:func:`tuning.problem.summarize`)
    evaluates a candidate on the held-out set. A candidate is evaluated whenever
    ``spec["eval_interval_s"]`` has passed since the last evaluation, and once at
    the end of the budget; the incumbent is the best finite held-out cost so far,
    starting from the paper's gains (``spec["paper_heldout"]``). Each evaluation
    is a trace row (times as :func:`run` describes).
    """
    import numpy as np
    from .report import incumbent_fields
    t_seed, eval_s = time.time(), 0.0
    paper = spec["paper_heldout"]
    inc = incumbent_fields(paper)
    rows, rollouts, it, last_eval = [], 0, 0, 0.0
    while True:
        theta, n = advance()
        it, rollouts = it + 1, rollouts + n
        done = time.time() - t_seed >= spec["budget_s"]
        if done or time.time() - t_seed - last_eval >= spec["eval_interval_s"]:
            t = time.time()
            s = heldout(theta)
            eval_s += time.time() - t
            last_eval = time.time() - t_seed
            if np.isfinite(s["cost"]) and s["cost"] < inc["cost"]:
                inc = incumbent_fields(s)
            rows.append({"t": setup_s + last_eval, "t_compute": last_eval, "iteration": it,
                         "rollouts": rollouts, "compile_s": compile_s, "eval_s": eval_s,
                         "candidate_cost": s["cost"], **inc})
        if done:
            return rows, it, rollouts, eval_s


def run(spec: dict, t0: float) -> list[dict]:
    """The runs ``spec`` describes (one per seed); returns their traces and timings.

    The process sets up and compiles once (``setup_s``, of which ``compile_s``
    compiling), then runs each seed for ``budget_s`` of compute (steps and
    held-out evaluations). A seed's trace times ``t`` are
    ``setup_s + time since the seed started``: the whole-process time a fresh
    process would show for it, since every seed pays the same setup;
    ``t_compute`` is the time since the seed started.
    """
    import jax
    import jax.numpy as jnp
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from tuning import problem as tp

    clock = _Clock(t0)
    problem, opts, held, _ = fixed_sets(spec)
    dtype = jnp.result_type(float)
    refs = cost.CostRefs(*(jnp.asarray(v, dtype) for v in spec["train_refs"]))
    held_refs = cost.CostRefs(*spec["heldout_refs"])
    weights = tp.cost_weights(opts, dtype)
    program = _compiled(spec, problem, opts, refs, weights, clock)
    theta0 = cost.to_log(hj.paper_gains(), problem.box)
    evaluate = clock.compile(tp.make_evaluate(problem), cost.from_log(theta0), held)
    tp.summarize(evaluate(cost.from_log(theta0), held), held_refs, weights, problem)
    setup_s, compile_s = clock.now(), clock.compile_s
    dev = jax.devices()[0]
    out = []
    for seed in spec["seeds"]:
        advance = _stepper(spec, seed, program, problem, opts, refs, weights)
        t_seed = time.time()
        rows, it, rollouts, eval_s = budgeted_run(
            advance, lambda theta: tp.summarize(evaluate(cost.from_log(theta), held), held_refs,
                                                weights, problem), spec, setup_s, compile_s)
        out.append({"case": spec["case"], "rig": spec["rig"], "method": spec["method"],
                    "seed": seed, "budget_s": spec["budget_s"],
                    "wall_s": setup_s + time.time() - t_seed, "setup_s": setup_s,
                    "compile_s": compile_s, "eval_s": eval_s, "iterations": it,
                    "rollouts": rollouts, "heldout_fingerprint": fingerprint(held),
                    "paper_heldout": spec["paper_heldout"], "trace": rows, "load_avg": os.getloadavg(),
                    "device": f"{dev.platform}:{dev.device_kind}"})
    return out


def main(argv: list[str] | None = None) -> int:
    """``race_worker SPEC.json OUT.json``: run, then write ``OUT.json`` atomically."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m experiments.race.worker SPEC.json OUT.json", file=sys.stderr)
        return 2
    t0 = time.time()
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    spec = json.loads(open(argv[0]).read())
    if spec["settings"].get("precision") == "float64":
        import jax
        jax.config.update("jax_enable_x64", True)
    out = run(spec, t0)
    from heli_jax.cli.io import write_json
    write_json(argv[1], {"runs": out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
