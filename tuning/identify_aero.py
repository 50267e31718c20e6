"""Identify a Quanser Aero plant from its logs and validate it on logs it was not fitted on.

    python -m tuning.identify_aero                                    # the default split
    python -m tuning.identify_aero --data open_loop --data nominal_pid --validate nominal_pd

The logs are the published Quanser Aero runs (``open_loop``, ``nominal_pd``,
``nominal_pid``: :mod:`heli_jax.identify.aero_data` says where they come from),
read from ``--root`` (default: ``$HELI_JAX_AERO_DATA`` or ``../shared/data/quanser_aero``)
through the mappings in ``mappings/``; they are never copied. ``--data`` names the
training logs and ``--validate`` the held-out ones (each repeatable): a name of that set,
or a path, to a CSV log in the project's columns or to a folder laid out as one of the
lab's runs (:func:`heli_jax.identify.aero_fit.load_runs`); a path's log is named by
its file or folder name in the outputs. The method is
:mod:`heli_jax.identify.aero_fit` (output error, staged; its docstring). ``--start
PLANT_TOML`` re-identifies from a plant identified before, with a prior around it
(``--prior``, weight :data:`~heli_jax.identify.aero_fit.DEFAULT_PRIOR` by default) that
keeps what the new logs leave undetermined, and the rotors' coefficients in the start's
ratios, times one fitted factor per axis (an inertia's change; ``--free-rotors`` fits
them one by one).

Writes into ``--out`` (default ``results/rig/quanser_aero``), checked before any work:

* ``identify.json`` -- the structure, each fitted quantity with its standard error, the
  stages and whether each converged, the quantities at a bound and those whose sign
  contradicts their physics (``unphysical``), and ``validation``: one
  entry ``{"log", "horizon_s", "fit_theta", "fit_alpha"}`` (NRMSE fit %) per log and
  horizon (0.5, 2 and 5 s, and the whole run of the open-loop log); ``role`` says
  whether the log was fitted on or held out;
* ``identified_plant.toml`` -- the plant (:func:`heli_jax.model.aero.load` reads it);
* ``predictions/<log>.csv`` -- ``t,theta,alpha,theta_hat,alpha_hat`` at H = 2 s, so the
  fit can be recomputed, and ``predictions/<log>.png``, measured against predicted. They
  hold the logged angles, so the project never commits them (``.gitignore``): the logs'
  repository states no licence.

Exit status: 0 -- every stage converged; 3 -- a stage spent its evaluation budget (the
outputs are written and say so); 2 -- bad input or no logs; 130 -- interrupted.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from heli_jax.cli.io import ArgumentParser

OUTPUTS = ("identify.json", "identified_plant.toml", "predictions")
EXIT_NOT_CONVERGED = 3
PREDICTION_H = 2.0
DEFAULT_DATA, DEFAULT_VALIDATE = ["open_loop", "nominal_pd"], ["nominal_pid"]


def build_parser() -> argparse.ArgumentParser:
    """The flags (``--help`` documents each)."""
    p = ArgumentParser(prog="python -m tuning.identify_aero",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", action="append", default=None, metavar="LOG",
                   help="a training log (repeat): a name of the published set, a CSV log "
                        "(columns t, V_p, V_y, theta, alpha) or a folder laid out as one of "
                        "the lab's runs; default: open_loop and nominal_pd")
    p.add_argument("--validate", action="append", default=None, metavar="LOG",
                   help="a held-out log (repeat), as --data; default: nominal_pid")
    p.add_argument("--root", default=None, help="the folder of the logs")
    p.add_argument("--terms", default=None, help="comma-separated plant terms "
                   "(default: --start's, else heli_jax.identify.aero_fit.FIT_TERMS)")
    p.add_argument("--start", default=None, metavar="PLANT_TOML",
                   help="first guess: a plant file (identified_plant.toml of an earlier "
                        "run, say), its lags kept where the logs have no rotor speeds")
    p.add_argument("--prior", type=float, default=None,
                   help="with --start: the weight of the prior that keeps each quantity near "
                        "the start's value (heli_jax.identify.aero_fit.fit); 0 drops it; "
                        "default: aero_fit.DEFAULT_PRIOR")
    p.add_argument("--free-rotors", action="store_true",
                   help="with --start: fit the rotors' coefficients (K_pp..K_yy, r_pp..r_yy) "
                        "one by one, not as the start's times one factor per axis")
    p.add_argument("--hold", default="tau_p", help="lags kept at the rotor speeds' values "
                   "in the last stage (tau_p, tau_y, comma-separated; '' frees both)")
    p.add_argument("--window", type=float, default=2.0, help="fit window [s]")
    p.add_argument("--max-nfev", default="40,120",
                   help="evaluations of the two fit stages: lags held, then all free")
    p.add_argument("--estimate-starts", action="store_true",
                   help="in the last stage, also fit each window's start (angles and rates), "
                        "which the encoders' steps bias")
    p.add_argument("--out", default="results/rig/quanser_aero",
                   help="output directory")
    return p


def _checked(args: argparse.Namespace):
    """``(train, held, terms, hold, budget, start)`` from the flags; ``ValueError`` naming
    the flag."""
    from heli_jax.identify import aero_data, aero_fit
    from heli_jax.model.aero import TERMS
    from heli_jax.cli.io import did_you_mean
    train = args.data or DEFAULT_DATA
    held = args.validate or DEFAULT_VALIDATE
    for flag, names in (("--data", train), ("--validate", held)):
        for n in names:
            if n not in aero_data.RUNS and not Path(n).exists():
                raise ValueError(f"{flag} {n!r} is not a log of the Quanser Aero set "
                                 f"{sorted(aero_data.RUNS)}{did_you_mean(n, aero_data.RUNS)}, "
                                 f"a CSV file or a run folder")
    both = sorted(set(train) & set(held))
    if both:
        raise ValueError(f"--validate {both[0]!r} is also a training log (--data): "
                         f"a held-out log must not be fitted on")
    stems = [_stem(n) for n in train + held]
    twice = sorted({n for n in stems if stems.count(n) > 1})
    if twice:
        raise ValueError(f"two logs are named {twice[0]!r} (a path's file or folder name): "
                         f"rename one")
    start = None
    if args.start is not None:
        from heli_jax.model import aero
        plant = aero.load(args.start)                 # ValueError naming the file and key
        start = aero_fit.values_of(plant)
    default = aero_fit.FIT_TERMS if start is None else tuple(sorted(plant.terms))
    terms = default if args.terms is None else tuple(t for t in args.terms.split(",") if t)
    unknown = sorted(set(terms) - set(TERMS))
    if unknown:
        raise ValueError(f"--terms: unknown {unknown}; choose from {list(TERMS)}")
    if "reaction" in terms and "lag" not in terms:
        raise ValueError("--terms: reaction needs lag (it is driven by the rotor states)")
    hold = tuple(h for h in args.hold.split(",") if h)
    if set(hold) - {"tau_p", "tau_y"}:
        raise ValueError(f"--hold: tau_p, tau_y or '', got {args.hold!r}")
    try:
        budget = tuple(int(v) for v in args.max_nfev.split(","))
    except ValueError:
        budget = ()
    if len(budget) != 2 or min(budget) < 1:
        raise ValueError(f"--max-nfev must be two integers >= 1, got {args.max_nfev!r}")
    if args.prior is None:
        args.prior = aero_fit.DEFAULT_PRIOR
    if not args.prior >= 0:
        raise ValueError(f"--prior must be >= 0, got {args.prior}")
    if not args.window > 0:
        raise ValueError(f"--window must be > 0 [s], got {args.window}")
    return train, held, terms, hold, budget, start


def _stem(name: str) -> str:
    """A log's name in the outputs: the set's name, or a path's file or folder name."""
    from heli_jax.identify import aero_data
    return name if name in aero_data.RUNS else Path(name.rstrip("/")).stem


def plot_prediction(path: Path, table, name: str) -> None:
    """Measured against predicted angles at H = 2 s over the whole log."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for i, label in enumerate(("θ [rad]", "ψ [rad]")):
        axes[i].plot(table[:, 0], table[:, 1 + i], "k-", lw=0.8, label="measured")
        axes[i].plot(table[:, 0], table[:, 3 + i], "C0-", lw=0.8,
                     label=f"predicted, restarted every {PREDICTION_H:g} s")
        axes[i].set_ylabel(label)
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{name}: measured vs simulated from the measured state")
    save_figure(fig, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (module docstring)."""
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir
    args = build_parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)

    def fail(msg) -> int:
        print(f"tuning.identify_aero: error: {one_line(msg)}", file=sys.stderr)
        return 2
    import jax
    jax.config.update("jax_enable_x64", True)    # the fit's residuals span 1e-4 to 1 rad
    from heli_jax.identify import aero_data, aero_fit
    try:
        train, held, terms, hold, budget, start = _checked(args)
        root = Path(args.root) if args.root else aero_data.find()
        paths = [n for n in train + held if n not in aero_data.RUNS]
        if len(paths) < len(train + held) and (root is None or not root.is_dir()):
            raise ValueError(aero_data.where_to_get() if root is None
                             else f"--root {str(root)!r} is not a folder")
        out = prepare_output_dir(args.out, writes=OUTPUTS,
                                 reads=(str(root) if root else None, args.start, *paths))
        runs = {_stem(n): r for n, r in aero_fit.load_runs(train + held, root).items()}
        train = [_stem(n) for n in train]
        for n in train:
            length = (len(runs[n].y) - 1) * runs[n].dt
            if args.window > length:
                raise ValueError(f"--window {args.window:g} s is longer than the training log "
                                 f"{n} ({length:.1f} s): it holds no window to fit")
    except (ValueError, OSError, OutputError) as e:
        return fail(e)
    t0 = time.perf_counter()
    final, stages = aero_fit.identify([runs[n] for n in train], terms, args.window, budget,
                                      hold=hold, estimate_starts=args.estimate_starts,
                                      start=start, prior=args.prior,
                                      scale_rotors=start is not None and not args.free_rotors)
    wall = time.perf_counter() - t0
    report = _report(args, final, stages, runs, train, terms, hold, wall)
    _write(out, report, final, runs, aero_data)
    _print(report, out)
    return 0 if report["converged"] else EXIT_NOT_CONVERGED


def _report(args, final, stages, runs, train, terms, hold, wall) -> dict:
    """What ``identify.json`` holds (module docstring)."""
    from heli_jax.identify import aero_fit
    rows = aero_fit.validation(final.plant, runs)
    for r in rows:
        r["role"] = "training" if r["log"] in train else "held out"
    stage_rows = []
    for name, st in stages:
        if isinstance(st, aero_fit.FitResult):
            stage_rows.append(dict(stage=name, converged=st.converged, evaluations=st.nfev,
                                   cost=st.cost, message=st.message, wall_s=st.wall_s,
                                   at_bounds=list(st.at_bounds)))
        else:
            stage_rows.append(dict(stage=name, tau_p=st[0], tau_y=st[1]))
    scaled = ({n: g for g, row in aero_fit.ROTOR_ROWS.items() for n in row}
              if args.start is not None and not args.free_rotors else {})
    fitted = aero_fit.free_names(terms) + (tuple(aero_fit.ROTOR_ROWS) if scaled else ())
    quantities = {n: dict(value=final.values[n], std=final.std.get(n),
                          held=n not in final.std and n not in scaled,
                          at_bound=n in final.at_bounds, **(
                              {"scaled_by": scaled[n]} if n in scaled else {}))
                  for n in fitted}
    return dict(command="python -m tuning.identify_aero " + " ".join(
                    [f"--data {n}" for n in args.data or DEFAULT_DATA]
                    + [f"--validate {n}" for n in args.validate or DEFAULT_VALIDATE]
                    + [f"--hold '{args.hold}'", f"--window {args.window:g}",
                       f"--max-nfev {args.max_nfev}"]
                    + (["--estimate-starts"] if args.estimate_starts else [])
                    + ([f"--start {args.start}", f"--prior {args.prior:g}"]
                       + (["--free-rotors"] if args.free_rotors else []) if args.start
                       else [])),
                terms=sorted(terms), held=list(hold), per_unit_inertia=True,
                converged=all(s.get("converged", True) for s in stage_rows),
                at_bounds=list(final.at_bounds), unphysical=aero_fit.unphysical(final.values),
                quantities=quantities, stages=stage_rows,
                validation=rows, wall_time_s=wall,
                std_note="least-squares standard errors with white residuals: output-error "
                         "residuals are correlated in time, so these understate the spread")


def _write(out: Path, report: dict, final, runs: dict, aero_data) -> None:
    from heli_jax.cli.io import atomic_write_bytes, write_json
    from heli_jax.identify import aero_fit
    from heli_jax.model.aero import dumps
    import numpy as np
    write_json(out / "identify.json", report)
    status = "converged" if report["converged"] else "NOT converged"
    at = f", at a bound: {', '.join(final.at_bounds)}" if final.at_bounds else ""
    source = (f"{report['command']} on the Quanser Aero logs of {aero_data.REPOSITORY} "
              f"(commit {aero_data.COMMIT[:12]}); per unit inertia; {status}{at}")
    atomic_write_bytes(out / "identified_plant.toml", dumps(final.plant, source).encode())
    for name, run in runs.items():
        table = aero_fit.prediction_table(final.plant, run, PREDICTION_H)
        lines = ["t,theta,alpha,theta_hat,alpha_hat"] + [
            ",".join(f"{v:.9g}" for v in row) for row in np.asarray(table)]
        atomic_write_bytes(out / "predictions" / f"{name}.csv", ("\n".join(lines) + "\n").encode())
        plot_prediction(out / "predictions" / f"{name}.png", table, name)


def _print(report: dict, out: Path) -> None:
    print(f"identification: {report['wall_time_s']:.0f} s (compile included); terms: "
          f"{', '.join(report['terms'])}")
    for st in report["stages"]:
        if "converged" in st:
            verdict = "converged" if st["converged"] else "NOT converged (budget spent)"
            bounds = f"; at a bound: {', '.join(st['at_bounds'])}" if st["at_bounds"] else ""
            print(f"  {st['stage']}: {verdict}, {st['evaluations']} evaluations, "
                  f"cost {st['cost']:.5g}{bounds}")
        else:
            print(f"  {st['stage']}: tau_p {st['tau_p']:.4f} s, tau_y {st['tau_y']:.4f} s")
    print("quantity     value     std error")
    for n, q in report["quantities"].items():
        std = ("held" if q["held"] else f"x {q['scaled_by']}" if "scaled_by" in q
               else f"{q['std']:.3g}")
        print(f"{n:>8} {q['value']:10.4g} {std:>12}{'  (at a bound)' if q['at_bound'] else ''}")
    print("| log | role | horizon [s] | fit θ [%] | fit ψ [%] |\n|---|---|---|---|---|")
    for r in report["validation"]:
        print(f"| {r['log']} | {r['role']} | {r['horizon_s']:g} | {r['fit_theta']:.1f} | "
              f"{r['fit_alpha']:.1f} |")
    for n in report["unphysical"]:
        print(f"warning: {n} = {report['quantities'][n]['value']:.4g} has the wrong sign for "
              f"its physics (a rotor drives its own axis forwards): check the log's mapping")
    print(f"wrote {out}/identify.json, identified_plant.toml, predictions/")


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "tuning.identify_aero", complete=(0, EXIT_NOT_CONVERGED))
