"""Rotor-lag compensation for a law that commands thrust as if it were instantaneous.

The TSC (eqs. 13, 23/32) computes the voltages ``w_des`` whose thrust it wants
*now*. On a rig whose rotors lag the voltage, ``tau w' = V - w`` per rotor (the
``lag`` term of :mod:`heli_jax.model.aero`), that thrust arrives filtered by
``1 / (tau s + 1)``. :class:`LagCompensated` wraps such a law (the TSC by
default) as a stateful law of the sampled loop and inverts the lag on the
commanded thrust. With the control period ``T`` and, per rotor,
``a = exp(-T / tau)`` and ``b = 1 - exp(-T / tau_f)``, at control instant ``k``:

1. ``w_des_k`` from the wrapped law (its readings, the observer's estimate, the
   gains and the model, unchanged);
2. the thrust asked of the rotor, ``w_des`` through a first-order low-pass of
   time constant ``tau_f``: ``z_{k+1} = b w_des_k + (1 - b) z_k``. The inverse of
   a lag is a derivative, ``V = z + tau z'``; the low-pass is what makes it
   proper, and it bounds the lead's gain on the law's sample-to-sample
   variation (encoder steps) by ``tau / tau_f`` (continuous-time view);
3. the voltage that brings the rotor model from ``w_hat_k`` to ``z_{k+1}`` in
   one period of zero-order hold, the exact inverse of the discretised lag:
   ``V_k = (z_{k+1} - a w_hat_k) / (1 - a)``. Unsaturated, this is
   ``V_k = z_k + (z_{k+1} - z_k) / (1 - a)``: the lead-lag
   ``(tau s + 1) / (tau_f s + 1)`` of ``w_des``, discretised exactly;
4. the rotor model driven by the voltage the amplifier delivers:
   ``w_hat_{k+1} = a w_hat_k + (1 - a) sat(V_k)``;
5. anti-windup: in a period whose command was clipped, ``z_{k+1} = w_hat_{k+1}``,
   the thrust the delivered voltage gives, so that the inversion carries no debt
   into the next period (without it, ``V = w_hat + (z - w_hat) / (1 - a)`` stays
   at the rail until the model has caught up with ``z``).

What it assumes. Each rotor is the linear first-order lag with the model's
``tau`` and starts where its model starts (``w_hat = 0``, the rotors at rest),
and the voltage is held over each period (the sampled loop's zero-order hold).
Then the rotor state equals ``z`` at every control instant, exactly
(``tests/test_lag_compensation.py`` checks it against a ``scipy.signal.lfilter``
of ``w_des``): the lag is replaced by the low-pass ``tau_f``. Under saturation the
rotor model follows the delivered voltage and the low-pass restarts from it.

What it does not. The rotor's true lag is never measured: with a ``tau`` other
than the plant's, ``w_hat`` drifts from the rotor during transients and returns
to it at rest (both are unit-gain lags). A thrust map (``w |w|``), the reaction
torque of a rotor's acceleration and friction are not inverted; the robust term
of eq. (13) is what covers them. The observer of eq. (25) is the loop's, driven
by the applied voltages as if their thrust were instantaneous; it does not use
``w_hat`` (its model error is the lead ``tau z'`` during transients); in short Monte
Carlo runs a law that ran its own eq. (25) on the rotor model's thrust held fewer
samples than with the loop's NSO.

Off: ``tau = tau_f = 0`` gives ``a = 0``, ``b = 1``, ``V_k = w_des_k`` bit for bit
(the wrapped law, as the loop runs it without the wrapper). The default
controller of :func:`heli_jax.simulate` is the TSC itself, without this wrapper.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.params import concrete
from ..sim import actuators
from ..sim.config import SimConfig, require_sampled
from .controller import control

__all__ = ["LagCompensated", "LagState", "lag_compensated", "discrete_poles", "RECORD_KEY",
           "to_record", "from_record", "from_gains_file"]

RECORD_KEY = "lag_compensation"   # the entry of a gains file that holds the compensation


class LagState(NamedTuple):
    """The compensation's state between control instants; each (2, ...) [V]."""

    z: Any       # the thrust asked of each rotor (w_des low-passed), (pitch, yaw) rotor
    w_hat: Any   # each rotor's state in the law's lag model, driven by the delivered voltage


def discrete_poles(tau: Any, tau_f: Any, period: float):
    """``(a, b)`` = ``(exp(-T / tau), 1 - exp(-T / tau_f))``, with ``a = 0`` at ``tau = 0``
    and ``b = 1`` at ``tau_f = 0`` (values and gradients finite there)."""
    def decay(t):
        pos = t > 0
        return jnp.where(pos, jnp.exp(-period / jnp.where(pos, t, 1.0)), 0.0)
    return decay(tau), 1.0 - decay(tau_f)


class LagCompensated(NamedTuple):
    """A law with its rotor lag inverted (module docstring); build it with :func:`lag_compensated`.

    ``tau`` and ``tau_f`` are float arrays (traced: a new value does not recompile,
    ``jax.grad`` reaches them); ``law`` is the wrapped stateless law
    ``law(y, x_hat, ref, gains, model, config) -> (V, psi)``, a pytree.
    """

    tau: Any     # (2,) the law's model of each rotor's lag (pitch, yaw) [s], >= 0
    tau_f: Any   # (2,) time constant of the low-pass on the commanded thrust [s], >= 0
    law: Any     # the wrapped law (jax.tree_util.Partial of heli_jax.control by default)

    def init(self, y: Any, ref: Any, params: Any, config: SimConfig) -> LagState:
        """Rotors at rest: ``z = w_hat = 0`` (2, ...) like the reading ``y``."""
        del ref, params
        require_sampled(config, "the lag compensation")
        zero = jnp.zeros_like(jnp.asarray(y))
        return LagState(zero, zero)

    def step(self, state: LagState, y: Any, x_hat: Any, ref: Any, gains: Any, params: Any,
             config: SimConfig):
        """One control instant: the wrapped law, the low-pass, the inversion, the rotor model.

        Returns:
          ``(V, psi, new_state)``: the voltages (2, ...), the wrapped law's ``psi``
          (4, ...) and the next :class:`LagState`.
        """
        w_des, psi = self.law(y, x_hat, ref, gains, params, config)
        a, b = discrete_poles(self.tau, self.tau_f, config.control_period)
        a, b = (jnp.reshape(v, (2,) + (1,) * (jnp.ndim(w_des) - 1)) for v in (a, b))
        z = b * w_des + (1.0 - b) * state.z
        V = (z - a * state.w_hat) / (1.0 - a)
        V_sat = actuators.saturate(V, config)
        w_hat = a * state.w_hat + (1.0 - a) * V_sat
        # Anti-windup: a clipped period asks of the rotor what the delivered voltage gives.
        # Without it the debt z - w_hat, amplified by 1 / (1 - a) (50 at tau = 0.1 s and
        # 500 Hz), pins the command at the rail until the model has caught up; in short
        # Monte Carlo runs that turned the TSC's saturated transients into limit cycles.
        z = jnp.where(V_sat != V, w_hat, z)
        shape = jnp.broadcast_shapes(jnp.shape(state.z), jnp.shape(V))
        new = LagState(*(jnp.broadcast_to(v, shape) for v in (z, w_hat)))
        return V, psi, new


def _pair(name: str, value: Any) -> np.ndarray:
    c = concrete(value)
    if c is None or c.shape not in ((), (2,)):
        raise ValueError(f"lag compensation {name} must be a number or a pair (pitch, yaw), "
                         f"got {value!r}")
    c = np.broadcast_to(c, (2,)).astype(np.float64)
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError(f"lag compensation {name} must be finite and >= 0 [s], got {c.tolist()}")
    return c


def lag_compensated(tau: Any, tau_f: Any = 0.03, law: Any = None) -> LagCompensated:
    """The TSC (or ``law``) with the rotor lag ``tau`` inverted, for the sampled loop.

    ::

        plant = aero.load("results/rig/quanser_aero/identified_plant.toml")
        law = lag_compensated((plant.coeffs.tau_p, plant.coeffs.tau_y), tau_f=0.03)
        traj = hj.simulate(gains, ref, [0.0] * 6, params=plant, model_params=plant.rigid_model(),
                           config=hj.SimConfig(control="sampled", ...), controller=law)

    Args:
      tau: the law's model of the rotor lags [s], a number or (pitch, yaw), >= 0.
      tau_f: the low-pass on the commanded thrust [s], a number or a pair, >= 0.
      law: a stateless law ``law(y, x_hat, ref, gains, model, config) -> (V, psi)``;
        ``None`` for the TSC (:func:`heli_jax.control`).

    Raises:
      ValueError: naming ``tau`` or ``tau_f`` if it is not a finite number >= 0 or a pair
        of them, or if ``law`` is not callable.
    """
    t, tf = _pair("tau", tau), _pair("tau_f", tau_f)
    if law is None:
        law = jax.tree_util.Partial(control)
    elif not callable(law):
        raise ValueError(f"lag compensation law must be callable, got {type(law).__name__}")
    elif not isinstance(law, jax.tree_util.Partial):
        law = jax.tree_util.Partial(law)
    f = jnp.result_type(float)
    return LagCompensated(jnp.asarray(t, f), jnp.asarray(tf, f), law)


def to_record(law: LagCompensated) -> dict:
    """``{"tau": [pitch, yaw], "tau_f": [pitch, yaw]}`` [s]: what a gains file keeps of ``law``
    (under :data:`RECORD_KEY`; the wrapped law is the TSC)."""
    return {"tau": np.asarray(law.tau, float).tolist(),
            "tau_f": np.asarray(law.tau_f, float).tolist()}


def from_record(doc: dict) -> LagCompensated | None:
    """The TSC with the compensation of a gains file's :data:`RECORD_KEY` entry, or ``None``
    when ``doc`` (the file's JSON object) has none.

    Raises:
      ValueError: naming the entry if it is not ``{"tau": ..., "tau_f": ...}`` of valid values.
    """
    rec = doc.get(RECORD_KEY)
    if rec is None:
        return None
    if not isinstance(rec, dict) or set(rec) != {"tau", "tau_f"}:
        raise ValueError(f"{RECORD_KEY} must be {{\"tau\": ..., \"tau_f\": ...}}, got {rec!r}")
    return lag_compensated(rec["tau"], rec["tau_f"])


def from_gains_file(path: Any) -> LagCompensated | None:
    """:func:`from_record` of the JSON gains file at ``path`` (already read as gains).

    Raises:
      ValueError: naming ``path`` and the entry, as :func:`from_record`.
      OSError: if the file cannot be read.
    """
    import json
    from pathlib import Path
    try:
        return from_record(json.loads(Path(path).read_text()))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
