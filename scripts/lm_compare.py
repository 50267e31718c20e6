"""Measurement: the project's Levenberg-Marquardt loops against optimistix's, on both jobs.

This is a measurement, not part of the library. It runs, on the same
residual function, from the same start:

* **tuner** -- the default tracking tune (``python -m tuning.optimize --case
  tracking``: its problem, training batch, normalisations and paper-gain start,
  built by :func:`tuning.run.setup` and :func:`tuning.run.start`): the tuner's
  LM step (:func:`tuning.lm.make_step`) for the run's iterations, against
  ``optimistix.least_squares`` with ``optimistix.LevenbergMarquardt`` on the
  residuals of :func:`tuning.lm.costs_and_residuals`;
* **identify** -- the three passes of :func:`heli_jax.identify.rig_identify.identify`
  on the demonstration's logs (``experiments.identify.study``: the true rig, seed 0,
  three 20 s experiments at 1 kHz, started from the Quanser preset):
  :func:`heli_jax.identify.identification.fit` against optimistix on the residuals of
  the fit windows, each pass from the project's previous pass (the same start
  for both solvers).

What optimistix cannot express, and what stands in for it:

* tuner: the log-gain box (ours projects each candidate and holds a gain at a
  bound whose gradient points out): optimistix has no bounds, so its residual
  function clips the gains into the box (flat beyond a bound); the damping
  grid (ours tries four dampings per step in one rollout): one damping per
  step; the accept test on the full training cost (ours includes the
  saturation and observer terms, and their gradient): optimistix accepts on
  the sum of squares; ours drops a non-finite sample, optimistix would see NaN.
* identify: the Schur complement that eliminates the window states (ours
  solves a 9x9 system per trial): optimistix's QR of the dense Jacobian over
  all free coordinates, one tangent per coordinate; the step cap on the shared
  coordinates (a factor e on log / logit ones, half the value on linear ones)
  and the damping ``lam diag(H)``: optimistix's classical trust region on
  ``lam I``. The pass's free set (pass 1 holds ``c_p`` and ``r``) is the
  optimised subset.

"final cost" is the cost each job minimises, evaluated the same way for both:
the tuner's mean training cost on the batch (:func:`tuning.population.population_costs`,
the cost ours accepts on) and the sum of squares the optimistix run minimises
(the least-squares part, per sample), the identifier's sum of squared weighted
residuals over the fit windows. "evals" counts evaluations of the residual
function over the whole batch / all fit windows (a linearisation is one, plus
its tangents); "Jacobians" the linearisations. Wall times, with no persistent
compilation cache: "warm" runs compiled code (ours: a second identical run;
optimistix: its solve compiled ahead of time, then run); "cold" includes the
compile (ours: the first run after ``jax.clear_caches()``; optimistix: the
ahead-of-time compile plus the run).

    pip install -e .[compare]
    python scripts/lm_compare.py                      # both jobs
    python scripts/lm_compare.py --job identify
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from heli_jax.cli.runtime import configure_cpu  # noqa: E402

configure_cpu()   # the command lines' XLA settings, without the persistent compile cache

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402


def timed(run):
    """``(cold result, cold s, warm s)``: ``run()`` after clearing JAX's caches, then again."""
    jax.clear_caches()
    t0 = time.perf_counter()
    out = run()
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    run()
    return out, cold, time.perf_counter() - t0


def optx_solve(fn, y0, rtol, atol, max_steps):
    """``optimistix.least_squares`` with ``LevenbergMarquardt(rtol, atol)`` from ``y0``:
    ``((value, steps, accepted, result), cold s, warm s)``.

    One solve is one XLA program (optimistix's ``while_loop``): it is compiled
    ahead of time (timed: tracing, lowering, compiling), then run once. Its
    cold time is the compile plus the run.
    """
    def solve(y):
        sol = optx.least_squares(fn, optx.LevenbergMarquardt(rtol=rtol, atol=atol), y,
                                 max_steps=max_steps, throw=False)
        return sol.value, sol.stats["num_steps"], sol.state.num_accepted_steps, sol.result

    jax.clear_caches()
    t0 = time.perf_counter()
    compiled = jax.jit(solve).lower(y0).compile()
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(y0))
    warm = time.perf_counter() - t0
    return out, t_compile + warm, warm


def optx_row(job, out, cold, warm, cost, note=""):
    _, steps, accepted, result = out
    return dict(job=job, solver=f"optimistix LM {note}".strip(),
                steps=f"{int(steps)} ({int(accepted)} accepted)", jacobians=int(steps),
                evals=int(steps), warm=warm, cold=cold, cost=cost, stop=_stop(result))


def _stop(result) -> str:
    """optimistix's stopping reason, short."""
    if bool(result == optx.RESULTS.successful):
        return "converged (rtol, atol)"
    msg = optx.RESULTS[result]
    return "max_steps" if "maximum number of steps" in msg else msg.split(".")[0]


def tuner_rows(args) -> list[dict]:
    """The default tracking tune: ours for its iterations, optimistix with two step caps."""
    from tuning import lm as tlm, optimize, population as tpop, run as trun
    from tuning.problem import sample_batch

    out = tempfile.mkdtemp(prefix="lm_compare_")
    opts = optimize.resolve_options(["--case", "tracking", "--no-progress", "--out", out])
    ctx, state = trun.setup(opts)
    trun.start(ctx, state)
    problem, refs, weights = ctx.problem, ctx.step_refs, ctx.weights
    key = ctx.method.batch_key(ctx.keys["train"], 0)
    batch = sample_batch(key, opts.batch, problem)
    idx = tpop.tuned_index(problem)
    lo, hi = (b[idx] for b in tpop.log_bounds(problem))
    v0 = tpop.flatten(ctx.theta0)

    def train_cost(v_sub):
        full = v0.at[idx].set(jnp.clip(v_sub, lo, hi))
        return float(tpop.population_costs(full[None], batch, refs, weights, problem)[0])

    def ls_cost(v_sub):
        _, r, rb, _ = tlm.costs_and_residuals(jnp.clip(v_sub, lo, hi), v0, idx, batch, refs,
                                              weights, problem)
        return float((jnp.sum(r ** 2) + jnp.sum(rb ** 2)) / opts.batch)

    def ours():
        step = tlm.make_step(problem, opts.batch)
        theta, st = ctx.theta0, tlm.init_state(np.asarray(ctx.theta0.T).dtype)
        for _ in range(opts.iterations):
            theta, st, _ = step(theta, st, key, refs, weights)
        jax.block_until_ready(theta)
        return tpop.flatten(theta)[idx], int(st.accepted)

    (v_ours, acc), cold, warm = timed(ours)
    n = opts.iterations
    rows = [dict(job="tuner", solver="ours (tuning.lm)", steps=f"{n} ({acc} accepted)",
                 jacobians=n, evals=n * (1 + len(tlm.LAMBDA_GRID)), warm=warm, cold=cold,
                 cost=f"{train_cost(v_ours):.5g} / {ls_cost(v_ours):.5g}",
                 stop=f"{n} iterations (the run's)")]
    print(row_line(rows[-1]), flush=True)

    def fn(y, _):
        _, r, rb, _ = tlm.costs_and_residuals(jnp.clip(y, lo, hi), v0, idx, batch, refs,
                                              weights, problem)
        return r, rb

    for cap in args.tuner_caps:
        out, cold, warm = optx_solve(fn, v0[idx], args.tuner_rtol, args.tuner_atol, cap)
        y = out[0]
        rows.append(optx_row("tuner", out, cold, warm,
                             f"{train_cost(y):.5g} / {ls_cost(y):.5g}", f"(max {cap} steps)"))
        print(row_line(rows[-1]), flush=True)
    return rows


def demo_log():
    """The demonstration's log (experiments.identify, seed 0) and its initial-guess rig."""
    import heli_jax as hj
    from experiments.identify.study import make_logs, true_rig
    from heli_jax.identify.logs import read_log, write_log

    t, V, y, exp = make_logs(true_rig(), 0)
    path = Path(tempfile.mkdtemp(prefix="lm_compare_")) / "log.csv"
    write_log(path, t, V, y, exp)
    return read_log(path), hj.get_rig("quanser_2dof")


def identify_rows(args) -> list[dict]:
    """The identifier's three passes, each from our previous pass, ours against optimistix."""
    from heli_jax.identify import identification as idf, rig_identify as rid

    log, rig = demo_log()
    options = idf.IdentifyOptions()
    windows = idf.make_windows(log, options)
    sigma = rid.residual_sigma(rig)
    p0 = rig.params
    m, g, dt = jnp.asarray(float(p0.m)), jnp.asarray(float(p0.g)), log.dt
    weak = np.isin(np.array(idf.NAMES), ("c_p", "r"))
    z = idf.to_internal(idf.equation_error(log, idf.combinations(p0)))
    X = windows.x0
    fitw = np.flatnonzero(windows.fit)
    calls = [0]
    linearise = idf.linearise

    def counted(*a, **kw):          # ours' residual evaluations: one linearisation per trial
        calls[0] += 1
        return linearise(*a, **kw)

    idf.linearise = counted
    rows = []
    for k, (name, free) in enumerate((("pass 1 (7 free)", ~weak), ("pass 2 (9 free)", None),
                                      ("pass 3 (reweighted)", None))):
        if k == 2:
            sigma = rid.reweighted_sigma(res, windows, sigma)
        job = f"identify {name}"
        calls[0] = 0
        res, cold, warm = timed(lambda: idf.fit(z, windows, sigma, p0.m, p0.g, dt, options,
                                                free=free, X0=X))
        n_eval = calls[0] // 2
        rows.append(dict(job=job, solver="ours (identification.fit)",
                         steps=f"{res.iterations} ({len(res.cost_history) - 1} accepted)",
                         jacobians=n_eval, evals=n_eval, warm=warm, cold=cold,
                         cost=f"{res.cost_history[-1]:.10g}",
                         stop="converged" if res.converged else "max_iter"))
        print(row_line(rows[-1]), flush=True)
        free_idx = np.flatnonzero(np.ones(9, bool) if free is None else free)
        Vf, yf, wf = (jnp.asarray(a[fitw]) for a in (windows.V, windows.y, windows.w))
        sig, z_all = jnp.asarray(sigma), jnp.asarray(z)

        def fn(y, _):
            zz = z_all.at[free_idx].set(y[0])

            def one(x0, Vw, yw, ww):
                ys = idf._simulate_window(zz, x0, Vw, m, g, dt)
                return jnp.where(ww[:, None] > 0, (ys - yw) / sig, 0.0)
            return jax.vmap(one)(y[1], Vf, yf, wf)

        y0 = (jnp.asarray(z[free_idx]), jnp.asarray(X[fitw]))
        out, cold, warm = optx_solve(fn, y0, args.identify_rtol, args.identify_atol,
                                     args.identify_cap)
        c = float(jnp.sum(fn(out[0], None) ** 2))
        rows.append(optx_row(job, out, cold, warm, f"{c:.10g}"))
        print(row_line(rows[-1]), flush=True)
        z, X = res.z, res.X0
    idf.linearise = linearise
    return rows


HEAD = "| job | solver | steps | Jacobians | evals | warm [s] | cold [s] | final cost | stop |"


def row_line(r: dict) -> str:
    return (f"| {r['job']} | {r['solver']} | {r['steps']} | {r['jacobians']} | {r['evals']} "
            f"| {r['warm']:.2f} | {r['cold']:.2f} | {r['cost']} | {r['stop']} |")


def table(rows: list[dict]) -> str:
    return "\n".join([HEAD, "|" + " --- |" * 9] + [row_line(r) for r in rows])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--job", choices=("both", "tuner", "identify"), default="both")
    p.add_argument("--tuner-caps", type=int, nargs="+", default=[20, 60],
                   help="optimistix's max_steps on the tuner job (one row each)")
    p.add_argument("--tuner-rtol", type=float, default=1e-4)
    p.add_argument("--tuner-atol", type=float, default=1e-6)
    p.add_argument("--identify-rtol", type=float, default=1e-8)
    p.add_argument("--identify-atol", type=float, default=1e-8)
    p.add_argument("--identify-cap", type=int, default=200, help="optimistix's max_steps")
    args = p.parse_args(argv)
    print(f"jax {jax.__version__}, optimistix {optx.__version__}, "
          f"load average {' '.join(f'{v:.2f}' for v in __import__('os').getloadavg())}")
    rows = []
    if args.job in ("both", "tuner"):
        rows += tuner_rows(args)
    if args.job in ("both", "identify"):
        with jax.enable_x64(True):
            rows += identify_rows(args)
    print(table(rows))
    print(f"load average {' '.join(f'{v:.2f}' for v in __import__('os').getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
