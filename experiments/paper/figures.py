"""Figures of the paper experiment from its simulated trajectories (matplotlib, Agg; no physics here)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from heli_jax.evaluation import scenarios
from heli_jax.cli.io import save_figure  # noqa: E402

from .setup import CASES, CONTROLLERS, FIRST_FIG, LABELS, PAPER_CASE, PSI_TOLS, TITLES

DPI = 110
COLORS = {"tsc": "C0", "synergetic": "C2", "smc": "C3", "lqr": "C1"}
# Cases whose reference moves: it fills the plot after the transient, so the
# legend and insets go in room made above it.
MOVING = {c: scenarios.get(c).kind != "setpoint" for c in CASES}


@dataclasses.dataclass
class _Sink:
    """Where the figures go: the folder, the resolution, and the names written so far."""

    out: Path
    dpi: int
    files: list

    def save(self, fig, name: str) -> None:
        save_figure(fig, self.out / name, dpi=self.dpi)
        plt.close(fig)
        self.files.append(name)


def _inset(ax, t, ys, t0, t1, *, loc=(0.45, 0.45, 0.5, 0.45), styles=None, pad=0.1):
    """Zoomed copy of the lines ``ys`` on ``[t0, t1]`` in an inset of ``ax``."""
    ins = ax.inset_axes(loc)
    m = (t >= t0) & (t <= t1)
    lo, hi = np.inf, -np.inf
    for i, y in enumerate(ys):
        ins.plot(t[m], y[m], **(styles[i] if styles else {}))
        lo, hi = min(lo, np.min(y[m])), max(hi, np.max(y[m]))
    span = max(hi - lo, 1e-9)
    ins.set_xlim(t0, t1)
    ins.set_ylim(lo - pad * span, hi + pad * span)
    ins.tick_params(labelsize=7)
    ins.grid(alpha=0.3)
    ax.indicate_inset_zoom(ins, edgecolor="0.4")
    return ins


SYM = {0: (r"\theta", "pitch"), 1: (r"\alpha", "yaw")}


def _angle_fig(traj, case, comp, fig_no, sink):
    sym, word = SYM[comp]
    t = traj.t
    y, r = traj.x[:, 2 * comp], traj.ref[:, comp]
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    ax.plot(t, y, color="C0", lw=1.4, label=f"${sym}$ (TSC + NSO)")
    ax.plot(t, r, "k--", lw=1.0, label=f"reference ${sym}_d$")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(f"{word} angle ${sym}$ [rad]")
    ax.set_title(f"Fig. {fig_no}. The {word} angle of Case {PAPER_CASE[case]}", fontsize=10)
    ax.grid(alpha=0.3)
    if MOVING[case]:
        # The reference fills the plot after the transient: make room above it.
        lo, hi = min(y.min(), r.min()), max(y.max(), r.max())
        ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.6 * (hi - lo))
        ax.legend(loc="upper left", bbox_to_anchor=(0.1, 0.99), fontsize=8)
    else:
        ax.legend(loc="upper right", fontsize=8)
    # After the transient the error is far below the line width: show it in an inset.
    t_z = min(1.5, 0.5 * t[-1])
    m = t >= t_z
    ins = ax.inset_axes((0.45, 0.1, 0.52, 0.33) if not MOVING[case] else (0.5, 0.66, 0.47, 0.27))
    ins.plot(t[m], (y - r)[m], color="C0", lw=0.8)
    ins.axhline(0.0, color="k", lw=0.5)
    ins.set_title(f"tracking error ${sym} - {sym}_d$ [rad], t ≥ {t_z:g} s", fontsize=7)
    ins.tick_params(labelsize=7)
    ins.grid(alpha=0.3)
    sink.save(fig, f"fig{fig_no:02d}_{case}_{word}.png")


def _estimation_fig(traj, case, comp, fig_no, sink):
    sym, word = SYM[comp]
    t = traj.t
    e = traj.x - traj.x_hat
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    t_z = min(1.5, 0.5 * t[-1])
    for ax, k, lab, unit in ((axes[0], 2 * comp, f"${sym} - \\hat{{{sym}}}$", "rad"),
                             (axes[1], 2 * comp + 1,
                              f"$\\dot{{{sym}}} - \\hat{{\\dot{{{sym}}}}}$", "rad/s")):
        ax.plot(t, e[:, k], color="C0", lw=1.0, label=f"estimation error {lab}")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{lab} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        ins = _inset(ax, t, [e[:, k]], t_z, t[-1], loc=(0.4, 0.4, 0.55, 0.5),
                     styles=[dict(color="C0", lw=0.8)])
        ins.set_title(f"t ≥ {t_z:g} s", fontsize=7)
    axes[1].set_xlabel("time t [s]")
    axes[0].set_title(f"Fig. {fig_no}. Estimation errors of the {word} angle and its velocity, "
                      f"Case {PAPER_CASE[case]}", fontsize=10)
    sink.save(fig, f"fig{fig_no:02d}_{case}_{word}_estimation.png")


def _voltage_fig(traj, case, fig_no, sink):
    t = traj.t
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, constrained_layout=True)
    t_z = min(1.5, 0.5 * t[-1])
    for k, (ax, v, lab) in enumerate(zip(axes, ("$V_p$", "$V_y$"), ("main rotor", "tail rotor"))):
        ax.plot(t, traj.V[:, k], color="C0" if k == 0 else "C1", lw=1.0, label=f"{lab} {v}")
        ax.set_ylabel(f"{v} [V]")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        ins = _inset(ax, t, [traj.V[:, k]], t_z, t[-1], loc=(0.4, 0.4, 0.55, 0.5),
                     styles=[dict(color="C0" if k == 0 else "C1", lw=0.7)])
        ins.set_title(f"t ≥ {t_z:g} s", fontsize=7)
    axes[1].set_xlabel("time t [s]")
    axes[0].set_title(f"Fig. {fig_no}. The control voltages of Case {PAPER_CASE[case]} "
                      "(inset: after the transient)", fontsize=10)
    sink.save(fig, f"fig{fig_no:02d}_{case}_voltages.png")


def paper_figures(trajs, sink):
    for case in CASES:
        tr = trajs["tsc"][case]["dist_0"]
        n = FIRST_FIG[case]
        _angle_fig(tr, case, 0, n, sink)
        _angle_fig(tr, case, 1, n + 1, sink)
        _estimation_fig(tr, case, 0, n + 2, sink)
        _estimation_fig(tr, case, 1, n + 3, sink)
        _voltage_fig(tr, case, n + 4, sink)


def compare_figure(trajs, case, sink):
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    for name in CONTROLLERS:
        tr = trajs[name][case]["dist_0"]
        e = np.abs(np.stack([tr.x[:, 0], tr.x[:, 2]], 1) - tr.ref)
        for k in range(2):
            axes[0, k].semilogy(tr.t, np.maximum(e[:, k], 1e-7), color=COLORS[name], lw=0.8,
                                label=LABELS[name])
            axes[1, k].plot(tr.t, tr.V[:, k], color=COLORS[name], lw=0.6, label=LABELS[name],
                            zorder=1 if name == "smc" else 3)
    for k, sym in enumerate((r"\theta", r"\alpha")):
        axes[0, k].set_ylabel(f"$|{sym} - {sym}_d|$ [rad]")
        axes[0, k].set_ylim(1e-6, 10)
        axes[1, k].set_yscale("symlog", linthresh=10.0)
        axes[1, k].set_ylabel(("$V_p$" if k == 0 else "$V_y$") + " [V] (symlog scale)")
        axes[1, k].set_xlabel("time t [s]")
        for ax in axes[:, k]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"{TITLES[case]}: the four laws, same observer, plant and disturbance",
                 fontsize=10)
    sink.save(fig, f"compare_{case}.png")


def chattering_figure(zoh_trajs, res, sink):
    case = CASES[0]
    t_c = res["settings"]["t_chatter"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    for i, (member, lab) in enumerate((("zero", "d = 0"), ("dist_0", "|d| ≤ 2, realisation 0"))):
        for name in CONTROLLERS:
            tr = zoh_trajs[name][case][member]
            m = (tr.t >= t_c) & (tr.t <= t_c + 0.3)
            ch = res[case]["controllers"][name]["sampled"][
                "zero_disturbance" if member == "zero" else "realisation0"]["chattering_total"]
            for k in range(2):
                # The SMC's switching would hide the other laws: draw it underneath.
                axes[i, k].plot(tr.t[m], tr.V[m, k], color=COLORS[name],
                                lw=0.6 if name == "smc" else 1.2, zorder=1 if name == "smc" else 3,
                                label=f"{LABELS[name]} ({ch:.3g} V/s)" if k == 0 else None)
        for k, v in enumerate(("$V_p$", "$V_y$")):
            axes[i, k].set_ylabel(f"{v} [V], {lab}")
            axes[i, k].grid(alpha=0.3)
        axes[i, 0].legend(fontsize=7, loc="upper right", title="chattering index", title_fontsize=7)
    for k in range(2):
        axes[1, k].set_xlabel("time t [s]")
    fig.suptitle(f"Case {PAPER_CASE[case]} ({case}) voltages on [{t_c:g}, {t_c + 0.3:g}] s, after the transient; law sampled "
                 "and held at 1 kHz (index over the whole window after t = "
                 f"{t_c:g} s)", fontsize=10)
    sink.save(fig, "chattering.png")


def theorem_figure(trajs, res, sink):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for ax, case in zip(axes, CASES):
        th = res[case]["theorem1"]
        for name, member, style, lab in (
                ("tsc", "full", dict(color="C0"), "TSC, full state"),
                ("tsc", "zero", dict(color="C0", ls=":"), "TSC, observer"),
                ("synergetic", "full", dict(color="C2"), "synergetic, full state")):
            tr = trajs[name][case][member]
            ax.semilogy(tr.t, np.maximum(np.max(np.abs(tr.psi), 1), 1e-9), lw=1.0, label=lab,
                        **style)
        ax.axvline(th["full_state"]["bound"], color="k", ls="--", lw=0.9,
                   label=f"eq. (14), derived β: {th['full_state']['bound']:.3g} s")
        ax.axvline(th["full_state"]["bound_paper_beta"], color="0.5", ls="-.", lw=0.9,
                   label=f"eq. (14), printed β: {th['full_state']['bound_paper_beta']:.3g} s")
        for tol in PSI_TOLS:
            ax.axhline(tol, color="0.8", lw=0.5)
        ax.set_ylim(1e-8, 1e2)
        ax.set_xlim(0, min(3.0, trajs["tsc"][case]["full"].t[-1]))
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(r"$\max_i |\psi_i|$")
        ax.set_title(f"Theorem 1, {TITLES[case]} (d = 0)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    sink.save(fig, "theorem1.png")


def saturation_figure(sat_trajs, sink, v_max):
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True, constrained_layout=True)
    for i, case in enumerate(CASES):
        for name in CONTROLLERS:
            tr = sat_trajs[name][case]["dist_0"]
            axes[i, 0].plot(tr.t, tr.x[:, 0], color=COLORS[name], lw=0.9, label=LABELS[name])
            axes[i, 1].plot(tr.t, tr.x[:, 2], color=COLORS[name], lw=0.9)
            axes[i, 2].plot(tr.t, tr.V[:, 0], color=COLORS[name], lw=0.6)
        tr = sat_trajs["tsc"][case]["dist_0"]
        axes[i, 0].plot(tr.t, tr.ref[:, 0], "k--", lw=0.8, label="reference")
        axes[i, 1].plot(tr.t, tr.ref[:, 1], "k--", lw=0.8)
        axes[i, 0].set_ylabel(f"{case}: $\\theta$ [rad]")
        axes[i, 1].set_ylabel(r"$\alpha$ [rad]")
        axes[i, 2].set_ylabel("applied $V_p$ [V]")
        axes[i, 2].set_ylim(-1.15 * v_max, 1.15 * v_max)
        for ax in axes[i]:
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Actuator saturation |V| ≤ {v_max:g} V with the paper's gains "
                 "(|d| ≤ 2, realisation 0)", fontsize=10)
    sink.save(fig, "saturation.png")


def uncertainty_figure(trajs, res, sink):
    n = res["settings"]["n_params"]
    spread = res["settings"]["param_spread"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    for i, case in enumerate(CASES):
        tr0 = trajs["tsc"][case]["dist_0"]
        for k, sym in enumerate((r"$\theta$", r"$\alpha$")):
            ax = axes[i, k]
            for j in range(n):
                tr = trajs["tsc"][case][f"param_{j}"]
                ax.plot(tr.t, tr.x[:, 2 * k], color="C1", lw=0.6, alpha=0.7,
                        label=f"±{100 * spread:g} % plants ({n})" if j == 0 else None)
            ax.plot(tr0.t, tr0.x[:, 2 * k], color="C0", lw=1.2, label="Table 1")
            ax.plot(tr0.t, tr0.ref[:, k], "k--", lw=0.8, label="reference")
            ax.set_ylabel(f"{case}: {sym} [rad]")
            ax.grid(alpha=0.3)
            t_z = min(1.5, 0.5 * tr0.t[-1])
            msk = tr0.t >= t_z
            if MOVING[case]:  # room above the reference for the inset
                ys = [trajs["tsc"][case][f"param_{j}"].x[:, 2 * k] for j in range(n)]
                lo, hi = min(map(np.min, ys)), max(map(np.max, ys))
                ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.6 * (hi - lo))
            ins = ax.inset_axes((0.45, 0.55, 0.52, 0.36) if not MOVING[case]
                                else (0.45, 0.66, 0.52, 0.25))
            for j in range(n):
                tr = trajs["tsc"][case][f"param_{j}"]
                ins.plot(tr.t[msk], (tr.x[:, 2 * k] - tr.ref[:, k])[msk], color="C1", lw=0.5)
            ins.plot(tr0.t[msk], (tr0.x[:, 2 * k] - tr0.ref[:, k])[msk], color="C0", lw=0.7)
            ins.axhline(0.0, color="k", lw=0.5)
            ins.set_title(f"tracking error {sym} $-$ reference [rad], t ≥ {t_z:g} s", fontsize=7)
            ins.tick_params(labelsize=7)
            ins.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time t [s]")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"TSC + NSO with ±{100 * spread:g} % on Table 1 (law designed on Table 1; "
                 "|d| ≤ 2, realisation 0)", fontsize=10)
    sink.save(fig, "uncertainty.png")


def make_all(out, trajs, sat_trajs, zoh_trajs, res, *, v_max, dpi=DPI):
    """Write every figure into the folder ``out`` at ``dpi``; returns the file names."""
    sink = _Sink(Path(out), dpi, [])
    paper_figures(trajs, sink)
    for case in CASES:
        compare_figure(trajs, case, sink)
    chattering_figure(zoh_trajs, res, sink)
    theorem_figure(trajs, res, sink)
    saturation_figure(sat_trajs, sink, v_max)
    uncertainty_figure(trajs, res, sink)
    return sink.files
