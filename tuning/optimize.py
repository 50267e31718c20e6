"""Tune the TSC + NSO gains by gradient descent through the closed loop.

    python -m tuning.optimize --case tracking

Tunes ``T_1..T_4``, ``kappa_1, kappa_2``, ``l_1, l_2`` (and ``D_2, D_4`` with
``--tune-D``) in log space with optax Adam, on fresh batches of disturbance
seeds x perturbed initial states, against the cost of :mod:`heli_jax.cost`.
Gains are selected on a held-out set (never trained on) and reported on it and
on a second, untouched test set. Outputs go to ``results/tuning/<case>/``:
``gains.json``, ``history.csv``, ``summary.json``, ``trajectories.png``,
``cost.png`` and a resumable ``checkpoint.npz``. Ctrl-C saves the best gains so far.
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

SPEC: list[tuple[str, Any, Any, str, tuple | None]] = [
    # (name, type, default, help, choices)
    ("case", str, "tracking", "paper case: tracking (Case 2, sin t / cos t) or regulation "
     "(Case 1, set-point (1, 2))", ("tracking", "regulation")),
    ("iterations", int, 120, "number of optimiser steps", None),
    ("lr", float, 0.08, "Adam learning rate in log-gain space (0.08 ~ 8 %% per step)", None),
    ("schedule", str, "cosine", "learning-rate schedule", ("constant", "cosine", "exponential")),
    ("batch", int, 16, "training samples per step (disturbance seed x initial state)", None),
    ("heldout", int, 64, "held-out samples for selection and reporting", None),
    ("test", int, 64, "untouched test samples, evaluated once at the end", None),
    ("seed", int, 0, "base seed; training, held-out, test and calibration keys derive from it",
     None),
    ("horizon", float, 4.0, "training horizon [s] (a truncated window of the 10 s task)", None),
    ("eval_horizon", float, 10.0, "held-out / test horizon [s]", None),
    ("dt", float, 1e-3, "integration step [s] (RK4)", None),
    ("rho", float, 0.1, "weight of the effort term (mean squared voltage / the paper's)", None),
    ("w_obs", float, 0.0, "weight of the observer-error term", None),
    ("v_max", float, None, "actuator saturation |V| <= v_max [V] (off by default; e.g. 24)",
     None),
    ("w_sat", float, 1.0, "weight of the commanded-beyond-v_max term (with --v-max)", None),
    ("tune_D", bool, False, "also tune the robust gains D_2, D_4", None),
    ("estimator", str, "clip", "gradient aggregation: clip (median-clipped mean) or mean",
     ("clip", "mean")),
    ("clip_factor", float, 3.0, "per-sample gradients are clipped to this x the median norm",
     None),
    ("ic_spread", float, 0.5, "initial states: paper x(0) + U(-s, s) per component", None),
    ("dist_bound", float, 2.0, "bound of the piecewise-constant random disturbance [rad/s^2]",
     None),
    ("precision", str, "float32", "floating-point precision", ("float32", "float64")),
    ("eval_every", int, 10, "held-out evaluation (and best-gain selection) every N steps", None),
    ("checkpoint_every", int, 10, "write checkpoint.npz every N steps", None),
    ("fd_check", str, "start", "compare the gradient with central finite differences of the "
     "held-out cost: at the start, at start and end, or never", ("none", "start", "both")),
    ("fd_step", float, 0.02, "finite-difference step in log-gain space", None),
    ("out", str, None, "output directory (default results/tuning/<case>[_vmax<V>])", None),
    ("resume", bool, False, "continue from <out>/checkpoint.npz", None),
    ("progress", bool, True, "show a progress bar (--no-progress to hide)", None),
]
DEFAULTS = {name: default for name, _, default, _, _ in SPEC}
TYPES = {name: typ for name, typ, _, _, _ in SPEC}
CHOICES = {name: ch for name, _, _, _, ch in SPEC}
# Settings that must match to resume from a checkpoint.
RESUME_KEYS = ("case", "lr", "schedule", "batch", "heldout", "seed", "horizon", "eval_horizon",
               "dt", "rho", "w_obs", "v_max", "w_sat", "tune_D", "estimator", "clip_factor",
               "ic_spread", "dist_bound", "precision")


class UsageError(ValueError):
    """Bad flags or config: reported as one line with exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m tuning.optimize", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--config", default=argparse.SUPPRESS,
                   help="JSON or TOML file of settings (keys as the flags, '-' or '_'); "
                        "flags given on the command line override it")
    for name, typ, default, help_, choices in SPEC:
        flag = "--" + name.replace("_", "-")
        if typ is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                           help=f"{help_} (default: {default})")
        else:
            p.add_argument(flag, type=typ, choices=choices, default=argparse.SUPPRESS,
                           help=f"{help_} (default: {default})",
                           metavar=None if choices else name.upper())
    return p


def _coerce(name: str, value: Any) -> Any:
    typ = TYPES[name]
    if value is None and DEFAULTS[name] is None:
        return None
    if typ is bool:
        if not isinstance(value, bool):
            raise UsageError(f"{name} must be true or false, got {value!r}")
        return value
    try:
        v = typ(value)
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be of type {typ.__name__}, got {value!r}") from None
    if typ is int and isinstance(value, float) and value != int(value):
        raise UsageError(f"{name} must be an integer, got {value!r}")
    if CHOICES[name] and v not in CHOICES[name]:
        raise UsageError(f"{name} must be one of {CHOICES[name]}, got {v!r}")
    return v


def resolve_options(argv: list[str] | None) -> dict:
    """Defaults <- config file <- command-line flags, validated."""
    from heli_jax.io import load_config_file

    ns = vars(build_parser().parse_args(argv))
    opts = dict(DEFAULTS)
    if "config" in ns:
        try:
            file_opts = load_config_file(ns.pop("config"))
        except ValueError as e:
            raise UsageError(str(e)) from None
        unknown = sorted(set(file_opts) - set(DEFAULTS))
        if unknown:
            raise UsageError(f"unknown setting(s) in config file: {', '.join(unknown)}")
        opts.update({k: _coerce(k, v) for k, v in file_opts.items()})
    opts.update(ns)
    validate(opts)
    if opts["out"] is None:
        suffix = "" if opts["v_max"] is None else f"_vmax{opts['v_max']:g}"
        opts["out"] = f"results/tuning/{opts['case']}{suffix}"
    return opts


def validate(o: dict) -> None:
    """Range checks; raise :class:`UsageError` naming the setting."""
    positive_int = ("iterations", "batch", "heldout", "test", "eval_every", "checkpoint_every")
    for k in positive_int:
        if o[k] < 1:
            raise UsageError(f"--{k.replace('_', '-')} must be >= 1, got {o[k]}")
    for k in ("lr", "horizon", "eval_horizon", "dt", "clip_factor", "fd_step"):
        if not (math.isfinite(o[k]) and o[k] > 0):
            raise UsageError(f"--{k.replace('_', '-')} must be > 0, got {o[k]}")
    for k in ("rho", "w_obs", "w_sat", "ic_spread", "dist_bound"):
        if not (math.isfinite(o[k]) and o[k] >= 0):
            raise UsageError(f"--{k.replace('_', '-')} must be >= 0, got {o[k]}")
    if o["v_max"] is not None and not o["v_max"] > 0:
        raise UsageError(f"--v-max must be > 0, got {o['v_max']}")
    for k in ("horizon", "eval_horizon"):
        n = o[k] / o["dt"]
        if abs(n - round(n)) > 1e-6 * n or round(n) < 1:
            raise UsageError(f"--{k.replace('_', '-')}={o[k]} is not a whole number of "
                             f"steps dt={o['dt']}")


def main(argv: list[str] | None = None) -> int:
    try:
        opts = resolve_options(argv)
    except UsageError as e:
        print(f"tuning.optimize: error: {e}", file=sys.stderr)
        return 2
    from heli_jax.runtime import configure_cpu
    configure_cpu()  # before JAX starts: faster loops on CPU (see heli_jax/runtime.py)
    from .run import run  # imports jax: after argument parsing, so --help is instant
    result = run(opts)
    return 130 if result.get("interrupted") else 0


if __name__ == "__main__":
    sys.exit(main())
