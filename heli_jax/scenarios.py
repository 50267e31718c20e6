"""The scenarios every tool runs: the paper's cases, their x(0), and the one sample drawer.

A :class:`Scenario` names a reference, a nominal initial state, the box its
random initial states are drawn from and the bounded random disturbance of
Section 4. The paper's two cases are :data:`SCENARIOS` ``"regulation"`` (its
Case 1, set-point (1, 2) rad) and ``"tracking"`` (its Case 2, (sin t, cos t));
the tuner, the Monte Carlo engine, the paper experiment and the benchmark all
take them from here, under these names.

Random samples. Sample ``i`` of a draw from ``key`` is a pure function of
``fold_in(key, i)``, split at once into three named subkeys: the disturbance,
the initial state and the plant perturbation (:func:`sample_keys`). A sample is
therefore the same whatever the batch around it, and replayable alone. The
uniform variates are drawn in float32 and then cast, so a seed names the same
samples in float32 and float64.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from . import references

__all__ = ["Scenario", "SCENARIOS", "CASES", "PAPER_X0", "SEED_LIMIT", "get", "reference",
           "check_seed", "sample_keys", "uniform", "initial_states"]

PAPER_X0 = (2.0, 2.0, 3.0, 3.0)  # Section 4's x(0) = (theta, theta_dot, alpha, alpha_dot)
SEED_LIMIT = 2 ** 32             # a seed is an integer in [0, 2^32): what jax.random.key takes


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A closed-loop task: reference, initial states and disturbance (hashable).

    Attributes:
      name: the name every tool uses (``--case NAME``).
      title: a one-line description for tables and plots.
      kind: ``"setpoint"`` or ``"sinusoid"``: the reference family.
      ref_args: the reference factory's arguments (:mod:`heli_jax.references`).
      x0: nominal initial plant state (4,) [rad, rad/s, rad, rad/s].
      ic_spread: random initial states are ``x0 + U(-ic_spread, ic_spread)``
        per component.
      dist_bound: bound of the piecewise-constant random disturbance [rad/s^2].
      dist_hold: its hold time [s].
      paper_case: the paper's case number, or ``None`` for a scenario of ours.
    """

    name: str
    title: str
    kind: str
    ref_args: tuple
    x0: tuple = PAPER_X0
    ic_spread: float = 0.5
    dist_bound: float = 2.0
    dist_hold: float = 0.05
    paper_case: int | None = None

    def reference(self):
        """A fresh reference object (a pytree of arrays, so it can be traced)."""
        if self.kind == "setpoint":
            return references.setpoint(*self.ref_args)
        return references.sinusoid(*self.ref_args)

    @property
    def ic_low(self) -> tuple:
        return tuple(v - self.ic_spread for v in self.x0)

    @property
    def ic_high(self) -> tuple:
        return tuple(v + self.ic_spread for v in self.x0)


SCENARIOS = {
    "tracking": Scenario("tracking", "Case 2: tracking (sin t, cos t)", "sinusoid", (),
                         paper_case=2),
    "regulation": Scenario("regulation", "Case 1: regulation to (θ, α) = (1, 2) rad",
                           "setpoint", (1.0, 2.0), paper_case=1),
}
CASES = tuple(SCENARIOS)


def get(name: str) -> Scenario:
    """The scenario called ``name``; ``ValueError`` listing the choices otherwise."""
    if isinstance(name, Scenario):
        return name
    if name not in SCENARIOS:
        raise ValueError(f"unknown case {name!r}; choose from {', '.join(CASES)}")
    return SCENARIOS[name]


def reference(name: str):
    """The reference of scenario ``name``."""
    return get(name).reference()


def check_seed(seed: Any, name: str = "seed") -> int:
    """The one seed policy of every tool: an integer in ``[0, 2^32)``, returned as ``int``.

    ``jax.random.key`` wraps larger or negative integers silently, so two
    different seeds could name the same samples; a bool is not a seed.

    Raises:
      ValueError: naming ``name`` otherwise.
    """
    import numbers
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) \
            or not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"{name} must be an integer in [0, 2^32), got {seed!r}")
    return int(seed)


def sample_keys(key: Any, index: Any):
    """Per-sample subkeys ``(disturbance, initial state, plant)``, each of shape (B,).

    Args:
      key: a JAX PRNG key (``jax.random.key(seed)``).
      index: (B,) integer sample indices.
    """
    index = jnp.asarray(index, jnp.uint32)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i), 3))(index)
    return keys[:, 0], keys[:, 1], keys[:, 2]


def uniform(keys: Any, n: int, dtype: Any = None, low: float = 0.0, high: float = 1.0):
    """``(B, n)`` uniform variates on ``[low, high)``, one row per key.

    Drawn in float32 and cast to ``dtype``, so a key gives the same samples
    (to float32 resolution) in either precision.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    u = jax.vmap(lambda k: jax.random.uniform(k, (n,), jnp.float32, low, high))(keys)
    return u.astype(dtype)


def initial_states(keys: Any, low: Any, high: Any, dtype: Any = None):
    """Initial plant states ``(B, 4)`` uniform in the box ``[low, high]`` (each (4,))."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    lo, hi = jnp.asarray(low, dtype), jnp.asarray(high, dtype)
    return lo + (hi - lo) * uniform(keys, 4, dtype)
