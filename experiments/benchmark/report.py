"""The benchmark's results: host description, the targets, markdown tables, the JSON file.

Every results file records the jax and jaxlib versions and the CPU model
(:func:`host_info`), so that numbers from different runs can be told apart.
"""
from __future__ import annotations

import os
import platform
from importlib import metadata
from typing import Any

import numpy as np

from heli_jax.cli import io as hio
from heli_jax.cli.runtime import cpu_env

FORWARD_IMPLS = {
    "jax-vmap": "JAX jit(vmap(simulate))",
    "jax-batch_last": "JAX rollout, batch-last",
    "jax-batch_last_procs": "JAX rollout, batch-last, one process per core",
    "jax-batch_last_pool": "JAX rollout, batch-last, XLA's default thread pool",
    "jax-batch_last_v256": "JAX rollout, batch-last, XLA's default 256-bit vectors",
    "jax-sharded": "JAX rollout, batch-last, sharded",
    "numpy": "NumPy, vectorised",
}


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def host_info() -> dict:
    """The machine and the software the results come from (read without importing JAX)."""
    return dict(cpu=cpu_model(), cpu_count=os.cpu_count(), python=platform.python_version(),
                numpy=np.__version__, jax=_version("jax"), jaxlib=_version("jaxlib"),
                xla_cpu_threads_NPROC=os.environ.get("NPROC", "1"),
                worker_xla_flags=dict(os.environ, **cpu_env(os.environ)).get("XLA_FLAGS", ""))


def best_row(rows: list[dict], dtype: str, batch: int, impls: tuple[str, ...]) -> dict | None:
    """The fastest of ``rows`` with this dtype, batch and one of ``impls``."""
    cand = [r for r in rows if r["dtype"] == dtype and r["batch"] == batch and r["impl"] in impls]
    return max(cand, key=lambda r: r["steps_per_s"]) if cand else None


def targets(res: dict) -> dict:
    """The issue's targets, evaluated on the results (printed, never asserted)."""
    out: dict[str, Any] = {}
    # one process; the one-process-per-core row is reported on its own below
    jax_impls = ("jax-batch_last", "jax-batch_last_pool", "jax-batch_last_v256", "jax-sharded",
                 "jax-vmap")
    bmax = max((r["batch"] for r in res["forward"]), default=None)
    if bmax is not None and res["numpy"]:
        for dtype in sorted({r["dtype"] for r in res["forward"]}):
            j = best_row(res["forward"], dtype, bmax, jax_impls)
            n = best_row(res["numpy"], dtype, bmax, ("numpy",))
            if j and n:
                out[f"speedup_vs_numpy_{dtype}_batch{bmax}"] = dict(
                    value=j["steps_per_s"] / n["steps_per_s"], target=3.0, best=j["impl"])
                jp = best_row(res["forward"], dtype, bmax, ("jax-batch_last_procs",))
                if jp:
                    out[f"speedup_vs_numpy_{dtype}_batch{bmax}_all_cores"] = dict(
                        value=jp["steps_per_s"] / n["steps_per_s"], target=3.0,
                        best=f"{jp['impl']} ({jp['processes']} processes; NumPy on one)")
                jc = max((r for r in res["forward"] if r["dtype"] == dtype
                          and r["batch"] == bmax and "steps_per_cpu_s" in r),
                         key=lambda r: r["steps_per_cpu_s"], default=None)
                if jc and "steps_per_cpu_s" in n:
                    out[f"speedup_vs_numpy_{dtype}_batch{bmax}_per_cpu_s"] = dict(
                        value=jc["steps_per_cpu_s"] / n["steps_per_cpu_s"], target=3.0,
                        best=jc["impl"])
    if bmax is not None and res.get("scipy"):
        # SciPy runs one trajectory on one core: JAX on one thread of one core too
        one_core = ("jax-batch_last", "jax-vmap")
        j = best_row(res["forward"], "float64", bmax, one_core) or \
            best_row(res["forward"], "float32", bmax, one_core)
        if j:
            out["speedup_vs_scipy_per_trajectory"] = dict(
                value=j["steps_per_s"] / res["scipy"]["steps_per_s"], target=1000.0,
                jax=f"{j['impl']} {j['dtype']} batch {j['batch']}")
    for g in res["gradient"]:
        out[f"value_and_grad_over_forward_remat_{g['remat']}"
            + ("" if g["adjoint"] == "autodiff" else f"_{g['adjoint']}")] = dict(
                value=g["ratio"], target=3.0)
    grads = {(g["remat"], g["adjoint"]): g for g in res["gradient"]}
    if (True, "autodiff") in grads and (True, "recompute") in grads:
        # the hand-written adjoint must stay faster than JAX's one-line remat
        out["recompute_adjoint_speedup_over_jax_checkpoint"] = dict(
            value=(grads[True, "autodiff"]["value_and_grad_s"]
                   / grads[True, "recompute"]["value_and_grad_s"]), target=1.0)
    mem = [m for m in res["memory"] if m["remat"]]
    if len(mem) >= 2:
        a, b = sorted(mem, key=lambda m: m["n_steps"])[:: len(mem) - 1]
        growth = (b["run_delta_mb"] + 1.0) / (a["run_delta_mb"] + 1.0)
        out["remat_memory_growth_vs_horizon_growth"] = dict(
            value=growth, horizon_growth=b["n_steps"] / a["n_steps"],
            sublinear=growth < b["n_steps"] / a["n_steps"])
    if res.get("compile"):
        out["tuner_step_compile_s"] = dict(value=res["compile"]["tuner_step_compile_s"],
                                           target=15.0)
    for k, v in out.items():
        if "target" in v:
            better_low = k.startswith("value_and_grad") or k.endswith("compile_s")
            v["met"] = v["value"] <= v["target"] if better_low else v["value"] >= v["target"]
    return out


def _fusion_cell(f: dict | None) -> str:
    """``fwd / a + b + c``: the per-step loops' fusion counts (loops of 1-step bodies only)."""
    if not f:
        return "-"
    return (" + ".join(map(str, f["forward"][:1])) + " / "
            + " + ".join(map(str, f["value_and_grad"][:3])))


def _arith_cell(ratio: float | None, loops: dict | None) -> str:
    """``total (a + b + ...)``: value_and_grad's arithmetic per trajectory-step over the
    forward's, and that of each of its loops that does arithmetic (over 5 % of the forward's)."""
    if ratio is None:
        return "-"
    if not loops or not loops.get("forward"):
        return f"{ratio:.1f}"
    fwd = max(r["arith_ops"] for r in loops["forward"])
    parts = [r["arith_ops"] / fwd for r in loops["value_and_grad"] if r["arith_ops"] > 0.05 * fwd]
    return f"{ratio:.2f} (" + " + ".join(f"{v:.2f}" for v in parts) + ")"


def markdown(res: dict) -> str:
    """The results as markdown tables (forward throughput, then the rest)."""
    dev, host = res.get("device", {}), res["host"]
    lines = [f"Device: {dev.get('platform')} / {dev.get('device_kind')} "
             f"({host['cpu']}, {host['cpu_count']} cores); jax {host['jax']}, jaxlib "
             f"{host['jaxlib']}; load average {res['load_avg_start'][0]:.2f} at start, "
             f"{res['load_avg_end'][0]:.2f} at end{' (--quick)' if res['quick'] else ''}. "
             f"Workers' XLA_FLAGS: `{host['worker_xla_flags'] or '(none)'}`."]
    lines += _forward_lines(res)
    if res.get("scipy"):
        s = res["scipy"]
        lines += ["", f"SciPy solve_ivp (RK45, rtol {s['rtol']:g}, atol {s['atol']:g}), "
                  f"{s['n_traj']} trajectories of {s['t_final']:g} s: {s['per_traj_s']:.2f} s "
                  f"per trajectory ({s['nfev_per_traj']:.0f} RHS evaluations), "
                  f"{s['steps_per_s'] / 1e3:.2f} k equivalent steps/s."]
    lines += _gradient_lines(res)
    if res.get("compile"):
        c = res["compile"]
        lines += ["", f"Compile: simulate {c['simulate_compile_s']:.2f} s; tuner step "
                  f"(value_and_grad + adam, batch {c['tuner_batch']}, {c['n_steps']} steps) "
                  f"{c['tuner_step_compile_s']:.2f} s."]
    for p in res.get("profile", []):
        lines += _profile_lines(p)
    if res.get("targets"):
        lines += ["", "| target | value | goal | met |", "| --- | ---: | ---: | --- |"]
        for k, v in res["targets"].items():
            goal = v.get("target", v.get("horizon_growth"))
            met = v.get("met", v.get("sublinear"))
            lines.append(f"| {k} | {v['value']:.2f} | {goal:g} | {met} |")
    return "\n".join(lines)


def _forward_lines(res: dict) -> list[str]:
    """The forward-throughput tables, per second of wall time and of process CPU time."""
    impls, names = list(FORWARD_IMPLS), FORWARD_IMPLS
    rows = res["forward"] + res["numpy"]
    batches = sorted({r["batch"] for r in rows})

    def table(key: str) -> list[str]:
        out = ["| implementation | dtype | " + " | ".join(f"B={b}" for b in batches) + " |",
               "| --- | --- | " + " | ".join("---:" for _ in batches) + " |"]
        for dtype in sorted({r["dtype"] for r in rows}):
            for impl in impls:
                cells = []
                for b in batches:
                    r = [x for x in rows if x["impl"] == impl and x["dtype"] == dtype
                         and x["batch"] == b and key in x]
                    cells.append(f"{r[0][key] / 1e6:.3f}" if r else "-")
                if any(c != "-" for c in cells):
                    label = names[impl]
                    if impl == "jax-sharded":
                        devs = {x["devices"] for x in rows if x["impl"] == impl}
                        label += f" over {max(devs)} host devices"
                    if impl == "jax-batch_last_procs":
                        procs = {x["processes"] for x in rows if x["impl"] == impl}
                        label += f" ({max(procs)})"
                    out.append(f"| {label} | {dtype} | " + " | ".join(cells) + " |")
        return out

    if not rows:
        return []
    return (["", f"Forward throughput, million trajectory-steps/s (RK4, dt = "
             f"{res['plan']['dt']:g} s; JAX over {res['plan']['t_final']:g} s, NumPy over "
             f"{res['plan']['numpy_steps']} steps):", ""] + table("steps_per_s")
            + ["", "The same per second of process CPU time (all threads; less sensitive "
               "to other processes' load than wall time):", ""] + table("steps_per_cpu_s"))


def _gradient_lines(res: dict) -> list[str]:
    """The reverse-mode table, the forward-mode sentence and the reverse-mode memory table."""
    lines = []
    if res["gradient"]:
        lines += ["", "| gradient (float32) | batch | steps | forward [s] | value_and_grad [s] "
                  "| ratio | compiled arithmetic / fwd: vg (its step loops) "
                  "| fusions per step, fwd / vg loops "
                  "| compile fwd / vg [s] |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for g in res["gradient"]:
            ar = g["arith_ratio"]
            lines.append(f"| {g['label']} (remat={g['remat']}, adjoint={g['adjoint']}, "
                         f"save_every={g['save_every']}) | {g['batch']} | "
                         f"{g['n_steps']} | {g['forward_s']:.3f} | {g['value_and_grad_s']:.3f} | "
                         f"{g['ratio']:.2f} | " + _arith_cell(ar, g["loops"])
                         + " | " + _fusion_cell(g["loop_fusions"])
                         + f" | {g['forward_compile_s']:.1f} / "
                         f"{g['value_and_grad_compile_s']:.1f} |")
        lines.append(f"\nCost: {res['gradient'][0]['cost']}.")
    jf = res.get("jacfwd")
    if jf:
        lines.append(f"\nForward mode (the default tuner's derivatives): jax.jacfwd over "
                     f"{jf['tangents']} log-gains, batch {jf['batch']}, {jf['n_steps']} steps: "
                     f"{jf['jacfwd_s']:.3f} s against the forward pass's {jf['forward_s']:.3f} s, "
                     f"{jf['ratio']:.2f}x ({jf['ratio_per_tangent']:.2f}x per tangent); compile "
                     f"{jf['forward_compile_s']:.1f} / {jf['jacfwd_compile_s']:.1f} s.")
    if res["memory"]:
        lines += ["", "| reverse-mode memory (float32) | steps | batch | RSS before [MB] | "
                  "peak in value_and_grad [MB] | growth [MB] |",
                  "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for m in res["memory"]:
            lines.append(f"| remat={m['remat']}, save_every={m['save_every']} | {m['n_steps']} | "
                         f"{m['batch']} | {m['rss_before_mb']:.0f} | {m['run_peak_mb']:.0f} | "
                         f"{m['run_delta_mb']:.0f} |")
    return lines


def _profile_lines(p: dict) -> list[str]:
    """One op profile: its op counts against the one-core ceiling, its rates and time shares."""
    lines = ["", f"Profile ({p['dtype']}, batch {p['batch']}), per trajectory-step "
             "(4 RK4 stages) and the one-core ceiling at the microbenchmarked rates:", "",
             "| op count | exp+log+sin+cos | sin+cos | ceiling [M steps/s] | "
             "batch-last measured / ceiling |", "| --- | ---: | ---: | ---: | ---: |"]
    for label, key, c in (("as the equations need", "needed_", p["ops_per_traj_step_needed"]),
                          ("compiled, each op once", "static_", p["ops_per_traj_step_static"]),
                          ("compiled, stacked pieces re-evaluated", "", p["ops_per_traj_step"])):
        tr = sum(c.get(o, 0) for o in ("exponential", "log", "sine", "cosine"))
        sc = c.get("sine", 0) + c.get("cosine", 0)
        frac = p.get(f"fraction_of_{key}ceiling")
        lines.append(f"| {label} | {tr:.0f} | {sc:.0f} | "
                     f"{p[f'ceiling_{key}steps_per_s_one_core'] / 1e6:.2f} | "
                     + (f"{frac:.0%}" if frac is not None else "-") + " |")
    r = p["elementwise_rates_per_s"]
    lines.append("\nRates [G/s]: " + ", ".join(f"{k} {v / 1e9:.2f}" for k, v in r.items())
                 + ". Time shares of the needed ops: "
                 + ", ".join(f"{k} {v:.0%}" for k, v in sorted(
                     p["time_share_needed"].items(), key=lambda kv: -kv[1])[:5]) + ".")
    return lines


def write_results(res: dict, path: str) -> None:
    """Write ``res`` as strict JSON to ``path``, atomically (:func:`heli_jax.cli.io.write_json`)."""
    hio.write_json(path, res)
