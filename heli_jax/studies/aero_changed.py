"""A changed Quanser Aero, re-identified from its closed-loop logs alone: a synthetic study.

The question: a user adds a mass or friction to the rig, records closed-loop runs under
the lab's PD and PID laws, and re-identifies from ONE of them starting from the
nominal plant (``python -m tuning.identify_aero --start``). Does the result predict the
other run, and does it beat the nominal plant there? No real changed-rig logs are at
hand, so the study builds them (:mod:`heli_jax.identify.changed_rig`):

1. the lab's laws, estimated from the real ``nominal_pd`` / ``nominal_pid`` logs
   (:func:`heli_jax.identify.lab_laws.fit_law`);
2. each changed rig (:data:`CONDITIONS`) from the identified nominal plant;
3. its logs under both laws, the real logs' reference (a step to (0.524, 0.785) rad
   at 5 s, 30 s), through the sampled loop with encoders and noise;
4. re-identification from one log, with :func:`heli_jax.identify.aero_fit.identify`
   started from the nominal plant exactly as ``--start`` does, validated on the other
   at H = 0.5, 2, 5 s, beside the nominal plant's own fit there, and the recovered
   coefficients against the truth.

:func:`run_condition` does steps 3-4 for one rig; the caller owns the laws and the keys.
"""
from __future__ import annotations

import time
from typing import Any, NamedTuple

import jax

from ..identify import aero_fit, changed_rig
from ..model.aero import AeroPlant

__all__ = ["Condition", "CONDITIONS", "REFERENCE", "T_FINAL", "COMPARED", "changed_plant",
           "run_condition", "coefficient_table"]

REFERENCE = (0.5235987755982988, 0.7853981633974483)   # the logs' step [rad]
T_FINAL = 30.0
# What a re-identification is compared on: the quantities a mass or a brake changes.
COMPARED = ("D_p", "D_y", "K_pp", "K_py", "K_yp", "K_yy", "k_sin", "k_cos", "o_p", "o_y",
            "c_p", "c_y")


class Condition(NamedTuple):
    """A changed rig: its name, what was changed (words), and the change's arguments."""

    name: str
    description: str
    kind: str        # "mass" or "friction"
    args: dict


CONDITIONS = (
    Condition("added_mass", "10 g at 0.15 m from the pivot on the main rotor's side, "
              "level with the beam", "mass", {"mass": 0.010, "d": 0.15}),
    Condition("added_friction", "a yaw brake: Coulomb 0.0044 N m and viscous "
              "0.0044 N m s/rad", "friction", {"coulomb": 0.0044, "viscous": 0.0044,
                                               "axis": "yaw"}),
)


def changed_plant(nominal: AeroPlant, cond: Condition) -> AeroPlant:
    """The changed rig of ``cond`` built from ``nominal``."""
    if cond.kind == "mass":
        return changed_rig.added_mass(nominal, **cond.args)
    if cond.kind == "friction":
        return changed_rig.added_friction(nominal, **cond.args)
    raise ValueError(f"unknown condition kind {cond.kind!r}: mass or friction")


def _fits(plant: AeroPlant, run: aero_fit.AeroRun, horizons: Any) -> dict:
    return {f"{h:g}": [float(v) for v in aero_fit.nrmse_fit(plant, run, h)] for h in horizons}


def run_condition(nominal: AeroPlant, truth: AeroPlant, laws: dict, key: Any, *,
                  t_final: float = T_FINAL, window: float = 2.0,
                  max_nfev: tuple = (40, 120), horizons: Any = aero_fit.HORIZONS,
                  hold: tuple = ("tau_p",), noise_std: float = 1e-4,
                  prior: float = 0.0, scale_rotors: bool = False,
                  train: Any = None, compare: tuple = ("reidentified", "nominal", "truth")
                  ) -> dict:
    """Logs of ``truth`` under each law of ``laws`` (``{"pd": law, "pid": law}``), then each
    log re-identified alone from ``nominal`` and validated on the others (``train``: only
    those logs re-identified; every log by default; ``compare``: the plants whose fits
    are reported).

    Returns ``{"logs": {name: log}, "splits": [...]}``, one split per training log:
    its re-identified values, the stages, the fits (NRMSE %, theta / psi) of the
    re-identified, the nominal and the true plant on every log, and the wall time.
    """
    logs, runs = {}, {}
    for (name, law), k in zip(laws.items(), jax.random.split(key, len(laws))):
        logs[name] = changed_rig.simulate_log(truth, law, REFERENCE, t_final, k, noise_std)
        runs[name] = changed_rig.run_of(name, logs[name])
    start = aero_fit.values_of(nominal)
    terms = tuple(sorted(nominal.terms))
    splits = []
    for train in (runs if train is None else train):
        t0 = time.perf_counter()
        final, stages = aero_fit.identify([runs[train]], terms, window, max_nfev, hold=hold,
                                          start=start, prior=prior,
                                          scale_rotors=scale_rotors)
        wall = time.perf_counter() - t0
        plants = {"reidentified": final.plant, "nominal": nominal, "truth": truth}
        fits = {who: {name: _fits(plants[who], run, horizons) for name, run in runs.items()}
                for who in compare}
        splits.append(dict(
            train=train, held_out=[n for n in runs if n != train], values=final.values,
            converged=all(s.converged for _, s in stages if isinstance(s, aero_fit.FitResult)),
            at_bounds=list(final.at_bounds), wall_s=wall, fits=fits,
            stages=[dict(stage=n, nfev=s.nfev, converged=s.converged, cost=s.cost)
                    for n, s in stages if isinstance(s, aero_fit.FitResult)]))
    return {"logs": logs, "splits": splits}


def coefficient_table(nominal: AeroPlant, truth: AeroPlant, values: dict,
                      names: Any = COMPARED) -> list:
    """Per quantity: nominal, truth, re-identified, and the share of the change recovered,
    ``(reid - nominal) / (truth - nominal)`` where the change is over 5 % of the nominal
    (an inertia's 1 % is below what one log resolves)."""
    nom, tru = aero_fit.values_of(nominal), aero_fit.values_of(truth)
    rows = []
    for n in names:
        change = tru[n] - nom[n]
        share = (values[n] - nom[n]) / change if abs(change) > 0.05 * max(abs(nom[n]), 1e-3) \
            else None
        rows.append(dict(name=n, nominal=nom[n], truth=tru[n], reidentified=values[n],
                         recovered=share))
    return rows
