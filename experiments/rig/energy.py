"""The least ISE any voltage history reaches on a rig case within an energy budget.

    python -m experiments.rig.energy --out results/rig/quanser_2dof

The rig's voltage target asks for an ISE half the lab LQR+I's at no more
delivered energy ``E = int V_p^2 + V_y^2 dt``. This module asks whether *any*
control can do that on the case's nominal sample (its x(0), the nominal plant,
no disturbance, exact state, the case's horizon): an open-loop optimal-control
problem, solved by direct single shooting.

* **Control:** piecewise constant on knots of ``knot`` seconds (whole control
  periods), ``V = v_max tanh(z)`` per channel, so no voltage leaves the limits.
* **Plant:** eq. (1) (:func:`heli_jax.model.plant.plant_vf`) with the library's RK4;
  the ISE, energy and time outside the pitch range are the left Riemann sums
  of :class:`heli_jax.Metrics` (``ise``, ``effort``, ``t_out``).
* **Cost** of problem ``i``:
  ``ISE + lam_i E + mu max(0, E - B_i)^2 + w_out int dist(theta, range)^2 dt``.
  ``B_i = inf``: the Lagrangian sweep, one point of the ISE-against-energy
  front per ``lam_i``; ``lam_i = 0``, ``B_i`` the LQR+I's energy less a margin:
  the budget problem, from every start (zero voltage, a seeded random history,
  and the knot means of the delivered voltages of the LQR+I, the paper's and
  the tuned TSC on the same sample).
* **Optimiser:** optax's L-BFGS (zoom line search), vmapped over the problems,
  on a coarse grid, one RK4 step per knot: the eq. (1) flow is smooth on the
  knot's scale, and the left sum's bias against the rig's ``dt`` is about the
  constant ``(h/2) |e(0)|^2``, which moves no optimum. ``--polish N`` adds N
  iterations at the rig's ``dt``. Each problem keeps its best feasible iterate
  (inside the range, within its budget; checked every :data:`CHUNK`).

**Reported numbers** are every problem's history replayed through
:func:`heli_jax.simulate` at the rig's ``dt`` (:class:`OpenLoop`, a stateful
law of the sampled loop), beside the closed loops on the same sample with the
rig's encoders, limits and loop: like for like. A replayed point is an
achieved ISE at its energy, so the least one within a budget is an *upper
bound* on the least ISE there. A local optimiser gives evidence, not proof,
of what no control can do. The test set's random disturbance
(``|d| <= 2`` rad/s^2) and spread of x(0) make every closed loop's ISE larger
than on the nominal sample.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from .shooting import MU, W_OUT, OpenLoop, knots, make_setup, shoot, solve, squash, unsquash

KNOT = 0.01          # [s] default knot length of the voltage history
ITERATIONS = 400     # default L-BFGS iterations on the coarse grid
# default L-BFGS iterations at the rig's dt after it: none. Measured on rig-tracking, 50 of
# them moved no replayed point by more than 0.0008 rad^2 s, and took 377 s (docs/rigs.md).
POLISH = 0
# [V^2 s] the budget problems aim this far below the budget: the penalty's optimum
# lies above its aim by about lam* / (2 mu), lam* ~ 1e-3 the front's slope there.
BUDGET_MARGIN = 1.0
# The Lagrangian sweep [rad^2 s per V^2 s]: from "energy is free" to "energy is dear".
LAMBDAS = (0.0, 5e-5, 1e-4, 2e-4, 4e-4, 7e-4, 1e-3, 1.2e-3, 1.4e-3, 2e-3, 5e-3)
SWEEP_INITS = ("tuned", "lqr_i")   # the sweep starts from the first present; the budget from all


def loop_config(rig: Any, t_final: float):
    """The rig's loop (limits, encoders, pitch range, its rate), every step saved."""
    import heli_jax as hj
    return rig.config(hj.SimConfig(t_final=t_final, save_every=1), encoders=True)


def closed_loop(rig: Any, case: str, config: Any, gains: Any, law: Any = None):
    """One controller on the nominal, disturbance-free sample: its :class:`heli_jax.Trajectory`."""
    import jax.numpy as jnp
    import heli_jax as hj
    from ..paper.setup import reference
    sc = hj.scenarios.get(case)
    x0 = jnp.asarray(sc.x0, jnp.result_type(float))
    return hj.simulate(gains, reference(case), x0, x_hat0=sc.observer_start(x0, config),
                       params=rig.params, config=config, controller=law)


def replay(V: Any, rig: Any, case: str, config: Any):
    """The knot history ``V`` (K, 2) on the library's sampled loop (:class:`OpenLoop`)."""
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    per = round(config.n_steps / np.shape(V)[0] / config.control_every)
    table = jnp.repeat(jnp.asarray(V, jnp.result_type(float)), per, axis=0)
    return closed_loop(rig, case, config, hj.paper_gains(), OpenLoop(table))


def knot_means(V_steps: Any, K: int) -> Any:
    """Mean over each knot of a per-step history (n + 1, 2) (the last saved point dropped)."""
    import numpy as np
    V = np.asarray(V_steps)[:-1]
    return V.reshape(K, -1, 2).mean(axis=1)


def metrics_of(tr: Any, config: Any) -> dict:
    """ISE, energy, RMS |V| and the pitch-range flag of one run (the library's Metrics)."""
    from heli_jax.evaluation import metrics as hm
    m = tr.metrics
    return dict(ise=float(m.ise), energy=float(m.effort),
                rms_voltage=float(hm.rms_voltage(float(m.effort), config.t_final)),
                left_range=bool(tr.left_range), failed=bool(tr.failed))


def _controllers(rig: Any, case: str, tuned_dir: Any, notes: list) -> dict:
    """``{name: (label, gains, law)}``: the lab LQR+I, the paper's and (if found) the tuned TSC."""
    import heli_jax as hj
    from .study import tuned_path
    out = {"lqr_i": ("lab LQR+I", hj.paper_gains(), hj.lqr_i.lqr_i(rig.params)),
           "paper": ("paper gains (TSC + NSO)", hj.paper_gains(), None)}
    path = tuned_path(tuned_dir, case)
    if path.is_file():
        out["tuned"] = ("tuned gains (TSC + NSO)", hj.io.load_gains(path), None)
    else:
        notes.append(f"no tuned gains at {path}: the tuned TSC is left out")
    return out


def problems(inits: dict, budgets: dict, lambdas: tuple, sweep_inits: tuple,
             margin: float) -> list[dict]:
    """The problems: the Lagrangian sweep (from the first of ``sweep_inits`` present),
    and one budget problem per budget and start."""
    start = next(n for n in sweep_inits if n in inits)
    out = [dict(kind="sweep", lam=float(lam), budget=math.inf, target=None, init=start)
           for lam in lambdas]
    out += [dict(kind="budget", lam=0.0, budget=float(b), aim=float(b) - margin, target=name,
                 init=i)
            for name, b in budgets.items() for i in inits]
    return out


def pareto(points: list[dict]) -> list[dict]:
    """The points no other point beats in both energy and ISE, by energy."""
    pts = sorted(points, key=lambda p: (p["energy"], p["ise"]))
    front, low = [], math.inf
    for p in pts:
        if p["ise"] < low:
            front.append(p)
            low = p["ise"]
    return front


def study(rig: Any, case: str = "rig-tracking", knot: float = KNOT,
          iterations: int = ITERATIONS, polish: int = POLISH, seed: int = 0,
          tuned_dir: Any = None, t_final: float = 10.0, lambdas: tuple = LAMBDAS,
          sweep_inits: tuple = SWEEP_INITS, progress: bool = True) -> dict:
    """The whole computation; returns the ``energy_front.json`` dict (with the histories).

    1. the closed loops on the nominal sample (their ISE, energy and delivered
       voltages, the initial histories);
    2. L-BFGS on a coarse grid (one RK4 step per knot) for every problem;
    3. with ``polish``, that many more iterations at the rig's ``dt``;
    4. every problem's best history replayed through :func:`heli_jax.simulate`,
       whose numbers are the ones reported.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    t_begin = time.perf_counter()
    tuned_dir = Path("results") / "rig" / rig.name if tuned_dir is None else tuned_dir
    config = loop_config(rig, t_final)
    notes: list = []
    laws = _controllers(rig, case, tuned_dir, notes)
    for line in notes:
        print(f"note: {line}", file=sys.stderr)
    fine = make_setup(rig, case, t_final, knot)
    coarse = make_setup(rig, case, t_final, knot, dt=knot)
    K = fine.ref.shape[0]
    if abs(round(knot / config.control_period) * config.control_period - knot) > 1e-9 * knot:
        raise ValueError(f"--knot must be a whole number of control periods "
                         f"({config.control_period:g} s), got {knot!r}")
    v_lim = np.asarray(rig.v_max, float)
    closed, inits, V_hist = _closed_loops(rig, case, config, laws, K, v_lim)
    t_closed = time.perf_counter() - t_begin
    rng = np.asarray(jax.random.normal(jax.random.key(seed), (K, 2)))
    inits = {"zero": np.zeros((K, 2)), "random": 0.5 * rng, **inits}
    budgets = {"lqr_i": closed["lqr_i"]["energy"]}
    probs = problems(inits, budgets, lambdas, sweep_inits, BUDGET_MARGIN)
    dtype = jnp.result_type(float)
    z0 = jnp.asarray(np.stack([inits[p["init"]] for p in probs]), dtype)
    lam = np.array([p["lam"] for p in probs])
    bud = np.array([p["budget"] for p in probs])
    aim = np.array([p.get("aim", p["budget"]) for p in probs])
    t0 = time.perf_counter()
    z, _, _ = solve(z0, lam, bud, coarse, iterations, aim=aim, progress=progress,
                    desc="coarse grid")
    t_coarse = time.perf_counter() - t0
    t0 = time.perf_counter()
    if polish:
        z, _, _ = solve(jnp.asarray(z, dtype), lam, bud, fine, polish, aim=aim,
                        progress=progress, desc="rig dt")
    o = jax.jit(jax.vmap(shoot, in_axes=(0, None)))(jnp.asarray(z, dtype), fine)
    found = np.asarray((o.t_out == 0) & (o.energy <= bud))
    t_fine = time.perf_counter() - t0
    t0 = time.perf_counter()
    V_opt = np.asarray(squash(jnp.asarray(z), jnp.asarray(v_lim, dtype)))
    for p, v, ise, e, ok in zip(probs, V_opt, o.ise, o.energy, found):
        r = metrics_of(replay(v, rig, case, config), config)
        p.update(found=bool(ok), shoot_ise=float(ise), shoot_energy=float(e), **r)
    t_replay = time.perf_counter() - t0
    ok = [p for p in probs if not p["failed"]]     # every replayed point is achieved
    at = _at_energy(closed, probs, ok)
    best = at["lqr_i"]["from_problem"]
    return dict(
        rig=rig.name, case=case, knot=knot, t_final=t_final, dt=config.dt, seed=seed,
        iterations=iterations, polish=polish, lambdas=list(lambdas),
        sweep_inits=list(sweep_inits), budget_margin=BUDGET_MARGIN, mu=MU, w_out=W_OUT,
        config=repr(config), notes=notes, closed_loop=closed, problems=probs,
        front=pareto(ok), at_energy=at,
        wall_s=dict(closed_loop=t_closed, coarse=t_coarse, fine=t_fine, replay=t_replay,
                    total=time.perf_counter() - t_begin),
        load_average=list(os.getloadavg()),
        histories=dict(knot_voltages=V_opt[best].tolist() if best is not None else None,
                       closed_loop={n: v[::10].tolist() for n, v in V_hist.items()}))


def _closed_loops(rig: Any, case: str, config: Any, laws: dict, K: int, v_lim: Any):
    """``(metrics, knot voltages, delivered voltages)`` of each law's closed loop, by name.

    The knot voltages (the means over each knot, unsquashed) start the shooting problems.
    """
    import numpy as np
    closed, inits, V_hist = {}, {}, {}
    for name, (label, gains, law) in laws.items():
        tr = closed_loop(rig, case, config, gains, law)
        closed[name] = dict(label=label, **metrics_of(tr, config))
        V_hist[name] = np.asarray(tr.V)
        inits[name] = unsquash(knot_means(tr.V, K), v_lim)
    return closed, inits, V_hist


def _at_energy(closed: dict, probs: list, ok: list) -> dict:
    """Per closed loop, the least ISE of the achieved points ``ok`` within its energy.

    The LQR+I's entry also holds half its ISE and whether a point reached it.
    """
    at = {}
    for name, c in closed.items():
        within = [p for p in ok if p["energy"] <= c["energy"]]
        b = min(within, key=lambda p: p["ise"]) if within else None
        at[name] = dict(energy=c["energy"], rms_voltage=c["rms_voltage"], ise=c["ise"],
                        least_ise=b["ise"] if b else None, least_energy=b["energy"] if b else None,
                        from_problem=probs.index(b) if b else None,
                        ratio=c["ise"] / b["ise"] if b else None)
    lq = at["lqr_i"]
    lq["half_ise"] = 0.5 * closed["lqr_i"]["ise"]
    lq["target_reached"] = lq["least_ise"] is not None and lq["least_ise"] <= lq["half_ise"]
    return at


def _parser():
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.rig.energy",
                       description="The least ISE any voltage history reaches on a rig case "
                                   "within an energy budget (open-loop single shooting), "
                                   "against the lab LQR+I and the TSC on the nominal sample.")
    p.add_argument("--out", required=True, help="output directory (energy_front.*)")
    p.add_argument("--rig", default="quanser_2dof", help="a rig preset (default %(default)s)")
    p.add_argument("--case", default="rig-tracking", help="a rig case (default %(default)s)")
    p.add_argument("--tuned-dir", default=None,
                   help="where the rig tuner wrote <case>/gains.json (default results/rig/<rig>)")
    p.add_argument("--knot", type=float, default=KNOT,
                   help="knot length of the piecewise-constant voltages [s] (default %(default)s)")
    p.add_argument("--iterations", type=int, default=ITERATIONS,
                   help="L-BFGS iterations on the coarse grid (default %(default)s)")
    p.add_argument("--polish", type=int, default=POLISH,
                   help="L-BFGS iterations at the rig's dt after the coarse grid (default %(default)s: none)")
    p.add_argument("--t-final", type=float, default=10.0,
                   help="horizon [s] (default the rig cases' %(default)s; shorter for tests)")
    p.add_argument("--lambdas", default=",".join(f"{v:g}" for v in LAMBDAS),
                   help="the sweep's energy prices, comma-separated (default %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the random initial history (default %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="skip energy_front.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def cli(argv=None) -> int:
    args = _parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    import heli_jax as hj
    from . import energy_report as rep
    try:
        rig = hj.get_rig(args.rig)
        if hj.scenarios.get(args.case).rig is not True:
            raise ValueError(f"--case must be a rig case ({', '.join(hj.scenarios.RIG_CASES)}),"
                             f" got {args.case!r}")
        if rig.terms:       # the study simulates rig.params, eq. (1)
            raise ValueError(f"rig {rig.name} has Aero plant terms that this study leaves out")
        if rig.v_max is None or rig.pitch_range is None:
            raise ValueError(f"rig {rig.name} has no voltage limits or pitch range")
        hj.scenarios.check_seed(args.seed, "--seed")
        if args.iterations < 1 or args.polish < 0:
            raise ValueError(f"--iterations must be >= 1 and --polish >= 0, got {args.iterations}, "
                             f"{args.polish}")
        hj.SimConfig(t_final=args.t_final)
        knots(args.t_final, hj.SimConfig().dt, args.knot)
        try:
            lambdas = tuple(float(v) for v in args.lambdas.split(","))
        except ValueError:
            raise ValueError(f"--lambdas must be comma-separated numbers, got "
                             f"{args.lambdas!r}") from None
        if not all(math.isfinite(v) and v >= 0 for v in lambdas):
            raise ValueError(f"--lambdas must be finite and >= 0, got {args.lambdas!r}")
        out = hj.io.prepare_output_dir(args.out)
    except ValueError as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    command = "python -m experiments.rig.energy " + " ".join(argv if argv is not None
                                                             else sys.argv[1:])
    try:
        res = study(rig, args.case, knot=args.knot, iterations=args.iterations,
                    polish=args.polish, seed=args.seed, tuned_dir=args.tuned_dir,
                    t_final=args.t_final, lambdas=lambdas, progress=not args.no_progress)
        paths = rep.write(res, out, command, plots=not args.no_plots)
    except ValueError as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (exit 130): nothing was written (the files are written at the end)",
              file=sys.stderr)
        return 130
    lq = res["at_energy"]["lqr_i"]
    print(f"at the LQR+I's energy {lq['energy']:.1f} V^2 s: least ISE found "
          f"{rep.fmt(lq['least_ise'])} against half the LQR+I's {lq['half_ise']:.4f} "
          f"(target {'reached' if lq['target_reached'] else 'not reached'}); wrote "
          + ", ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(cli, "experiments.rig.energy")
