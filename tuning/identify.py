"""Identify a rig's eq. (1) parameters from logs of voltages and angles (command line).

    python -m tuning.identify --data log.csv --rig quanser_2dof --out results/identify/mine
    python -m tuning.identify --data run1/ --data run2/ --mapping setup.toml --rig-file my.toml

The log formats are in ``docs/identify.md``: CSV (columns ``t, V_p, V_y,
theta, alpha``, optional ``experiment``) or MATLAB/QUARC "To File" ``.mat``
files, with a ``--mapping`` saying which row or column is which signal;
``--data`` repeats for several runs. Each run is checked against the rig
before the fit (``--allow-*`` override the checks). The rig (``--rig`` or
``--rig-file``) is the initial guess; its hardware and mass carry over. Writes into ``--out``
(default ``results/identify/<rig>``): ``rig.toml`` (the identified rig, for
``python -m tuning.optimize --rig-file``), ``identify.json`` (combinations,
uncertainties, conditioning, residuals, warnings, settings) and
``heldout.png`` (measured against simulated angles on the held-out windows).
A bad log is one line on stderr (exit 2) and nothing is written. The method
is :mod:`heli_jax.identify.identification`.

Exit status: 0 -- every combination identified by a converged fit of full
rank; 3 -- the fit finished but cannot stand as a rig (it did not converge, its
Jacobian is rank-deficient, or a combination is not identified): the summary
and ``identify.json`` (``status``) say why and which parameters would carry the
initial guess, ``heldout.png`` is written and ``rig.toml`` is not; 2 -- bad
input (nothing written); 130 -- interrupted (nothing written).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from heli_jax.cli.io import ArgumentParser
from heli_jax.identify.log_sources import add_log_arguments


OUTPUTS = ("rig.toml", "identify.json", "heldout.png")
EXIT_INCOMPLETE = 3   # the fit finished, but not every number of a rig file was identified


def build_parser() -> argparse.ArgumentParser:
    """The flags (``--help`` documents each)."""
    p = ArgumentParser(prog="python -m tuning.identify", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_log_arguments(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rig", default=None, help="initial-guess rig preset (paper, "
                   "quanser_2dof); quanser_2dof when neither --rig nor --rig-file is given")
    g.add_argument("--rig-file", default=None, help="initial-guess rig file (TOML or JSON)")
    p.add_argument("--out", default=None, help="output directory (default "
                   "results/identify/<rig>)")
    p.add_argument("--window", type=float, default=5.0, help="shooting window [s]")
    p.add_argument("--holdout-every", type=int, default=5,
                   help="every n-th window is held out for validation")
    p.add_argument("--max-iter", type=int, default=60, help="Levenberg-Marquardt iterations")
    p.add_argument("--rel-std-limit", type=float, default=0.10,
                   help="a combination with a larger relative uncertainty is not identified")
    p.add_argument("--no-reweight", action="store_true", help="skip the second pass that "
                   "weights each channel by its residual level (the noise beyond quantisation)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def plot_heldout(path: Path, heldout: list, n_max: int = 4) -> None:
    """Measured against simulated (fitted and initial-guess) angles on held-out windows."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from heli_jax.cli.io import save_figure

    shown = heldout[:n_max]
    fig, axes = plt.subplots(2, len(shown), figsize=(3.6 * len(shown), 5), squeeze=False)
    for j, (t, y, y_sim, y_0) in enumerate(shown):
        for i, name in enumerate(("θ [rad]", "α [rad]")):
            ax = axes[i, j]
            ax.plot(t, y[:, i], "k.", ms=1.5, label="measured")
            ax.plot(t, y_sim[:, i], "C0-", lw=1.2, label="identified")
            ax.plot(t, y_0[:, i], "C3--", lw=1.0, label="initial guess")
            ax.set_xlabel("t [s]")
            if j == 0:
                ax.set_ylabel(name)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("held-out windows: measured vs simulated from the window's start")
    save_figure(fig, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    from heli_jax.cli.io import (OutputError, as_recorded, one_line, prepare_output_dir,
                                 write_json)
    args = build_parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)

    def fail(msg):
        print(f"tuning.identify: error: {one_line(msg)}", file=sys.stderr)
        return 2

    from heli_jax.identify import identification as idf
    from heli_jax.model import rig as hr
    from heli_jax.identify.log_sources import allow_from_args, check_logs, read_logs
    from heli_jax.identify.logs import join_logs
    from .options import resolve_rig
    try:
        rig = resolve_rig(args.rig, args.rig_file, default="quanser_2dof")
        if rig.terms:       # this fit is of eq. (1)'s constants alone
            raise ValueError(f"rig {rig.name} has Aero plant terms ({', '.join(rig.terms)}) "
                             "that this eq. (1) fit leaves out; an Aero's plant is fitted by "
                             "python -m tuning.identify_aero (docs/aero.md)")
        options = idf.IdentifyOptions(window=args.window, holdout_every=args.holdout_every,
                                      max_iter=args.max_iter, rel_std_limit=args.rel_std_limit,
                                      reweight=not args.no_reweight)
        runs = read_logs(args.data, args.mapping, min_samples=10,
                         ignore_rates=args.ignore_rates)
        idf.make_windows(join_logs(runs), options)  # too short a log fails here, before output
        log = join_logs(check_logs(runs, rig, allow_from_args(args)))
        log = dataclasses.replace(log, source=as_recorded(log.source))
        inputs = [f for spec in args.data for f in spec.split(",")] + list(args.mapping or [])
        out = prepare_output_dir(f"results/identify/{rig.name}" if args.out is None else args.out,
                                 writes=OUTPUTS, reads=(args.rig_file, *inputs))
    except (ValueError, OutputError) as e:
        return fail(e)
    for note in log.notes:
        print(f"note: {one_line(note)}", file=sys.stderr)
    from tqdm.auto import tqdm
    from heli_jax.identify.rig_identify import identify
    bar = tqdm(desc="identify", unit="it", disable=args.no_progress)

    def progress(it, cost):
        bar.update(1)
        bar.set_postfix(cost=f"{cost:.6g}")
    try:
        result = identify(log, rig, options, progress)
    except ValueError as e:
        bar.close()
        return fail(e)
    bar.close()
    complete = result.report["status"]["complete"]
    if complete:   # a rig file holds identified numbers only
        hr.save_rig(result.rig, out / "rig.toml")
    write_json(out / "identify.json", dict(result.report, rig=result.rig.to_dict(),
                                           rig_file="rig.toml" if complete else None,
                                           initial_rig=rig.name))
    plot_heldout(out / "heldout.png", result.heldout)
    _print(result.report, out)
    return 0 if complete else EXIT_INCOMPLETE


def _print(report: dict, out: Path) -> None:
    from .reporting import fmt, fmt_all
    print(f"{'combination':>12} {'initial':>11} {'identified':>12} {'rel. std':>9}")
    for name, c in report["combinations"].items():
        rel = "not ident." if not c["identified"] else f"{fmt(c['rel_std'], '{:.3f}', 100)} %"
        print(f"{name:>12} {c['initial']:11.5g} {c['value']:12.6g} {rel:>10}")
    res = report["residuals"]
    print(f"held-out RMS residual (theta, alpha): {fmt_all(res['heldout_rms_rad'])} rad "
          f"(initial guess {fmt_all(res['heldout_rms_initial_rad'])})")
    cond = report["conditioning"]["cond"]
    print(f"condition number {fmt(cond) if cond is not None else 'undefined (nothing excited)'}"
          f"; {report['wall_time_s']:.1f} s")
    for w in report["warnings"]:
        print(f"warning: {w}")
    status = report["status"]
    if status["complete"]:
        print(f"wrote {out}/rig.toml, identify.json, heldout.png")
        return
    guessed = ", ".join(status["params_from_initial_guess"]) or "none"
    print(f"not a rig: {'; '.join(status['problems'])}; rig.toml not written (parameters that "
          f"would carry the initial guess: {guessed}); wrote {out}/identify.json, heldout.png "
          f"(exit status {EXIT_INCOMPLETE})")


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "tuning.identify", complete=(0, EXIT_INCOMPLETE))
