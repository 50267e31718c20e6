"""The dimension study's tables and figure: the race's tables per n, and where the gradient overtakes.

For each number of tuned parameters ``n`` the runs are tabulated as the race
tabulates a case (:func:`experiments.race.report.build`: the incumbent at
fractions of the compute budget, the time to within 2 % of the best held-out
cost any method reached at that ``n``). :func:`crossover` compares the
methods' medians at the full budget: the smallest ``n`` from which Adam's
median held-out cost stays below CMA-ES's, or ``None`` (no crossover up to
the largest ``n``).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import report as race_report

GRADIENT, BASELINE = "adam", "cmaes"


def build(runs: list[dict], meta: dict) -> dict:
    """Per-n tables of the finished ``runs`` and ``meta`` (the study's settings)."""
    out = {**meta, "dimensions": {}, "runs": runs}
    for n in sorted({r["n"] for r in runs}):
        rs = [r for r in runs if r["n"] == n]
        c = race_report.build(rs, meta)["cases"][rs[0]["case"]]
        c.pop("runs")
        c["knots"] = rs[0]["knots"]
        c["load_avg_runs"] = [[r["load_start"][0], r["load_end"][0]] for r in rs]
        out["dimensions"][str(n)] = c
    out["crossover"] = crossover(out)
    return out


def _median(c: dict, method: str, key: str = "cost_at_1") -> float:
    return c["fixed_budget"][method][key]["median"] if method in c["fixed_budget"] else math.nan


def crossover(report: dict) -> dict:
    """Where the gradient's median held-out cost at the budget drops below CMA-ES's, and stays.

    Returns ``{"n": n or None, "largest_n": ..., "by_n": {n: adam / cmaes}}``; the
    ratio is of the medians at the full budget (below 1: Adam ahead).
    """
    dims = report["dimensions"]
    ratio = {n: _median(c, GRADIENT) / _median(c, BASELINE) for n, c in dims.items()}
    ns = sorted(dims, key=int)
    first = None
    for i, n in enumerate(ns):
        if all(ratio[m] < 1 for m in ns[i:]):
            first = int(n)
            break
    return {"n": first, "largest_n": int(ns[-1]) if ns else None,
            "adam_ahead_at": [int(n) for n in ns if ratio[n] < 1],
            "adam_over_cmaes_at_budget": ratio}


def _fmt(s: dict, digits: str = ".3f") -> str:
    return race_report._fmt(s, digits)


def statement(report: dict) -> str:
    """One sentence: at which ``n`` the gradient's median overtakes CMA-ES's, or that it does not."""
    x = report["crossover"]
    if not all(GRADIENT in c["fixed_budget"] and BASELINE in c["fixed_budget"]
               for c in report["dimensions"].values()):
        return "Not both methods at every n: no crossover to report."
    r = x["adam_over_cmaes_at_budget"]
    ahead = x["adam_ahead_at"]
    where = ", ".join(f"n = {n} ({r[str(n)]:.3f})" for n in ahead)
    behind = ", ".join(f"n = {n} ({v:.3f})" for n, v in r.items() if int(n) not in ahead)
    if x["n"] is None:
        return (f"No crossover up to n = {x['largest_n']}: Adam's median held-out cost at the "
                f"full budget is below CMA-ES's at " + (where or "no n") + " and not below it at "
                + behind + " (Adam / CMA-ES in brackets), so it does not stay ahead from any n on.")
    return (f"Adam's median held-out cost at the full budget is below CMA-ES's from "
            f"n = {x['n']} on, up to n = {x['largest_n']}, the largest measured (Adam / CMA-ES: "
            + where + (f"; behind at {behind}" if behind else "") + ").")


def summary(report: dict) -> str:
    """Markdown: the per-n summary table, the time-to-target table and the crossover sentence."""
    fr = race_report.FRACTIONS
    lines = [f"Case {report['case']}; compute budget {report['budget_s']:g} s per run, "
             f"{report['seeds']} seeds; median [min, max] over seeds. Command: "
             f"`{report['command']}`", "",
             "| n (K) | method | " + " | ".join(f"cost at {f:g} of the budget" for f in fr)
             + " | setup [s] | of which compiles [s] | rollouts | iterations |",
             "|---" * (len(fr) + 6) + "|"]
    for n, c in report["dimensions"].items():
        for m, b in c["fixed_budget"].items():
            lines.append(f"| {n} ({c['knots']}) | {m} | "
                         + " | ".join(_fmt(b[f"cost_at_{f:g}"]) for f in fr)
                         + f" | {_fmt(b['setup_s'], '.1f')} | {_fmt(b['compile_s'], '.1f')} | "
                         f"{_fmt(b['rollouts'], '.0f')} | {_fmt(b['iterations'], '.0f')} |")
    lines += ["", "| n (K) | best held-out cost at n | method | time to within 2 % [s] | "
              "less compiles [s] | rollouts | seeds reached | load (1 min) during runs |",
              "|---" * 8 + "|"]
    for n, c in report["dimensions"].items():
        runs = [r for r in report["runs"] if str(r["n"]) == n]
        for m, ft in c["fixed_target"].items():
            v = ft["0.02"]
            loads = [x for r in runs if r["method"] == m for x in (r["load_start"][0],
                                                                  r["load_end"][0])]
            lines.append(f"| {n} ({c['knots']}) | {c['best_heldout_cost']:.4f} | {m} | "
                         f"{_fmt(v['time_s'], '.1f')} | {_fmt(v['time_less_compile_s'], '.1f')}"
                         f" | {_fmt(v['rollouts'], '.0f')} | {v['reached']}/{v['time_s']['n']} "
                         f"| {min(loads):.1f} to {max(loads):.1f} |")
    ratio = report["crossover"]["adam_over_cmaes_at_budget"]
    if ratio and all(math.isfinite(v) for v in ratio.values()):
        lines += ["", "Adam / CMA-ES, median held-out cost at the full budget: "
                  + ", ".join(f"n = {n}: {v:.3f}" for n, v in ratio.items()) + "."]
    lines += ["", statement(report), ""]
    return "\n".join(lines)


def write(out: Path, report: dict) -> None:
    """``table.md`` (summary, then the race's tables per n) and ``dimension.png``."""
    from heli_jax.cli.io import atomic_write_bytes
    per_n = race_report.tables({**report, "cases": {
        f"n = {n} (K = {c['knots']})": c for n, c in report["dimensions"].items()}})
    atomic_write_bytes(Path(out) / "table.md",
                       (summary(report) + "\n# Per n: the race's tables\n\n" + per_n).encode())
    plot(Path(out) / "dimension.png", report)


def plot(path: Path, report: dict) -> None:
    """Held-out cost at the budget against n; the median incumbent against wall time per n."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    dims = report["dimensions"]
    ns = [int(n) for n in dims]
    methods = list(dict.fromkeys(m for c in dims.values() for m in c["fixed_budget"]))
    colors = {}
    for m in methods:
        s = [dims[str(n)]["fixed_budget"].get(m, {}).get("cost_at_1") for n in ns]
        ok = [i for i, v in enumerate(s) if v is not None]
        med = np.array([s[i]["median"] for i in ok])
        err = np.array([[s[i]["median"] - s[i]["min"] for i in ok],
                        [s[i]["max"] - s[i]["median"] for i in ok]])
        h = axes[0].errorbar([ns[i] for i in ok], med, yerr=err, marker="o", capsize=3, label=m)
        colors[m] = h[0].get_color()
    paper = next(iter(dims.values()))["paper_heldout"]["cost"]
    axes[0].axhline(paper, color="k", lw=0.7, ls=":", label="paper's gains")
    axes[0].set_xlabel("tuned parameters n = 4 K + 4")
    axes[0].set_ylabel("held-out cost at the budget")
    axes[0].set_xscale("log")
    axes[0].xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    axes[0].set_xticks(ns, [str(n) for n in ns])
    styles = ("-", "--", ":", "-.")
    for j, n in enumerate(ns):
        for m in methods:
            mr = [r for r in report["runs"] if r["n"] == n and r["method"] == m]
            if not mr:
                continue
            grid = np.linspace(0, max(r["wall_s"] for r in mr), 200)
            v = np.array([[race_report.incumbent_at(r, x) for x in grid] for r in mr])
            axes[1].plot(grid, np.median(v, axis=0), color=colors[m], ls=styles[j % 4],
                         label=f"{m}, n = {n}")
    axes[1].set_xlabel("whole-process time [s] (setup, compiles, held-out evaluations)")
    axes[1].set_ylabel("median incumbent held-out cost")
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"tuner dimension study, {report['case']}: median and range over seeds")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
