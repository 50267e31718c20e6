"""The front of tuned rig gains over the chattering budget: tracking against chattering.

    python -m experiments.rig.pareto                     # quanser_2dof, rig-tracking
    python -m experiments.rig.pareto --scales 0.5,1,2 --iterations 10

For each ``K`` of ``--scales`` the tuner runs on the rig case with
``--chatter-budget Kx`` (:mod:`tuning.constraints`: K times the paper gains' RMS
dV/dt per channel on the training batch) and the rig defaults otherwise
(``--iterations`` and the held-out size from here; no dominance polish, which
would ignore the budget), in this process, so that
every point reuses the first one's compiled step (the budget is a traced weight).
Every tuned gain set, the paper's gains and the lab's LQR+I then run on the rig
study's test set (:func:`experiments.rig.study.test_set`, encoders on) and are
summarised by :func:`experiments.rig.study.summarise`: the rig report's columns.
It writes under ``--out`` (atomically): ``pareto.md`` (the table),
``pareto.json`` (every number, the tuned gains of every point) and ``pareto.png``
(total ISE and RMS error from 2 s against chattering, per channel).

A point is *dominated* when another point is no worse in every one of total
ISE, RMS error from 2 s and chattering on both channels, and better in one.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

SCALES = (0.25, 0.5, 1.0, 1.5, 2.0)
ITERATIONS = 20     # LM steps per point: the rig default's half (its held-out cost flattens)
OBJECTIVES = (("ise", None), ("rms_error", 0), ("rms_error", 1), ("chattering", 0),
              ("chattering", 1))


def tune(rig_name: str, case: str, scale: float, iterations: int, heldout: int,
         out: Path, extra: dict) -> dict:
    """One tuner run with ``--chatter-budget {scale}x``; returns its summary (gains inside)."""
    from tuning.options import TuneOptions
    from tuning.run import run
    opts = TuneOptions.create(rig=rig_name, case=case, chatter_budget=f"{scale:g}x",
                              iterations=iterations, heldout=heldout, test=8, out=str(out),
                              progress=False, **{"polish": "none", **extra})
    t0 = time.perf_counter()
    s = run(opts)
    s["pareto_wall_s"] = time.perf_counter() - t0
    return s


def dominated(rows: list[dict]) -> list[list[str]]:
    """For each row, the names of the rows that dominate it (module docstring)."""
    def vec(r):
        s = r["summary"]
        return [s[k] if i is None else s[k][i] for k, i in OBJECTIVES]
    out = []
    for r in rows:
        a = vec(r)
        out.append([q["name"] for q in rows if q is not r and all(
            b <= x for b, x in zip(vec(q), a)) and any(b < x for b, x in zip(vec(q), a))])
    return out


def table(res: dict) -> list[str]:
    """Markdown lines of ``pareto.md``'s table."""
    lines = ["| point | budget K × paper | budget p / y [V/s] | active p / y | ISE [rad²s] | "
             "RMS e θ / α from 2 s [mrad] | chatter p / y [V/s] | RMS dV/dt p / y [V/s] | "
             "RMS \\|V\\| [V] | fail | at a bound | dominated by |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    f2 = lambda v, s=1.0, f=".3g": "–" if v is None else " / ".join(format(x * s, f) for x in v)
    for r in res["points"]:
        s, b = r["summary"], r.get("budget") or {}
        act = b.get("active")
        lines.append(
            f"| {r['name']} | {'–' if r.get('scale') is None else format(r['scale'], 'g')} | "
            f"{f2(b.get('budget'))} | "
            f"{'–' if act is None else ' / '.join('yes' if a else 'no' for a in act)} | "
            f"{s['ise']:.4f} | {f2(s['rms_error'], 1e3, '.2f')} | {f2(s['chattering'])} | "
            f"{f2(s['slew_rms'])} | {s['rms_voltage']:.3f} | {s['failed']}/{s['n']} | "
            f"{', '.join(e['gain'] for e in r.get('at_bounds', [])) or '–'} | "
            f"{', '.join(r['dominated_by']) or 'none'} |")
    return lines


def plot(out: Path, res: dict, dpi: int = 110) -> str:
    """``pareto.png``: ISE (top) and RMS error from 2 s (bottom) against chattering, per channel."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter
    from heli_jax.cli.io import save_figure
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    tuned = [r for r in res["points"] if r.get("scale") is not None]
    marks = {"paper gains": ("C0", "s"), "lab LQR+I": ("C1", "D")}
    for j, ch in enumerate(("pitch", "yaw")):
        for i, (key, label) in enumerate((("ise", "total ISE [rad²s]"),
                                          ("rms_error", f"RMS error from 2 s, {ch} [mrad]"))):
            a = ax[i, j]
            y = lambda r: r["summary"][key] if key == "ise" else 1e3 * r["summary"][key][j]
            xs = [r["summary"]["chattering"][j] for r in tuned]
            a.plot(xs, [y(r) for r in tuned], "-o", color="C2", label="tuned, budget K × paper")
            for r, x in zip(tuned, xs):
                a.annotate(f"{r['scale']:g}×", (x, y(r)), textcoords="offset points",
                           xytext=(4, 4), fontsize=8)
            for r in res["points"]:
                if r["name"] in marks:
                    c, m = marks[r["name"]]
                    a.plot(r["summary"]["chattering"][j], y(r), m, color=c, ms=8,
                           label=r["name"])
            # log scales labelled at 1, 2, 5 x 10^k (the minor labels would overlap);
            # the ISE spans less than a decade: linear
            a.set_xscale("log")
            if key != "ise":
                a.set_yscale("log")
            for axis, on in ((a.xaxis, True), (a.yaxis, key != "ise")):
                if on:
                    axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                    axis.set_major_formatter(ScalarFormatter())
                    axis.set_minor_formatter(NullFormatter())
            a.set_xlabel(f"chattering {ch} (total variation from 2 s) [V/s]")
            a.set_ylabel(label)
            a.grid(alpha=0.3, which="both")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(f"{res['rig']}, {res['case']}: {res['n_test']} test samples, encoders on")
    save_figure(fig, out / "pareto.png", dpi=dpi)
    plt.close(fig)
    return "pareto.png"


def main(rig_name: str = "quanser_2dof", case: str = "rig-tracking", scales=SCALES,
         iterations: int = ITERATIONS, heldout: int = 64, n_test: int = 128, seed: int = 0,
         t_final: float = 10.0, out=None, extra: dict | None = None, plots: bool = True) -> dict:
    """Tune every point, evaluate every controller, write the files; returns ``pareto.json``."""
    import heli_jax as hj
    from heli_jax.cli.io import atomic_write_bytes, write_json
    from .study import simulate, summarise, test_set
    rig = hj.get_rig(rig_name)
    out = Path("results") / "rig" / rig.name if out is None else Path(out)
    t0 = time.perf_counter()
    cfg = rig.config(hj.SimConfig(t_final=t_final, save_every=1), encoders=True)
    x0, dist, xh0 = test_set(case, n_test, seed, cfg)
    laws = [("paper gains", None, hj.paper_gains(), None, None),
            ("lab LQR+I", None, hj.paper_gains(), hj.lqr_i.lqr_i(rig.params), None)]
    with tempfile.TemporaryDirectory(prefix="pareto_runs_") as tmp:
        for k in scales:
            s = tune(rig.name, case, k, iterations, heldout, Path(tmp) / f"{k:g}x", extra or {})
            laws.append((f"tuned {k:g}×", k, hj.Gains.from_dict(s["gains"]["tuned"]), None, s))
    t_tune = time.perf_counter() - t0
    points = []
    for name, k, gains, law, s in laws:
        tr = simulate(gains, law, case, x0, dist, xh0, rig, cfg)
        row = {"name": name, "scale": k, "gains": gains.to_dict(),
               "summary": summarise(tr, rig, cfg, True)["summary"]}
        if s is not None:
            row.update(budget=s["cost"]["chatter_budget"], at_bounds=s["at_bounds"],
                       tune_wall_s=s["pareto_wall_s"], heldout_cost=s["heldout"]["tuned"]["cost"],
                       iterations=s["iterations_done"], best_iteration=s["best_iteration"])
        points.append(row)
    for r, d in zip(points, dominated(points)):
        r["dominated_by"] = d
    command = " ".join(["python -m experiments.rig.pareto", *sys.argv[1:]])
    res = {"rig": rig.name, "case": case, "scales": list(scales), "iterations": iterations,
           "heldout": heldout, "n_test": n_test, "seed": seed, "t_final": t_final,
           "extra_options": extra or {}, "points": points, "tune_s": t_tune,
           "total_s": time.perf_counter() - t0, "load_average": os.getloadavg(),
           "command": command}
    lines = [f"# Chattering front: {rig.name}, {case}", "",
             f"Generated by `{command}`: the tuner (`python -m tuning.optimize --rig {rig.name} "
             f"--case {case} --chatter-budget Kx --iterations {iterations} --heldout {heldout} "
             f"--polish none`, the rig defaults otherwise: the gradient steps' answers) at "
             f"K = {', '.join(f'{k:g}' for k in scales)}, then "
             f"every controller on {n_test} test samples (seed {seed}, {t_final:g} s, encoders "
             f"on). Tuning {t_tune:.0f} s, in all {res['total_s']:.0f} s, load average "
             f"{res['load_average'][0]:.2f} at the end. Method: `experiments/rig/pareto.py`; "
             "columns as the rig report's (`experiments/rig/report.py`); the budget is the "
             "tuner's, on its training batch, and 'active' says whether it binds there.", "",
             *table(res), ""]
    if plots:
        res["figure"] = plot(out, res, dpi=50 if n_test < 8 else 110)
        lines += [f"![front]({res['figure']})", ""]
    write_json(out / "pareto.json", res)
    atomic_write_bytes(out / "pareto.md", "\n".join(lines).encode())
    return res


def _parser():
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.rig.pareto",
                       description="Tuned rig gains over a sweep of chattering budgets, with "
                                   "the paper's gains and the lab's LQR+I: table and plot.")
    p.add_argument("--rig", default="quanser_2dof", help="a rig preset (default %(default)s)")
    p.add_argument("--case", default="rig-tracking", help="the rig case (default %(default)s)")
    p.add_argument("--scales", default=",".join(f"{k:g}" for k in SCALES),
                   help="budgets as multiples of the paper gains' level (default %(default)s)")
    p.add_argument("--iterations", type=int, default=ITERATIONS,
                   help="tuner steps per point (default %(default)s)")
    p.add_argument("--heldout", type=int, default=64, help="held-out samples per point")
    p.add_argument("--n-test", type=int, default=128, help="test samples (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="test-set seed (default %(default)s)")
    p.add_argument("--t-final", type=float, default=10.0, help="test horizon [s] (default 10)")
    p.add_argument("--horizon", type=float, default=None,
                   help="the tuner's training horizon [s] (default the rig default; for tests)")
    p.add_argument("--batch", type=int, default=None, help="the tuner's batch (for tests)")
    p.add_argument("--out", default=None, help="output folder (default results/rig/<rig>)")
    p.add_argument("--no-plots", action="store_true", help="skip pareto.png")
    return p


def cli(argv=None) -> int:
    args = _parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()
    import heli_jax as hj
    try:
        scales = tuple(float(v) for v in args.scales.split(","))
        if not scales or not all(v > 0 for v in scales):
            raise ValueError(f"--scales must be numbers > 0, got {args.scales!r}")
        if min(args.iterations, args.heldout, args.n_test) < 1:
            raise ValueError("--iterations, --heldout and --n-test must be >= 1")
        rig = hj.get_rig(args.rig)
        out = hj.io.prepare_output_dir(Path("results") / "rig" / rig.name if args.out is None
                                       else args.out,
                                       writes=("pareto.md", "pareto.json", "pareto.png"))
    except (ValueError, OSError) as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    extra = {k: getattr(args, k) for k in ("horizon", "batch") if getattr(args, k) is not None}
    if args.t_final < 10.0:
        extra["eval_horizon"] = args.t_final
    try:
        res = main(rig.name, args.case, scales, args.iterations, args.heldout, args.n_test,
                   args.seed, args.t_final, out, extra, plots=not args.no_plots)
    except ValueError as e:          # a tuner setting it refuses (tuning.options.UsageError)
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    print("\n".join(table(res)))
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(cli, "experiments.rig.pareto")
