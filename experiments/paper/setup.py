"""Setup of the paper experiment: its cases, control laws, disturbance and thresholds.

The cases are :mod:`heli_jax.evaluation.scenarios`' ``"regulation"`` (the paper's Case 1)
and ``"tracking"`` (its Case 2), in the paper's order; their titles, x(0) and
disturbance come from there. :mod:`experiments.paper.study` simulates,
:mod:`experiments.paper.report` and :mod:`experiments.paper.figures` present;
all three read these constants from here.
"""
from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

import heli_jax as hj
from heli_jax.laws import baselines
from heli_jax.evaluation import scenarios

CONTROLLERS = ("tsc", "synergetic", "smc", "lqr")
LABELS = {"tsc": "TSC + NSO (paper)", "synergetic": "conventional synergetic",
          "smc": "first-order SMC (sign)", "lqr": "LQR + feedforward"}
# The paper's cases, Case 1 first, under the names every tool uses.
CASES = tuple(sorted((n for n in scenarios.CASES if scenarios.get(n).paper_case is not None),
                     key=lambda n: scenarios.get(n).paper_case))
TITLES = {c: scenarios.get(c).title for c in CASES}
PAPER_CASE = {c: scenarios.get(c).paper_case for c in CASES}
# The paper's Figures 2-6 show Case 1, Figures 7-11 Case 2 (five per case).
FIRST_FIG = {c: 2 + 5 * (PAPER_CASE[c] - 1) for c in CASES}


def _common(field: str) -> Any:
    """A setting that both paper cases share (the batch holds them together)."""
    values = {getattr(scenarios.get(c), field) for c in CASES}
    assert len(values) == 1, f"the paper's cases differ in {field}: {values}"
    return values.pop()


X0 = _common("x0")               # Section 4's x(0)
D_BAR = _common("dist_bound")    # disturbance bound of Section 4 [rad/s^2]
DIST_HOLD = _common("dist_hold")  # its hold time [s]
BAND = 0.02          # settling band (2 % of the initial error)
# Thresholds on max_i |psi_i| for Theorem 1. Smaller ones are not reachable in float32:
# W(psi_1) turns the rounding of theta (~1e-7) into psi_2 ~ 1e-5.
PSI_TOLS = (1e-1, 1e-2, 1e-3, 1e-4)
PARAM_SPREAD = 0.2   # +-20 % on Table 1


def reference(case: str) -> hj.references.Sinusoid:
    """The reference of scenario ``case`` as a :class:`~heli_jax.sim.references.Sinusoid`.

    A set-point becomes a zero-amplitude sinusoid offset by it: the same values
    ``r``, ``r' = r'' = 0`` exactly, and the pytree structure of the tracking
    reference, so that both cases share one batch (and one compile).
    """
    ref = scenarios.reference(case)
    if isinstance(ref, hj.references.Setpoint):
        return hj.references.sinusoid(amplitude=0.0, omega=1.0, phase=0.0,
                                      offset=np.asarray(ref.angles))
    return ref


# LQR linearisation point per case: the offset of the reference, i.e. the set-point
# of regulation and the mean of sin t for tracking.
LQR_THETA = {c: float(np.asarray(reference(c).offset)[0]) for c in CASES}


def initial_error(case: str) -> np.ndarray:
    """``|(theta, alpha)(0) - r(0)|`` of ``case`` from :data:`X0` [rad]."""
    r0 = np.asarray(reference(case)(0.0)[0])
    return np.abs(np.asarray(X0)[[0, 2]] - r0)


def sample_params(key: Any, n: int, spread: float = PARAM_SPREAD) -> list[hj.PlantParams]:
    """``n`` plants with every Table 1 entry but ``g`` scaled by ``U[1 - spread, 1 + spread]``."""
    nominal = hj.PlantParams()
    fields = [f for f in hj.PlantParams._fields if f != "g"]
    u = np.asarray(jax.random.uniform(key, (n, len(fields)), minval=1.0 - spread,
                                      maxval=1.0 + spread), np.float64)
    return [hj.PlantParams.create(**{f: float(getattr(nominal, f) * u[j, i])
                                     for i, f in enumerate(fields)}) for j in range(n)]


@functools.lru_cache(maxsize=None)
def laws(case: str) -> tuple:
    """The four control laws, in :data:`CONTROLLERS` order, for ``case`` (Table 1 model)."""
    return (jax.tree_util.Partial(hj.control), jax.tree_util.Partial(hj.synergetic_control),
            baselines.sliding_mode(), baselines.lqr(hj.PlantParams(), theta=LQR_THETA[case]))


def windows(t_final: float) -> tuple[float, float]:
    """``(t_chatter, ss_window)``: start of the chattering window, steady-state window [s]."""
    return min(2.0, 0.5 * t_final), 0.2 * t_final
