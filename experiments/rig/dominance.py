"""Can any gains of the TSC + NSO dominate the paper's on a rig? A global search.

    python -m experiments.rig.dominance                    # about 2 min on 2 cores
    python -m experiments.rig.dominance --generations 5 --search-n 8 --test-n 16   # a smoke run

The rig targets ask the tuned gains to dominate the paper's on ``rig-tracking``
with the encoders on: total ISE, chattering per channel (total variation per
second and RMS dV/dt) and RMS |V| no higher than the paper gains', and an RMS
error from 2 s at least ``--factor`` (1.5) times lower per channel. Gains meet
all of them exactly when the worst ratio ``f`` of :mod:`tuning.dominance` is at
most 1, each number measured on the same samples (:class:`tuning.dominance.Numbers`,
the rig study's definitions; the table's numbers are the rig study's own
summary). This command minimises ``f`` with CMA-ES (pycma,
:func:`tuning.dominance.polish`, the tuner's dominance polish) over all ten
log-gains (T, kappa, l, D) in the tuner's box, from several starts (the
paper's gains and every gains file given with ``--start``), on a search set of
``--search-n`` samples drawn with a seed of its own; the best point of each
start is then measured on the rig study's test set (seed 0, 128 samples, as
``results/rig/quanser_2dof/report.md``). The tuner polishes one start for
a fixed budget; this search restarts from several, for as long as asked, and
with ``--offmodel`` asks for the targets in plants the model leaves out too,
so a front that no point of it crosses is the gain family's, not the tuner's
(within the search's reach: it is a local method with restarts, not a proof).
``--filter`` widens the family: the TSC's voltages pass through a lead-lag per
channel whose two time constants are searched with the gains
(:mod:`tuning.dominance`, "a voltage filter"; :mod:`heli_jax.laws.lag`); a start
without a filter of its own begins at :data:`tuning.dominance.FILTER_START`, and
``dominance_gains.json`` keeps the filter under ``lag_compensation``, which
``experiments.rig.offmodel --gains`` reads.

Writes ``dominance.json``, ``dominance.md`` and ``dominance_gains.json`` (the best point
by the search set) under ``--out`` (``results/rig/quanser_2dof``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from heli_jax.cli.io import ArgumentParser

CASE = "rig-tracking"


def main(args) -> dict:
    import jax
    from tqdm.auto import tqdm
    import heli_jax as hj
    from heli_jax.cli.io import prepare_output_dir, write_json, atomic_write_bytes
    from heli_jax.evaluation import cost
    from tuning import dominance as dm, optimize, population as tpop
    from tuning.problem import Problem
    from heli_jax.laws import lag
    from .offmodel import plants, summarise_in
    from .study import test_set
    out = prepare_output_dir(args.out, writes=("dominance.json", "dominance.md", "dominance_gains.json"),
                             reads=args.start)
    t0 = time.perf_counter()
    rig = hj.get_rig(args.rig)
    problem = Problem.from_options(optimize.resolve_options(
        ["--rig", args.rig, "--case", CASE, "--tune-D"]))
    lags = tuple(args.offmodel)
    cfg = rig.config(hj.SimConfig(t_final=args.t_final, save_every=1), encoders=True)
    numbers = dm.Numbers(rig, CASE, cfg, plants(rig, lags) if lags else None, args.filter)
    search_set = [numbers.sample_set(args.search_n, jax.random.key(args.seed))]
    x0, dist, xh0 = test_set(CASE, args.test_n, 0, cfg)

    def test_summaries(gains, law=None):  # the rig study's own summaries, for the table
        return {label: summarise_in(plant, gains, law, CASE, x0, dist, xh0, rig, cfg)
                for label, plant in numbers.plants.items()}

    def vector(g, law, default):        # a candidate: log-gains, then the filter's coordinates
        v = np.asarray(tpop.flatten(cost.to_log(g, problem.box)), float)
        if not args.filter:
            return v
        c = default if law is None else dm.filter_coords(law.tau, law.tau_f)
        return np.concatenate([v, c])

    start_filter = dm.filter_coords(dm.FILTER_START[0] * dm.FILTER_START[1], dm.FILTER_START[1])
    starts = {"paper": vector(hj.paper_gains(), None, start_filter)}
    for path in args.start:
        starts[str(path)] = vector(hj.io.load_gains(path), lag.from_gains_file(path),
                                   start_filter)
    v_paper = vector(hj.paper_gains(), None, dm.NO_FILTER)     # the paper's TSC, unfiltered
    paper_search = numbers.on(np.repeat(v_paper[None], args.popsize, axis=0), search_set)[0]
    paper_test_summary = test_summaries(hj.paper_gains())
    paper_test = dm.numbers_of_summaries(paper_test_summary)
    names, n_plants = dm.labels(numbers.plants), len(numbers.plants)
    rows = []
    bar = tqdm(total=args.generations * len(starts), desc="dominance search",
               disable=not args.progress, unit="gen")
    for k, (label, v0) in enumerate(starts.items()):
        res = dm.polish(numbers, search_set, v0, paper_search, problem, args.generations,
                        args.popsize, args.sigma0, args.seed + k, args.factor, bar)
        if res["interrupted"]:
            raise KeyboardInterrupt
        v = np.asarray(res["v"], np.float32)
        gains = cost.from_log(tpop.unflatten(v[:10]))
        law = dm.filter_law(v[10:]) if args.filter else None
        s = test_summaries(gains, law)
        f_test, j = dm.worst_ratio(dm.numbers_of_summaries(s), paper_test, args.factor, n_plants)
        rows.append({"start": label, "f_search": res["f"], "f_test": f_test,
                     "binding_test": names[j], "trace": res["trace"],
                     "gains": {k2: np.asarray(v).tolist() for k2, v in gains._asdict().items()},
                     **({lag.RECORD_KEY: lag.to_record(law)} if law is not None else {}),
                     "test": s})
    bar.close()
    res = {"case": CASE, "rig": args.rig, "factor": args.factor,
           "paper_test": paper_test_summary, "runs": rows,
           "settings": json.loads(json.dumps(vars(args), default=str)),   # paths as text
           "wall_s": time.perf_counter() - t0,
           "command": " ".join(["python -m experiments.rig.dominance", *sys.argv[1:]])}
    write_json(out / "dominance.json", res)
    best = min(rows, key=lambda r: r["f_search"])       # chosen on the search set, not the test
    extra = {lag.RECORD_KEY: best[lag.RECORD_KEY]} if lag.RECORD_KEY in best else {}
    write_json(out / "dominance_gains.json",
               dict(best["gains"], **extra, source="experiments.rig.dominance", case=CASE,
                    rig=args.rig, start=best["start"], f_search=best["f_search"],
                    f_test=best["f_test"]))
    atomic_write_bytes(out / "dominance.md", "\n".join(table(res)).encode())
    print("\n".join(table(res)))
    return res


def table(res: dict) -> list[str]:
    """``dominance.md``: each start's best point on the test set beside the paper gains'."""
    plants = list(res["paper_test"])
    others = [p for p in plants if p != "nominal"]

    filtered = bool(res["settings"].get("filter"))

    def row(name, ss, f="", binding="", rec=None):
        s = ss["nominal"]
        cells = [name, f, binding.replace("|", "\\|")]
        if filtered:
            cells.append("none" if rec is None else " / ".join(
                f"{1e3 * a:.3g}, {1e3 * b:.3g}" for a, b in zip(rec["tau"], rec["tau_f"])))
        cells += [f"{s['ise']:.4f}",
                 f"{s['chattering'][0]:.3g} / {s['chattering'][1]:.3g}",
                 f"{s['slew_rms'][0]:.3g} / {s['slew_rms'][1]:.3g}",
                 f"{s['rms_voltage']:.2f}",
                 f"{1e3 * s['rms_error'][0]:.2f} / {1e3 * s['rms_error'][1]:.2f}"]
        cells += [f"{1e3 * ss[p]['rms_error'][0]:.2f} / {1e3 * ss[p]['rms_error'][1]:.2f}, "
                  f"{ss[p]['chattering'][0]:.3g} / {ss[p]['chattering'][1]:.3g}" for p in others]
        return "| " + " | ".join(cells) + " |"
    st = res["settings"]
    lines = [f"# Can gains dominate the paper's? {res['case']} on {res['rig']}, encoders on",
             "",
             f"CMA-ES on the worst ratio f to the paper gains' numbers (the errors times "
             f"{res['factor']:g}); f <= 1 meets every dominance target"
             + (f", in the nominal plant and in {', '.join(others)}" if others else "")
             + f". Search set: {st['search_n']} samples (seed {st['seed']}); the table: the "
             f"rig study's test set ({st['test_n']} samples, seed 0). Command: "
             f"`{res['command']}` ({res['wall_s'] / 60:.1f} min).",
             "",
             "| gains | f (search / test) | binding on the test set | "
             + ("filter τ, τ_f p / y [ms] | " if filtered else "") + "ISE [rad² s] | "
             "chattering p / y [V/s] | RMS dV/dt p / y [V/s] | RMS \\|V\\| [V] | "
             "RMS error θ / α from 2 s [mrad] |"
             + "".join(f" {p}: error θ / α [mrad], chattering p / y [V/s] |" for p in others),
             "|---|---|---|" + ("---|" if filtered else "") + "---:|---:|---:|---:|---:|"
             + "---:|" * len(others),
             row("paper", res["paper_test"])]
    for r in res["runs"]:
        lines.append(row(f"best from {r['start']}", r["test"],
                         f"{r['f_search']:.4f} / {r['f_test']:.4f}", r["binding_test"],
                         r.get("lag_compensation")))
    best = min(r["f_test"] for r in res["runs"])
    lines += ["", ("Some gains meet every target on the test set (f <= 1)." if best <= 1 else
                   f"No point found meets every target: the best f on the test set is "
                   f"{best:.4f} (> 1).")]
    return lines


def _parser():
    p = ArgumentParser(prog="python -m experiments.rig.dominance",
                       description=__doc__.splitlines()[0])
    p.add_argument("--rig", default="quanser_2dof")
    p.add_argument("--start", action="append", default=[], type=Path,
                   help="a gains.json to start a search from (repeatable; the paper's always)")
    p.add_argument("--factor", type=float, default=1.5,
                   help="how many times below the paper's the error from 2 s must be")
    p.add_argument("--offmodel", type=float, nargs="*", default=[], metavar="LAG",
                   help="also require the targets (chattering, error from 2 s) in the rig with "
                        "these rotor lags [s] and Coulomb friction (experiments.rig.offmodel), "
                        "e.g. --offmodel 0.05 0.1")
    p.add_argument("--filter", action="store_true",
                   help="search a lead-lag filter of the TSC's voltages with the gains "
                        "(tuning.dominance: a voltage filter)")
    p.add_argument("--generations", type=int, default=40)
    p.add_argument("--popsize", type=int, default=10)
    p.add_argument("--sigma0", type=float, default=0.3, help="CMA-ES's initial step (log-gains)")
    p.add_argument("--search-n", type=int, default=32)
    p.add_argument("--test-n", type=int, default=128)
    p.add_argument("--seed", type=int, default=1, help="the search set's seed (the test set's is 0)")
    p.add_argument("--t-final", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("results/rig/quanser_2dof"))
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    return p


def cli(argv=None) -> int:
    args = _parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()
    import heli_jax as hj
    try:
        for k in ("generations", "popsize", "search_n", "test_n"):
            if getattr(args, k) < 1:
                raise ValueError(f"--{k.replace('_', '-')} must be >= 1")
        if not all(v > 0 and math.isfinite(v) for v in args.offmodel):
            raise ValueError(f"--offmodel lags must be > 0, got {args.offmodel}")
        if not (args.factor > 0 and math.isfinite(args.factor)):
            raise ValueError(f"--factor must be a positive number, got {args.factor}")
        hj.get_rig(args.rig)
        from heli_jax.laws import lag
        for path in args.start:
            hj.io.load_gains(path)
            law = lag.from_gains_file(path)
            if law is not None and not args.filter:
                raise ValueError(f"{path} has a voltage filter ({lag.RECORD_KEY}): search with "
                                 "--filter, or start from its gains in a file without it")
        hj.io.prepare_output_dir(args.out, writes=("dominance.json", "dominance.md", "dominance_gains.json"),
                                 reads=args.start)
    except (ValueError, OSError) as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    main(args)
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(cli, "experiments.rig.dominance")
