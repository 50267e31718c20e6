"""One run of the tuner race: one method, one seed, a wall-time budget, in its own process.

    python -m experiments.race_worker SPEC.json OUT.json

Started by :mod:`experiments.tuner_race`, one process per run, so that every
run pays its own compiles (the whole-process view). ``SPEC.json`` names the
case, rig, method, seed, budget and the normalisation constants the race
computed once for all runs; the held-out set is drawn from the race's fixed
key (:data:`HELDOUT_SEED`), the same for every method and seed, and its
fingerprint is written out so that the race can check it.

The clock starts when :func:`main` starts (JAX's import is counted; the
race records the whole process's wall time beside it). Every compile is
ahead of time (``lower().compile()``) and timed (``compile_s``), as is every
held-out evaluation (``eval_s``); the wall time of each trace row includes
all of them. The incumbent is the best held-out candidate so far, starting
from the paper's gains; a candidate is evaluated whenever ``eval_interval_s``
has passed since the last evaluation, and once at the end.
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
    def __init__(self, t0: float):
        self.t0, self.compile_s, self.eval_s = t0, 0.0, 0.0

    def now(self) -> float:
        return time.time() - self.t0

    def compile(self, fn, *args):
        t = time.time()
        out = fn.lower(*args).compile()
        self.compile_s += time.time() - t
        return out


def _stepper(spec, problem, opts, refs, weights, clock):
    """``(first candidate, step() -> (candidate log-gains, rollouts))`` of the run's method."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    from heli_jax import cost
    from tuning import gradient_free as gf, methods, population as tpop

    method, seed = spec["method"], spec["seed"]
    k_train = jax.random.fold_in(jax.random.key(seed), 0)
    theta0 = cost.to_log(hj.paper_gains(), problem.box)
    b = spec["batch"]
    if method in ("lm", "adam"):
        m = methods.get(method)
        from tuning.run import schedule
        sched = schedule(opts)
        state = {"theta": theta0, "opt": m.init_state(theta0, sched(0)), "it": 0}
        step = clock.compile(m.make_step(problem, b), theta0, state["opt"],
                             m.batch_key(k_train, 0), refs, weights)
        from tuning.lm import LAMBDA_GRID
        extra = b * len(LAMBDA_GRID) if method == "lm" else 0   # LM's candidates

        def advance():
            it = state["it"]
            opt = m.prepare(state["opt"], sched(it))
            state["theta"], state["opt"], so = step(state["theta"], opt,
                                                    m.batch_key(k_train, it), refs, weights)
            state["it"] = it + 1
            jax.block_until_ready(so.cost)
            return state["theta"], b + extra
        return advance

    k = spec["popsize"]
    v0 = np.asarray(tpop.flatten(theta0), float)
    es = (gf.CMAES(v0, problem, k, spec["sigma0"], seed) if method == "cmaes"
          else gf.RandomSearch(v0, problem, k, seed))
    dtype = np.asarray(theta0.T).dtype
    pop = clock.compile(gf.make_population_cost(problem, k, b), jnp.zeros((k, 10), dtype),
                        k_train, refs, weights)
    gen = {"n": 0}

    def advance():
        vs = es.ask()
        c = np.asarray(pop(jnp.asarray(vs, dtype), jax.random.fold_in(k_train, gen["n"]),
                           refs, weights))
        es.tell(c)
        gen["n"] += 1
        return tpop.unflatten(jnp.asarray(es.incumbent(), dtype)), k * b
    return advance


def run(spec: dict, t0: float) -> dict:
    """The run ``spec`` describes; returns its trace and timings."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from heli_jax import cost
    from tuning import problem as tp

    clock = _Clock(t0)
    problem, opts, held, _ = fixed_sets(spec)
    dtype = jnp.result_type(float)
    refs = cost.CostRefs(*(jnp.asarray(v, dtype) for v in spec["train_refs"]))
    held_refs = cost.CostRefs(*spec["heldout_refs"])
    weights = tp.cost_weights(opts, dtype)
    advance = _stepper(spec, problem, opts, refs, weights, clock)
    theta0 = cost.to_log(__import__("heli_jax").paper_gains(), problem.box)
    evaluate = clock.compile(tp.make_evaluate(problem), cost.from_log(theta0), held)

    def heldout(theta):
        t = time.time()
        s = tp.summarize(evaluate(cost.from_log(theta), held), held_refs, weights, problem)
        clock.eval_s += time.time() - t
        return s

    paper = spec["paper_heldout"]
    inc = {"cost": paper["cost"], "ise": paper["ise"], "rms_voltage": paper["rms_voltage"]}
    rows, rollouts, it = [], 0, 0
    last_eval = clock.now()
    while True:
        theta, n = advance()
        it, rollouts = it + 1, rollouts + n
        done = clock.now() >= spec["budget_s"]
        if done or clock.now() - last_eval >= spec["eval_interval_s"]:
            s = heldout(theta)
            last_eval = clock.now()
            if np.isfinite(s["cost"]) and s["cost"] < inc["cost"]:
                inc = {k: s[k] for k in ("cost", "ise", "rms_voltage")}
            rows.append({"t": last_eval, "iteration": it, "rollouts": rollouts,
                         "compile_s": clock.compile_s, "eval_s": clock.eval_s,
                         "candidate_cost": s["cost"], "cost": inc["cost"], "ise": inc["ise"],
                         "rms_voltage": inc["rms_voltage"]})
        if done:
            break
    dev = jax.devices()[0]
    return {"case": spec["case"], "rig": spec["rig"], "method": spec["method"],
            "seed": spec["seed"], "budget_s": spec["budget_s"], "wall_s": clock.now(),
            "compile_s": clock.compile_s, "eval_s": clock.eval_s, "iterations": it,
            "rollouts": rollouts, "heldout_fingerprint": fingerprint(held),
            "paper_heldout": paper, "trace": rows, "device": f"{dev.platform}:{dev.device_kind}"}


def main(argv: list[str] | None = None) -> int:
    """``race_worker SPEC.json OUT.json``: run, then write ``OUT.json`` atomically."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m experiments.race_worker SPEC.json OUT.json", file=sys.stderr)
        return 2
    t0 = time.time()
    from heli_jax.runtime import configure_cpu
    configure_cpu()
    spec = json.loads(open(argv[0]).read())
    if spec["settings"].get("precision") == "float64":
        import jax
        jax.config.update("jax_enable_x64", True)
    out = run(spec, t0)
    out["load_avg"] = os.getloadavg()
    from heli_jax.io import write_json
    write_json(argv[1], out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
