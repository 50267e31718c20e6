"""The Quanser Aero's step: three controllers simulated on the identified plant, beside the
real rig's logged runs.

    python -m experiments.rig.aero            # -> results/rig/quanser_aero/

The case is ``aero-step`` (:mod:`heli_jax.evaluation.scenarios`): from rest at (0, 0),
a step to (0.524, 0.785) rad. Simulated, from the case's nominal x(0) without a
disturbance, on the rig's plant (:meth:`heli_jax.Rig.plant`: the identified Aero
plant, rotor lag, friction and reaction torque included) in its sampled loop
(500 Hz, encoders of 2048 and 4096 counts/rev, +-24 V), over the case's 12 s:

* **tuned TSC + NSO** -- ``<tuned-dir>/tuned_gains.json``, the Aero's tuned gains, written
  by :mod:`experiments.rig.aero_lag_tune` on plants of the lag Monte Carlo's spread under
  a chattering budget (left out, with a note, when missing);
* **hand TSC + NSO** -- the case's hand gains
  (:data:`heli_jax.evaluation.scenarios.AERO_HAND_GAINS`, where ``tuning.optimize``
  starts);
* **LQR+I** -- the lab's law (:func:`heli_jax.laws.lqr_i.lqr_i`, Quanser's weights)
  designed on the linearisation of the model the TSC uses, the rigid-body model
  (:meth:`heli_jax.Rig.model`, 4 states: the rotor lag is not in the design) about
  the target pitch (:func:`tuning.problem.lab_controller`).

The TSC and the NSO use the same rigid-body model: they command thrust as if the
rotors had no lag. **Measured on the rig**: the logged PD and PID runs
(``nominal_pd``, ``nominal_pid`` of the published logs, :mod:`heli_jax.identify.aero_data`),
when present. Their reference, in ``reference.mat``, steps from (0, 0) to
(pi/6, pi/4) = (0.5236, 0.7854) rad at t = 5 s; their rows are computed over the
12 s after that step, against the logged reference, on the logged angles (as the
controller saw them) and the delivered voltages ``clip(V, -24, 24)`` of the
logged commands.

Every row, simulated or measured, on its 500-Hz grid from the step: the ISE of
both angles [rad^2 s]; the settling time per channel in a 2-degree band (the time
after which the error stays within 2 deg, inf if it is outside at the end); the
peak pitch; the RMS delivered voltage per channel; and the chattering family
(:func:`heli_jax.evaluation.metrics.chattering_family`) of the delivered voltages
from 2 s after the step. "Holds" is: both channels settled in the band. It
writes ``comparison.md``, ``comparison.json`` and ``step_response.png`` under
``--out``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

CASE = "aero-step"
TUNED = "tuned_gains.json"  # the Aero's tuned gains (experiments.rig.aero_lag.TUNED), in --tuned-dir
BAND = math.radians(2.0)    # [rad] the settling band
CHATTER_FROM = 2.0          # [s] after the step: the chattering family's window
LOGGED = ("nominal_pd", "nominal_pid")
OUTPUTS = ("comparison.md", "comparison.json", "step_response.png")
LABELS = {"tuned": "tuned TSC + NSO", "hand": "hand TSC + NSO", "lqr_i": "LQR+I",
          "nominal_pd": "PD, measured on the rig", "nominal_pid": "PID, measured on the rig"}


def metrics(t: np.ndarray, e: np.ndarray, V: np.ndarray, theta: np.ndarray) -> dict:
    """The row of one run: ``t`` (n,) from the step, errors ``e`` and voltages ``V`` (n, 2)."""
    from heli_jax.evaluation import metrics as hm
    ts = np.asarray(hm.settling_time(t, e, band=BAND, scale=1.0))
    fam = hm.chattering_family(t, V, CHATTER_FROM)
    return {"ise": float(np.sum(hm.ise(t, e))),
            "settling_time": [float(v) for v in ts],
            "holds": bool(np.all(np.isfinite(ts))),
            "peak_theta": float(np.max(theta)),
            "final_error": [float(v) for v in e[-1]],
            "rms_voltage": [float(v) for v in np.sqrt(np.mean(V ** 2, axis=0))],
            **{k: [float(x) for x in np.asarray(v)] for k, v in fam.items()}}


def controllers(rig, tuned_dir: Path, notes: list) -> dict:
    """``{name: (gains, law or None for the TSC)}`` of the simulated rows."""
    import heli_jax as hj
    from tuning import problem as tp
    out = {}
    path = Path(tuned_dir) / TUNED
    if path.is_file():
        out["tuned"] = (hj.io.load_gains(path), None)
    else:
        notes.append(f"no tuned gains at {path}: the tuned row is left out (run python -m "
                     f"experiments.rig.aero_lag_tune --out {path})")
    out["hand"] = (hj.scenarios.get(CASE).start(), None)
    law = tp.lab_controller(tp.Problem(case=CASE, rig=rig))
    if law is None:
        notes.append(f"rig {rig.name} has no sampled loop: the LQR+I row is left out")
    else:
        out["lqr_i"] = (hj.paper_gains(), law)  # the lab's law ignores the TSC gains
    return out


def horizon() -> float:
    import heli_jax as hj
    return hj.scenarios.get(CASE).horizon


def simulate(rig, gains, law, t_final: float | None = None):
    """One run of the case from its nominal x(0), over ``t_final`` (default the case's
    horizon): ``(t, e (n, 2), V (n, 2), theta)``."""
    import heli_jax as hj
    sc = hj.scenarios.get(CASE)
    plant = rig.plant()
    config = rig.config(hj.SimConfig(dt=1e-3, t_final=t_final or sc.horizon))
    config = config.replace(save_every=config.control_every)   # the loop's own grid
    x0 = np.concatenate([sc.x0, np.zeros(plant.n_state - 4)])
    tr = hj.simulate(gains, sc.reference(), x0, x_hat0=sc.observer_start(np.asarray(sc.x0),
                                                                          config),
                     params=plant, model_params=rig.model(), config=config, controller=law)
    x, ref = np.asarray(tr.x, float), np.asarray(tr.ref, float)
    return np.asarray(tr.t, float), x[:, [0, 2]] - ref, np.asarray(tr.V, float), x[:, 0]


def measured(root: Path, run: str, v_max, t_final: float | None = None):
    """The logged run over ``t_final`` (default the case's horizon) after its reference
    step: ``(t, e, V delivered, theta)``, and the step's time and target."""
    from heli_jax.identify.log_mat import load_matrix
    ref = load_matrix(root / run / "reference.mat")
    y = load_matrix(root / run / "measurements.mat")
    cmd = load_matrix(root / run / "real_control.mat")
    t = ref[0]
    steps = np.flatnonzero(np.any(np.diff(ref[1:3], axis=1) != 0, axis=0))
    if steps.size == 0:
        raise ValueError(f"{root / run / 'reference.mat'}: the logged reference never steps")
    k = int(steps[0]) + 1
    end = k + int(round((t_final or horizon()) / (t[1] - t[0]))) + 1
    sl = slice(k, min(end, t.size))
    e = (y[1:3, sl] - ref[1:3, sl]).T
    V = np.clip(cmd[1:3, sl].T, -np.asarray(v_max), np.asarray(v_max))
    step = {"at_s": float(t[k]), "to": [float(v) for v in ref[1:3, k]]}
    return (t[sl] - t[k], e, V, y[1, sl]), step


def main(rig, out: Path, tuned_dir: Path, data: Path | None, plots: bool = True,
         t_final: float | None = None) -> dict:
    """Simulate, read the logs, and write the comparison over ``t_final`` (default the
    case's horizon); returns what it wrote."""
    import heli_jax as hj
    notes, rows, curves = [], {}, {}
    for name, (gains, law) in controllers(rig, tuned_dir, notes).items():
        curves[name] = simulate(rig, gains, law, t_final)
        rows[name] = dict(metrics(*curves[name]), kind="simulated")
    steps = {}
    if data is None:
        notes.append("measured rows left out: " + hj.identify.aero_data.where_to_get())
    else:
        for run in LOGGED:
            curves[run], steps[run] = measured(data, run, rig.v_max, t_final)
            rows[run] = dict(metrics(*curves[run]), kind="measured on the rig")
    hand = dict(zip(("T", "kappa", "l", "D"), hj.scenarios.get(CASE).start_gains))
    res = {"case": CASE, "rig": rig.name, "horizon_s": t_final or horizon(), "band_rad": BAND,
           "chattering_from_s": CHATTER_FROM, "hand_gains": hand, "rows": rows,
           "logged_steps": steps, "notes": notes,
           "lqr_i_design": "Quanser's LQR+I weights on the rigid-body model's linearisation "
                           f"at theta = {hj.scenarios.get(CASE).design_pitch} rad (4 states, "
                           "no rotor lag)"}
    hj.io.write_json(out / "comparison.json", res)
    hj.io.atomic_write_bytes(out / "comparison.md", table(res).encode("utf-8"))
    if plots:
        figure(out / "step_response.png", curves)
    return res


def table(res: dict) -> str:
    """The markdown comparison (one row per controller)."""
    def f(v, spec="{:.3g}"):
        return "inf" if not math.isfinite(v) else spec.format(v)

    def pair(v, spec="{:.3g}"):
        return " / ".join(f(x, spec) for x in v)

    lines = [f"# {res['case']} on {res['rig']}", "",
             f"Step from rest at (0, 0) to (0.524, 0.785) rad; {res['horizon_s']:g} s from the "
             f"step; settling band 2 deg; chattering from {res['chattering_from_s']:g} s. "
             "Simulated: the identified plant with its rotor lag, sampled loop at 500 Hz, "
             "encoders, +-24 V. Pairs are pitch / yaw.", "",
             "| controller | kind | holds | ISE [rad² s] | settling time [s] | peak θ [rad] | "
             "RMS V [V] | chattering [V/s] | RMS dV/dt [V/s] | power above 10 Hz |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in res["rows"].items():
        lines.append(f"| {LABELS[name]} | {r['kind']} | {'yes' if r['holds'] else 'no'} | "
                     f"{f(r['ise'], '{:.4f}')} | {pair(r['settling_time'], '{:.2f}')} | "
                     f"{f(r['peak_theta'], '{:.3f}')} | {pair(r['rms_voltage'], '{:.1f}')} | "
                     f"{pair(r['chattering'], '{:.0f}')} | {pair(r['slew_rms'], '{:.0f}')} | "
                     f"{pair([100 * v for v in r['high_band_share']], '{:.1f}')} % |")
    lines += ["", "Hand gains: " + ", ".join(f"{k} = {v:g}" for k, v in
                                             res["hand_gains"].items()) + ".",
              f"LQR+I: {res['lqr_i_design']}."]
    for run, s in res["logged_steps"].items():
        lines.append(f"{LABELS[run]}: the logged reference steps to ({s['to'][0]:.4f}, "
                     f"{s['to'][1]:.4f}) rad at t = {s['at_s']:g} s; its row starts there.")
    lines += [f"Note: {n}" for n in res["notes"]]
    return "\n".join(lines) + "\n"


def figure(path: Path, curves: dict) -> None:
    """Pitch, yaw and both voltages of every row against time from the step."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for i, (name, (t, e, V, _)) in enumerate(curves.items()):
        style = dict(color=f"C{i}", lw=1.0, ls="--" if name in LOGGED else "-")
        target = (0.524, 0.785)
        for j in range(2):
            ax[0, j].plot(t, e[:, j] + target[j], label=LABELS[name], **style)
            ax[1, j].plot(t, V[:, j], **style)
    for j, axis in enumerate(("θ [rad]", "α [rad]")):
        ax[0, j].axhline((0.524, 0.785)[j], color="k", lw=0.5)
        ax[0, j].set_ylabel(axis)
        ax[1, j].set_ylabel(("V_p", "V_y")[j] + " delivered [V]")
        ax[1, j].set_xlabel("time from the step [s]")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle("aero-step: simulated on the identified Aero (solid), measured on the rig "
                 "(dashed)")
    save_figure(fig, path)
    plt.close(fig)


def cli(argv=None) -> int:
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.rig.aero",
                       description="The Aero's step: tuned and hand TSC + NSO and LQR+I "
                                   "simulated, the logged PD and PID runs measured.")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rig", default=None, help="a rig preset (default quanser_aero)")
    g.add_argument("--rig-file", default=None, metavar="F", help="a rig file (.toml or .json)")
    p.add_argument("--out", default=None, help="output folder (default results/rig/<rig>)")
    p.add_argument("--tuned-dir", default=None,
                   help=f"where the tuned {TUNED} is (default the output folder)")
    p.add_argument("--no-data", action="store_true", help="leave the measured rows out")
    p.add_argument("--no-plots", action="store_true", help="skip step_response.png")
    p.add_argument("--t-final", type=float, default=None,
                   help="horizon from the step [s] (default the case's 12 s; shorter for tests)")
    args = p.parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()
    import heli_jax as hj
    from heli_jax.identify import aero_data
    try:
        rig = hj.load_rig(args.rig_file) if args.rig_file else hj.get_rig(args.rig or
                                                                           "quanser_aero")
        if rig.v_max is None or rig.control_rate is None:
            raise ValueError(f"rig {rig.name} has no voltage limits or loop rate: the Aero "
                             "comparison needs both")
        out = hj.io.prepare_output_dir(Path("results") / "rig" / rig.name if args.out is None
                                       else args.out, writes=OUTPUTS, reads=(args.rig_file,))
        res = main(rig, out, Path(args.tuned_dir) if args.tuned_dir else out,
                   None if args.no_data else aero_data.find(), plots=not args.no_plots,
                   t_final=args.t_final)
    except ValueError as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    print(table(res), end="")
    print(f"wrote {', '.join(OUTPUTS[:2 if args.no_plots else 3])} to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(cli, "experiments.rig.aero")
