"""The tuner race's tables and figures: fixed budget, fixed target, median and range over seeds.

The incumbent of a run at time ``t`` is the best held-out candidate
evaluated by then (the paper's gains before the first evaluation). The
fixed-budget table reads it at fractions of the compute budget (after the
process's setup and compiles, the same for every method); the fixed-target
table in whole-process time (setup and compiles included) and without the
compiles. The
fixed-target table takes, per case, the best held-out cost any run found and
reports, per method, the wall time (and rollouts) until a run's incumbent is
within 2 % (and 10 %) of it: the median over seeds, ``inf`` where a seed never
got there (so a median of ``inf`` means half the seeds or more did not).

Runs made in a compilation cache of their own (the driver's ``--cache``) are
reported per method and pass, ``"lm, cold"`` and ``"lm, warm"`` (:func:`entry`),
against the one target of their case; LM over CMA-ES is given per pass.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FRACTIONS = (0.25, 0.5, 1.0)     # fixed-budget columns, as fractions of the budget
TOLERANCES = (0.02, 0.10)        # fixed-target rows: within 2 % and 10 % of the best found


CHATTER_KEYS = tuple(f"{k}_{c}" for k in ("chattering", "slew_rms", "high_band_share")
                     for c in "py")


def incumbent_fields(s: dict) -> dict:
    """What a run keeps of a held-out summary (:func:`tuning.problem.summarize`) for its
    incumbent: cost, ISE, RMS voltage and the chattering family per channel (``*_p``, ``*_y``;
    NaN for a summary without it)."""
    fam = {f"{k}_{c}": float(s[k][j]) if k in s else math.nan
           for k in ("chattering", "slew_rms", "high_band_share") for j, c in enumerate("py")}
    return {"cost": s["cost"], "ise": s["ise"], "rms_voltage": s["rms_voltage"], **fam}


def incumbent_at(run: dict, t: float, key: str = "cost", axis: str = "t") -> float:
    """The run's incumbent ``key`` at wall time (or rollouts) ``t`` (NaN if not recorded)."""
    value = incumbent_fields(run["paper_heldout"])[key]
    for row in run["trace"]:
        if row[axis] <= t:
            value = row.get(key, math.nan)
    return value


def reach(run: dict, target: float) -> tuple[float, float, float]:
    """``(wall time, rollouts, wall time less compiles)`` when the incumbent first reaches
    ``target`` (``inf`` if never)."""
    for row in run["trace"]:
        if row["cost"] <= target:
            return row["t"], row["rollouts"], row["t"] - row.get("compile_s", 0.0)
    return math.inf, math.inf, math.inf


def entry(run: dict) -> str:
    """The table row a run belongs to: its method, and its cache pass where it had one."""
    cache = run.get("cache", "shared")
    return run["method"] if cache == "shared" else f"{run['method']}, {cache}"


def _ratio(c: dict, first: str, second: str, key: str, tol: str = "0.02") -> dict:
    """``first``'s median time to within ``tol`` over ``second``'s: ``{"ratio", "reached"}``,
    the ratio None unless both medians are finite, ``reached`` whether each median is."""
    ft = c["fixed_target"]
    t = [ft[m][tol][key]["median"] for m in (first, second)]
    reached = [math.isfinite(v) for v in t]
    return {"ratio": t[0] / t[1] if all(reached) and t[1] > 0 else None, "reached": reached}


def _show_ratio(r: dict, first: str, second: str) -> str:
    """The ratio of :func:`_ratio`, or which side's median never got there."""
    if r["ratio"] is not None:
        return f"{r['ratio']:.2f}"
    if not any(r["reached"]):
        return "– (neither median is finite)"
    only, other = (first, second) if r["reached"][0] else (second, first)
    return f"{only} only (the median of {other} is inf)"


def _stats(values: list[float]) -> dict:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v)),
            "n": int(v.size)}


def build(runs: list[dict], meta: dict) -> dict:
    """Tables of the finished ``runs`` (the worker's results) and ``meta`` (the race's settings)."""
    out = {**meta, "cases": {}}
    for case in dict.fromkeys(r["case"] for r in runs):
        rs = [r for r in runs if r["case"] == case]
        methods = list(dict.fromkeys(entry(r) for r in rs))
        best = min(min([row["cost"] for row in r["trace"]] + [r["paper_heldout"]["cost"]])
                   for r in rs)
        budget = max(r["budget_s"] for r in rs)
        c = {"best_heldout_cost": best, "paper_heldout": rs[0]["paper_heldout"],
             "heldout_fingerprints": sorted({r["heldout_fingerprint"] for r in rs}),
             "load_avg": [r["load_before"][0] for r in rs if "load_before" in r],
             "fixed_budget": {}, "fixed_target": {}, "runs": rs}
        for m in methods:
            mr = [r for r in rs if entry(r) == m]
            c["fixed_budget"][m] = {
                # At the whole budget: the final incumbent (the last evaluation comes
                # after the step that crossed the budget).
                **{f"cost_at_{f:g}": _stats([incumbent_at(r, f * budget if f < 1 else math.inf,
                                                          axis="t_compute") for r in mr])
                   for f in FRACTIONS},
                "ise": _stats([incumbent_at(r, math.inf, "ise") for r in mr]),
                "rms_voltage": _stats([incumbent_at(r, math.inf, "rms_voltage") for r in mr]),
                **{k: _stats([incumbent_at(r, math.inf, k) for r in mr]) for k in CHATTER_KEYS},
                "rollouts": _stats([r["rollouts"] for r in mr]),
                "iterations": _stats([r["iterations"] for r in mr]),
                "compile_s": _stats([r["compile_s"] for r in mr]),
                "eval_s": _stats([r["eval_s"] for r in mr]),
                "setup_s": _stats([r["setup_s"] for r in mr])}
            c["fixed_target"][m] = {}
            for tol in TOLERANCES:
                hits = [reach(r, best * (1 + tol)) for r in mr]
                c["fixed_target"][m][f"{tol:g}"] = {
                    "target": best * (1 + tol), "time_s": _stats([h[0] for h in hits]),
                    "rollouts": _stats([h[1] for h in hits]),
                    "time_less_compile_s": _stats([h[2] for h in hits]),
                    "reached": sum(math.isfinite(h[0]) for h in hits)}
        # LM over CMA-ES, per cache pass ("shared", "cold", "warm"); and each method warm
        # over cold, where both passes ran.
        c["lm_over_cmaes"] = {}
        for p in dict.fromkeys(r.get("cache", "shared") for r in rs):
            lm, es = (entry({"method": m, "cache": p}) for m in ("lm", "cmaes"))
            if lm in c["fixed_target"] and es in c["fixed_target"]:
                c["lm_over_cmaes"][p] = {
                    f"{name}_{tol}": _ratio(c, lm, es, key, tol) for tol in map(str, TOLERANCES)
                    for key, name in (("time_s", "time_to_target"),
                                      ("time_less_compile_s", "time_to_target_less_compile"))}
        fb = c["fixed_budget"]
        c["warm_over_cold"] = {
            m: {**{f"time_to_target_{tol}": _ratio(c, f"{m}, warm", f"{m}, cold", "time_s", tol)
                   for tol in map(str, TOLERANCES)},
                "setup": fb[f"{m}, warm"]["setup_s"]["median"]
                / fb[f"{m}, cold"]["setup_s"]["median"],
                "programs_read": [next(r.get("programs_read") for r in rs if entry(r) == e)
                                  for e in (f"{m}, cold", f"{m}, warm")]}
            for m in dict.fromkeys(r["method"] for r in rs)
            if f"{m}, warm" in fb and f"{m}, cold" in fb}
        out["cases"][case] = c
    return out


def _median(s: dict | None, digits: str, scale: float = 1.0) -> str:
    """The median over seeds of a ``_stats`` entry (``–`` where not recorded)."""
    v = math.nan if s is None else scale * s["median"]
    return "–" if not math.isfinite(v) else format(v, digits)


def _fmt(s: dict, digits: str = ".3f") -> str:
    f = lambda x: "inf" if not math.isfinite(x) else format(x, digits)
    return f"{f(s['median'])} [{f(s['min'])}, {f(s['max'])}]"


def tables(report: dict) -> str:
    """Markdown: one fixed-budget and one fixed-target table per case."""
    lines = [f"Compute budget {report['budget_s']:g} s per run, {report['seeds']} seeds; "
             f"median [min, max] over seeds. Command: `{report['command']}`", ""]
    for case, c in report["cases"].items():
        load = c["load_avg"]
        lines += [f"## {case}", "",
                  f"Paper gains: held-out cost {c['paper_heldout']['cost']:.3f}, ISE "
                  f"{c['paper_heldout']['ise']:.4g}. Best held-out cost found by any run: "
                  f"{c['best_heldout_cost']:.4f}. Load average (1 min) before the runs: "
                  + (f"{min(load):.1f} to {max(load):.1f}." if load else "not recorded."), "",
                  "| method | " + " | ".join(f"cost at {f:g} of the compute budget"
                                            for f in FRACTIONS)
                  + " | ISE at budget | RMS V | chattering p / y [V/s] | RMS dV/dt p / y [V/s] "
                  "| power above the band p / y [%] | rollouts | iterations | setup [s] | "
                  "of which compiles [s] | held-out eval [s] |",
                  "|---" * (len(FRACTIONS) + 11) + "|"]
        for m, b in c["fixed_budget"].items():
            lines.append(f"| {m} | " + " | ".join(_fmt(b[f"cost_at_{f:g}"]) for f in FRACTIONS)
                         + f" | {_fmt(b['ise'], '.4g')} | {_fmt(b['rms_voltage'], '.1f')} | "
                         + " | ".join(" / ".join(_median(b.get(f"{k}_{c}"), fmt, scale)
                                                 for c in "py")
                                      for k, fmt, scale in (("chattering", ".3g", 1.0),
                                                            ("slew_rms", ".3g", 1.0),
                                                            ("high_band_share", ".3g", 100.0)))
                         + " | "
                         f"{_fmt(b['rollouts'], '.0f')} | {_fmt(b['iterations'], '.0f')} | "
                         f"{_fmt(b['setup_s'], '.1f')} | {_fmt(b['compile_s'], '.1f')} | "
                         f"{_fmt(b['eval_s'], '.1f')} |")
        lines += ["", "| method | " + " | ".join(
            f"time to within {float(t) * 100:g} % [s] | less compiles [s] | rollouts "
            f"| seeds reached" for t in next(iter(c["fixed_target"].values()))) + " |",
            "|---" * (1 + 4 * len(TOLERANCES)) + "|"]
        for m, ft in c["fixed_target"].items():
            lines.append(f"| {m} | " + " | ".join(
                f"{_fmt(v['time_s'], '.1f')} | {_fmt(v['time_less_compile_s'], '.1f')} | "
                f"{_fmt(v['rollouts'], '.0f')} | {v['reached']}/{v['time_s']['n']}"
                for v in ft.values()) + " |")
        for p, ratios in c.get("lm_over_cmaes", {}).items():
            where = "" if p == "shared" else f" ({p} compilation cache)"
            lines += ["", f"LM / CMA-ES{where}, median whole-process time to within 2 % "
                      f"of the best: {_show_ratio(ratios['time_to_target_0.02'], 'LM', 'CMA-ES')}"
                      f" (less compiles: "
                      f"{_show_ratio(ratios['time_to_target_less_compile_0.02'], 'LM', 'CMA-ES')});"
                      f" to within 10 %: "
                      f"{_show_ratio(ratios['time_to_target_0.1'], 'LM', 'CMA-ES')} (less "
                      f"compiles: "
                      f"{_show_ratio(ratios['time_to_target_less_compile_0.1'], 'LM', 'CMA-ES')})"]
        for m, r in c.get("warm_over_cold", {}).items():
            read = " / ".join("–" if n is None else str(n) for n in r["programs_read"])
            lines += ["", f"{m}, warm / cold: setup {r['setup']:.2f}; median whole-process "
                      f"time to within 2 % of the best "
                      f"{_show_ratio(r['time_to_target_0.02'], 'warm', 'cold')}, to within 10 % "
                      f"{_show_ratio(r['time_to_target_0.1'], 'warm', 'cold')} (programs read "
                      f"from the compilation cache, cold / warm: {read})"]
        lines.append("")
    return "\n".join(lines)


def print_tables(report: dict) -> None:
    print(tables(report))


def write(out: Path, report: dict) -> None:
    """``table.md`` and one ``race_<case>.png`` per case."""
    from heli_jax.cli.io import atomic_write_bytes
    atomic_write_bytes(Path(out) / "table.md", tables(report).encode())
    for case, c in report["cases"].items():
        plot(Path(out) / f"race_{case}.png", case, c, report["budget_s"])


def plot(path: Path, case: str, c: dict, budget: float) -> None:
    """Incumbent held-out cost against wall time and rollouts: median line, min-max band."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colors = {}
    for m in c["fixed_budget"]:
        mr = [r for r in c["runs"] if entry(r) == m]
        # One colour per method; a warm pass dashed, without its band.
        color = colors.setdefault(mr[0]["method"], f"C{len(colors)}")
        warm = mr[0].get("cache") == "warm"
        for ax, axis, end in ((axes[0], "t", max(r["wall_s"] for r in mr)),
                              (axes[1], "rollouts", max(r["rollouts"] for r in mr))):
            grid = np.linspace(0, end, 200)
            v = np.array([[incumbent_at(r, x, axis=axis) for x in grid] for r in mr])
            ax.plot(grid, np.median(v, axis=0), label=m, color=color, ls="--" if warm else "-")
            if not warm:
                ax.fill_between(grid, v.min(axis=0), v.max(axis=0), alpha=0.2, color=color)
    for ax, label in zip(axes, ("whole-process time [s] (setup, compiles, held-out evaluations)",
                                "closed-loop rollouts")):
        ax.set_xlabel(label)
        ax.set_ylabel("incumbent held-out cost")
        ax.axhline(c["best_heldout_cost"] * 1.02, color="k", lw=0.7, ls="--")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[1].set_xscale("symlog", linthresh=100)
    axes[1].set_xlim(left=0)        # no negative rollouts on the symmetric log axis
    axes[0].legend()
    fig.suptitle(f"tuner race, {case}: median and range over seeds (dashed: best found + 2 %)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
