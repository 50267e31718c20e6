"""A family of dual-rotor plants around eq. (1): the effects a Quanser Aero's logs show.

:class:`AeroPlant` is eq. (1)-(4) (:class:`~heli_jax.PlantParams`, the ``base``) plus the
terms named in its static ``terms``; with none named it *is* eq. (1), bit for bit (its
vector field is :func:`heli_jax.model.plant.plant_vf`). The numbers of the terms are
the leaves of :class:`AeroCoeffs`, traced by jit and reached by ``grad``; a term that
is not named is not computed, whatever its coefficient. With ``a1 = J_p + m l_cm^2``
and ``b1(theta)`` of eq. (2), every term adds a torque [N m] to eq. (1)'s numerators:

    theta_ddot = eq.(1) + (tau_grav + o_p - F_p(theta_dot) + r_pp w_p' + r_py w_y') / a1
    alpha_ddot = eq.(1) + (o_y - F_y(alpha_dot) + r_yp w_p' + r_yy w_y') / b1(theta)

``gravity``
    a centre of mass ``h`` below the beam (and an along-beam offset beyond eq. (1)'s
    ``l_cm``): ``tau_grav = -k_sin sin(theta) - k_cos cos(theta)``, ``k_sin = m g h``
    (> 0 pulls pitch back to level), ``k_cos`` of either sign. Eq. (1) keeps its
    ``-m g l_cm cos(theta)``; ``h`` does not enter the inertias (they are ``J_p, J_y``).
``offsets``
    constant torques ``o_p``, ``o_y`` (cable drag, an untrimmed rotor, an off-level base).
``coulomb``
    ``F_i(v) = c_i tanh(v / eps)``: Coulomb friction, smoothed so that its gradient
    exists. ``eps`` [rad/s] (default 0.01) is the rate below which the friction
    fades linearly (``tanh(1) = 0.76`` of ``c_i`` at ``|v| = eps``).
``stribeck``
    static friction above the kinetic level: ``F_i(v) += s_i exp(-(v / v_s)^2) tanh(v / eps)``,
    the excess ``s_i`` at rest decaying over the Stribeck rate ``v_s`` [rad/s].
``lag``
    a first-order lag from voltage to rotor, per rotor: ``tau_i w_i' = V_i - w_i``, the
    rotor states ``w = (w_p, w_y)`` [V] are states 5 and 6 (``n_state = 6``) and drive
    the thrust in place of ``V``.
``reaction``
    the reaction torque of a rotor that speeds up: ``r_ij w_j'`` (needs ``lag``), any sign.
``thrust_map``
    the thrust of a rotor state ``w``: ``w + beta_i w |w|`` (a propeller's ``omega |omega|``)
    in place of ``w``.
``tilt``
    the rotors tilt with pitch: the yaw torques of the thrusts are ``cos(theta)`` times
    eq. (1)'s ``K_yp, K_yy`` terms.

Cross-coupling of either sign on both axes is eq. (1)'s own ``K_py`` and ``K_yp``.

:meth:`AeroPlant.rigid_model` is the model a model-based law and the observer use
(:class:`~heli_jax.model.protocol.Model`, on the 4-state): eq. (4)'s drift with
``gravity`` and ``offsets``, and the thrust inversion of eq. (23)/(32) with ``tilt``.
It omits the friction terms (the robust term of eq. (13) covers them), the rotor
lag, the reaction torque and the thrust map: the law commands thrust as if it were
instantaneous and linear in the voltage.
"""
from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import plant, trig
from .params import PlantParams, _require

__all__ = ["TERMS", "AeroCoeffs", "AeroPlant", "AeroModel", "load", "dumps", "FITTED_BASE",
           "fitted_coeffs", "scaled"]

TERMS = ("gravity", "offsets", "coulomb", "stribeck", "lag", "reaction", "thrust_map", "tilt")
# The coefficients each term reads (``eps`` is read by both friction terms).
TERM_COEFFS = {"gravity": ("k_sin", "k_cos"), "offsets": ("o_p", "o_y"),
               "coulomb": ("c_p", "c_y", "eps"), "stribeck": ("s_p", "s_y", "v_s", "eps"),
               "lag": ("tau_p", "tau_y"), "reaction": ("r_pp", "r_py", "r_yp", "r_yy"),
               "thrust_map": ("beta_p", "beta_y"), "tilt": ()}
_POSITIVE = ("eps", "v_s", "tau_p", "tau_y")
_NONNEG = ("c_p", "c_y", "s_p", "s_y")


class AeroCoeffs(NamedTuple):
    """The coefficients of the terms (SI units); a term's are read only if it is named."""

    k_sin: Any = 0.0    # gravity, m g h, CoM below the beam [N m]
    k_cos: Any = 0.0    # gravity, along-beam offset beyond eq. (1)'s l_cm [N m]
    o_p: Any = 0.0      # constant pitch torque [N m]
    o_y: Any = 0.0      # constant yaw torque [N m]
    c_p: Any = 0.0      # pitch Coulomb friction [N m]
    c_y: Any = 0.0      # yaw Coulomb friction [N m]
    s_p: Any = 0.0      # pitch static-friction excess [N m]
    s_y: Any = 0.0      # yaw static-friction excess [N m]
    v_s: Any = 0.05     # Stribeck rate [rad/s]
    eps: Any = 0.01     # friction smoothing rate [rad/s]
    tau_p: Any = 0.17   # pitch (main) rotor lag [s]
    tau_y: Any = 0.17   # yaw (tail) rotor lag [s]
    r_pp: Any = 0.0     # pitch torque per pitch-rotor acceleration [N m s / V]
    r_py: Any = 0.0     # pitch torque per yaw-rotor acceleration [N m s / V]
    r_yp: Any = 0.0     # yaw torque per pitch-rotor acceleration [N m s / V]
    r_yy: Any = 0.0     # yaw torque per yaw-rotor acceleration [N m s / V]
    beta_p: Any = 0.0   # pitch-rotor thrust map [1 / V]
    beta_y: Any = 0.0   # yaw-rotor thrust map [1 / V]


def _friction(v: Any, c: Any, s: Any, terms: frozenset, k: AeroCoeffs) -> Any:
    """``F(v)`` of ``coulomb`` and ``stribeck``, or ``None`` if neither is named."""
    if not terms & {"coulomb", "stribeck"}:
        return None
    level = (c if "coulomb" in terms else 0.0) + (
        s * jnp.exp(-(v / k.v_s) ** 2) if "stribeck" in terms else 0.0)
    return level * jnp.tanh(v / k.eps)


def _gravity_offsets(s: Any, c: Any, terms: frozenset, k: AeroCoeffs):
    """The extra pitch and yaw torques of ``gravity`` and ``offsets`` (0.0 when off)."""
    tp = -k.k_sin * s - k.k_cos * c if "gravity" in terms else 0.0
    tp = tp + k.o_p if "offsets" in terms else tp
    ty = k.o_y if "offsets" in terms else 0.0
    return tp, ty


@dataclasses.dataclass(frozen=True)
class AeroModel:
    """The rigid-body model of an :class:`AeroPlant` (:meth:`AeroPlant.rigid_model`): eq. (4)
    with ``gravity``, ``offsets`` and ``tilt`` of ``terms``, on the 4-state."""

    base: PlantParams
    coeffs: AeroCoeffs
    terms: frozenset = frozenset()

    def drift(self, x: Any):
        """``(f2, f4, b_eff)``: eq. (4)'s drift plus gravity and offsets; ``b_eff`` is the
        yaw inertia divided by the tilt factor ``cos(theta)`` (``b1`` without ``tilt``)."""
        s, c = trig.sincos(x[0])
        f2, f4, b1 = plant.drift(s, c, x[1], x[3], self.base)
        tp, ty = _gravity_offsets(s, c, self.terms, self.coeffs)
        a1 = self.base.J_p + self.base.m * self.base.l_cm ** 2
        f2 = f2 + tp / a1 if self.terms & {"gravity", "offsets"} else f2
        f4 = f4 + ty / b1 if "offsets" in self.terms else f4
        return f2, f4, (b1 / c if "tilt" in self.terms else b1)

    def input_accel(self, V: Any, ctx: Any):
        """``(u2, u4)`` of the voltages, eq. (4) with the yaw row tilted."""
        return plant.input_accel(V, ctx, self.base)

    def solve_voltages(self, u2: Any, u4: Any, ctx: Any) -> Any:
        """The voltages of ``(u2, u4)``: eq. (23)/(32) with the yaw row tilted."""
        return plant.solve_voltages(u2, u4, ctx, self.base)

    def validate(self, batch: tuple[int, ...] | None = None) -> "AeroModel":
        AeroPlant(self.base, self.coeffs, self.terms).validate(batch)
        return self


@dataclasses.dataclass(frozen=True)
class AeroPlant:
    """Eq. (1) and the terms named in ``terms`` (module docstring); a pytree whose leaves are
    ``base`` and ``coeffs`` and whose ``terms`` is static (a new set recompiles)."""

    base: PlantParams = PlantParams()
    coeffs: AeroCoeffs = AeroCoeffs()
    terms: frozenset = frozenset()

    @classmethod
    def create(cls, terms: Any = (), base: PlantParams | None = None, **coeffs: Any) -> "AeroPlant":
        """A validated plant from term names and coefficients (:class:`AeroCoeffs` fields)."""
        unknown = set(coeffs) - set(AeroCoeffs._fields)
        if unknown:
            raise ValueError(f"unknown AeroCoeffs field(s): {sorted(unknown)}")
        terms = frozenset(terms)
        out = cls(PlantParams() if base is None else base, AeroCoeffs(**coeffs), terms)
        return out.validate()

    @property
    def n_state(self) -> int:
        """4, and 6 with ``lag`` (the rotor states ``w_p, w_y`` last)."""
        return 6 if "lag" in self.terms else 4

    def validate(self, batch: tuple[int, ...] | None = None) -> "AeroPlant":
        """Raise ``ValueError`` for an unknown term, ``reaction`` without ``lag``, or an
        invalid coefficient of a named term (lags, rates > 0, friction >= 0)."""
        if not isinstance(self.terms, frozenset) or not self.terms <= set(TERMS):
            got = (sorted(map(str, self.terms)) if isinstance(self.terms, frozenset)
                   else repr(self.terms))
            raise ValueError(f"AeroPlant.terms must be a frozenset of {', '.join(TERMS)}, "
                             f"got {got}")
        if "reaction" in self.terms and "lag" not in self.terms:
            raise ValueError("AeroPlant term 'reaction' needs 'lag' (it is driven by w')")
        self.base.validate(batch)
        for term in self.terms:
            for name in TERM_COEFFS[term]:
                _require(f"AeroCoeffs.{name}", getattr(self.coeffs, name),
                         positive=name in _POSITIVE, nonneg=name in _NONNEG)
        return self

    def vector_field(self, x: Any, V: Any, d: Any) -> Any:
        """``x_dot`` (n_state, ...): eq. (4) with the named terms; eq. (1) itself with none."""
        t, k, p = self.terms, self.coeffs, self.base
        if not t:
            return plant.plant_vf(x, V, d, p)
        s, c = trig.sincos(x[0])
        f2, f4, b1 = plant.drift(s, c, x[1], x[3], p)
        if "lag" in t:
            w = x[4:6]
            wd = jnp.stack([(V[0] - w[0]) / k.tau_p, (V[1] - w[1]) / k.tau_y])
        else:
            w, wd = V, None
        if "thrust_map" in t:
            w = jnp.stack([w[0] + k.beta_p * w[0] * jnp.abs(w[0]),
                           w[1] + k.beta_y * w[1] * jnp.abs(w[1])])
        u2, u4 = plant.input_accel(w, b1 / c if "tilt" in t else b1, p)
        tp, ty = _gravity_offsets(s, c, t, k)
        fp = _friction(x[1], k.c_p, k.s_p, t, k)
        fy = _friction(x[3], k.c_y, k.s_y, t, k)
        if fp is not None:
            tp, ty = tp - fp, ty - fy
        if "reaction" in t:
            tp = tp + k.r_pp * wd[0] + k.r_py * wd[1]
            ty = ty + k.r_yp * wd[0] + k.r_yy * wd[1]
        a1 = p.J_p + p.m * p.l_cm ** 2
        mech = [x[1], f2 + tp / a1 + u2 + d[0], x[3], f4 + ty / b1 + u4 + d[1]]
        if wd is not None:
            mech += [wd[0], wd[1]]
        return jnp.stack(jnp.broadcast_arrays(*mech))

    def rigid_model(self) -> AeroModel:
        """This plant's :class:`AeroModel`: drift with gravity and offsets, tilted inversion."""
        return AeroModel(self.base, self.coeffs, self.terms & {"gravity", "offsets", "tilt"})

    def to_dict(self) -> dict:
        """``{"terms": [...], "params": {...}, "coeffs": {...}}`` of Python floats; only the
        coefficients of the named terms (what a rig file states)."""
        used = sorted({n for term in self.terms for n in TERM_COEFFS[term]})
        return {"terms": sorted(self.terms),
                "params": {n: float(np.asarray(getattr(self.base, n)))
                           for n in PlantParams._fields},
                "coeffs": {n: float(np.asarray(getattr(self.coeffs, n))) for n in used}}

    @classmethod
    def from_dict(cls, d: dict) -> "AeroPlant":
        """The plant a rig file's table ``{terms, params, coeffs}`` states, validated; a
        coefficient of a term not named is refused (it would be silently ignored)."""
        if not isinstance(d, dict) or set(d) - {"terms", "params", "coeffs"}:
            raise ValueError("an Aero plant is a table with keys terms, params, coeffs")
        terms = d.get("terms", [])
        if not isinstance(terms, (list, tuple)) or not all(isinstance(s_, str) for s_ in terms):
            raise ValueError(f"terms must be a list of names from {', '.join(TERMS)}")
        unknown = set(terms) - set(TERMS)
        if unknown:
            raise ValueError(f"unknown Aero term(s) {sorted(unknown)}: choose from "
                             f"{', '.join(TERMS)}")
        used = {n for term in terms for n in TERM_COEFFS[term]}
        coeffs = dict(d.get("coeffs", {}))
        stray = set(coeffs) - used
        if stray:
            raise ValueError(f"coefficient(s) {sorted(stray)} belong to no named term")
        return cls.create(terms, PlantParams.create(**d.get("params", {})), **coeffs)


# The identified quantities of eq. (1) that a robustness study scales: the damping and
# the thrust constants. J_p = J_y = 1 are the fit's normalisation (per unit inertia), and
# m, l_cm are not fitted (the gravity term carries the beam's weight).
FITTED_BASE = ("D_p", "D_y", "K_pp", "K_py", "K_yp", "K_yy")


def fitted_coeffs(terms: Any) -> tuple[str, ...]:
    """The coefficients of ``terms`` that a robustness study scales, sorted: all but the
    smoothing rate ``eps`` (a numerical choice, not fitted) and the rotor lags (drawn on
    their own range: their identification is the least certain, 0.16-0.34 s)."""
    return tuple(sorted({c for t in terms for c in TERM_COEFFS[t]} - {"eps", "tau_p", "tau_y"}))


def scaled(plant: AeroPlant, base_factors: Any, coeff_factors: Any,
           lags: Any = None) -> AeroPlant:
    """``plant`` with :data:`FITTED_BASE` times ``base_factors`` (6, n) and
    :func:`fitted_coeffs` times ``coeff_factors`` (len, n), row by row; the lags
    ``(tau_p, tau_y)`` set to ``lags`` (2, n), or the plant's. Every leaf (n,)."""
    n = jnp.shape(base_factors)[-1]
    full = lambda v: jnp.broadcast_to(jnp.asarray(v, jnp.result_type(float)), (n,))
    base = plant.base._replace(**{k: full(v) for k, v in plant.base._asdict().items()})
    base = base._replace(**{k: getattr(base, k) * base_factors[j]
                            for j, k in enumerate(FITTED_BASE)})
    coeffs = plant.coeffs._replace(**{k: full(v) for k, v in plant.coeffs._asdict().items()})
    coeffs = coeffs._replace(**{k: getattr(coeffs, k) * coeff_factors[j]
                                for j, k in enumerate(fitted_coeffs(plant.terms))})
    if lags is not None:
        coeffs = coeffs._replace(tau_p=full(lags[0]), tau_y=full(lags[1]))
    return type(plant)(base, coeffs, plant.terms)


def load(path: Any) -> AeroPlant:
    """The plant a TOML file states: ``terms = [...]``, ``[params]`` (eq. (1)'s fields),
    ``[coeffs]`` (the named terms' coefficients), and an optional ``source`` string."""
    try:
        d = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: {err}") from None
    source = d.pop("source", "")
    if not isinstance(source, str):
        raise ValueError(f"{path}: source must be a string")
    try:
        return AeroPlant.from_dict(d)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def dumps(plant: AeroPlant, source: str = "") -> str:
    """``plant`` as the TOML text :func:`load` reads (floats written with ``repr``)."""
    d = plant.to_dict()
    lines = [f"source = {json.dumps(source)}"] if source else []   # a TOML basic string
    lines.append("terms = [" + ", ".join(f'"{t}"' for t in d["terms"]) + "]")
    for table in ("params", "coeffs"):
        lines += ["", f"[{table}]"] + [f"{k} = {v!r}" for k, v in d[table].items()]
    return "\n".join(lines) + "\n"


jax.tree_util.register_dataclass(AeroPlant, data_fields=["base", "coeffs"], meta_fields=["terms"])
jax.tree_util.register_dataclass(AeroModel, data_fields=["base", "coeffs"], meta_fields=["terms"])
