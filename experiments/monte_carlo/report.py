"""Host-side statistics, tables and figures of Monte Carlo studies (:mod:`heli_jax.studies.monte_carlo`).

Everything here works on NumPy results a study has already gathered: the
per-field summaries (:func:`summarize`), the worst samples
(:func:`worst_samples`), the envelope quantiles from the histograms
(:func:`envelope_quantiles`), the rows of ``summary.csv`` and the PNG figures.
Nothing here runs a simulation but :func:`envelope_plot`, which re-simulates a
few samples to draw them (:func:`heli_jax.studies.monte_carlo.trajectories`).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from heli_jax.cli import io as hio
from heli_jax.studies import monte_carlo as mc

__all__ = ["LABELS", "UNITS", "DEFINITIONS", "TABLE_FIELDS", "stat_row", "summarize", "worst_samples",
           "envelope_quantiles", "summary_rows", "envelope_plot", "histogram_plot",
           "comparison_plot", "replay_plot"]

# What each per-sample field is called in every table and figure, and its unit.
LABELS = {"ise": "ISE", "settling_time": "settling time", "ss_error": "steady-state error",
          "v_peak": "peak |V|", "v_rms": "RMS |V| per channel", "obs_err": "observer error",
          "chattering_p": "chattering V_p", "chattering_y": "chattering V_y",
          "slew_rms_p": "RMS dV_p/dt", "slew_rms_y": "RMS dV_y/dt",
          "high_band_p": "V_p power above the band", "high_band_y": "V_y power above the band"}
UNITS = {"ise": "rad^2 s", "settling_time": "s", "ss_error": "rad", "v_peak": "V",
         "v_rms": "V", "obs_err": "int |x-x_hat|^2 dt", "chattering_p": "V/s",
         "chattering_y": "V/s", "slew_rms_p": "V/s", "slew_rms_y": "V/s",
         "high_band_p": "fraction", "high_band_y": "fraction"}
# Every per-sample field of the tables (the figures show STAT_FIELDS).
TABLE_FIELDS = mc.STAT_FIELDS + mc.CHATTER_FIELDS
DEFINITIONS = {
    "ise": "online int (theta-theta_r)^2 + (alpha-alpha_r)^2 dt over the horizon",
    "settling_time": "first saved time (every 0.01 s) after which |e_theta| and |e_alpha| <= "
                     "band to the end; inf if never (heli_jax.evaluation.metrics.settling_time, scale=1)",
    "ss_error": "mean |e| over the final 20 % of the horizon, worse channel "
                "(heli_jax.evaluation.metrics.steady_state_error)",
    "v_peak": "peak |V|: peak commanded max(|V_p|, |V_y|)",
    "v_rms": "RMS |V| per channel: heli_jax.evaluation.metrics.rms_voltage, "
             "sqrt(int V_p^2 + V_y^2 dt / (2 t_final)) [V]",
    "obs_err": "int |x - x_hat|^2 dt",
    "chattering": "chattering_*, slew_rms_*, high_band_*: heli_jax.evaluation.metrics.chattering_family "
                  "of the delivered V_p, V_y over the final 20 % of the horizon on the saved "
                  "grid (every 0.01 s): total variation per second, RMS dV/dt, share of the "
                  "power above heli_jax.evaluation.metrics.HIGH_BAND_HZ",
    "success": "finite and settled by success_time_s",
    "mean": "over finite values; median/p95/worst count non-finite as +inf",
    "null": "a non-finite value (inf: never settled, or diverged); see n_nonfinite",
}


def stat_row(v: Any) -> dict:
    """Mean over the finite values; median, P95 and worst (max) over all, non-finite as +inf."""
    v = np.asarray(v, np.float64)
    fin = np.isfinite(v)
    w = np.where(fin, v, np.inf)
    q = lambda p: float(np.quantile(w, p, method="inverted_cdf"))
    return dict(mean=float(v[fin].mean()) if fin.any() else float("nan"),
                median=q(0.5), p95=q(0.95), worst=float(w.max()),
                worst_index=int(np.argmax(w)), n_nonfinite=int((~fin).sum()))


def summarize(stats: mc.SampleStats) -> dict:
    """:func:`stat_row` per field, the success rate and the divergence count."""
    out = {f: stat_row(getattr(stats, f)) for f in TABLE_FIELDS}
    out["success_rate"] = float(np.mean(stats.success))
    out["n_success"] = int(np.sum(stats.success))
    out["n_diverged"] = int(np.sum(stats.diverged))
    out["n_left_range"] = int(np.sum(stats.left_range))  # left the rig's pitch range: failures
    out["n"] = int(len(stats.ise))
    return out


def worst_samples(stats: mc.SampleStats, k: int = 5, by: str = "ise") -> list:
    """The ``k`` worst samples by ``by`` (diverged ones first): index and every field."""
    v = np.where(np.isfinite(getattr(stats, by)), getattr(stats, by), np.inf)
    order = np.lexsort((-v, ~(stats.diverged | stats.left_range)))[:k] if k > 0 else []
    return [dict(index=int(i), **{f: float(getattr(stats, f)[i]) for f in TABLE_FIELDS},
                 diverged=bool(stats.diverged[i]), left_range=bool(stats.left_range[i]),
                 success=bool(stats.success[i]))
            for i in order]


def envelope_quantiles(study: mc.Study, spec: mc.MCSpec,
                       qs: Sequence[float] = (0.05, 0.5, 0.95)) -> np.ndarray:
    """Quantiles of theta(t), alpha(t) from the histograms: shape (len(qs), n_t, 2) [rad].

    Exact to one bin (``spec.env_bin``); values outside ``env_range`` (and
    diverged samples) are counted in the edge bins.
    """
    lo, _ = spec.env_range
    counts = study.env_counts
    cdf = np.cumsum(counts, axis=-1)
    total = cdf[..., -1:]
    centres = lo + (np.arange(counts.shape[-1]) + 0.5) * spec.env_bin
    return np.stack([centres[np.argmax(cdf >= q * total, axis=-1)] for q in qs])


SUMMARY_FIELDS = ["gains", "metric", "label", "unit", "mean", "median", "p95", "worst",
                  "worst_index", "n_nonfinite"]


def summary_rows(summaries: dict) -> list:
    """The rows of ``summary.csv`` (:data:`SUMMARY_FIELDS`): one per gain set and metric."""
    rows = []
    for name, s in summaries.items():
        for f in TABLE_FIELDS:
            rows.append({"gains": name, "metric": f, "label": LABELS[f], "unit": UNITS[f],
                         **{k: s[f][k] for k in SUMMARY_FIELDS[4:]}})
        rows.append({"gains": name, "metric": "success_rate", "label": "success rate",
                     "mean": s["success_rate"]})
    return rows


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _colours(names):
    return dict(zip(names, ["C0", "C3", "C2", "C1", "C4", "C5"]))


def envelope_plot(path: str, studies: dict, spec: mc.MCSpec, config: Any,
                  plots_n: int = 20) -> None:
    """Median and 5-95 % of theta(t), alpha(t) per gain set, with ``plots_n`` samples drawn.

    Args:
      studies: ``{name: (Study, Gains)}``.
    """
    plt = _pyplot()
    ref = mc.reference_for(spec.case)
    names = list(studies)
    colours = _colours(names)
    fig, axes = plt.subplots(2, len(names), figsize=(5.5 * len(names), 6), squeeze=False,
                             sharex=True)
    for col, name in enumerate(names):
        st, gains = studies[name]
        q = envelope_quantiles(st, spec)
        t = st.env_t
        r = np.stack([np.asarray(ref(tt)[0]) for tt in t])
        trajs = mc.trajectories(gains, spec, range(min(plots_n, spec.n)), config) \
            if plots_n > 0 else None
        for row, (ch, label) in enumerate(((0, r"$\theta$"), (1, r"$\alpha$"))):
            ax = axes[row, col]
            if trajs is not None:
                ax.plot(trajs.t, trajs.x[:, 2 * ch], color="0.6", lw=0.4, alpha=0.6)
            ax.fill_between(t, q[0, :, ch], q[2, :, ch], color=colours[name], alpha=0.3,
                            label="5-95 %")
            ax.plot(t, q[1, :, ch], color=colours[name], label="median")
            ax.plot(t, r[:, ch], "k--", lw=1, label="reference")
            if t[-1] > 3.0:  # zoom on the transient, where the band is wide
                zoom = ax.inset_axes([0.42, 0.08, 0.33, 0.38])
                keep = t <= 2.0
                if trajs is not None:
                    kt = trajs.t <= 2.0
                    zoom.plot(trajs.t[kt], trajs.x[kt, 2 * ch], color="0.6", lw=0.4, alpha=0.6)
                zoom.fill_between(t[keep], q[0, keep, ch], q[2, keep, ch], color=colours[name],
                                  alpha=0.3)
                zoom.plot(t[keep], q[1, keep, ch], color=colours[name])
                zoom.plot(t[keep], r[keep, ch], "k--", lw=1)
                zoom.set_title("first 2 s", fontsize=7)
                zoom.tick_params(labelsize=6)
            ax.set_ylabel(label + " [rad]")
            if row == 0:
                ax.set_title(f"{name} gains, N={spec.n}")
            if row == 1:
                ax.set_xlabel("t [s]")
            ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    hio.save_figure(fig, path)
    plt.close(fig)


def histogram_plot(path: str, studies: dict) -> None:
    """Histograms of every per-sample field, gain sets overlaid."""
    plt = _pyplot()
    names = list(studies)
    colours = _colours(names)
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    for ax, f in zip(axes.flat, mc.STAT_FIELDS):
        vals = {n: getattr(studies[n][0].stats, f) for n in names}
        fin = np.concatenate([v[np.isfinite(v)] for v in vals.values()])
        if fin.size == 0:
            ax.set_title(f"{LABELS[f]}: no finite values")
            continue
        logx = f != "settling_time" and fin.min() > 0
        if f == "settling_time":  # saved every 0.01 s: align the bins to that grid
            width = 0.01 * max(1, math.ceil((fin.max() - fin.min()) / 0.6))
            bins = np.arange(fin.min() - width / 2, fin.max() + width, width)
        elif logx and fin.max() > fin.min():
            bins = np.geomspace(fin.min(), fin.max() * 1.0001, 60)
        else:
            bins = 60
        for n, v in vals.items():
            ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", color=colours[n],
                    label=f"{n} ({np.mean(np.isfinite(v)):.0%} finite)")
        if logx:
            ax.set_xscale("log")
        ax.set_title(f"{LABELS[f]} [{UNITS[f]}]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    hio.save_figure(fig, path)
    plt.close(fig)


def comparison_plot(path: str, summaries: dict) -> None:
    """Median and P95 of each field, and the success rate, per gain set."""
    plt = _pyplot()
    names = list(summaries)
    colours = _colours(names)
    fields = mc.STAT_FIELDS
    fig, axes = plt.subplots(1, len(fields) + 1, figsize=(2.2 * (len(fields) + 1), 3.4))
    for ax, f in zip(axes, fields):
        for k, n in enumerate(names):
            for dx, key, alpha in ((-0.2, "median", 1.0), (0.2, "p95", 0.45)):
                v = summaries[n][f][key]
                ax.bar(k + dx, v if math.isfinite(v) else 0.0, 0.4, color=colours[n],
                       alpha=alpha, label=("median" if key == "median" else "P95")
                       if k == 0 else None)
                if not math.isfinite(v):  # e.g. never settled: say so, draw nothing
                    ax.text(k + dx, 0, "inf", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(names)), names)
        ax.set_title(f"{LABELS[f]} [{UNITS[f]}]", fontsize=8)
    for k, n in enumerate(names):
        axes[-1].bar(k, summaries[n]["success_rate"], color=colours[n])
    axes[-1].set_xticks(range(len(names)), names)
    axes[-1].set_ylim(0, 1)
    axes[-1].set_title("success rate", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    hio.save_figure(fig, path)
    plt.close(fig)


def replay_plot(path: str, traces: dict, title: str) -> None:
    """theta, alpha and both voltages of replayed samples (``{name: Trajectory}``)."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for name, tr in traces.items():
        t, x, r, V = map(np.asarray, (tr.t, tr.x, tr.ref, tr.V))
        axes[0].plot(t, x[:, 0], label=f"theta {name}")
        axes[1].plot(t, x[:, 2], label=f"alpha {name}")
        axes[2].plot(t, V[:, 0], lw=0.7, label=f"V_p {name}")
        axes[2].plot(t, V[:, 1], lw=0.7, label=f"V_y {name}")
    axes[0].plot(t, r[:, 0], "k--", lw=1, label="reference")
    axes[1].plot(t, r[:, 1], "k--", lw=1, label="reference")
    for ax, lab in zip(axes, ("theta [rad]", "alpha [rad]", "V [V]")):
        ax.set_ylabel(lab)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    hio.save_figure(fig, path)
    plt.close(fig)
