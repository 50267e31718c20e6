"""What a Monte Carlo study samples: the validated :class:`MCSpec` and the sampler.

A study draws ``N`` samples. Sample ``i`` is a pure function of ``(seed, i)``:
:func:`heli_jax.evaluation.scenarios.sample_keys` folds ``i`` into ``key(seed)`` and splits
it into three named subkeys, for

* the disturbance: :func:`heli_jax.sim.disturbances.bounded_random` with the
  scenario's bound and hold (2 rad/s^2, 0.05 s);
* the initial state: ``x(0) ~ U[ic_low, ic_high]`` per component, by default
  the scenario's box, the paper's ``(2, 2, 3, 3) +- 0.5``; ``x_hat(0) = 0``;
* the plant: every Table 1 field but ``g`` times ``1 + X u``, ``u ~ U[-1, 1]``,
  ``X = param_uncertainty / 100``. The controller and the observer keep the
  nominal Table 1 model by default (``MCSpec.model="nominal"``, passed as
  ``model_params``), so the perturbation is a true model error for them.

So the numbers do not depend on the chunk size or the number of devices, and
any sample can be replayed alone (:func:`sample_one`). The study itself, which
runs and judges the samples, is :mod:`heli_jax.studies.monte_carlo`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..sim import disturbances as dist_mod
from ..evaluation import scenarios
from ..model.params import PlantParams
from ..sim.config import SimConfig

__all__ = ["MCSpec", "Sample", "sample", "sample_one", "perturbed_params", "model_for",
           "reference_for", "PERTURBED_FIELDS", "CASES", "MODELS"]

CASES = scenarios.CASES
MODELS = ("nominal", "true")
PERTURBED_FIELDS = tuple(f for f in PlantParams._fields if f != "g")


def _finite_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class MCSpec:
    """What a study samples and how it judges a sample (hashable, validated).

    Attributes:
      n: number of samples N (>= 1).
      seed: base seed; sample ``i`` uses ``fold_in(key(seed), i)``.
      case: a scenario of :mod:`heli_jax.evaluation.scenarios`: ``"tracking"`` (sin t, cos t;
        the paper's Case 2) or ``"regulation"`` (1, 2; Case 1).
      param_uncertainty: X in percent, 0 <= X < 100; each Table 1 field but g
        is scaled by ``1 + (X/100) u``, ``u ~ U[-1, 1]``.
      ic_low, ic_high: (4,) box of x(0) [rad, rad/s, rad, rad/s]; ``low <= high``;
        ``None``: the scenario's box (``Scenario.ic_low``/``ic_high``).
      disturbance_bound: bound of the bounded-random disturbance [rad/s^2];
        ``None``: the scenario's ``dist_bound``.
      disturbance_hold: its hold time [s]; ``None``: the scenario's ``dist_hold``.
      band: settling band on ``max(|e_theta|, |e_alpha|)`` [rad].
      success_by: a sample succeeds if settled by this time [s]; ``None`` means
        half the horizon.
      ss_fraction: the steady-state window is the final fraction of the horizon.
      env_range, env_bin: histogram range and bin width of the envelopes [rad].
      env_dt: time spacing of the envelopes [s] (rounded to saved points).
      plant: the nominal plant, the 11 :class:`PlantParams` values in field
        order (``tuple(rig.params)`` for a rig); ``None``: Table 1.
      model: the plant model of the controller and the observer: ``"nominal"``
        (Table 1, so the perturbed plant is genuinely uncertain to them;
        default) or ``"true"`` (the sample's own parameters: matched model,
        only the disturbance and x(0) are unknown). See :func:`model_for`.
    """

    n: int = 4096
    seed: int = 0
    case: str = "tracking"
    param_uncertainty: float = 10.0
    ic_low: tuple | None = None
    ic_high: tuple | None = None
    disturbance_bound: float | None = None
    disturbance_hold: float | None = None
    band: float = 0.05
    success_by: float | None = None
    ss_fraction: float = 0.2
    env_range: tuple = (-3.0, 6.0)
    env_bin: float = 0.005
    env_dt: float = 0.05
    model: str = "nominal"
    plant: tuple | None = None

    def __post_init__(self) -> None:
        # sample indices are uint32 (scenarios.sample_keys): a larger N would repeat samples
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) \
                or not 1 <= self.n <= scenarios.SEED_LIMIT:
            raise ValueError(f"MCSpec.n must be an integer >= 1 and <= 2^32 (sample indices "
                             f"are uint32), got {self.n!r}")
        object.__setattr__(self, "seed", scenarios.check_seed(self.seed, "MCSpec.seed"))
        for name, choices in (("model", MODELS), ("case", CASES)):
            if getattr(self, name) not in choices:
                raise ValueError(f"MCSpec.{name} must be one of {choices}, "
                                 f"got {getattr(self, name)!r}")
        sc = scenarios.get(self.case)
        for name, default in (("ic_low", sc.ic_low), ("ic_high", sc.ic_high),
                              ("disturbance_bound", sc.dist_bound),
                              ("disturbance_hold", sc.dist_hold)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, default)
        if not 0 <= _finite_number("MCSpec.param_uncertainty", self.param_uncertainty) < 100:
            raise ValueError(f"MCSpec.param_uncertainty must lie in [0, 100) percent, "
                             f"got {self.param_uncertainty}")
        for name in ("ic_low", "ic_high", "env_range"):
            v, size = getattr(self, name), 2 if name == "env_range" else 4
            if not isinstance(v, (tuple, list, np.ndarray)) or len(v) != size:
                raise ValueError(f"MCSpec.{name} must have {size} entries, got {v!r}")
            object.__setattr__(self, name, tuple(_finite_number(f"MCSpec.{name}[{j}]", vj)
                                                 for j, vj in enumerate(v)))
        for j, (lo, hi) in enumerate(zip(self.ic_low, self.ic_high)):
            if lo > hi:
                raise ValueError(f"MCSpec initial-condition range {j} is empty: "
                                 f"low {lo} > high {hi}")
        if not self.env_range[0] < self.env_range[1]:
            raise ValueError(f"MCSpec.env_range is empty: {self.env_range}")
        for name, low, strict in (("disturbance_bound", 0, False), ("disturbance_hold", 0, True),
                                  ("band", 0, True), ("env_bin", 0, True), ("env_dt", 0, True),
                                  ("success_by", 0, False)):
            v = getattr(self, name)
            x = None if v is None else _finite_number(f"MCSpec.{name}", v)
            if x is not None and (x <= low if strict else x < low):
                raise ValueError(f"MCSpec.{name} must be {'>' if strict else '>='} {low}, "
                                 f"got {v}")
        if self.plant is not None:
            if not isinstance(self.plant, (tuple, list)) or len(self.plant) != len(
                    PlantParams._fields):
                raise ValueError(f"MCSpec.plant must be the {len(PlantParams._fields)} "
                                 f"PlantParams values in field order, got {self.plant!r}")
            plant = tuple(_finite_number(f"MCSpec.plant.{f}", v)
                          for f, v in zip(PlantParams._fields, self.plant))
            PlantParams(*plant).validate(())
            object.__setattr__(self, "plant", plant)
        if not 0 < _finite_number("MCSpec.ss_fraction", self.ss_fraction) <= 1:
            raise ValueError(f"MCSpec.ss_fraction must lie in (0, 1], got {self.ss_fraction}")

    def success_time(self, config: SimConfig) -> float:
        """The success deadline [s]: ``success_by`` or half the horizon."""
        return 0.5 * config.t_final if self.success_by is None else float(self.success_by)

    def replace(self, **changes: Any) -> "MCSpec":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


reference_for = scenarios.reference


class Sample(NamedTuple):
    """A batch of Monte Carlo samples, batch axis last (the layout of :func:`rollout`)."""

    index: Any                 # (B,) int32 global sample indices
    disturbance: Any           # Disturbance-like with a (B,) key
    x0: Any                    # (4, B) initial plant state
    params: PlantParams        # fields (B,), g scalar


def sample(spec: MCSpec, index: Any, seed: Any = None, dtype: Any = None,
           nominal: PlantParams | None = None) -> Sample:
    """Draw the samples with global indices ``index`` (shape (B,)); jittable.

    Args:
      spec: the :class:`MCSpec`.
      index: (B,) integer sample indices.
      seed: base seed (may be traced); ``spec.seed`` by default.
      dtype: float dtype, the JAX default by default.
      nominal: the nominal :class:`PlantParams` (``spec.plant``, Table 1 by default); pass them
        as traced arguments under jit (see :func:`evaluate`).
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    index = jnp.asarray(index, jnp.uint32)
    seed = spec.seed if seed is None else seed
    k_dist, k_ic, k_par = scenarios.sample_keys(jax.random.key(seed), index)
    x0 = scenarios.initial_states(k_ic, spec.ic_low, spec.ic_high, dtype).T      # (4, B)
    nominal = _nominal_params(spec, dtype) if nominal is None else nominal
    params = perturbed_params(k_par, nominal, spec.param_uncertainty / 100.0, dtype)
    base = dist_mod.bounded_random(k_dist, spec.disturbance_bound, spec.disturbance_hold)
    return Sample(index=index, disturbance=dist_mod.BatchedDisturbance(base), x0=x0,
                  params=params)


def perturbed_params(keys: Any, nominal: PlantParams, spread: Any, dtype: Any = None):
    """Plants ``p (1 + spread U(-1, 1))``, one per key, for every field of ``nominal`` but g.

    Args:
      keys: (B,) plant keys (the third of :func:`heli_jax.evaluation.scenarios.sample_keys`).
      nominal: the nominal :class:`PlantParams`.
      spread: the relative half-width (0.1: +-10 %).

    Returns:
      :class:`PlantParams` with fields (B,) (``g`` nominal).
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    u_par = scenarios.uniform(keys, len(PERTURBED_FIELDS), dtype, -1.0, 1.0).T   # (10, B)
    fields = {f: jnp.asarray(getattr(nominal, f), dtype) * (1.0 + spread * u_par[j])
              for j, f in enumerate(PERTURBED_FIELDS)}
    return PlantParams(**fields, g=jnp.asarray(nominal.g, dtype))


_sample_jit = jax.jit(sample, static_argnums=0)


def sample_one(spec: MCSpec, index: int):
    """Sample ``index`` alone, unbatched: ``(disturbance, x0 (4,), params)``.

    The values are bit-identical to those of the same index inside any batch.
    """
    s = _sample_jit(spec, jnp.asarray([index], jnp.uint32))
    d = dataclasses.replace(s.disturbance.base, key=s.disturbance.base.key[0])
    params = PlantParams(*(jnp.reshape(v, jnp.shape(v))[0] if jnp.ndim(v) else v
                           for v in s.params))
    return d, s.x0[:, 0], params


def model_for(spec: MCSpec, nominal: PlantParams | None = None) -> PlantParams | None:
    """The plant model inside the control law and the observer (``model_params``).

    The ``nominal`` model (Table 1 by default) when ``spec.model == "nominal"``,
    so each sample's perturbed plant is a true model error for the TSC and the
    NSO; ``None`` (the sample's own parameters) when ``spec.model == "true"``.
    """
    if spec.model == "true":
        return None
    return _nominal_params(spec) if nominal is None else nominal


def _nominal_params(spec: MCSpec | None = None, dtype: Any = None) -> PlantParams:
    """The study's nominal plant as arrays: ``spec.plant``, or Table 1."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    values = PlantParams() if spec is None or spec.plant is None else spec.plant
    return PlantParams(*(jnp.asarray(v, dtype) for v in values))
