"""Tables, targets and figures of the rig study (``python -m experiments.rig``); no physics here.

Columns, per case, controller and encoder setting, over the test set (failed
runs -- diverged or out of the pitch range -- are counted and left out of the
rest):

* ``ISE`` -- mean of the online :attr:`heli_jax.Metrics.ise` over the horizon [rad^2 s];
* ``ISE 0-2 s / bound`` -- mean ISE over the transient window (trapezoidal on
  the saved steps) over the mean lower bound of :mod:`experiments.rig.bound`;
* ``RMS e`` -- RMS tracking error per channel from 2 s on, pooled over the
  samples (the root of the mean square) [mrad], beside the quantisation
  floor ``step / sqrt(12)`` of the encoders;
* ``settle`` -- mean settling time into an absolute 0.02 rad band, worse
  channel, over the samples that settle (their share in brackets) [s];
* ``ss`` -- steady-state error: mean ``|e|`` over the last 2 s, worse channel,
  mean over the samples [mrad] and in encoder counts (each channel's error
  over its step; the worse one);
* ``RMS V``, ``peak V`` -- RMS and peak *delivered* ``|V|`` per channel (pitch /
  yaw; RMS pooled, peak the largest) [V]; ``RMS |V|`` -- the project's one
  RMS voltage (:func:`heli_jax.evaluation.metrics.rms_voltage`, both channels), the
  figure the targets compare;
* ``sat`` -- fraction of the horizon with some channel's command beyond its limit;
* ``chatter``, ``RMS dV/dt``, ``power > 10 Hz`` -- the chattering family per
  channel from 2 s on (:func:`heli_jax.evaluation.metrics.chattering_family`, on every
  step: the held voltages at the loop's period): total variation per second
  and RMS dV/dt [V/s] (pooled), and the share of the voltage's power above
  :data:`heli_jax.evaluation.metrics.HIGH_BAND_HZ`;
* ``fail`` -- failed runs (:attr:`heli_jax.Trajectory.failed`).
"""
from __future__ import annotations

from pathlib import Path


from heli_jax.evaluation.metrics import HIGH_BAND_HZ

LABELS = {"paper": "paper gains (TSC + NSO)", "tuned": "tuned gains (TSC + NSO)",
          "lqr_i": "lab LQR+I"}
ENC = {"encoders_on": "on", "encoders_off": "off"}
TABLE_FIELDS = ["case", "controller", "encoders", "n", "failed", "ise", "ise_transient",
                "bound", "bound_ratio", "rms_error_theta", "rms_error_alpha",
                "quant_floor_theta", "quant_floor_alpha", "settling_time", "settled_fraction",
                "ss_error_max", "ss_counts_max", "v_rms_p", "v_rms_y", "rms_voltage", "v_peak_p",
                "v_peak_y", "sat_fraction", "chattering_p", "chattering_y", "slew_rms_p",
                "slew_rms_y", "high_band_share_p", "high_band_share_y"]
MC_FIELDS = ["case", "controller", "n", "param_uncertainty", "failed", "ise_mean", "ise_median",
             "ise_p95", "ise_worst", "ss_error_mean", "ss_error_p95", "rms_voltage", "wall_s",
             "first_chunk_s"]


def table_rows(res: dict) -> list[dict]:
    """One flat row per case, controller and encoder setting (``table.csv``)."""
    rows = []
    for case, c in res["cases"].items():
        for name, by_enc in c["controllers"].items():
            for enc, s in by_enc.items():
                rows.append(dict(
                    case=case, controller=name, encoders=ENC[enc], n=s["n"], failed=s["failed"],
                    ise=s["ise"], ise_transient=s["ise_transient"], bound=c["bound"]["mean"],
                    bound_ratio=s.get("bound_ratio"), rms_error_theta=s["rms_error"][0],
                    rms_error_alpha=s["rms_error"][1],
                    quant_floor_theta=s["quantisation_floor"][0],
                    quant_floor_alpha=s["quantisation_floor"][1],
                    settling_time=s["settling_time"], settled_fraction=s["settled_fraction"],
                    ss_error_max=s["ss_error_max"], ss_counts_max=s.get("ss_counts_max"),
                    v_rms_p=s["v_rms"][0], v_rms_y=s["v_rms"][1], rms_voltage=s["rms_voltage"],
                    v_peak_p=s["v_peak"][0], v_peak_y=s["v_peak"][1],
                    sat_fraction=s["sat_fraction"], chattering_p=_at(s["chattering"], 0),
                    chattering_y=_at(s["chattering"], 1),
                    **{f"{k}_{ch}": _at(s.get(k), j)
                       for k in ("slew_rms", "high_band_share")
                       for j, ch in enumerate("py")}))
    return rows


def _at(v, i):
    """``v[i]``, or None where ``v`` is (every run failed: no value per channel)."""
    return None if v is None else v[i]


def _met(v, target: float):
    """``v >= target``, or None where the ratio is undefined."""
    return None if v is None else v >= target


def _get(res, case, name, enc="encoders_on"):
    return res["cases"].get(case, {}).get("controllers", {}).get(name, {}).get(enc)


def targets(res: dict) -> dict:
    """The issue's targets on ``rig-tracking`` with encoders, from the computed summaries.

    A ratio over a set where a run of either controller failed is None, and so
    is whether its target is met (:func:`tuning.reporting.ratio`).
    """
    from tuning.reporting import ratio
    out: dict = {}
    for case in res["cases"]:
        tuned, paper, lab = (_get(res, case, n) for n in ("tuned", "paper", "lqr_i"))
        t: dict = {}
        if tuned is None:
            t["note"] = "no tuned gains: the targets that compare them are not evaluated"
        else:
            if lab is not None:
                t["ise_lqr_i_over_tuned"] = ratio(lab["ise"], tuned["ise"], lab, tuned)
                t["ise_met_2x"] = _met(t["ise_lqr_i_over_tuned"], 2.0)
                t["ise_met_3x"] = _met(t["ise_lqr_i_over_tuned"], 3.0)
                t["rms_voltage_tuned_vs_lqr_i"] = [tuned["rms_voltage"], lab["rms_voltage"]]
                t["no_more_voltage_than_lqr_i"] = _met(
                    ratio(lab["rms_voltage"], tuned["rms_voltage"], lab, tuned), 1.0)
            if paper is not None:
                t["rms_error_paper_over_tuned"] = ratio(paper["rms_error_total"],
                                                        tuned["rms_error_total"], paper, tuned)
                t["rms_error_met_1_5x"] = _met(t["rms_error_paper_over_tuned"], 1.5)
                t["rms_error_met_2x"] = _met(t["rms_error_paper_over_tuned"], 2.0)
                t["rms_voltage_tuned_vs_paper"] = [tuned["rms_voltage"], paper["rms_voltage"]]
                t["no_more_voltage_than_paper"] = _met(
                    ratio(paper["rms_voltage"], tuned["rms_voltage"], paper, tuned), 1.0)
            if paper is not None and not (tuned["failed"] or paper["failed"]):
                from tuning import dominance as dm
                f, j = dm.worst_ratio(dm.numbers_of_summaries({"nominal": tuned}),
                                      dm.numbers_of_summaries({"nominal": paper}))
                t["dominance_f"], t["dominance_binding"] = f, dm.NAMES[j]
                t["dominates_paper"] = f <= 1.0
            if "ss_counts_max" in tuned:
                t["ss_counts_tuned_mean_worst"] = [tuned["ss_counts_max"],
                                                   tuned["ss_counts_worst"]]
                t["ss_within_2_counts"] = (None if tuned["ss_counts_worst"] is None
                                           else tuned["ss_counts_worst"] <= 2.0)
        out[case] = t
    return out


def _f(v, fmt="{:.3g}", scale=1.0):
    from tuning.reporting import fmt as show
    return show(v, fmt, scale)


def _pair(v, fmt="{:.3g}", scale=1.0):
    from tuning.reporting import fmt_all
    return fmt_all(v, fmt, scale, sep=" / ")


def _verdict(met) -> str:
    return "undefined (failed runs)" if met is None else ("met" if met else "not met")


def case_table(res: dict, case: str) -> str:
    """The markdown table of one case."""
    c = res["cases"][case]
    w = f"{c['bound']['window_s']:g}"
    head = (f"| controller | enc | ISE [rad²s] | ISE 0–{w} s / bound | RMS e θ / α from {w} s "
            "[mrad] "
            "(floor) | settle [s] | ss [mrad] / [counts] | RMS V p / y [V] | RMS \\|V\\| [V] | "
            f"peak V p / y [V] | sat | chatter p / y [V/s] | RMS dV/dt p / y [V/s] | "
            f"power > {HIGH_BAND_HZ:g} Hz p / y | fail |")
    lines = [head, "|" + "---|" * 15]
    for name, by_enc in c["controllers"].items():
        for enc, s in by_enc.items():
            floor = (f" ({_pair(s['quantisation_floor'], '{:.2f}', 1e3)})"
                     if ENC[enc] == "on" else "")
            ss = _f(s["ss_error_max"], "{:.2f}", 1e3)
            if "ss_counts_max" in s:
                ss += f" / {_f(s['ss_counts_max'], '{:.2f}')}"
            settle = f"{_f(s['settling_time'], '{:.2f}')} ({s['settled_fraction']:.0%})"
            lines.append(
                f"| {LABELS[name]} | {ENC[enc]} | {_f(s['ise'], '{:.4f}')} | "
                f"{_f(s.get('bound_ratio'), '{:.2f}')} | "
                f"{_pair(s['rms_error'], '{:.2f}', 1e3)}{floor} | {settle} | {ss} | "
                f"{_pair(s['v_rms'], '{:.2f}')} | {_f(s['rms_voltage'], '{:.2f}')} | "
                f"{_pair(s['v_peak'], '{:.1f}')} | {_f(s['sat_fraction'], '{:.1%}')} | "
                f"{_pair(s['chattering'], '{:.3g}')} | {_pair(s.get('slew_rms'), '{:.3g}')} | "
                f"{_pair(s.get('high_band_share'), '{:.2%}')} | {s['failed']}/{s['n']} |")
    return "\n".join(lines)


def voltage_split(res: dict, case: str) -> list[str]:
    """The paragraph on where each controller's voltage goes: the window and after it.

    Next to it, the voltage exact tracking takes after the window, and what the
    LQR+I's RMS |V| leaves of it for the start (both channels, as ``RMS |V|``).
    """
    c = res["cases"][case]
    tv = c["bound"].get("tracking_voltage")
    if tv is None:
        return []
    w, t_f = c["bound"]["window_s"], res["settings"]["t_final"]
    L = [f"Voltage: exact, disturbance-free tracking of the reference over [{w:g}, {t_f:g}] s "
         f"takes RMS V p / y = {tv['v_rms'][0]:.2f} / {tv['v_rms'][1]:.2f} V, "
         f"{tv['energy']:.0f} V²s of ∫V_p² + V_y² dt (`experiments/rig/bound.py`). Delivered, "
         f"over [0, {w:g}] s / [{w:g}, {t_f:g}] s (encoders on, mean over the test set):"]
    parts = []
    for name, label in (("paper", "paper gains"), ("tuned", "tuned gains"), ("lqr_i", "LQR+I")):
        s = _get(res, case, name)
        if s is not None and "energy_transient" in s and s.get("rms_voltage") is not None:
            per_ch = ""
            if s.get("energy_transient_channels") is not None:
                (tp_, ty), (ap, ay) = s["energy_transient_channels"], s["energy_after_channels"]
                per_ch = f"; p {tp_:.0f} / {ap:.0f}, y {ty:.0f} / {ay:.0f} V²s"
            parts.append(f"{label} {s['energy_transient']:.0f} / {s['energy_after']:.0f} V²s "
                         f"(V p / y from {w:g} s: {s['v_rms_after'][0]:.2f} / "
                         f"{s['v_rms_after'][1]:.2f} V{per_ch})")
    lab = _get(res, case, "lqr_i")
    L[0] += " " + "; ".join(parts) + "."
    if lab is not None and "energy_transient" in lab and lab.get("rms_voltage") is not None:
        total = lab["energy_transient"] + lab["energy_after"]
        L[0] += (f" At the LQR+I's RMS |V| ({lab['rms_voltage']:.2f} V, {total:.0f} V²s), a "
                 f"controller that tracks exactly from {w:g} s has at most "
                 f"{total - tv['energy']:.0f} V²s for the start from the stop, against the "
                 f"LQR+I's own {lab['energy_transient']:.0f}.")
    win = [(label, _get(res, case, name)) for name, label in
           (("paper", "paper gains"), ("tuned", "tuned gains"), ("lqr_i", "LQR+I"))]
    win = [(label, s["rms_voltage_budget_window"]) for label, s in win
           if s is not None and s.get("rms_voltage_budget_window") is not None]
    if win:
        L[0] += (" RMS |V| over the tuner's training window [0, 3] s (what `--v-budget` "
                 "compares with): " + ", ".join(f"{a} {v:.2f} V" for a, v in win) + ".")
    return L + [""]


def report(res: dict) -> str:
    """``report.md``: settings, one table per case, the bound, the targets, the Monte Carlo."""
    st = res["settings"]
    rig = st["rig"]
    L = [f"# Rig study: {rig['name']}", "",
         f"Generated by `{st['command']}` (seed {st['seed']}, {st['n_test']} test samples per "
         f"case, horizon {st['t_final']:g} s, dt {st['dt'] * 1e3:g} ms; "
         f"{st['simulate_s']:.0f} s of simulation, {st['total_s']:.0f} s in all).", "",
         f"Rig: {rig['source']}. Limits ±{rig['v_max'][0]:g} V (pitch), ±{rig['v_max'][1]:g} V "
         f"(yaw); encoders {rig['encoder_counts']} counts/rev; pitch range {rig['pitch_range']} "
         f"rad; loop {rig['control_rate']} Hz. Volt convention: {rig['units']}.", ""]
    for n in st["notes"]:
        L += [f"*Note:* {n}.", ""]
    L += ["Column definitions: `experiments/rig/report.py`. The encoders-off rows read exact "
          "angles in the same sampled loop. Failed runs (diverged or outside the pitch range) "
          "are counted and left out of the other columns.", ""]
    for case, c in res["cases"].items():
        b = c["bound"]
        L += [f"## {case}: {c['title']}", "", case_table(res, case), "",
              f"ISE lower bound over [0, {b['window_s']:g}] s (mean over the test set): "
              f"**{b['mean']:.4f}** rad²s (pitch {b['mean_per_channel'][0]:.4f}, yaw "
              f"{b['mean_per_channel'][1]:.4f}), with |θ̇| ≤ {b['W']:.2f} and "
              f"|α̇| ≤ {b['Omega']:.2f} rad/s (the largest over every run above, +1 %). "
              "Derivation: `experiments/rig/bound.py`.", ""]
        holds = all(s.get("bound_holds", True) for by in c["controllers"].values()
                    for s in by.values())
        L += [f"Every non-failed run's transient ISE is above its sample's bound: "
              f"{'yes' if holds else 'NO'}.", ""]
        L += voltage_split(res, case)
    L += ["## Targets (encoders on)", ""]
    for case, t in res["targets"].items():
        L += [f"**{case}**", ""]
        if "note" in t:
            L += [f"- {t['note']}", ""]
            continue
        if "ise_lqr_i_over_tuned" in t:
            L.append(f"- ISE of LQR+I over the tuned gains' ISE: "
                     f"{_f(t['ise_lqr_i_over_tuned'], '{:.2f}')}× "
                     f"(target ≥ 2×: {_verdict(t['ise_met_2x'])}; goal 3×: "
                     f"{_verdict(t['ise_met_3x'])}); at no more RMS |V|: "
                     f"{_verdict(t['no_more_voltage_than_lqr_i'])} (tuned "
                     f"{_f(t['rms_voltage_tuned_vs_lqr_i'][0], '{:.2f}')} V, LQR+I "
                     f"{_f(t['rms_voltage_tuned_vs_lqr_i'][1], '{:.2f}')} V).")
        if "rms_error_paper_over_tuned" in t:
            L.append(f"- RMS error from 2 s, paper's over tuned: "
                     f"{_f(t['rms_error_paper_over_tuned'], '{:.2f}')}× (target ≥ 1.5×: "
                     f"{_verdict(t['rms_error_met_1_5x'])}; goal 2×: "
                     f"{_verdict(t['rms_error_met_2x'])}); at no more RMS |V|: "
                     f"{_verdict(t['no_more_voltage_than_paper'])} (tuned "
                     f"{_f(t['rms_voltage_tuned_vs_paper'][0], '{:.2f}')} V, paper "
                     f"{_f(t['rms_voltage_tuned_vs_paper'][1], '{:.2f}')} V).")
        if "dominance_f" in t:
            L.append(f"- Dominance over the paper gains (ISE, chattering per channel and RMS |V| "
                     f"no higher, RMS error from 2 s 1.5× below per channel): worst ratio f = "
                     f"{t['dominance_f']:.4f}, binding: {t['dominance_binding']} "
                     f"({'met' if t['dominates_paper'] else 'not met'}; `tuning.dominance`).")
        if "ss_counts_tuned_mean_worst" in t:
            m, w = t["ss_counts_tuned_mean_worst"]
            L.append(f"- Tuned steady-state error, worse channel: {_f(m, '{:.2f}')} counts on "
                     f"average, {_f(w, '{:.2f}')} in the worst sample (target ≤ 2: "
                     f"{_verdict(t['ss_within_2_counts'])}).")
        L.append("- The test-set cost of the tuned against the paper's gains is the tuner's "
                 "number (its `table.md` beside `gains.json`).")
        L.append("")
    if res["monte_carlo"]:
        L += [f"## Monte Carlo: ±{res['monte_carlo'][0]['param_uncertainty']:g} % on every rig "
              "parameter but g (controllers on the nominal model, encoders on)", "",
              "| case | controller | N | fail | ISE mean | median | P95 | worst | ss mean [mrad] "
              "| ss P95 [mrad] | RMS \\|V\\| [V] | wall [s] |", "|" + "---|" * 12]
        for r in res["monte_carlo"]:
            L.append(f"| {r['case']} | {LABELS[r['controller']]} | {r['n']} | {r['failed']} | "
                     f"{_f(r['ise_mean'], '{:.4f}')} | {_f(r['ise_median'], '{:.4f}')} | "
                     f"{_f(r['ise_p95'], '{:.4f}')} | {_f(r['ise_worst'], '{:.4f}')} | "
                     f"{_f(r['ss_error_mean'], '{:.2f}', 1e3)} | "
                     f"{_f(r['ss_error_p95'], '{:.2f}', 1e3)} | {_f(r['rms_voltage'], '{:.2f}')} | "
                     f"{r['wall_s']:.1f} |")
        L += ["", "Wall times are the engine's chunk loop on this machine (one device), "
              "compile included: the engine compiles each study's first chunk "
              "(`first_chunk_s` in `results.json`).", ""]
    if st.get("figures"):
        L += ["## Figures", ""] + [f"![{f}]({f})" for f in st["figures"]] + [""]
    return "\n".join(L)


COLORS = {"paper": "C0", "tuned": "C2", "lqr_i": "C1"}


def plots(out: Path, trajs: dict, rig, dpi: int = 110) -> list[str]:
    """``trajectories_<case>.png``: sample 0 (encoders on), angles and delivered voltages."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    files = []
    for case, by_name in trajs.items():
        if not by_name:
            continue
        fig, ax = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
        ref = next(iter(by_name.values()))
        t = ref.t[0]
        for j, (sym, lim) in enumerate(((r"\theta", rig.v_max[0]), (r"\alpha", rig.v_max[1]))):
            a = ax[0, j]
            a.plot(t, ref.ref[0, :, j], "k--", lw=1, label="reference")
            for name, tr in by_name.items():
                a.plot(t, tr.x[0, :, 2 * j], color=COLORS[name], lw=1.2, label=LABELS[name])
                ax[1, j].plot(t, tr.V[0, :, j], color=COLORS[name], lw=0.8)
            if j == 0 and rig.pitch_range is not None:
                for v in rig.pitch_range:
                    a.axhline(v, color="0.5", lw=0.8, ls=":")
            a.set_ylabel(f"${sym}$ [rad]")
            a.grid(alpha=0.3)
            v = ax[1, j]
            for s in (-1, 1):
                v.axhline(s * lim, color="r", lw=0.8, ls=":")
            v.set_ylabel(f"delivered $V_{'p' if j == 0 else 'y'}$ [V]")
            v.set_xlabel("t [s]")
            v.grid(alpha=0.3)
        ax[0, 0].legend(fontsize=8, loc="lower right")
        fig.suptitle(f"{rig.name}, {case}: test sample 0, encoders on "
                     f"(dotted: pitch range, voltage limits)")
        name = f"trajectories_{case}.png"
        save_figure(fig, out / name, dpi=dpi)
        plt.close(fig)
        files.append(name)
    return files
