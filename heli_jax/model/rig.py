"""Rigs as data: a helicopter's eq. (1) parameters with its hardware, as presets and files.

A :class:`Rig` is what a user knows about the helicopter on their bench:

* ``params`` -- the constants of eq. (1) (the fields of Table 1,
  :class:`~heli_jax.PlantParams`);
* ``v_max`` -- the per-channel voltage limits ``(v_p, v_y)`` [V];
* ``encoder_counts`` -- the encoders' counts per revolution ``(pitch, yaw)``,
  at least :data:`MIN_ENCODER_COUNTS` each;
* ``pitch_range`` -- the mechanical pitch range ``(low, high)`` [rad];
* ``control_rate`` -- the digital loop's rate [Hz] (``None``: continuous control);
* ``name``, ``source`` (where the values come from) and ``units`` (the volt
  convention: what one "volt" of ``K_pp .. K_yy`` and ``v_max`` is).

:meth:`Rig.config` turns a rig into the :class:`~heli_jax.SimConfig` of its
sampled-data loop. Two presets ship in :data:`RIGS`: ``paper`` (Table 1, no
hardware: its config is the base config unchanged) and ``quanser_2dof`` (the
Quanser 2-DOF Helicopter's published values). A user's rig is a TOML or JSON
file (:func:`load_rig`, :func:`save_rig`); the format is in ``docs/rigs.md``
and ``rigs/quanser_2dof.toml`` is an example to copy.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..cli.io import atomic_write_bytes, did_you_mean, load_config_file, one_line
from .params import PlantParams, numeric, show
from ..sim.config import SimConfig

__all__ = ["Rig", "RIGS", "get_rig", "load_rig", "save_rig"]

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")  # it names a results folder
# The coarsest encoder a rig may have [counts/rev]: a step of 0.098 rad (5.6 deg), a
# quarter of the 0.35 rad pitch swing of rig-tracking. Real rigs read 1000s of counts.
MIN_ENCODER_COUNTS = 64
_OPTIONAL = ("v_max", "encoder_counts", "pitch_range", "control_rate")
_FIELDS = ("name", "source", "units", *_OPTIONAL, "params")
_FILE_KEYS = ("base", *_FIELDS)
_SUFFIXES = (".toml", ".json")


def _number(v: Any) -> bool:
    """A finite int or float, not a bool (``True`` for a limit is a mistake, not 1)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:                       # an int beyond the float range
        return False


def _pair(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 2


def _checked(label: str, field: str, value: Any) -> Any:
    """``value`` of rig field ``field`` in its stored form (tuples of floats or ints).

    Raises:
      ValueError: ``"{label} must be ..., got {value}"``.
    """
    def bad(want):
        return ValueError(f"{label} must be {want}, got {show(value)}")

    if field == "name":
        if not (isinstance(value, str) and _NAME.match(value)):
            raise bad("a non-empty string of letters, digits, '_', '.' and '-' "
                      "(it names a results folder)")
        return value
    if field in ("source", "units"):
        if not isinstance(value, str) or not value.strip():
            raise bad("a non-empty string")
        return value
    if value is None:                           # the optional hardware: absent
        return None
    if field == "v_max":
        if not (_pair(value) and all(_number(v) and v > 0 for v in value)):
            raise bad("a pair of numbers > 0 [V]")
        return tuple(float(v) for v in value)
    if field == "encoder_counts":
        if not (_pair(value) and all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                                     for v in value)):
            raise bad("a pair of integers > 0 [counts/rev]")
        if min(value) < MIN_ENCODER_COUNTS:
            raise bad(f"at least {MIN_ENCODER_COUNTS} counts/rev on each axis (fewer reads "
                      f"the angle in steps over {2 * math.pi / MIN_ENCODER_COUNTS:.2f} rad, "
                      f"coarser than the rig cases' references: a typo or another unit?)")
        return tuple(int(v) for v in value)
    if field == "pitch_range":
        if not (_pair(value) and all(_number(v) for v in value) and value[0] < value[1]):
            raise bad("a pair of numbers (low, high) with low < high [rad]")
        return tuple(float(v) for v in value)
    if field == "control_rate":
        if not (_number(value) and value > 0):
            raise bad("a number > 0 [Hz]")
        return float(value)
    raise AssertionError(field)


def _checked_params(label: str, params: Any) -> PlantParams:
    """``params`` as a :class:`PlantParams` of Python floats, validated."""
    if not isinstance(params, PlantParams):
        raise ValueError(f"{label} must be a PlantParams, got {show(params)}")
    values = []
    for name in PlantParams._fields:
        v = getattr(params, name)
        try:
            arr = numeric(name, v)              # NumPy and JAX scalars are welcome too
        except ValueError:
            arr = None
        if arr is None or arr.shape != () or not np.isfinite(arr):
            raise ValueError(f"{label}.{name} must be a finite number (one rig, not a batch), "
                             f"got {show(v)}")
        values.append(float(arr))
    p = PlantParams(*values)
    try:
        p.validate(batch=())
    except ValueError as e:
        raise ValueError(f"{label}: {e}") from None
    return p


@dataclasses.dataclass(frozen=True)
class Rig:
    """One helicopter rig: eq. (1)'s constants and the hardware around them.

    Frozen and hashable; built through the constructor, :func:`get_rig`,
    :meth:`from_dict` or :func:`load_rig`, each validating every field (lists
    become tuples, ints floats).

    Attributes:
      name: short name (letters, digits, ``_.-``); it names the rig's results folder.
      source: where the values come from.
      units: the volt convention: what one volt of ``K_pp .. K_yy`` and of
        ``v_max`` is (motor volts, command volts...), stated in words.
      params: the constants of eq. (1), Python floats (SI units, Table 1's fields).
      v_max: ``None`` (no limit) or the voltage limits ``(v_p, v_y)`` [V].
      encoder_counts: ``None`` (exact angles) or ``(pitch, yaw)`` [counts/rev].
      pitch_range: ``None`` or the pitch range ``(low, high)`` [rad].
      control_rate: ``None`` (continuous control) or the loop rate [Hz].
    """

    name: str
    source: str
    units: str
    params: PlantParams = PlantParams()
    v_max: tuple[float, float] | None = None
    encoder_counts: tuple[int, int] | None = None
    pitch_range: tuple[float, float] | None = None
    control_rate: float | None = None

    def __post_init__(self) -> None:
        for field in _FIELDS:
            value = getattr(self, field)
            if field == "params":
                value = _checked_params("Rig.params", value)
            else:
                value = _checked(f"Rig.{field}", field, value)
            object.__setattr__(self, field, value)  # frozen: the normalised value

    @property
    def encoder_step(self) -> tuple[float, float] | None:
        """The angle of one count ``(2 pi / counts_p, 2 pi / counts_y)`` [rad], or ``None``."""
        if self.encoder_counts is None:
            return None
        return tuple(2.0 * math.pi / n for n in self.encoder_counts)

    def plant(self) -> PlantParams:
        """The rig's plant: its eq. (1) parameters (a :class:`~heli_jax.model.protocol.Plant`)."""
        return self.params

    def loop(self, dt: float = SimConfig.dt, *, encoders: bool = True) -> Any:
        """The rig's control loop as a typed object (:mod:`heli_jax.sim.loop`) at step ``dt``:
        ``Sampled(every, Encoders(step))`` for a rig with a loop rate or encoders, else
        ``Continuous()``. Its saturation and pitch range are in :meth:`config`."""
        return self.config(SimConfig(dt=dt), encoders=encoders).loop

    def config(self, base: SimConfig | None = None, *, encoders: bool = True) -> SimConfig:
        """``base`` with this rig's hardware: the :class:`SimConfig` of its loop.

        Sets what the rig specifies and keeps every other field of ``base``:

        * ``v_max`` -> ``v_max``;
        * ``control_rate`` -> ``control="sampled"``, ``control_every =
          1 / (control_rate * dt)`` steps (it must be a whole number);
        * ``encoder_counts`` -> ``encoder_step = 2 pi / counts`` (only with
          ``encoders=True``). Encoders need the sampled loop: a rig with
          encoders and no rate is read at every integration step
          (``control="sampled"``, ``control_every=1``);
        * ``pitch_range`` -> ``pitch_range``.

        A rig with none of them (the ``paper`` preset) returns ``base`` itself,
        so results computed without a rig are unchanged.

        Args:
          base: the settings to start from (default ``SimConfig()``).
          encoders: model the rig's encoders (``False``: the loop reads exact
            angles, for the encoders-off comparison).

        Raises:
          ValueError: one line naming the rig, if the control period is not a
            whole number of steps ``dt`` or the result is not a valid config.
        """
        base = SimConfig() if base is None else base
        if not isinstance(base, SimConfig):
            raise ValueError(f"rig {self.name}: base must be a SimConfig, got {show(base)}")
        changes: dict[str, Any] = {}
        if self.v_max is not None:
            changes["v_max"] = self.v_max
        if self.pitch_range is not None:
            changes["pitch_range"] = self.pitch_range
        if encoders and self.encoder_counts is not None:
            changes.update(control="sampled", encoder_step=self.encoder_step)
            if self.control_rate is None:
                changes["control_every"] = 1
        if self.control_rate is not None:
            ratio = 1.0 / (self.control_rate * base.dt)
            every = round(ratio)
            if every < 1 or abs(ratio - every) > 1e-6 * ratio:
                raise ValueError(
                    f"rig {self.name}: the control period 1/{self.control_rate:g} Hz is not a "
                    f"whole number of steps dt={base.dt:g} s (1/(rate*dt) = {ratio:.6g})")
            changes.update(control="sampled", control_every=every)
        if not changes:
            return base
        try:
            return base.replace(**changes)
        except ValueError as e:
            raise ValueError(f"rig {self.name}: {e}") from None

    def to_dict(self) -> dict:
        """Every field as plain JSON values (tuples as lists, ``None`` for absent hardware)."""
        d: dict[str, Any] = {"name": self.name, "source": self.source, "units": self.units}
        for field in _OPTIONAL:
            v = getattr(self, field)
            d[field] = list(v) if isinstance(v, tuple) else v
        d["params"] = dict(self.params._asdict())
        return d

    @classmethod
    def from_dict(cls, d: Any, *, context: str = "rig") -> "Rig":
        """A validated rig from a mapping in the rig-file layout (see ``docs/rigs.md``).

        ``name``, ``source`` and ``units`` are required. ``base`` (default
        ``"paper"``) names the preset that every other field left out comes
        from, hardware included; ``None`` for a hardware field means "absent".
        ``params`` is a table of :class:`PlantParams` fields, each optional.

        Raises:
          ValueError: one line, ``"{context}: {field} must be ..., got ..."``,
            for a missing, unknown or invalid field.
        """
        def fail(msg):
            return ValueError(one_line(f"{context}: {msg}"))

        if not isinstance(d, dict):
            raise fail(f"must be a table of rig fields, got {show(d)}")
        unknown = [k for k in d if k not in _FILE_KEYS]
        if unknown:
            hint = did_you_mean(unknown[0], _FILE_KEYS)
            raise fail(f"unknown field {unknown[0]!r}{hint}; the fields are "
                       f"{', '.join(_FILE_KEYS)}")
        missing = [k for k in ("name", "source", "units") if k not in d]
        if missing:
            raise fail(f"{missing[0]} is required")
        base_name = d.get("base", "paper")
        if not (isinstance(base_name, str) and base_name in RIGS):
            raise fail(f"base must be one of {', '.join(map(repr, RIGS))}, got "
                       f"{show(base_name)}")
        base = RIGS[base_name]
        values = {}
        for field in _FIELDS[:-1]:
            try:
                values[field] = _checked(field, field, d.get(field, getattr(base, field)))
            except ValueError as e:
                raise fail(e) from None
        table = d.get("params", {})
        if not isinstance(table, dict):
            raise fail(f"params must be a table of PlantParams fields, got {show(table)}")
        for k, v in table.items():
            if k not in PlantParams._fields:
                hint = did_you_mean(k, PlantParams._fields)
                raise fail(f"unknown field params.{k}{hint}; the fields are "
                           f"{', '.join(PlantParams._fields)}")
            if not _number(v):
                raise fail(f"params.{k} must be a finite number, got {show(v)}")
        try:
            values["params"] = _checked_params("params", base.params._replace(**table))
        except ValueError as e:
            raise fail(e) from None
        return cls(**values)


def _paper() -> Rig:
    return Rig(
        name="paper",
        source="H. D. Long's paper, Table 1: a Twin Rotor MIMO System (TRMS) model",
        units="SI; K_pp..K_yy in N m per volt of the model's input; no voltage limits, "
              "encoders, pitch range or loop rate (the paper models none)")


def _quanser_2dof() -> Rig:
    return Rig(
        name="quanser_2dof",
        source="Quanser 2-DOF Helicopter: spec sheet (Table 2) and lab setup scripts "
               "setup_heli_2d_configuration.m, setup_lab_heli_2d.m (they agree); l_cm = 0.186 m "
               "is Quanser's, independent identifications found 0.015-0.017 m",
        units="SI; K_pp..K_yy in N m per MOTOR volt, and v_max is the amplifiers' output "
              "range: +-24 V pitch (UPM-24-05), +-15 V yaw (UPM-15-03). Caveat: Quanser's "
              "scripts fold the amplifier cable gains (5 pitch, 3 yaw) into the thrust "
              "constants, so K may be per COMMAND volt; under that reading the command "
              "limits are +-4.8 V and +-5 V",
        params=PlantParams(J_p=0.0384, J_y=0.0432, l_cm=0.186, m=1.3872, D_p=0.800, D_y=0.318,
                           K_pp=0.204, K_py=0.0068, K_yp=0.0219, K_yy=0.072),
        v_max=(24.0, 15.0),
        encoder_counts=(4096, 8192),
        pitch_range=(-0.70, 0.70),              # the stops at about +-40 deg
        control_rate=1000.0)                    # the lab controllers' 1 kHz loop


RIGS: dict[str, Rig] = {"paper": _paper(), "quanser_2dof": _quanser_2dof()}


def get_rig(name: str) -> Rig:
    """The preset called ``name``; a one-line ``ValueError`` listing the presets otherwise."""
    if isinstance(name, str) and name in RIGS:
        return RIGS[name]
    raise ValueError(f"unknown rig {show(name)}; choose from {', '.join(RIGS)}")


def _check_suffix(p: Path) -> None:
    if p.suffix.lower() not in _SUFFIXES:
        raise ValueError(one_line(f"rig file {p} must end in .toml or .json, "
                                  f"got {p.suffix or 'no suffix'!r}"))


def load_rig(path: str | Path) -> Rig:
    """A validated :class:`Rig` from a TOML (``.toml``) or JSON (``.json``) file.

    Raises:
      ValueError: one line starting ``rig file {path}:`` naming the bad field,
        or saying that the file is missing, has another suffix or does not parse
        (a key given twice included).
    """
    p = Path(path)
    _check_suffix(p)
    if not p.is_file():
        raise ValueError(one_line(f"rig file not found: {p}"))
    try:
        data = load_config_file(str(p))
    except ValueError as e:
        raise ValueError(one_line(f"rig file {p}: {e}")) from None
    return Rig.from_dict(data, context=f"rig file {p}")


def _toml_string(s: str) -> str:
    """``s`` as a TOML basic string: quote, backslash and control characters escaped."""
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)      # ints as ints, floats by repr: they read back bit-identical


def to_toml(rig: Rig) -> str:
    """``rig`` in the flat rig-file TOML format (absent hardware left out)."""
    lines = []
    for k, v in rig.to_dict().items():
        if k != "params" and v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    lines.append("")
    lines.append("[params]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in rig.params._asdict().items()]
    return "\n".join(lines) + "\n"


def save_rig(rig: Rig, path: str | Path) -> None:
    """Write ``rig`` atomically as TOML (``.toml``) or JSON (``.json``); it loads back equal.

    Raises:
      ValueError: if ``rig`` is not a :class:`Rig` or ``path`` has another suffix.
    """
    if not isinstance(rig, Rig):
        raise ValueError(f"save_rig needs a Rig, got {show(rig)}")
    p = Path(path)
    _check_suffix(p)
    if p.suffix.lower() == ".json":
        text = json.dumps(rig.to_dict(), indent=2, allow_nan=False) + "\n"
    else:
        text = to_toml(rig)
    atomic_write_bytes(p, text.encode("utf-8"))
