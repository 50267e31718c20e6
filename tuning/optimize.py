"""Tune the TSC + NSO gains by gradient descent through the closed loop (command line).

    python -m tuning.optimize --case tracking
    python -m tuning.optimize --rig quanser_2dof --case rig-tracking

Tunes ``T_1..T_4``, ``kappa_1, kappa_2``, ``l_1, l_2`` (and ``D_2, D_4`` with
``--tune-D``) in log space with optax Adam, on fresh batches of disturbance
seeds x perturbed initial states, against the cost of :mod:`heli_jax.evaluation.cost`.
Gains are selected on a held-out set (never trained on) and reported on it and
on a second, untouched test set. Outputs go to ``results/tuning/<case>/``:
``gains.json``, ``history.csv``, ``summary.json``, ``trajectories.png``,
``cost.png`` and a resumable ``checkpoint.npz``, all or nothing (the previous
results stay if the run fails or is interrupted). Ctrl-C, at any moment, exits
130 with one line; ``checkpoint.npz`` then holds the best gains so far and
``--resume`` continues.

On a rig (``--rig NAME`` or ``--rig-file PATH``) the loop is the rig's
(voltage limits, encoders, the sampled-data loop at its rate, its pitch range),
the lab's LQR+I is reported beside the paper's and the tuned gains, and the
outputs go to ``results/rig/<rig>/<case>/`` with a ``table.md``.

The flags are the fields of :class:`tuning.options.TuneOptions`; the run is
:func:`tuning.run.run`; the design is described in ``docs/tuning.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

from heli_jax.cli.io import ArgumentParser

from .options import TuneOptions, UsageError, field_type, flag, usage_errors


OUTPUTS = ("gains.json", "history.csv", "summary.json", "trajectories.png", "cost.png",
           "table.md", "checkpoint.npz")


def build_parser() -> argparse.ArgumentParser:
    """One flag per :class:`TuneOptions` field, plus ``--config``; nothing defaults here."""
    p = ArgumentParser(
        prog="python -m tuning.optimize", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--config", default=argparse.SUPPRESS,
                   help="JSON or TOML file of settings (keys as the flags, '-' or '_'); "
                        "flags given on the command line override it")
    for f in dataclasses.fields(TuneOptions):
        typ, _ = field_type(f)
        help_ = f"{f.metadata['help']} (default: {f.default})".replace("%", "%%")
        if typ is bool:
            p.add_argument(flag(f.name), dest=f.name, action=argparse.BooleanOptionalAction,
                           default=argparse.SUPPRESS, help=help_)
        else:
            choices = f.metadata["choices"]
            p.add_argument(flag(f.name), dest=f.name, type=typ, choices=choices,
                           default=argparse.SUPPRESS, help=help_,
                           metavar=None if choices else f.name.upper())
    return p


def resolve_options(argv: list[str] | None) -> TuneOptions:
    """Defaults <- config file <- command-line flags, validated.

    Raises:
      UsageError: for a bad config file or value (argparse itself exits 2 on
        an unknown flag or a value it cannot parse).
    """
    from heli_jax.cli.io import load_config_file

    flags = vars(build_parser().parse_args(argv))
    if "config" in flags:
        path = flags.pop("config")
        with usage_errors():
            file_values = load_config_file(path)
        return TuneOptions.from_mapping(file_values, f"config file {path}", **flags)
    return TuneOptions.create(**flags)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 on bad input, 130 if interrupted)."""
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir
    try:
        opts = resolve_options(argv)
        # Before any simulation (and before JAX starts); the config and rig files it read
        # must not be among the outputs.
        prepare_output_dir(opts.out_dir, writes=OUTPUTS, reads=(opts.rig_file,))
    except (UsageError, OutputError) as e:
        print(f"tuning.optimize: error: {one_line(e)}", file=sys.stderr)
        return 2
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    from .run import run  # imports jax: after argument parsing, so --help is instant
    try:
        summary = run(opts)
    except (UsageError, OutputError) as e:   # a checkpoint that does not fit, say
        print(f"tuning.optimize: error: {one_line(e)}", file=sys.stderr)
        return 2
    if summary["interrupted"]:
        print(f"tuning.optimize: interrupted (exit 130): {opts.out_dir}/checkpoint.npz holds "
              f"the best gains so far; --resume continues", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "tuning.optimize")
