"""Before/after figures of a tuning run (matplotlib, Agg backend)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from heli_jax.cli.io import save_figure  # noqa: E402


def trajectories(path: Path, paper: Any, tuned: Any, case: str, sample: int = 0,
                 lab: Any = None, start_label: str = "paper gains") -> None:
    """Pitch, yaw, tracking errors and voltages of one held-out sample, paper vs tuned.

    ``paper``: the run's start (``start_label``, the paper gains by default); ``lab``:
    the lab's LQR+I on the same sample (a rig run), drawn as a third line.
    """
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    t = np.asarray(paper.t[sample])
    runs = [(start_label, paper, "C0"), ("tuned gains", tuned, "C3")]
    if lab is not None:
        runs.append(("LQR+I (lab)", lab, "C2"))
    for name, tr, style in runs:
        x, ref, V = (np.asarray(a[sample]) for a in (tr.x, tr.ref, tr.V))
        ax[0, 0].plot(t, x[:, 0], style, label=name)
        ax[0, 1].plot(t, x[:, 2], style, label=name)
        err = np.max(np.abs(x[:, [0, 2]] - ref), axis=1)
        ax[1, 0].semilogy(t, np.maximum(err, 1e-8), style, label=name)
        ax[1, 1].plot(t, V[:, 0], style, label=f"{name}: V_p")
        ax[1, 1].plot(t, V[:, 1], style, ls="--", alpha=0.7, label=f"{name}: V_y")
    ref = np.asarray(paper.ref[sample])
    ax[0, 0].plot(t, ref[:, 0], "k:", label="reference")
    ax[0, 1].plot(t, ref[:, 1], "k:", label="reference")
    ax[0, 0].set(ylabel="pitch θ [rad]", title=f"{case}: pitch")
    ax[0, 1].set(ylabel="yaw α [rad]", title=f"{case}: yaw")
    ax[1, 0].set(ylabel="max(|θ-θ_r|, |α-α_r|) [rad]", xlabel="t [s]", title="tracking error")
    ax[1, 1].set(ylabel="voltage [V]", xlabel="t [s]", title="control voltages")
    vmax = max(np.abs(np.asarray(tr.V[sample])).max() for _, tr, _ in runs)
    ax[1, 1].set_yscale("symlog", linthresh=max(1.0, 0.02 * vmax))
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("held-out sample 0: " + " vs ".join(name for name, _, _ in runs))
    save_figure(fig, path)
    plt.close(fig)


def cost_history(path: Path, history: list[dict]) -> None:
    """Training and held-out cost, and per-sample gradient norms, against iteration."""
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    it = [r["iteration"] for r in history if "train_cost" in r]
    ax[0].plot(it, [r["train_cost"] for r in history if "train_cost" in r], "C0", alpha=0.6,
               label="training batch")
    ho = [(r["iteration"], r["heldout_cost"]) for r in history
          if isinstance(r.get("heldout_cost"), float) and math.isfinite(r["heldout_cost"])]
    if ho:
        ax[0].plot(*zip(*ho), "C3o-", label="held-out")
    ax[0].set(xlabel="iteration", ylabel="cost (paper gains = 1 + ρ)", title="cost", yscale="log")
    ax[1].semilogy(it, [r["grad_norm_median"] for r in history if "train_cost" in r], "C0",
                   label="median per-sample")
    ax[1].semilogy(it, [r["grad_norm_max"] for r in history if "train_cost" in r], "C1",
                   label="max per-sample")
    ax[1].semilogy(it, [r["grad_norm"] for r in history if "train_cost" in r], "C3",
                   label="aggregated (clipped mean)")
    ax[1].set(xlabel="iteration", ylabel="gradient norm (log-gain space)", title="gradient norms")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    save_figure(fig, path)
    plt.close(fig)
