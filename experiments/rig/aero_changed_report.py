"""The outputs of ``python -m experiments.rig.aero_changed``: table, JSON, overlay plot, logs."""
from __future__ import annotations

from pathlib import Path

import numpy as np

LAW_NAMES = {"pd": "PD", "pid": "PID"}


def _law_rows(fits: dict) -> list:
    lines = ["| law | rotor | offset [V] | e_θ | θ̇ | e_ψ | ψ̇ | ∫e_θ | ∫e_ψ | R² | "
             "RMS residual [V] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for law, f in fits.items():
        for j, rotor in enumerate(("main (V_p)", "tail (V_y)")):
            ki = (f"{f.K_i[j, 0]:.2f} | {f.K_i[j, 1]:.2f}" if np.any(f.K_i) else "– | –")
            lines.append(f"| {LAW_NAMES[law]} | {rotor} | {f.offset[j]:.2f} | "
                         + " | ".join(f"{v:.2f}" for v in f.K[j]) + f" | {ki} | "
                         f"{f.r2[j]:.3f} | {f.rms[j]:.2f} |")
    return lines


def _pair(v) -> str:
    return f"{v[0]:.1f} / {v[1]:.1f}"


def _split_rows(results: dict) -> list:
    lines = ["| condition | trained on → held out | plant | 0.5 s | 2 s | 5 s | training 2 s | "
             "status |", "|---|---|---|---|---|---|---|---|"]
    for name, (cond, truth, res) in results.items():
        for s in res["splits"]:
            held = s["held_out"][0]
            split = f"{LAW_NAMES[s['train']]} → {LAW_NAMES[held]}"
            status = ("converged" if s["converged"] else "a stage spent its budget") + (
                f"; at a bound: {', '.join(s['at_bounds'])}" if s["at_bounds"] else "")
            for who in ("reidentified", "nominal", "truth"):
                f = s["fits"][who]
                lines.append(f"| {name} | {split} | {who} | {_pair(f[held]['0.5'])} | "
                             f"**{_pair(f[held]['2'])}** | {_pair(f[held]['5'])} | "
                             f"{_pair(f[s['train']]['2'])} | "
                             f"{status if who == 'reidentified' else ''} |")
    return lines


def _coeff_rows(results: dict, nominal) -> list:
    from heli_jax.studies.aero_changed import coefficient_table
    lines = ["| condition | quantity | nominal | truth | from PID | from PD | share of the "
             "change recovered (PID / PD), where it is over 5 % |", "|---|---|---|---|---|---|---|"]
    for name, (cond, truth, res) in results.items():
        by = {s["train"]: coefficient_table(nominal, truth, s["values"]) for s in res["splits"]}
        for a, b in zip(by["pid"], by["pd"]):
            share = ("–" if a["recovered"] is None else
                     f"{100 * a['recovered']:.0f} % / {100 * b['recovered']:.0f} %")
            lines.append(f"| {name} | {a['name']} | {a['nominal']:.4g} | {a['truth']:.4g} | "
                         f"{a['reidentified']:.4g} | {b['reidentified']:.4g} | {share} |")
    return lines


def _overlay(path: Path, results: dict, nominal) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    from heli_jax.identify import aero_fit, changed_rig
    fig, axes = plt.subplots(2, len(results), figsize=(6 * len(results), 5), sharex=True,
                             squeeze=False)
    for c, (name, (cond, truth, res)) in enumerate(results.items()):
        split = next(s for s in res["splits"] if s["train"] == "pid")
        held = split["held_out"][0]
        run = changed_rig.run_of(held, res["logs"][held])
        reid = aero_fit.plant_from(split["values"], nominal.terms)
        for who, plant, style in (("nominal", nominal, "C3--"),
                                  ("re-identified from PID", reid, "C0-")):
            table = aero_fit.prediction_table(plant, run, 2.0)
            for i in range(2):
                if who == "nominal":
                    axes[i, c].plot(table[:, 0], table[:, 1 + i], "k-", lw=0.8,
                                    label=f"synthetic {LAW_NAMES[held]} log")
                axes[i, c].plot(table[:, 0], table[:, 3 + i], style, lw=0.8, label=who)
        axes[0, c].set_title(f"{name}: held-out {LAW_NAMES[held]} log, H = 2 s", fontsize=9)
        axes[0, c].set_ylabel("θ [rad]")
        axes[1, c].set_ylabel("ψ [rad]")
        axes[1, c].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    save_figure(fig, path)
    plt.close(fig)


def write(out: Path, args, nominal, fits: dict, results: dict, wall: float) -> None:
    """Every output of the command into ``out``."""
    from heli_jax.cli.io import atomic_write_bytes, write_json
    from heli_jax.identify import aero_fit, changed_rig
    from heli_jax.identify.logs import write_log
    from heli_jax.studies.aero_changed import REFERENCE
    command = (f"python -m experiments.rig.aero_changed --plant {args.plant} --prior "
               f"{args.prior:g} --t-final {args.t_final:g} --seed {args.seed}"
               + (" --free-rotors" if args.free_rotors else ""))
    for name, (cond, truth, res) in results.items():
        for law, log in res["logs"].items():
            write_log(out / "logs" / f"{name}_{law}.csv", log["t"], log["V"], log["y"])
    lines = ["# A changed Quanser Aero, re-identified from one closed-loop log (synthetic)",
             "", f"`{command}`: {wall:.0f} s (compile included).", "",
             "## The lab's laws, least squares on the real logs (from the reference's step)",
             ""] + _law_rows(fits) + [
             "", "## Held-out NRMSE fit % θ / ψ (each re-identification from the nominal "
             "plant, on one log)", ""] + _split_rows(results) + [
             "", "## Coefficients (per unit inertia)", ""] + _coeff_rows(results, nominal)
    for name, (cond, truth, res) in results.items():
        lines += ["", f"`{name}`: {cond.description}."]
    atomic_write_bytes(out / "table.md", ("\n".join(lines) + "\n").encode())
    report = dict(
        command=command, wall_time_s=wall, nominal_plant=args.plant, prior=args.prior,
        scale_rotors=not args.free_rotors,
        reference=list(REFERENCE), rate_hz=changed_rig.RATE_HZ,
        encoder_counts=list(changed_rig.ENCODER_COUNTS),
        laws={law: dict(K=f.K.tolist(), K_i=f.K_i.tolist(), offset=f.offset.tolist(),
                        t_on=f.t_on, r2=f.r2.tolist(), rms_V=f.rms.tolist(), samples=f.n)
              for law, f in fits.items()},
        conditions={name: dict(
            description=cond.description, kind=cond.kind, args=cond.args,
            nominal=aero_fit.values_of(nominal), truth=aero_fit.values_of(truth),
            splits=res["splits"]) for name, (cond, truth, res) in results.items()})
    write_json(out / "aero_changed.json", report)
    _overlay(out / "overlay.png", results, nominal)
