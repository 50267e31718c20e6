"""The tuner's settings as one frozen dataclass: types, defaults, choices, help and resume keys.

:class:`TuneOptions` is the single description of a tuning run's settings.
The command line (:mod:`tuning.optimize`) builds its flags from the fields and
a config file is read through :meth:`TuneOptions.from_mapping`. The object is
built once per run and read in one direction: the problem
(:meth:`tuning.problem.Problem.from_options`), the method
(:func:`tuning.methods.from_options`: the optimiser with its batch and
learning-rate schedule) and the cost weights (:func:`tuning.problem.cost_weights`)
are built from it, and the run (:mod:`tuning.run`) reads only its own settings
(set sizes, seed, cadence, gradient check, output folder); nothing built from it
reads it again. Construction
validates every value (strict types: ``true`` is not an integer, ``3.0`` is
not one either) and raises :class:`UsageError` naming the setting.

Each field's ``metadata`` holds its ``help``, its ``choices`` (or ``None``)
and ``resume``: whether a resumed run must have the checkpoint's value
(:data:`RESUME_KEYS`). ``iterations`` is a resume key because the
learning-rate schedule spans the run's iterations: a resumed run continues
the schedule it started, never a stretched one.

Rigs. ``--rig NAME`` (a preset of :data:`heli_jax.model.rig.RIGS`, ``paper`` when
neither is given) or ``--rig-file PATH`` (a TOML or JSON rig file) picks the
helicopter; :attr:`TuneOptions.rig_spec` is the validated
:class:`heli_jax.Rig`. A rig with hardware (limits, encoders, a loop rate)
runs the rig cases (``--case`` defaults to ``rig-tracking`` there), and a run
of a rig case takes the defaults of :data:`RIG_DEFAULTS` for every setting it
does not give (:meth:`TuneOptions.create`): a short training window whose cost
starts after the voltage-limited transient, sized for the runtime target.
"""
import contextlib
import dataclasses
import math
import types
from typing import Any, Mapping

CASES = ("tracking", "regulation", "rig-tracking", "rig-regulation",
         "aero-step")                                   # heli_jax.evaluation.scenarios.CASES
RIG_CASES = ("rig-tracking", "rig-regulation")          # (checked by the tests)
AERO_CASES = ("aero-step",)
RIGS = ("paper", "quanser_2dof", "quanser_aero")  # heli_jax.model.rig.RIGS (checked by the tests)
# The settings of a run of a rig case that a user does not give (docs/tuning.md,
# "Tuning on a rig"): the cost's tracking term starts at 1 s, after the
# voltage-limited climb from the stop (the targets are on the error
# after it); training sees [0, 3 s], 40 steps, and no finite-difference check
# (a second gradient compile); then the dominance polish (tuning.dominance: 100
# CMA-ES generations, about a minute on two cores).
RIG_DEFAULTS = {"horizon": 3.0, "metric_start": 1.0, "iterations": 40, "fd_check": "none",
                "polish": "dominance"}
# The Aero's step (aero-step): its case's 12-s horizon for the held-out and test sets,
# training on [0, 4 s], the rise and the settling behind the rotor lag, from t = 0
# (there is no stop to climb from), and smaller held-out and test sets (each of their
# evaluations is a 12-s rollout), and the case's disturbance bound: under a minute on two
# cores. (heli_jax.evaluation.scenarios' aero-step: its horizon and bound, checked by the tests.)
AERO_DEFAULTS = {"horizon": 4.0, "metric_start": 0.0, "eval_horizon": 12.0, "iterations": 20,
                 "heldout": 32, "test": 32, "fd_check": "none", "dist_bound": 0.04}
METHODS = ("lm", "adam")           # tuning.methods.METHODS (checked by the tests)
# The field defaults are those of the default method, Levenberg-Marquardt: it
# converges in tens of steps on its fixed batch, so few held-out evaluations
# (each a 10 s rollout of the held-out set) are needed, and the finite-difference
# check (a second compile) is on request. A run of another method takes its own
# defaults for the settings it does not give (below a rig case's RIG_DEFAULTS).
METHOD_DEFAULTS = {"lm": {}, "adam": {"iterations": 120, "eval_every": 10, "fd_check": "start"}}


class UsageError(ValueError):
    """Bad flags, config or input file: reported as one line with exit code 2."""


def _opt(default: Any, help: str, *, choices: tuple | None = None, resume: bool = False):
    return dataclasses.field(default=default,
                             metadata={"help": help, "choices": choices, "resume": resume})


@dataclasses.dataclass(frozen=True)
class TuneOptions:
    """Every setting of a tuning run (see ``python -m tuning.optimize --help``)."""

    method: str = _opt("lm", "optimiser: lm (Levenberg-Marquardt on the tracking residuals of "
                       "one fixed training batch, forward-mode Jacobian; the default) or adam "
                       "(Adam on fresh batches, reverse-mode robust gradient)",
                       choices=METHODS, resume=True)
    case: str = _opt("tracking", "case: tracking (the paper's Case 2, sin t / cos t), regulation "
                     "(Case 1, set-point (1, 2)), rig-tracking (0.35 sin t / cos t from the "
                     "lower stop), rig-regulation (set-point (0.3, 1) from the stop) or aero-step "
                     "(the Quanser Aero's step from rest to (0.524, 0.785)); rig-tracking by "
                     "default with a rig that has hardware, aero-step with quanser_aero",
                     choices=CASES, resume=True)
    rig: str | None = _opt(None, "rig preset (heli_jax.model.rig.RIGS): paper (Table 1, no hardware; "
                           "the default), quanser_2dof or quanser_aero; its limits, encoders, pitch range "
                           "and loop rate set the loop", choices=RIGS, resume=True)
    rig_file: str | None = _opt(None, "rig file (TOML or JSON, see docs/rigs.md) instead of "
                                "--rig", resume=True)
    start: str = _opt("case", "the gains the run starts from: the case's (the paper's, or "
                      "aero-step's hand gains) or the paper's (Section 4)",
                      choices=("case", "paper"), resume=True)
    iterations: int = _opt(20, "number of optimiser steps (the schedule spans them; 120 by "
                           "default with --method adam)",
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
    metric_start: float = _opt(0.0, "the cost's tracking ISE starts at this time [s] (2 on the "
                               "rig cases: after the voltage-limited transient)", resume=True)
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
    v_budget: float | None = _opt(None, "voltage budget [V]: the cost penalises a sample's RMS "
                                  "delivered |V| over the training window above it (off by "
                                  "default; see heli_jax.evaluation.cost)", resume=True)
    chatter_budget: str | None = _opt(
        None, "chattering budget: RMS dV/dt of the held voltages per channel over the cost's "
        "window [V/s], one number or 'P,Y', or a multiple 'Kx' of the paper gains' level "
        "(0.5x: half of it, per channel); off or none: no budget. By default the paper "
        "gains' level on the training batch in a sampled-data loop (a rig), off otherwise "
        "(see heli_jax.evaluation.cost)", resume=True)
    tune_D: bool = _opt(False, "also tune the robust gains D_2, D_4", resume=True)
    polish: str = _opt("none", "after the gradient steps, on a rig: dominance runs CMA-ES on "
                       "the worst ratio f of ISE, chattering, RMS |V| and 1.5x the error from "
                       "2 s to the paper gains' (f <= 1: they dominate; tuning.dominance), "
                       "over all ten gains, from the better of the two, and keeps what beats "
                       "them on f (the rig cases' default); none: the gradient steps' gains",
                       choices=("none", "dominance"), resume=True)
    polish_generations: int = _opt(100, "CMA-ES generations of --polish dominance (10 "
                                   "candidates each)", resume=True)
    polish_samples: int = _opt(32, "samples of --polish dominance's search set; its test set "
                               "has twice as many", resume=True)
    estimator: str = _opt("clip", "gradient aggregation: clip (median-clipped mean) or mean",
                          choices=("clip", "mean"), resume=True)
    clip_factor: float = _opt(3.0, "per-sample gradients are clipped to this x the median "
                              "norm", resume=True)
    param_spread: float = _opt(0.0, "robust training: each training, held-out and test "
                               "sample's plant is the rig's with every eq. (1) constant but g "
                               "scaled by 1 + s U(-1, 1) (0.1: +-10 %), drawn from the sample's "
                               "key (a rig with Aero terms: every identified quantity, "
                               "tuning.samples); the law and the observer keep the nominal model",
                               resume=True)
    lag_range: str | None = _opt(None, "robust training: each sample's plant adds a "
                                 "first-order lag of each rotor, tau ~ U(LO, HI) [s] ('LO,HI', "
                                 "e.g. 0,0.1; floored at 1 ms), unseen by the law and the "
                                 "observer; the rotors start at the voltages that hold x(0) "
                                 "(tuning.samples); on a rig with Aero terms, in place of its "
                                 "identified lags (its rotors start at rest)", resume=True)
    coulomb: str | None = _opt(None, "robust training: each sample's plant adds Coulomb "
                               "friction c tanh(v / 0.01) with c ~ U(0, C) per axis: 'CP,CY' "
                               "[N m], or 'aero' for the Quanser Aero fit's levels per unit "
                               "inertia times this rig's inertias (tuning.samples)", resume=True)
    ic_spread: float = _opt(0.5, "initial states: paper x(0) + U(-s, s) per component (the "
                            "paper's cases; a rig case draws from its own box)", resume=True)
    dist_bound: float = _opt(2.0, "bound of the piecewise-constant random disturbance "
                             "[rad/s^2]", resume=True)
    precision: str = _opt("float32", "floating-point precision", choices=("float32", "float64"),
                          resume=True)
    eval_every: int = _opt(5, "held-out evaluation (and best-gain selection) every N steps "
                           "(10 by default with --method adam)")
    checkpoint_every: int = _opt(10, "write checkpoint.npz every N steps")
    fd_check: str = _opt("none", "compare the gradient with central finite differences of "
                         "the held-out cost: at the start, at start and end, or never "
                         "(start by default with --method adam)",
                         choices=("none", "start", "both"))
    fd_step: float = _opt(0.02, "finite-difference step in log-gain space")
    out: str | None = _opt(None, "output directory (default results/tuning/<case>[_vmax<V>]; "
                           "results/rig/<rig>/<case>[_vmax<V>] on a rig other than paper)")
    resume: bool = _opt(False, "continue from <out>/checkpoint.npz (the resume settings, "
                        "iterations included, must match)")
    progress: bool = _opt(True, "show a progress bar (--no-progress to hide)")

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _checked(f, getattr(self, f.name), flag(f.name)))
        object.__setattr__(self, "_rig", resolve_rig(self.rig, self.rig_file))
        _check_ranges(self)

    @classmethod
    def create(cls, **values: Any) -> "TuneOptions":
        """Options from typed ``values``, with the rig defaults filled in.

        With a rig other than ``paper`` and no ``case``, the case is
        ``rig-tracking`` (``aero-step`` for a rig with Aero plant terms); a run of a rig case takes :data:`RIG_DEFAULTS` for the
        settings missing from ``values``, and a run of a method its
        :data:`METHOD_DEFAULTS` (below the rig's). Otherwise the field defaults apply.
        """
        values = dict(values)
        rig = values.get("rig")
        if "case" not in values and (values.get("rig_file") is not None
                                     or rig not in (None, "paper")):
            aero = resolve_rig(rig, values.get("rig_file")).terms     # an Aero plant
            values["case"] = "aero-step" if aero else "rig-tracking"
        values = {**METHOD_DEFAULTS.get(values.get("method", "lm"), {}), **values}
        if values.get("case") in RIG_CASES:
            values = {**RIG_DEFAULTS, **values}
        if values.get("case") in AERO_CASES:
            values = {**AERO_DEFAULTS, **values}
        return cls(**values)

    @property
    def rig_spec(self):
        """The validated :class:`heli_jax.Rig` of ``--rig`` / ``--rig-file``."""
        return self._rig

    @property
    def chatter_setting(self) -> tuple | str | float | None:
        """``--chatter-budget`` parsed: ``None`` (the default), ``"off"``, ``(p, y)`` [V/s] or
        the multiple ``K`` of the paper gains' level (``Kx``)."""
        return _chatter_setting(self.chatter_budget)

    @property
    def lag_bounds(self) -> tuple | None:
        """``--lag-range`` parsed: ``(lo, hi)`` [s], or ``None``."""
        return _pair(self.lag_range, "--lag-range", "LO,HI with 0 <= LO <= HI < 1 [s]",
                     lambda v: 0 <= v[0] <= v[1] < 1)

    @property
    def coulomb_torques(self) -> tuple | None:
        """``--coulomb`` resolved: ``(c_p, c_y)`` [N m] (``aero``: :func:`tuning.samples.
        aero_coulomb` of the rig's constants), or ``None``."""
        if self.coulomb is not None and self.coulomb.strip().lower() == "aero":
            from .samples import aero_coulomb
            return aero_coulomb(self.rig_spec.params)
        return _pair(self.coulomb, "--coulomb", "CP,CY >= 0 [N m] or aero",
                     lambda v: min(v) >= 0)

    @property
    def rig_name(self) -> str:
        """The rig's name (``paper`` by default)."""
        return self._rig.name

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
        return cls.create(**{**typed, **overrides})

    @property
    def out_dir(self) -> str:
        """``out``, or the default ``results/tuning/<case>[_vmax<V>]``.

        On a rig other than ``paper``: ``results/rig/<rig name>/<case>[_vmax<V>]``.
        """
        if self.out is not None:
            return self.out
        suffix = "" if self.v_max is None else f"_vmax{self.v_max:g}"
        if self.rig_name != "paper":
            return f"results/rig/{self.rig_name}/{self.case}{suffix}"
        return f"results/tuning/{self.case}{suffix}"

    def resume_settings(self) -> dict:
        """The settings a checkpoint records and a resumed run must match."""
        return {k: getattr(self, k) for k in RESUME_KEYS}

    def to_dict(self) -> dict:
        """All settings as plain values, with ``out`` resolved and a rig file that this
        command wrote itself named where it lands (a run's ``summary.json``)."""
        from heli_jax.cli.io import as_recorded
        return dict(dataclasses.asdict(self), out=self.out_dir,
                    rig_file=as_recorded(self.rig_file))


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

    :func:`heli_jax.evaluation.cost.bounds` caps kappa at ``KAPPA_STIFF eps_o / dt``; above
    this ``dt`` (0.05 s at eps_o = 0.01) the cap falls below kappa's floor.
    """
    from heli_jax import SimConfig
    from heli_jax.evaluation import cost
    eps_o, stiff, floor = SimConfig.eps_o, cost.KAPPA_STIFF, cost.BOUNDS.kappa[0]
    return stiff * eps_o / floor, (f"the kappa cap {stiff:g} eps_o/dt falls below kappa's "
                                   f"floor {floor:g} (eps_o = {eps_o:g})")


@contextlib.contextmanager
def usage_errors(prefix: str = ""):
    """A ``ValueError`` (a library's check) raised inside becomes a :class:`UsageError` of
    the same message after ``prefix`` (the flag or file it is about)."""
    try:
        yield
    except UsageError:
        raise
    except ValueError as e:
        raise UsageError(f"{prefix}{e}") from None


def checked_seed(seed: Any, name: str = "--seed") -> int:
    """``seed`` under the one seed policy (:func:`heli_jax.evaluation.scenarios.check_seed`)."""
    from heli_jax.evaluation.scenarios import check_seed
    with usage_errors():
        return check_seed(seed, name)


def check_bound(name: str, value: Any, low: float, *, strict: bool = True) -> None:
    """``value`` finite and ``> low`` (``>= low`` if not ``strict``); UsageError naming ``name``."""
    if not (math.isfinite(value) and (value > low if strict else value >= low)):
        raise UsageError(f"{name} must be {'>' if strict else '>='} {low:g}, got {value}")


def resolve_rig(rig: str | None, rig_file: str | None, default: str = "paper"):
    """The :class:`heli_jax.Rig` of ``--rig NAME`` or ``--rig-file PATH`` (loaded and
    validated; preset ``default`` when neither is given); UsageError otherwise."""
    from heli_jax.model import rig as hr
    if rig is not None and rig_file is not None:
        raise UsageError(f"--rig and --rig-file are exclusive, got --rig {rig} and "
                         f"--rig-file {rig_file}")
    if rig_file is not None:
        with usage_errors("--rig-file: "):   # the message names the file; the flag is named here
            return hr.load_rig(rig_file)
    with usage_errors():
        return hr.get_rig(default if rig is None else rig)


def _chatter_setting(text: str | None) -> tuple | str | float | None:
    """``--chatter-budget`` parsed: ``None``, ``"off"``, a pair of budgets > 0 [V/s], or a
    float ``K`` > 0 for ``Kx``, K times the paper gains' level."""
    if text is None:
        return None
    if text.strip().lower() in ("off", "none"):
        return "off"
    if text.strip().lower().endswith("x"):
        try:
            k = float(text.strip()[:-1])
        except ValueError:
            k = math.nan
        if not (math.isfinite(k) and k > 0):
            raise UsageError(f"--chatter-budget Kx needs a number K > 0, got {text!r}")
        return k
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) not in (1, 2) or not all(math.isfinite(v) and v > 0 for v in values):
        raise UsageError(f"--chatter-budget must be a number > 0, a pair 'P,Y' of them, a "
                         f"multiple 'Kx' of the paper gains' level, or off/none, got {text!r}")
    return values * 2 if len(values) == 1 else values


def _pair(text: str | None, name: str, what: str, ok: Any) -> tuple | None:
    """``text`` ``'A,B'`` as two finite floats that satisfy ``ok``, or ``None``."""
    if text is None:
        return None
    try:
        v = tuple(float(p) for p in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 2 or not all(math.isfinite(x) for x in v) or not ok(v):
        raise UsageError(f"{name} must be {what}, got {text!r}")
    return v


def _check_rig(o: TuneOptions) -> None:
    """The case must fit the rig, and --v-max must not contradict its limits."""
    from heli_jax.evaluation import scenarios
    rig, sc = o.rig_spec, scenarios.get(o.case)
    if o.v_max is not None and rig.v_max is not None:
        raise UsageError(f"--v-max {o.v_max:g} conflicts with rig {rig.name}'s own limits "
                         f"{rig.v_max}; leave --v-max out (or use a rig file without v_max)")
    if rig.pitch_range is not None:
        low, high = rig.pitch_range
        lo = sc.ic_low[0] if sc.ic_box is not None else sc.x0[0] - o.ic_spread
        hi = sc.ic_high[0] if sc.ic_box is not None else sc.x0[0] + o.ic_spread
        if not low <= lo <= hi <= high:
            raise UsageError(f"--case {o.case} starts with pitch in [{lo:g}, {hi:g}] rad, outside "
                             f"rig {rig.name}'s pitch range [{low:g}, {high:g}]; choose one of "
                             f"the rig cases {', '.join(scenarios.RIG_CASES)}")
    if sc.ic_box is not None and o.ic_spread != 0.5:
        raise UsageError(f"--ic-spread applies to the paper's cases; --case {o.case} draws "
                         f"x(0) from its own box {sc.ic_low} .. {sc.ic_high}")


def _check_ranges(o: TuneOptions) -> None:
    """Range checks; raise :class:`UsageError` naming the flag."""
    for k in ("iterations", "batch", "heldout", "test", "eval_every", "checkpoint_every",
              "polish_samples"):
        check_bound(flag(k), getattr(o, k), 1, strict=False)
    check_bound(flag("polish_generations"), o.polish_generations, 0, strict=False)
    if o.polish != "none" and o.case not in RIG_CASES:
        raise UsageError(f"--polish {o.polish} compares with the paper gains on a rig case "
                         f"({', '.join(RIG_CASES)}), not --case {o.case}; use --polish none")
    _check_rig(o)
    for k in ("lr", "horizon", "eval_horizon", "dt", "clip_factor", "fd_step"):
        check_bound(flag(k), getattr(o, k), 0)
    if not (math.isfinite(o.param_spread) and 0 <= o.param_spread < 1):
        raise UsageError(f"--param-spread must lie in [0, 1), got {o.param_spread}")
    for k in ("rho", "w_obs", "w_sat", "ic_spread", "dist_bound", "metric_start"):
        check_bound(flag(k), getattr(o, k), 0, strict=False)
    for k in ("v_max", "v_budget"):
        if getattr(o, k) is not None:
            check_bound(flag(k), getattr(o, k), 0)
    if o.coulomb_torques is not None and o.rig_spec.terms:
        raise UsageError(f"--coulomb adds a term to an eq. (1) rig; rig {o.rig_name} has its "
                         f"own ({', '.join(o.rig_spec.terms)})")
    if o.lag_bounds is not None and o.rig_spec.terms and "lag" not in o.rig_spec.terms:
        raise UsageError(f"--lag-range draws an Aero rig's rotor lags; rig {o.rig_name}'s "
                         f"plant has no lag term")
    chatter = _chatter_setting(o.chatter_budget)
    if isinstance(chatter, (tuple, float)) and o.rig_spec.control_rate is None \
            and o.rig_spec.encoder_counts is None:
        raise UsageError(f"--chatter-budget needs a sampled-data loop (a rig with a loop rate "
                         f"or encoders); rig {o.rig_name} runs the continuous loop, whose "
                         f"held-voltage slew is 0")
    checked_seed(o.seed)
    limit, why = dt_limit()
    if o.dt > limit:
        raise UsageError(f"--dt {o.dt:g} is above the limit {limit:g} s: {why}, so the gain "
                         f"box is empty")
    for k in ("horizon", "eval_horizon"):
        n = getattr(o, k) / o.dt
        if not math.isfinite(n) or abs(n - round(n)) > 1e-6 * n or round(n) < 1:
            raise UsageError(f"{flag(k)}={getattr(o, k)} is not a whole number of "
                             f"steps dt={o.dt}")
        if not o.metric_start < getattr(o, k):
            raise UsageError(f"--metric-start {o.metric_start:g} must be below {flag(k)} "
                             f"{getattr(o, k):g}")
    from heli_jax import SimConfig
    with usage_errors():        # e.g. a loop rate that is no whole number of steps dt
        o.rig_spec.config(SimConfig(dt=o.dt, t_final=o.horizon))
        o.rig_spec.config(SimConfig(dt=o.dt, t_final=o.eval_horizon))
