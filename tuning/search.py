"""Gradient-free baseline: a (1+1)-evolution strategy on the gradient run's rollout budget.

    python -m tuning.search --run results/tuning/tracking

Reads the settings and rollout count of a finished ``tuning.optimize`` run and
searches the same log-gain box, with the same cost, training sampler, held-out
and test sets. Each iteration draws one Gaussian candidate around the incumbent
and compares the two on the same fresh training batch (paired, so the
comparison is not drowned by disturbance noise); the step size follows the
1/5 success rule. Two batches per iteration, so the ES gets
``rollouts // (2 * batch)`` iterations (at least one) for the gradient run's
``rollouts`` (:func:`es_budget`): the same count when it is a multiple of
``2 * batch``, else a little fewer (or, below ``2 * batch``, more). The
report gives both counts and says "same rollouts" only when they are equal.
Writes ``random_search.json`` next to the run's ``summary.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from heli_jax.cli.io import ArgumentParser

from .options import TuneOptions, UsageError, check_bound, checked_seed


def es_budget(rollouts: int, batch: int) -> tuple[int, int]:
    """``(iterations, rollouts used)`` of the ES for a gradient run's ``rollouts``.

    Each iteration costs two batches of ``batch`` rollouts (incumbent and
    candidate on the same batch); whole iterations only, at least one.
    """
    n_iter = max(1, rollouts // (2 * batch))
    return n_iter, n_iter * 2 * batch


def budget_phrase(used: int, budget: int) -> str:
    """How the ES's rollout count compares with the gradient run's, for the report line."""
    if used == budget:
        return f"the same {used} rollouts each"
    return (f"{used} rollouts against the gradient run's {budget} "
            f"({'fewer' if used < budget else 'more'}: whole ES iterations of 2 x batch)")


def build_parser() -> argparse.ArgumentParser:
    """The flags of ``python -m tuning.search``."""
    p = ArgumentParser(prog="python -m tuning.search", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--run", default="results/tuning/tracking",
                   help="directory of a finished tuning.optimize run (its summary.json)")
    p.add_argument("--sigma", type=float, default=0.3, help="initial step size in log-gain space")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the ES's own proposals, an integer in [0, 2^32)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, or 2 on bad input)."""
    a = build_parser().parse_args(argv)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir, write_json
    try:
        checked_seed(a.seed)
        check_bound("--sigma", a.sigma, 0)
        run_summary, opts = read_run(a.run)
        prepare_output_dir(a.run, flag="--run")   # random_search.json goes there
    except (UsageError, OutputError) as e:
        print(f"tuning.search: error: {one_line(e)}", file=sys.stderr)
        return 2
    result = search(run_summary, opts, sigma=a.sigma, seed=a.seed, progress=not a.no_progress)
    write_json(Path(a.run) / "random_search.json", result)
    g, r = run_summary["test"], result["test"]
    from .reporting import fmt
    print(f"test ISE reduction: gradient {fmt(g['ise_reduction'], '{:.2f}')}x, "
          f"(1+1)-ES {fmt(r['ise_reduction'], '{:.2f}')}x with "
          f"{budget_phrase(result['rollouts'], result['budget_rollouts'])}")
    return 0


def read_run(run_dir: str) -> tuple[dict, TuneOptions]:
    """A finished run's ``summary.json`` and its settings, checked.

    Raises:
      UsageError: one line naming the file, if it is missing, not JSON, or lacks
        (or has malformed) ``settings``, ``rollouts`` or ``test.ise_reduction``
        (a number, or null where a run failed).
    """
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        raise UsageError(f"no summary.json in {run_dir} (run tuning.optimize first)")
    try:
        s = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UsageError(f"cannot parse {path}: {e}") from None
    if not isinstance(s, dict):
        raise UsageError(f"{path} must hold a JSON object, got {type(s).__name__}")
    rollouts = s.get("rollouts")
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise UsageError(f"{path}: 'rollouts' must be a positive integer, got {rollouts!r}")
    test = s.get("test")
    missing = not (isinstance(test, dict) and "ise_reduction" in test)
    ise = None if missing else test["ise_reduction"]
    if missing or ise is not None and (isinstance(ise, bool) or not isinstance(ise, (int, float))):
        raise UsageError(f"{path}: 'test.ise_reduction' must be a number or null, got {ise!r}")
    return s, TuneOptions.from_mapping(s.get("settings"), f"{path} settings")


def search(run_summary: dict, opts: TuneOptions, sigma: float = 0.3, seed: int = 1,
           progress: bool = True) -> dict:
    """Run the (1+1)-ES with the budget of ``run_summary`` and the settings ``opts``."""
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    import jax
    if opts.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from tqdm.auto import tqdm

    import heli_jax as hj
    from heli_jax.evaluation import cost
    from .problem import (Problem, batch_metrics, calibrate, cost_weights, make_evaluate,
                          project, sample_batch, summarize)
    from .samples import run_keys

    problem = Problem.from_options(opts)
    keys = run_keys(opts.seed)                 # the gradient run's samples
    cal = sample_batch(keys["calibration"], opts.batch, problem)
    refs = calibrate(cal, problem, problem.train_config)
    weights = cost_weights(opts)
    box, mask = problem.box, problem.mask
    cfg = problem.train_config

    @jax.jit
    def paired(theta_a, theta_b, key):
        batch = sample_batch(key, opts.batch, problem)

        def mean_cost(theta):
            m = batch_metrics(cost.from_log(theta), batch, problem, cfg)
            c = cost.sample_cost(m, refs, weights, cfg.t_final, cfg.v_max, cfg.metric_start)
            return jnp.where(jnp.all(jnp.isfinite(c)), jnp.mean(c), jnp.inf)

        return mean_cost(theta_a), mean_cost(theta_b)

    budget = int(run_summary["rollouts"])
    n_iter, used = es_budget(budget, opts.batch)
    rng = np.random.default_rng(seed)
    theta = cost.to_log(hj.paper_gains(), box)
    flat_mask = np.concatenate([np.ravel(m) for m in mask]) > 0
    sizes = [np.size(t) for t in theta]
    t0 = time.time()
    successes = 0
    for it in tqdm(range(n_iter), desc="(1+1)-ES", disable=not progress):
        vec = np.concatenate([np.ravel(np.asarray(t)) for t in theta])
        vec = vec + sigma * rng.standard_normal(vec.size) * flat_mask
        cand = project(type(theta)(*(jnp.asarray(v) for v in
                                     np.split(vec, np.cumsum(sizes)[:-1]))), problem)
        c_inc, c_cand = (float(v) for v in paired(theta, cand,
                                                  jax.random.fold_in(keys["train"], it)))
        if c_cand < c_inc:
            theta, successes = cand, successes + 1
            sigma *= np.exp(0.8)          # 1/5 rule: grow on success...
        else:
            sigma *= np.exp(-0.2)         # ...shrink on failure (balance at 20 % success)
    wall = time.time() - t0

    evaluate = make_evaluate(problem)
    out = {"method": "(1+1)-ES, 1/5 success rule, paired comparisons",
           "rollouts": used, "budget_rollouts": budget,
           "same_rollouts": used == budget, "iterations": n_iter,
           "success_rate": successes / n_iter, "final_sigma": float(sigma), "wall_time_s": wall,
           "gains": cost.from_log(theta).to_dict()}
    from .reporting import ratio
    for name, n in (("heldout", opts.heldout), ("test", opts.test)):
        batch = sample_batch(keys[name], n, problem)
        brefs = calibrate(batch, problem, problem.eval_config)
        paper = summarize(evaluate(hj.paper_gains(), batch), brefs, weights, problem)
        found = summarize(evaluate(cost.from_log(theta), batch), brefs, weights, problem)
        out[name] = {"paper": paper, "es": found,
                     "ise_reduction": ratio(paper["ise"], found["ise"], paper, found),
                     "rms_voltage_ratio": ratio(found["rms_voltage"], paper["rms_voltage"],
                                                paper, found)}
    return out


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "tuning.search")
