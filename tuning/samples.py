"""The tuner's samples: a :class:`Batch` of initial states, disturbance keys and plants.

Samples are drawn from explicit keys: sample ``j`` of a batch uses
``fold_in(batch_key, j)`` (:func:`heli_jax.evaluation.scenarios.sample_keys`, the Monte
Carlo engine's sampler), so a batch is the same whatever its size around it.
With a parameter spread (:attr:`tuning.problem.Problem.param_spread`, robust
training) each sample also draws its own plant from its third subkey, the
Monte Carlo study's ``p (1 + s U(-1, 1))`` (:func:`heli_jax.studies.mc_spec.perturbed_params`),
while the law and the observer keep the nominal model: the training, held-out
and test sets, drawn from separate keys, hold separately drawn plants.

With a lag range or Coulomb levels (:attr:`tuning.problem.Problem.lag_bounds`,
``coulomb_torques``) each sample's plant is also an :class:`heli_jax.model.aero.AeroPlant`
of that base: a first-order lag ``tau w' = V - w`` of each rotor with
``tau ~ U(lo, hi)`` per rotor (floored at :data:`LAG_FLOOR`), and Coulomb friction
``c tanh(v / eps)`` with ``c ~ U(0, c_max)`` per axis, drawn from a key folded off
the sample's third subkey. The terms are fixed by the problem and the numbers are
arrays, so every batch of a problem has one layout: new draws compile nothing.

A rig with Aero terms (an identified plant, :meth:`heli_jax.Rig.plant`) is perturbed
in its own terms (:func:`aero_samples`): every identified quantity
(:func:`heli_jax.model.aero.scaled`) times ``1 + s U(-1, 1)`` of its own, and the
rotor lags drawn in the lag range in place of the identified ones; the law and the
observer keep the rig's rigid model (:meth:`heli_jax.Rig.model`).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import heli_jax as hj
from heli_jax.studies.mc_spec import perturbed_params


LAG_FLOOR = 1e-3   # [s] the least lag drawn: one control period of a 1 kHz rig (and > 0)
# [rad/s^2] Coulomb friction per unit inertia (pitch, yaw) of the Quanser Aero's identified
# plant (results/rig/quanser_aero/identified_plant.toml: c_p, c_y, fitted per unit inertia).
AERO_COULOMB_ACCEL = (0.035, 0.267)


def aero_coulomb(params: Any) -> tuple[float, float]:
    """``(c_p, c_y)`` [N m]: :data:`AERO_COULOMB_ACCEL` times the pitch and yaw inertias of
    ``params``, ``a1 = J_p + m l_cm^2`` and ``b1(0) = J_y + m l_cm^2`` (eq. (2)): the 2-DOF
    rig has no published friction identification, so it takes the Aero's per inertia."""
    ml2 = float(params.m) * float(params.l_cm) ** 2
    return (AERO_COULOMB_ACCEL[0] * (float(params.J_p) + ml2),
            AERO_COULOMB_ACCEL[1] * (float(params.J_y) + ml2))


class Batch(NamedTuple):
    """A batch of closed-loop samples around the paper's setup."""

    x0: Any     # (B, 4) initial mechanical states (start_state extends them to the plant's)
    keys: Any   # (B,) disturbance keys
    params: Any = None  # the samples' plants, (B,) fields (PlantParams or AeroPlant); None: nominal


def nominal(problem: Any) -> tuple:
    """``(plant, model)`` of the problem's rig (:meth:`heli_jax.Rig.plant`, an Aero's lag
    states included; :meth:`heli_jax.Rig.model`, ``None`` for eq. (1): its own model)."""
    rig = problem.rig_spec
    return rig.plant(), (rig.model() if rig.terms else None)


def plants(batch: Batch, problem: Any) -> tuple:
    """``(params, model_params)`` of a batch's rollout: its own plants with the problem's
    nominal model in the law and the observer (the rig's eq. (1) constants, or an Aero
    rig's rigid model), or the nominal plant (with its model, ``None`` for eq. (1),
    whose plant is its own model)."""
    if batch.params is None:
        return nominal(problem)
    rig = problem.rig_spec
    return batch.params, (rig.model() if rig.terms else problem.params)


def hold_rotors(problem: Any) -> bool:
    """Whether the lagged rotors start at the voltages that hold x(0) (:func:`start_state`):
    those of an eq. (1) rig's lag range; an Aero rig's rotors start at rest, as in its
    nominal run (the rig switched on at level)."""
    return problem.lag_bounds is not None and not problem.rig_spec.terms


def start_state(x0: Any, plant: Any, hold: bool = False) -> Any:
    """``x0`` (..., 4) extended to ``plant``'s state (``n_state``; eq. (1): ``x0`` itself).

    The plant's own states start at rest (an Aero's rotors at 0 V, the rig switched
    on); with ``hold`` (the lagged plants of a lag range, :func:`unmodelled`) the
    rotors start at the voltages of eq. (23)/(32) that hold ``x0`` with zero
    acceleration in the plant's eq. (1) constants, the rig started with its rotors
    spun up to hold the beam: with rotors at rest, a beam that starts 0.01 rad
    above its stop falls onto it within about 40 ms, before any thrust arrives
    (tau = 0.1 s), whatever the law.
    """
    from heli_jax.model import plant as hp
    n = getattr(plant, "n_state", 4)
    if n == 4:
        return x0
    if not hold:
        return jnp.concatenate([x0, jnp.zeros(x0.shape[:-1] + (n - 4,), x0.dtype)], axis=-1)
    base = plant.base
    f2, f4, b1 = hp.drift(jnp.sin(x0[..., 0]), jnp.cos(x0[..., 0]), x0[..., 1], x0[..., 3],
                          base)
    V = hp.solve_voltages(-f2, -f4, b1, base)                       # (2, ...)
    return jnp.concatenate([x0, jnp.moveaxis(V, 0, -1).astype(x0.dtype)], axis=-1)


def unmodelled(k_par: Any, base: Any, problem: Any) -> Any:
    """The samples' :class:`~heli_jax.model.aero.AeroPlant` of ``base`` with the problem's
    lag and Coulomb draws (module docstring), or ``base`` when it asks for neither."""
    from heli_jax.model.aero import AeroCoeffs, AeroPlant
    lag, c_max = problem.lag_bounds, problem.coulomb_torques
    if lag is None and c_max is None:
        return base
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, 1), (4,)))(k_par)  # (B, 4)
    coeffs, terms = {}, []
    if lag is not None:
        tau = jnp.maximum(lag[0] + (lag[1] - lag[0]) * u[:, :2], LAG_FLOOR)
        coeffs.update(tau_p=tau[:, 0], tau_y=tau[:, 1])
        terms.append("lag")
    if c_max is not None:
        coeffs.update(c_p=c_max[0] * u[:, 2], c_y=c_max[1] * u[:, 3])
        terms.append("coulomb")
    return AeroPlant(base, AeroCoeffs(**coeffs), frozenset(terms))


def aero_samples(k_par: Any, plant: Any, spread: float, lag: tuple | None) -> Any:
    """The samples' perturbations of the Aero ``plant`` (module docstring), one per key of
    ``k_par`` (B,): factors ``1 + spread U(-1, 1)`` and lags ``U(lo, hi)`` (floored at
    :data:`LAG_FLOOR`; the plant's own without ``lag``), from a key folded off each."""
    from heli_jax.model.aero import FITTED_BASE, fitted_coeffs, scaled
    nb, nc = len(FITTED_BASE), len(fitted_coeffs(plant.terms))
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, 2), (nb + nc + 2,)))(k_par).T
    f = 1.0 + spread * (2.0 * u[:nb + nc] - 1.0)
    lags = None if lag is None else jnp.maximum(lag[0] + (lag[1] - lag[0]) * u[nb + nc:],
                                                LAG_FLOOR)
    return scaled(plant, f[:nb], f[nb:], lags)


def sample_batch(key: Any, n: int, problem: Any) -> Batch:
    """``n`` samples: perturbed initial states, disturbance keys and (with a spread, a lag
    range or Coulomb levels) plants.

    Drawn by :mod:`heli_jax.evaluation.scenarios` (sample ``j`` from ``fold_in(key, j)``),
    the same sampler the Monte Carlo engine uses; x(0) is the case's nominal
    state ``+ U(-ic_spread, ic_spread)`` per component, or uniform in the
    case's own box (the rig cases); the plants as the module docstring says.
    """
    sc = hj.scenarios.get(problem.case)
    k_dist, k_ic, k_par = hj.scenarios.sample_keys(key, jnp.arange(n))
    rig = problem.rig_spec
    params = None
    if rig.terms and (problem.param_spread or problem.lag_bounds is not None):
        params = aero_samples(k_par, rig.plant(), problem.param_spread, problem.lag_bounds)
    elif problem.param_spread:
        params = perturbed_params(k_par, problem.params, problem.param_spread)
    if not rig.terms and (problem.lag_bounds is not None or problem.coulomb_torques is not None):
        params = unmodelled(k_par, problem.params if params is None else params, problem)
    if sc.ic_box is not None:
        return Batch(x0=hj.scenarios.initial_states(k_ic, sc.ic_low, sc.ic_high), keys=k_dist,
                     params=params)
    lo = jnp.asarray(sc.x0) - problem.ic_spread
    x0 = hj.scenarios.initial_states(k_ic, lo, lo + 2 * problem.ic_spread)
    return Batch(x0=x0, keys=k_dist, params=params)


def run_keys(seed: int) -> dict:
    """The keys of a run of ``--seed``: ``train``, ``heldout``, ``test``, ``calibration``."""
    root = jax.random.key(seed)
    return dict(zip(("train", "heldout", "test", "calibration"),
                    (jax.random.fold_in(root, i) for i in range(4))))
