"""One process of the race or the dimension study: its seeds in turn, compiled once.

    python -m experiments.race.worker SPEC.json OUT.json

Started by :mod:`experiments.race.driver`, one process per method and case
(the race) or per number of knots ``K`` and method (the dimension study). The
process sets up and compiles once (timed), then runs each seed for the same
compute budget: on a loaded two-core machine a compile takes minutes, and a
budget that counted it again for every seed would leave the methods no time to
run. ``SPEC.json`` names the case, rig, method, seeds, budget and the
normalisation constants the driver computed once for all runs; the held-out
set is drawn from the race's fixed key (:data:`HELDOUT_SEED`), the same for
every method, seed and ``K``, and its fingerprint is written out so that the
report can check it.

What is tuned (:func:`tuned`): the paper's law and its log-gains, or, where
the spec names ``knots``, the TSC whose ``T_i`` are scheduled over pitch
(:class:`tuning.scheduled.ScheduledTSC`, ``n = 4 K + 4`` parameters). Methods:
``lm`` and ``adam`` (:mod:`tuning.methods`; on the scheduled law Adam's step
is :func:`tuning.scheduled.make_adam_step`), ``cmaes`` (pycma through
:class:`tuning.gradient_free.CMAES`; the incumbent is the distribution mean)
and ``random`` (uniform in the box).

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
from typing import Any, Callable, NamedTuple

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


class Tuned(NamedTuple):
    """What a process tunes, and what its runs record besides the common fields."""

    theta0: Any               # the start: the paper's gains (log space)
    gradient_step: Callable   # (batch) -> step(theta, opt_state, key, refs, weights)
    population_cost: Callable  # (popsize, batch) -> cost(vectors, key, refs, weights)
    size: int                 # the flat vector's length
    bounds: Any               # its box for CMA-ES; None: the problem's log-gain box
    flatten: Callable         # theta -> (size,)
    unflatten: Callable       # (size,) -> theta
    evaluate: Callable        # jitted held-out evaluate(evaluate_input(theta), batch)
    evaluate_input: Callable
    fields: Callable          # (load at the seed's start, at its end) -> the run's own fields


def tuned(spec: dict, problem) -> Tuned:
    """What ``spec`` tunes: the scheduled law on ``spec["knots"]`` where it names them
    (Adam's step :func:`tuning.scheduled.make_adam_step`, or CMA-ES), else the paper's law
    and its log-gains (the steps of :mod:`tuning.methods`)."""
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from tuning import gradient_free as gf, methods, population as tpop, problem as tp
    from tuning import scheduled as ts
    if "knots" not in spec:
        return Tuned(cost.to_log(hj.paper_gains(), problem.box),
                     lambda b: methods.get(spec["method"]).make_step(problem, b),
                     lambda k, b: gf.make_population_cost(problem, k, b), 10, None,
                     tpop.flatten, tpop.unflatten, tp.make_evaluate(problem), cost.from_log,
                     lambda start, end: {"load_avg": end})
    k = spec["knots"]
    if spec["method"] not in ("adam", "cmaes"):
        raise ValueError(f"the scheduled law is tuned by adam or cmaes, not {spec['method']!r}")
    return Tuned(ts.initial(k, problem), lambda b: ts.make_adam_step(problem, b),
                 lambda pop, b: ts.make_population_cost(problem, k, pop, b), ts.dimension(k),
                 ts.log_bounds(k, problem), ts.flatten, lambda v: ts.unflatten(v, k),
                 ts.make_evaluate(problem), lambda theta: theta,
                 lambda start, end: {"knots": k, "n": ts.dimension(k),
                                     "popsize": spec.get("popsize"), "batch": spec["batch"],
                                     "load_start": start, "load_end": end})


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


def _program(spec, law, problem, refs, weights, clock):
    """The method's one compiled program (compiled once, timed; shared by the seeds)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tuning import methods

    theta0 = law.theta0
    key = jax.random.fold_in(jax.random.key(0), 0)
    if spec["method"] in methods.METHODS:
        m = methods.get(spec["method"])
        return clock.compile(law.gradient_step(spec["batch"]), theta0,
                             m.init_state(theta0, 0.0), m.batch_key(key, 0), refs, weights)
    dtype = np.asarray(law.flatten(theta0)).dtype
    k = spec["popsize"]
    return clock.compile(law.population_cost(k, spec["batch"]),
                         jnp.zeros((k, law.size), dtype), key, refs, weights)


def _stepper(spec, law, seed, program, problem, opts, refs, weights):
    """``advance() -> (candidate, rollouts)``: one step of the method, for ``seed``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tuning import gradient_free as gf, methods

    method, b = spec["method"], spec["batch"]
    k_train = jax.random.fold_in(jax.random.key(seed), 0)
    theta0 = law.theta0
    if method in methods.METHODS:
        m = methods.get(method)      # its state, schedule and batches; the step is the law's
        from tuning.methods import schedule
        sched = schedule(opts)
        state = {"theta": theta0, "opt": m.init_state(theta0, sched(0)), "it": 0}
        n = m.rollouts_per_step(b)

        def advance():
            it = state["it"]
            opt = m.prepare(state["opt"], sched(it))
            state["theta"], state["opt"], out = program(state["theta"], opt,
                                                        m.batch_key(k_train, it), refs, weights)
            state["it"] = it + 1
            jax.block_until_ready(out)
            return state["theta"], n
        return advance

    k = spec["popsize"]
    v0 = np.asarray(law.flatten(theta0), float)
    es = (gf.CMAES(v0, problem, k, spec["sigma0"], seed, bounds=law.bounds)
          if method == "cmaes" else gf.RandomSearch(v0, problem, k, seed))
    dtype = np.asarray(law.flatten(theta0)).dtype
    gen = {"n": 0}

    def advance():
        vs = es.ask()
        c = np.asarray(program(jnp.asarray(vs, dtype), jax.random.fold_in(k_train, gen["n"]),
                               refs, weights))
        es.tell(c)
        gen["n"] += 1
        return law.unflatten(jnp.asarray(es.incumbent(), dtype)), k * b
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
    ``t_compute`` is the time since the seed started. The load average is read
    as each seed starts and ends.
    """
    import jax
    import jax.numpy as jnp
    from heli_jax.evaluation import cost
    from tuning import problem as tp

    clock = _Clock(t0)
    problem, opts, held, _ = fixed_sets(spec)
    law = tuned(spec, problem)
    dtype = jnp.result_type(float)
    refs = cost.CostRefs(*(jnp.asarray(v, dtype) for v in spec["train_refs"]))
    held_refs = cost.CostRefs(*spec["heldout_refs"])
    weights = tp.cost_weights(opts, dtype)
    program = _program(spec, law, problem, refs, weights, clock)
    law_input = law.evaluate_input
    theta0 = law_input(law.theta0)
    evaluate = clock.compile(law.evaluate, theta0, held)
    tp.summarize(evaluate(theta0, held), held_refs, weights, problem)
    setup_s, compile_s = clock.now(), clock.compile_s
    dev = jax.devices()[0]
    out = []
    for seed in spec["seeds"]:
        load_start = os.getloadavg()
        advance = _stepper(spec, law, seed, program, problem, opts, refs, weights)
        t_seed = time.time()
        rows, it, rollouts, eval_s = budgeted_run(
            advance, lambda theta: tp.summarize(evaluate(law_input(theta), held), held_refs,
                                                weights, problem), spec, setup_s, compile_s)
        wall_s = setup_s + time.time() - t_seed
        out.append({"case": spec["case"], "rig": spec["rig"], "method": spec["method"],
                    "seed": seed, "budget_s": spec["budget_s"], "wall_s": wall_s,
                    "setup_s": setup_s, "compile_s": compile_s, "eval_s": eval_s,
                    "iterations": it, "rollouts": rollouts,
                    "heldout_fingerprint": fingerprint(held),
                    "paper_heldout": spec["paper_heldout"], "trace": rows,
                    **law.fields(load_start, os.getloadavg()),
                    "device": f"{dev.platform}:{dev.device_kind}"})
    return out


def main(argv: list[str] | None = None) -> int:
    """``worker SPEC.json OUT.json``: run, then write ``OUT.json`` atomically."""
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
    # Backend compiles and reads from the persistent compilation cache (JAX's monitoring
    # events): what tells a cold pass from a warm one in the results.
    from heli_jax.cli.compile_profile import CompileProfile
    profile = CompileProfile().listen()
    out = run(spec, t0)
    rows = list(profile.programs.values())
    for r in out:
        r.update(programs_compiled=sum(n for n, _, _ in rows),
                 programs_read=sum(h for _, h, _ in rows))
    from heli_jax.cli.io import write_json
    write_json(argv[1], {"runs": out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
