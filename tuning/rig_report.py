"""The rig run's side-by-side report: paper gains, tuned gains and the lab's LQR+I, held-out and test.

:func:`compare_rig` adds the ratios the rig targets are stated in to a
``summary.json`` comparison; :func:`write_table` writes them as ``table.md``
and :func:`print_table` prints the same table. Every figure comes from
:func:`tuning.problem.summarize` (the metrics of :mod:`heli_jax.evaluation.metrics`), so
the three controllers are measured on the same samples, in the same loop,
by the same code.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from heli_jax.cli.io import atomic_write_bytes
from heli_jax.evaluation.metrics import HIGH_BAND_HZ

from .reporting import failed_note, fmt, fmt_all, ratio, ratios

CONTROLLERS = (("paper", "paper gains"), ("tuned", "tuned gains"), ("lqr_i", "LQR+I (lab)"))
SETS = (("heldout", "held-out"), ("test", "test"))


def compare_rig(paper: dict, tuned: dict, lab: dict) -> dict:
    """The rig's entries of one set's comparison: the LQR+I and the ratios of the targets.

    ``*_reduction`` is the other controller's value over the tuned gains' (above
    1: the tuned gains are better); ``*_ratio`` is the tuned gains' over the other's
    (at most 1: no more voltage). A ratio over a set where a run of either
    controller failed, or of an undefined metric, is None
    (:func:`tuning.reporting.ratio`).
    """
    pt, lt = (paper, tuned), (lab, tuned)
    return {
        "lqr_i": lab,
        "ise_reduction_vs_lqr_i": ratio(lab["ise_whole"], tuned["ise_whole"], *lt),
        "ise_whole_reduction": ratio(paper["ise_whole"], tuned["ise_whole"], *pt),
        "rms_voltage_ratio_vs_lqr_i": ratio(tuned["rms_voltage"], lab["rms_voltage"], *lt),
        "rms_voltage_channels_ratio_vs_lqr_i": ratios(tuned["rms_voltage_channels"],
                                                      lab["rms_voltage_channels"], *lt),
        "rms_voltage_channels_ratio": ratios(tuned["rms_voltage_channels"],
                                             paper["rms_voltage_channels"], *pt),
        "rms_error_2s_reduction": ratios(paper["rms_error_2s"], tuned["rms_error_2s"], *pt),
        "rms_error_2s_reduction_vs_lqr_i": ratios(lab["rms_error_2s"], tuned["rms_error_2s"],
                                                  *lt),
    }


def loop_settings(problem: Any) -> dict:
    """The loop every controller ran in (the evaluation config), as plain values."""
    cfg = problem.eval_config
    return {"dt": cfg.dt, "control": cfg.control, "control_period": cfg.control_period,
            "v_limits": cfg.v_limits, "encoder_step": cfg.encoder_step,
            "pitch_range": cfg.pitch_range, "eval_horizon": cfg.t_final,
            "train_horizon": problem.train_config.t_final,
            "cost_metric_start": problem.metric_start}


def _rows(s: dict) -> list[tuple[str, Any]]:
    """``(label, value of one controller's summary -> str)`` for every row of the table."""
    ms = lambda v: fmt(v, "{:.3g}", 1e3)                        # rad -> mrad
    pct = lambda v: fmt(v, "{:.3g}", 100.0)
    ch = lambda key, j, f=fmt: (lambda d: f(d[key][j]))
    counts = lambda d: ("n/a" if d["ss_error_counts"] is None else     # no encoders
                        f"{fmt(d['ss_error_counts'], '{:.2f}')} "
                        f"({fmt(d['ss_error_counts_worst'], '{:.2f}')})")
    return [
        (f"cost ({s.get('start', 'paper gains')} = 1 + ρ + sat.)",
         lambda d: fmt(d["cost"], "{:.4g}")),
        ("ISE, whole horizon [rad² s]", lambda d: fmt(d["ise_whole"], "{:.4g}")),
        ("ISE from the cost's start [rad² s]", lambda d: fmt(d["ise"], "{:.4g}")),
        ("RMS error from 2 s, θ [mrad]", ch("rms_error_2s", 0, ms)),
        ("RMS error from 2 s, α [mrad]", ch("rms_error_2s", 1, ms)),
        ("steady-state error, worst channel [counts] mean (worst)", counts),
        ("RMS delivered V_p [V]", ch("rms_voltage_channels", 0)),
        ("RMS delivered V_y [V]", ch("rms_voltage_channels", 1)),
        ("RMS delivered V_p from 2 s [V]", ch("rms_voltage_channels_2s", 0)),
        ("RMS delivered V_y from 2 s [V]", ch("rms_voltage_channels_2s", 1)),
        ("peak delivered V_p [V]", ch("peak_voltage_channels", 0)),
        ("peak delivered V_y [V]", ch("peak_voltage_channels", 1)),
        ("chattering from 2 s (total variation), V_p [V/s]", ch("chattering", 0)),
        ("chattering from 2 s (total variation), V_y [V/s]", ch("chattering", 1)),
        ("RMS dV_p/dt from 2 s [V/s]", ch("slew_rms", 0)),
        ("RMS dV_y/dt from 2 s [V/s]", ch("slew_rms", 1)),
        (f"V_p power above {HIGH_BAND_HZ:g} Hz from 2 s [%]", ch("high_band_share", 0, pct)),
        (f"V_y power above {HIGH_BAND_HZ:g} Hz from 2 s [%]", ch("high_band_share", 1, pct)),
        ("time saturated [%]", lambda d: fmt(d["sat_fraction"], "{:.2f}", 100.0)),
        ("failures (diverged or left the pitch range)", lambda d: str(d["failures"])),
    ]


def table_lines(s: dict) -> list[str]:
    """The markdown table of a rig run's ``summary.json`` ``s``, and the target lines."""
    head = ["| metric |"] + [f" {sl} {cl} |" for sk, sl in SETS for _, cl in _controllers(s)]
    lines = ["".join(head), "|---|" + "---:|" * (len(SETS) * len(CONTROLLERS))]
    for label, fmt in _rows(s):
        cells = [fmt(s[sk][ck]) for sk, _ in SETS for ck, _ in CONTROLLERS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    floor = s.get("quantisation_floor")
    t = s["test"]
    lines += [
        "",
        f"Rig {s['rig']['name']}, case {s['case']}; loop: {_loop_phrase(s['loop'])}.",
        "Quantisation floor (step/√12): " + (
            "none (no encoders)" if floor is None else
            f"θ {1e3 * floor[0]:.3g} mrad, α {1e3 * floor[1]:.3g} mrad") + ".",
        _test_line(t, s.get("start", "paper gains")),
    ]
    if "at_bounds" in s:                         # a run's summary (the notes need its cost)
        from .constraints import constraint_notes
        lines += constraint_notes(s)
    if s.get("polish"):
        lines.append(polish_line(s["polish"]))
    return lines


def polish_line(p: dict) -> str:
    """The dominance polish's verdict (:func:`tuning.dominance.polish_stage`) in one line."""
    if not p.get("f_test"):
        return "dominance polish: not run"
    names = p["numbers"]["names"]
    ratio = [t / q for t, q in zip(p["numbers"]["tuned_test"], p["numbers"]["paper_test"])]
    parts = ", ".join(f"{n.split(': ')[1]} {r:.4f}" for n, r in zip(names, ratio))
    verdict = ("they dominate the paper gains" if p["dominates_test"]
               else f"they do not dominate the paper gains (binding: {p['binding_test']})")
    return (f"dominance over the paper gains (worst ratio f, errors x{p['factor']:g}; f <= 1 "
            f"meets every target): gradient steps f = {p['f_gradient']:.4f}; CMA-ES polish from "
            f"the {p['start']}, {p['generations']} generations of {p['popsize']} in "
            f"{p['wall_s']:.0f} s{' (interrupted)' if p['interrupted'] else ''}: "
            f"f = {p['f_search']:.4f} on its {p['samples']} samples, "
            f"{p['f_test']:.4f} on {p['test_samples']} others, so {verdict}"
            f"{'' if p['kept'] == 'polish' else '; the start is kept'}. "
            f"Ratios to the paper gains there: {parts}.")


def _controllers(s: dict) -> tuple:
    """:data:`CONTROLLERS` with the start's label of ``s`` (the paper gains by default)."""
    start = s.get("start", "paper gains")
    return tuple((k, start if k == "paper" else label) for k, label in CONTROLLERS)


def _test_line(t: dict, start: str = "paper gains") -> str:
    """The test set's comparison, or which runs failed where that leaves it undefined."""
    failed = failed_note(((label, t[key]) for key, label in
                          _controllers({"start": start})))
    if failed:
        return (f"Test set: {failed}; the ratios between the controllers are undefined "
                f"(cost {fmt(t['tuned']['cost'], '{:.4g}')} against the {start}' "
                f"{fmt(t['paper']['cost'], '{:.4g}')}, failed runs included).")
    return (f"Test set: ISE {fmt(t['ise_reduction_vs_lqr_i'], '{:.2f}')}x below LQR+I's at "
            f"{_pair(t['rms_voltage_channels_ratio_vs_lqr_i'])}x its RMS voltage per channel; "
            f"RMS error from 2 s {_pair(t['rms_error_2s_reduction'])}x below the {start}' "
            f"at {_pair(t['rms_voltage_channels_ratio'])}x their RMS voltage per channel; "
            f"cost {fmt(t['tuned']['cost'], '{:.4g}')} against the {start}' "
            f"{fmt(t['paper']['cost'], '{:.4g}')}.")


def _pair(v: list) -> str:
    return "(" + fmt_all(v, "{:.2f}") + ")"


def _loop_phrase(loop: dict) -> str:
    parts = [f"dt {loop['dt']:g} s", f"{loop['control']} control every "
             f"{loop['control_period']:g} s"]
    if loop["v_limits"] is not None:
        parts.append("limits ±{:g}/±{:g} V".format(*loop["v_limits"]))
    if loop["encoder_step"] is not None:
        parts.append("encoders {:.3g}/{:.3g} mrad".format(*(1e3 * v for v in loop["encoder_step"])))
    if loop["pitch_range"] is not None:
        parts.append("pitch range [{:g}, {:g}] rad".format(*loop["pitch_range"]))
    parts.append(f"{loop['eval_horizon']:g} s evaluation, training on {loop['train_horizon']:g} s "
                 f"with the cost's ISE from {loop['cost_metric_start']:g} s")
    return ", ".join(parts)


def write_table(path: Path, s: dict) -> None:
    """``table.md``: the side-by-side table of a rig run (atomically written)."""
    start = s.get("start", "paper gains")
    text = "\n".join([f"# {s['case']} on {s['rig']['name']}: {start}, tuned gains, LQR+I",
                      ""] + table_lines(s)) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def print_table(s: dict, out: Path) -> None:
    """The table on the terminal, after the run's one-line header."""
    p = s.get("polish") or {}
    polished = (f" and {p['generations']} polish generations" if p.get("generations")
                else "")
    print(f"\n{s['case']} on {s['rig']['name']}: {s['iterations_done']} iterations"
          f"{polished} in {s['wall_time_s']:.0f} s (gradient steps' best at "
          f"{s['best_iteration']})")
    for line in table_lines(s):
        print(line)
    print(f"results written to {out}/")
