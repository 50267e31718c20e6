"""The tuner's settings as one frozen dataclass: types, defaults, choices, help and resume keys.

:class:`TuneOptions` is the single description of a tuning run's settings.
The command line (:mod:`tuning.optimize`) builds its flags from the fields, a
config file is read through :meth:`TuneOptions.from_mapping`, and the run, the
checkpoint and :mod:`tuning.search` take the same object. Construction
validates every value (strict types: ``true`` is not an integer, ``3.0`` is
not one either) and raises :class:`UsageError` naming the setting.

Each field's ``metadata`` holds its ``help``, its ``choices`` (or ``None``)
and ``resume``: whether a resumed run must have the checkpoint's value
(:data:`RESUME_KEYS`). ``iterations`` is a resume key because the
learning-rate schedule spans the run's iterations: a resumed run continues
the schedule it started, never a stretched one.
"""
import argparse
import dataclasses
import math
import types
from typing import Any, Mapping

CASES = ("tracking", "regulation")   # heli_jax.scenarios.CASES (checked by the tests)


class UsageError(ValueError):
    """Bad flags, config or input file: reported as one line with exit code 2."""


class ArgumentParser(argparse.ArgumentParser):
    """The tuner's flag parser: errors as one line and exit 2, no prefix guessing.

    The same behaviour as :class:`heli_jax.io.ArgumentParser`, kept free of
    imports: importing :mod:`heli_jax` starts JAX, which would make ``--help``
    take seconds.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def _opt(default: Any, help: str, *, choices: tuple | None = None, resume: bool = False):
    return dataclasses.field(default=default,
                             metadata={"help": help, "choices": choices, "resume": resume})


@dataclasses.dataclass(frozen=True)
class TuneOptions:
    """Every setting of a tuning run (see ``python -m tuning.optimize --help``)."""

    case: str = _opt("tracking", "paper case: tracking (Case 2, sin t / cos t) or regulation "
                     "(Case 1, set-point (1, 2))", choices=CASES, resume=True)
    iterations: int = _opt(120, "number of optimiser steps (the schedule spans them)",
                           resume=True)
    lr: float = _opt(0.08, "Adam learning rate in log-gain space (0.08 ~ 8 % per step)",
                     resume=True)
    schedule: str = _opt("cosine", "learning-rate schedule",
                         choices=("constant", "cosine", "exponential"), resume=True)
    batch: int = _opt(16, "training samples per step (disturbance seed x initial state)",
                      resume=True)
    heldout: int = _opt(64, "held-out samples for selection and reporting", resume=True)
    test: int = _opt(64, "untouched test samples, evaluated once at the end")
    seed: int = _opt(0, "base seed; training, held-out, test and calibration keys derive "
                     "from it", resume=True)
    horizon: float = _opt(4.0, "training horizon [s] (a truncated window of the 10 s task)",
                          resume=True)
    eval_horizon: float = _opt(10.0, "held-out / test horizon [s]", resume=True)
    dt: float = _opt(1e-3, "integration step [s] (RK4); at most 5 eps_o (0.05 s), where the "
                     "kappa cap 2.5 eps_o/dt meets kappa's floor", resume=True)
    rho: float = _opt(0.1, "weight of the effort term (mean squared voltage / the paper's)",
                      resume=True)
    w_obs: float = _opt(0.0, "weight of the observer-error term", resume=True)
    v_max: float | None = _opt(None, "actuator saturation |V| <= v_max [V] (off by default; "
                               "e.g. 24)", resume=True)
    w_sat: float = _opt(1.0, "weight of the commanded-beyond-v_max term (with --v-max)",
                        resume=True)
    tune_D: bool = _opt(False, "also tune the robust gains D_2, D_4", resume=True)
    estimator: str = _opt("clip", "gradient aggregation: clip (median-clipped mean) or mean",
                          choices=("clip", "mean"), resume=True)
    clip_factor: float = _opt(3.0, "per-sample gradients are clipped to this x the median "
                              "norm", resume=True)
    ic_spread: float = _opt(0.5, "initial states: paper x(0) + U(-s, s) per component",
                            resume=True)
    dist_bound: float = _opt(2.0, "bound of the piecewise-constant random disturbance "
                             "[rad/s^2]", resume=True)
    precision: str = _opt("float32", "floating-point precision", choices=("float32", "float64"),
                          resume=True)
    eval_every: int = _opt(10, "held-out evaluation (and best-gain selection) every N steps")
    checkpoint_every: int = _opt(10, "write checkpoint.npz every N steps")
    fd_check: str = _opt("start", "compare the gradient with central finite differences of "
                         "the held-out cost: at the start, at start and end, or never",
                         choices=("none", "start", "both"))
    fd_step: float = _opt(0.02, "finite-difference step in log-gain space")
    out: str | None = _opt(None, "output directory (default results/tuning/<case>[_vmax<V>])")
    resume: bool = _opt(False, "continue from <out>/checkpoint.npz (the resume settings, "
                        "iterations included, must match)")
    progress: bool = _opt(True, "show a progress bar (--no-progress to hide)")

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _checked(f, getattr(self, f.name), flag(f.name)))
        _check_ranges(self)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source: str = "config file",
                     **overrides: Any) -> "TuneOptions":
        """Options from a mapping of settings (a config file, a run's saved settings).

        Keys use underscores; ``overrides`` (already typed, e.g. command-line
        flags) take precedence over ``values``.

        Raises:
          UsageError: naming ``source`` and the key, for an unknown key or a
            value of the wrong type.
        """
        if not isinstance(values, Mapping):
            raise UsageError(f"{source} must hold a table of settings, "
                             f"got {type(values).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(map(str, set(values) - set(fields)))
        if unknown:   # repr: a key may hold a line break, and the message is one line
            raise UsageError(f"unknown setting(s) in {source}: {', '.join(map(repr, unknown))}")
        typed = {k: _checked(fields[k], v, f"{source}: {k}") for k, v in values.items()}
        return cls(**{**typed, **overrides})

    @property
    def out_dir(self) -> str:
        """``out``, or the default ``results/tuning/<case>[_vmax<V>]``."""
        if self.out is not None:
            return self.out
        suffix = "" if self.v_max is None else f"_vmax{self.v_max:g}"
        return f"results/tuning/{self.case}{suffix}"

    def resume_settings(self) -> dict:
        """The settings a checkpoint records and a resumed run must match."""
        return {k: getattr(self, k) for k in RESUME_KEYS}

    def to_dict(self) -> dict:
        """All settings as plain values, with ``out`` resolved (a run's ``summary.json``)."""
        return dict(dataclasses.asdict(self), out=self.out_dir)


RESUME_KEYS = tuple(f.name for f in dataclasses.fields(TuneOptions) if f.metadata["resume"])


def flag(name: str) -> str:
    """The command-line flag of setting ``name`` (``eval_horizon`` -> ``--eval-horizon``)."""
    return "--" + name.replace("_", "-")


def field_type(f: dataclasses.Field) -> tuple[type, bool]:
    """``(base type, None allowed)`` of a field annotated ``T`` or ``T | None``."""
    if isinstance(f.type, types.UnionType):
        (base,) = (t for t in f.type.__args__ if t is not type(None))
        return base, True
    return f.type, False


_KIND = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _checked(f: dataclasses.Field, value: Any, name: str) -> Any:
    """``value`` if it has the field's type (an int is taken for a float); else UsageError."""
    typ, optional = field_type(f)
    if value is None and optional:
        return None
    is_bool = isinstance(value, bool)
    ok = (is_bool if typ is bool else
          isinstance(value, int) and not is_bool if typ is int else
          isinstance(value, (int, float)) and not is_bool if typ is float else
          isinstance(value, typ))
    if not ok:
        raise UsageError(f"{name} must be {_KIND[typ]}"
                         f"{' or null' if optional else ''}, got {value!r}")
    if typ is float:
        value = float(value)
    choices = f.metadata["choices"]
    if choices and value not in choices:
        raise UsageError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def dt_limit() -> tuple[float, str]:
    """The largest ``dt`` whose gain box is not empty, and why (one phrase).

    :func:`heli_jax.cost.bounds` caps kappa at ``KAPPA_STIFF eps_o / dt``; above
    this ``dt`` (0.05 s at eps_o = 0.01) the cap falls below kappa's floor.
    """
    from heli_jax import SimConfig, cost
    eps_o, stiff, floor = SimConfig.eps_o, cost.KAPPA_STIFF, cost.BOUNDS.kappa[0]
    return stiff * eps_o / floor, (f"the kappa cap {stiff:g} eps_o/dt falls below kappa's "
                                   f"floor {floor:g} (eps_o = {eps_o:g})")


def _check_ranges(o: TuneOptions) -> None:
    """Range checks; raise :class:`UsageError` naming the flag."""
    for k in ("iterations", "batch", "heldout", "test", "eval_every", "checkpoint_every"):
        if getattr(o, k) < 1:
            raise UsageError(f"{flag(k)} must be >= 1, got {getattr(o, k)}")
    for k in ("lr", "horizon", "eval_horizon", "dt", "clip_factor", "fd_step"):
        if not (math.isfinite(getattr(o, k)) and getattr(o, k) > 0):
            raise UsageError(f"{flag(k)} must be > 0, got {getattr(o, k)}")
    for k in ("rho", "w_obs", "w_sat", "ic_spread", "dist_bound"):
        if not (math.isfinite(getattr(o, k)) and getattr(o, k) >= 0):
            raise UsageError(f"{flag(k)} must be >= 0, got {getattr(o, k)}")
    if o.v_max is not None and not (math.isfinite(o.v_max) and o.v_max > 0):
        raise UsageError(f"--v-max must be > 0, got {o.v_max}")
    from heli_jax.scenarios import check_seed
    try:
        check_seed(o.seed, "--seed")
    except ValueError as e:
        raise UsageError(str(e)) from None
    limit, why = dt_limit()
    if o.dt > limit:
        raise UsageError(f"--dt {o.dt:g} is above the limit {limit:g} s: {why}, so the gain "
                         f"box is empty")
    for k in ("horizon", "eval_horizon"):
        n = getattr(o, k) / o.dt
        if not math.isfinite(n) or abs(n - round(n)) > 1e-6 * n or round(n) < 1:
            raise UsageError(f"{flag(k)}={getattr(o, k)} is not a whole number of "
                             f"steps dt={o.dt}")
