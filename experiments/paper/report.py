"""The paper experiment's report, ``comparison.md``: tables and one sentence per claim, from metrics.json's numbers."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .setup import CASES, CONTROLLERS, LABELS, PSI_TOLS, TITLES, initial_error

__all__ = ["report", "claims", "theorem_sentences", "saturation_sentence"]


def _f(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "n/a"
    v = float(v)
    if math.isinf(v):
        return "never"
    if math.isnan(v):
        return "nan"
    return format(v, fmt)


def _span(values, fmt: str = ".2g") -> str:
    """``a–b`` for the range of ``values``, or ``a`` when both ends print the same."""
    lo, hi = _f(min(values), fmt), _f(max(values), fmt)
    return lo if lo == hi else f"{lo}–{hi}"


def _table(res: dict, case: str) -> str:
    c = res[case]["controllers"]
    n = res["settings"]["n_disturbances"]
    hdr = ("| controller | settling time [s] | steady-state error [rad] | ISE [rad² s] | "
           "observer convergence [s] | "
           "peak \\|V\\| [V] | RMS \\|V\\| [V] | chattering, sampled [V/s] | "
           "chattering, sampled, d = 0 [V/s] | chattering, continuous [V/s] | "
           f"ISE, {n} realisations: mean (max) | ss error, {n} realisations: max [rad] |\n"
           "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    rows = []
    for name in CONTROLLERS:
        m, zs, ds = (c[name]["realisation0"], c[name]["sampled"],
                     c[name]["disturbance_stats"])
        rows.append(
            f"| {LABELS[name]} | {_f(m['settling_time_max'])} | {_f(m['ss_error_max'])} | "
            f"{_f(m['ise_total'])} | {_f(m['observer_time_max'])} | "
            f"{_f(np.max(m['v_peak']), '.4g')} | "
            f"{_f(m['rms_voltage'], '.4g')} | "
            f"{_f(zs['realisation0']['chattering_total'], '.4g')} | "
            f"{_f(zs['zero_disturbance']['chattering_total'], '.4g')} | "
            f"{_f(m['chattering_total'], '.4g')} | "
            f"{_f(ds['ise_total']['mean'])} ({_f(ds['ise_total']['max'])}) | "
            f"{_f(ds['ss_error_max']['max'])} |")
    return hdr + "\n".join(rows) + "\n"


def _chatter_table(res: dict, case: str) -> str:
    """The chattering family per channel (:func:`heli_jax.evaluation.metrics.chattering_family`) of the
    sampled-data runs (realisation 0), every step saved: what a digital controller applies."""
    c = res[case]["controllers"]
    band = res["settings"].get("high_band_hz", 10.0)
    hdr = ("| controller | total variation V_p / V_y [V/s] | RMS dV/dt V_p / V_y [V/s] | "
           f"power above {band:g} Hz V_p / V_y [%] |\n|---|---|---|---|\n")
    pair = lambda v, fmt, k=1.0: " / ".join(_f(k * x, fmt) for x in np.ravel(v))
    rows = []
    for name in CONTROLLERS:
        m = c[name]["sampled"]["realisation0"]
        rows.append(f"| {LABELS[name]} | {pair(m['chattering'], '.4g')} | "
                    f"{pair(m.get('slew_rms', [np.nan] * 2), '.4g')} | "
                    f"{pair(m.get('high_band_share', [np.nan] * 2), '.3g', 100.0)} |")
    return hdr + "\n".join(rows) + "\n"


def _sat_table(res: dict) -> str:
    v = res["settings"]["v_max"]
    hdr = (f"| case | controller | settling time [s] | steady-state error [rad] | ISE [rad² s] |"
           f" commanded peak \\|V\\| [V] | time at ±{v:g} V [%] | diverged |\n"
           "|---|---|---|---|---|---|---|---|\n")
    rows = []
    for case in CASES:
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["saturation"]["realisation0"]
            rows.append(f"| {case} | {LABELS[name]} | {_f(m['settling_time_max'])} | "
                        f"{_f(m['ss_error_max'])} | {_f(m['ise_total'])} | "
                        f"{_f(m['v_cmd_peak'], '.4g')} | "
                        f"{_f(100 * m['saturated_fraction'], '.3g')} | {m['diverged']} |")
    return hdr + "\n".join(rows) + "\n"


def _unc_table(res: dict) -> str:
    n = res["settings"]["n_params"]
    hdr = (f"| case | controller | settled (of {n}) | settling time, max [s] | "
           "steady-state error, max [rad] | ISE, mean (max) [rad² s] |\n"
           "|---|---|---|---|---|---|\n")
    rows = []
    for case in CASES:
        for name in CONTROLLERS:
            u = res[case]["controllers"][name]["uncertainty_stats"]
            rows.append(f"| {case} | {LABELS[name]} | {u['n_settled']} | "
                        f"{_f(u['settling_time_max']['max'])} | {_f(u['ss_error_max']['max'])} |"
                        f" {_f(u['ise_total']['mean'])} ({_f(u['ise_total']['max'])}) |")
    return hdr + "\n".join(rows) + "\n"


def _theorem_table(res: dict) -> str:
    tols = PSI_TOLS
    hdr = ("| case | feedback | V(0) | bound eq. (14), derived β [s] | bound, printed β [s] | "
           + " | ".join(f"max\\|ψ\\| < {t:g} from [s]" for t in tols)
           + " | 2 % settling [s] | max \\|x − x̂\\| |\n|" + "---|" * (7 + len(tols)) + "\n")
    rows = []
    for case in CASES:
        th = res[case]["theorem1"]
        for label, txt in (("full_state", "full state (x̂(0) = x(0))"),
                           ("observer", "observer (x̂(0) = 0)")):
            r = th[label]
            rows.append(f"| {case} | {txt} | {_f(r['V0'])} | {_f(r['bound'])} | "
                        f"{_f(r['bound_paper_beta'])} | "
                        + " | ".join(_f(t) for t in r["t_psi_below"])
                        + f" | {_f(r['settling_time_2pct'])} | {_f(r['max_estimation_error'])} |")
    syn = ("| case | law (full state, d = 0) | "
           + " | ".join(f"max\\|ψ\\| < {t:g} from [s]" for t in tols)
           + " |\n|" + "---|" * (2 + len(tols)) + "\n")
    for case in CASES:
        for name in ("tsc", "synergetic"):
            syn += (f"| {case} | {LABELS[name]} | " + " | ".join(
                _f(t) for t in res[case]["controllers"][name]["psi_times_full_state"]) + " |\n")
    return hdr + "\n".join(rows) + "\n\n" + syn


def _crossover(pa: list, pb: list) -> str:
    """Where law a's times to max|psi| < tol overtake law b's, in words."""
    ahead = [ta < tb for ta, tb in zip(pa, pb)]
    if all(ahead):
        return "the TSC is ahead at every threshold"
    if not any(ahead):
        return "the synergetic law is ahead at every threshold"
    k = ahead.index(True)
    return (f"the synergetic law is ahead down to max|ψ| < {PSI_TOLS[k - 1]:g} and the TSC "
            f"only below {PSI_TOLS[k]:g}" if k > 0 and all(ahead[k:]) else
            "the lead changes between thresholds")


def claims(res: dict) -> list[str]:
    """One sentence (or a few) per claim of the paper, worded from the numbers."""
    return [claim(res) for claim in (_claim_convergence, _claim_no_chattering,
                                     _claim_robustness, _claim_bounded_smooth)]


def _claim_convergence(res: dict) -> str:
    """The claim: faster convergence than (conventional) synergetic control."""
    s = res["settings"]
    n = s["n_disturbances"]
    parts, faster_ts, lower_ise = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        a, b = c["tsc"]["disturbance_stats"], c["synergetic"]["disturbance_stats"]
        ta, tb = a["settling_time_max"]["mean"], b["settling_time_max"]["mean"]
        ia, ib = a["ise_total"]["mean"], b["ise_total"]["mean"]
        pa, pb = c["tsc"]["psi_times_full_state"], c["synergetic"]["psi_times_full_state"]
        faster_ts.append(ta < tb)
        lower_ise.append(ia < ib)
        parts.append(
            f"{case}: 2 % settling {_f(ta)} s (TSC) vs {_f(tb)} s (synergetic) and ISE "
            f"{_f(ia)} vs {_f(ib)} rad² s (means over {n} realisations); with full state and "
            f"d = 0, {_crossover(pa, pb)} (max|ψ| < {PSI_TOLS[-1]:g} from {_f(pa[-1])} s vs "
            f"{_f(pb[-1])} s)")
    if all(faster_ts) and all(lower_ise):
        verdict = "holds, on both settling time and ISE"
    elif all(faster_ts):
        verdict = ("holds only for the final approach: the TSC enters the 2 % band earlier, "
                   "but its ISE is " + ("higher in every case" if not any(lower_ise)
                                                 else "not lower in every case")
                   + ". The terminal law |ψ/T|^(15/17) is *slower* than the linear |ψ/T| "
                   "wherever |ψ| > T = 0.08, i.e. in the large-error part of the transient, "
                   "and faster only near the manifold")
    else:
        verdict = "does not hold on these numbers"
    return (f"**Faster convergence than synergetic control (same T = 0.08)**: {verdict}. "
               + "; ".join(parts) + ".")


def _claim_no_chattering(res: dict) -> str:
    """The claim: no chattering, unlike SMC (in the sampled-data runs: what a digital
    controller applies)."""
    s = res["settings"]
    parts, ratios, ratios0 = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        a, b = (c[k]["sampled"]["realisation0"]["chattering_total"] for k in ("tsc", "smc"))
        za, zb = (c[k]["sampled"]["zero_disturbance"]["chattering_total"] for k in ("tsc", "smc"))
        ca, cb = (c[k]["realisation0"]["chattering_total"] for k in ("tsc", "smc"))
        ratios.append(b / a)
        ratios0.append(zb / max(za, 1e-30))
        parts.append(f"{case}: {_f(a, '.3g')} V/s (TSC) vs {_f(b, '.3g')} V/s (SMC) with "
                     f"|d| ≤ {s['disturbance']['bound']:g} and {_f(za, '.2g')} vs "
                     f"{_f(zb, '.3g')} V/s with d = 0 (law sampled at 1 kHz); {_f(ca, '.3g')} "
                     f"vs {_f(cb, '.3g')} V/s with |d| ≤ {s['disturbance']['bound']:g} in "
                     "continuous time")
    lo = min(ratios + ratios0)
    verdict = ("holds" if lo > 3 else "holds only partly" if max(ratios + ratios0) > 3
               else "is not supported")
    za_max = max(res[c_]["controllers"]["tsc"]["sampled"]["zero_disturbance"][
        "chattering_total"] / res[c_]["controllers"]["tsc"]["sampled"]["realisation0"][
        "chattering_total"] for c_ in CASES)
    return (f"**No chattering, unlike SMC**: {verdict}: after t = {s['t_chatter']:g} s the "
               f"total variation of V per second of sign-SMC (same gain levels) is "
               f"{_span(ratios)}× the TSC's under the "
               f"disturbance and at least {_f(min(ratios0), '.2g')}× without it; "
               + "; ".join(parts) + "."
               + (" Without disturbance the TSC's index is at most "
                  f"{_f(100 * za_max, '.2g')} % of its value with it, so what remains under "
                  "disturbance is the response to the jumps of the piecewise-constant d (a new "
                  "value every 0.05 s), not switching." if za_max < 0.1 else "")
               + " In continuous time (the law re-evaluated at each RK4 stage) the saved V "
               "of the SMC understates its switching; the sampled-data numbers are the "
               "relevant ones.")


def _claim_robustness(res: dict) -> str:
    """The claim: robustness to bounded disturbances."""
    s = res["settings"]
    n = s["n_disturbances"]
    parts, all_settle, tsc_ratio, bests = [], True, [], set()
    for case in CASES:
        c = res[case]["controllers"]
        ss = {k: c[k]["disturbance_stats"]["ss_error_max"]["max"] for k in CONTROLLERS}
        ss0 = c["tsc"]["zero_disturbance"]["ss_error_max"]
        unc = {k: c[k]["uncertainty_stats"] for k in CONTROLLERS}
        all_settle &= bool(np.isfinite(c["tsc"]["disturbance_stats"]["settling_time_max"]["max"]))
        all_settle &= unc["tsc"]["n_settled"] == s["n_params"]
        best = min((k for k in CONTROLLERS if k != "tsc"), key=ss.get)
        bests.add(best)
        tsc_ratio.append(ss["tsc"] / ss[best])
        parts.append(
            f"{case}: worst steady-state error over {n} realisations {_f(ss['tsc'])} rad for "
            f"the TSC (d = 0: {_f(ss0)} rad) against "
            + ", ".join(f"{k} {_f(ss[k])}" for k in CONTROLLERS if k != "tsc")
            + f"; with ±{100 * s['param_spread']:g} % plant parameters "
            + ", ".join(f"{unc[k]['n_settled']}/{s['n_params']} {k}" for k in CONTROLLERS)
            + " runs settle, worst TSC steady-state error "
            f"{_f(unc['tsc']['ss_error_max']['max'])} rad")
    if all_settle:
        verdict = ("holds: every disturbed and every perturbed TSC run settles into the 2 % "
                   "band and stays there")
    else:
        verdict = "does not hold in every run: some TSC runs never settle into the 2 % band"
    if max(tsc_ratio) > 1:
        verdict += (", but it is not an advantage of the TSC: the best baseline ("
                    + ", ".join(sorted(bests)) + f") has {_span([1 / r for r in tsc_ratio])}× "
                    "its worst steady-state error")
    else:
        verdict += ", with a smaller worst steady-state error than every baseline"
    return (f"**Robustness to bounded disturbances**: {verdict}; " + "; ".join(parts) + ".")


def _claim_bounded_smooth(res: dict) -> str:
    """The claim: bounded and smooth control."""
    s = res["settings"]
    parts, over, vs_lqr = [], [], []
    for case in CASES:
        c = res[case]["controllers"]
        m, fs = c["tsc"]["realisation0"], c["tsc"]["full_state"]
        vs_lqr.append(c["tsc"]["sampled"]["realisation0"]["chattering_total"]
                      / c["lqr"]["sampled"]["realisation0"]["chattering_total"])
        over.append(float(np.max(m["v_peak"])) / s["v_max"])
        parts.append(
            f"{case}: peak |V| {_f(np.max(m['v_peak']), '.4g')} V with the observer, "
            f"{_f(np.max(fs['v_peak']), '.4g')} V with full state, RMS "
            f"{_f(m['rms_voltage'], '.3g')} V per channel over {s['t_final']:g} s")
    ch = [res[c_]["controllers"]["tsc"]["sampled"]["realisation0"]["chattering_total"]
          / res[c_]["controllers"]["smc"]["sampled"]["realisation0"]["chattering_total"]
          for c_ in CASES]
    verdict = ("bounded, yes" + (f", but the transient peaks at {_span(over)}× the "
                                 f"±{s['v_max']:g} V of a "
                                 "Quanser-class rig" if min(over) > 1 else "")
               + ("; smooth compared with SMC after the transient" if max(ch) < 1 / 3
                  else "; not clearly smoother than SMC")
               + (f", though {_span(vs_lqr)}× rougher than "
                  "the LQR's under the same disturbance" if min(vs_lqr) > 1 else ""))
    return (f"**Bounded and smooth control**: {verdict}; " + "; ".join(parts)
               + ". See the saturation study below for what these voltages mean on a rig.")


def theorem_sentences(res: dict) -> list[str]:
    out = []
    for case in CASES:
        th = res[case]["theorem1"]
        fs, ob = th["full_state"], th["observer"]
        t_fs, t_ob = fs["t_psi_below"][2], ob["t_psi_below"][2]
        out.append(
            f"{case}: with full state the bound {'holds' if t_fs <= fs['bound'] else 'fails'}"
            f" — max|ψ| < {PSI_TOLS[2]:g} from {_f(t_fs)} s against {_f(fs['bound'])} s "
            f"(derived β; {_f(fs['bound_paper_beta'])} s with the printed β, which "
            f"{'also holds' if t_fs <= fs['bound_paper_beta'] else 'fails'}); with the "
            f"observer, the bound evaluated at ψ(0) from x̂(0) = 0 is {_f(ob['bound'])} s and "
            f"the simulation reaches max|ψ| < {PSI_TOLS[2]:g} at {_f(t_ob)} s, so it "
            + ("holds" if t_ob <= ob["bound"] else "is exceeded: Theorem 1 assumes exact states"
               ", and the observer's transient is not covered by it") + ".")
    return out


def saturation_sentence(res: dict) -> str:
    s = res["settings"]
    near, far, settled = [], [], []
    for case in CASES:
        e0 = initial_error(case)
        for name in CONTROLLERS:
            m = res[case]["controllers"][name]["saturation"]["realisation0"]
            label = (f"{name} ({case}: {_f(m['ss_error_max'])} rad, commanded peak "
                     f"{_f(m['v_cmd_peak'], '.4g')} V, {_f(100 * m['saturated_fraction'], '.2g')}"
                     " % of the time at the limit)")
            (near if m["ss_error_max"] < s["band"] * float(np.min(e0)) else far).append(label)
            if m["settling_time_max"] is not None and np.isfinite(m["settling_time_max"]):
                settled.append(f"{name} ({case})")
    return (f"With |V| ≤ {s['v_max']:g} V and the paper's gains, the runs that settle in the "
            f"2 % sense within {s['t_final']:g} s: " + (", ".join(settled) or "none")
            + f". Mean error over the last {s['ss_window']:g} s inside the 2 % band: "
            + (", ".join(near) or "none") + "; outside: " + (", ".join(far) or "none")
            + ". None of the laws knows the limit; the saturation table and figure show the "
            "result.")


def report(res: dict) -> str:
    s = res["settings"]
    lines = [
        "# The paper's claims against baselines",
        "",
        f"Generated by `python -m experiments.paper` (seed {s['seed']}, horizon "
        f"{s['t_final']:g} s, dt = {s['dt']:g} s, RK4, every step saved). Same plant (Table 1), "
        f"x(0) = {tuple(s['x0'])}, x̂(0) = 0, Section 4's gains, the same observer (eq. 25) and "
        f"the same {s['n_disturbances']} bounded random disturbance realisations "
        f"(|d| ≤ {s['disturbance']['bound']:g}, held {s['disturbance']['hold']:g} s) for every "
        "law; single-realisation columns use realisation 0 (the one in the figures). "
        "Definitions: `heli_jax/evaluation/metrics.py`. Settling: 2 % of each channel's initial error, "
        "worst channel. Observer convergence: |x − x̂| inside 2 % of its initial value plus "
        "the floor D̄/l (rates), D̄ε_o/(lκ) (angles) that a bounded disturbance sustains in "
        "eq. (25), worst component. Steady-state error: mean |e| over the last "
        f"{s['ss_window']:g} s, worst channel. Chattering: total variation of (V_p, V_y) per "
        f"second after t = {s['t_chatter']:g} s, summed over the channels; *sampled*: "
        "the same loop with the law sampled and held at 1 kHz (`SimConfig(control=\"zoh\")`), "
        "what a digital controller applies; *continuous*: the law evaluated at every RK4 "
        "stage (the default), whose saved V is the first stage's. RMS |V|: the RMS voltage "
        "per channel over the whole horizon, sqrt(∫ V_p² + V_y² dt / (2 t_f)) "
        "(`heli_jax.evaluation.metrics.rms_voltage`).",
        "",
        "Baselines (`heli_jax/laws/baselines.py`): conventional synergetic control "
        "(linear manifold, T = 0.08); first-order SMC s = ė + λe, "
        f"u = −f + r̈ − λė − k s − K sign(s), λ = k = {s['smc']['lam'][0]:g} 1/s, "
        f"K = {s['smc']['K'][0]:g} rad/s² (= D); LQR on the linearisation at rest at θ = "
        + " / ".join(f"{s['lqr']['theta_lin'][c]:g} ({c})" for c in CASES)
        + " plus the reference feedforward, Bryson weights Q = diag"
        f"({', '.join(_f(q) for q in s['lqr']['Q_diag'])}), R = diag"
        f"({', '.join(_f(r) for r in s['lqr']['R_diag'])}).",
        "",
    ]
    for case in CASES:
        lines += [f"## {TITLES[case]}", "", _table(res, case),
                  f"Chattering per channel, sampled-data loop (realisation 0, from t = "
                  f"{s['t_chatter']:g} s, every step):", "", _chatter_table(res, case),
                  f"![{case}](compare_{case}.png)", ""]
    lines += ["## Claims", ""] + [f"- {c}" for c in claims(res)] + [""]
    lines += ["## Theorem 1 (eq. 14) against the simulation (TSC, d = 0)", "",
              "Bound with the derivation's β = 2^η min (1/T_i)^(q/p) (implemented) and with the "
              "printed β = 2^η min 1/T_i; simulated: the time after which max_i |ψ_i| stays "
              "below each threshold, and the 2 % settling time of the angles. With the observer, "
              "ψ uses the estimated rates, so ψ(0) (and the bound) differ.", "",
              _theorem_table(res)] + [f"- {t}" for t in theorem_sentences(res)] + [
              "", "![theorem 1](theorem1.png)", ""]
    lines += [f"## Beyond the paper: actuator saturation ±{s['v_max']:g} V (paper's gains)", "",
              _sat_table(res), saturation_sentence(res), "", "![saturation](saturation.png)", ""]
    lines += [f"## Beyond the paper: ±{100 * s['param_spread']:g} % plant parameters "
              f"({s['n_params']} samples, realisation 0)", "",
              "Every Table 1 entry but g is scaled by an independent factor in "
              f"[{1 - s['param_spread']:g}, {1 + s['param_spread']:g}]; the control laws and the "
              "observer keep Table 1 (`model_params`).", "",
              _unc_table(res), "![uncertainty](uncertainty.png)", ""]
    lines += ["![chattering](chattering.png)", ""]
    return "\n".join(lines)

