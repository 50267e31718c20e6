"""The scenarios every tool runs: the paper's and the rig's cases, their x(0), and the one sample drawer.

A :class:`Scenario` names a reference, a nominal initial state, the box its
random initial states are drawn from, where the observer starts, and the
bounded random disturbance of Section 4. The paper's two cases are
:data:`SCENARIOS` ``"regulation"`` (its Case 1, set-point (1, 2) rad) and
``"tracking"`` (its Case 2, (sin t, cos t)); the tuner, the Monte Carlo engine,
the paper experiment and the benchmark all take them from here, under these
names.

The rig cases (``rig=True``) are the same tasks scaled to a real rig's pitch
stops (the Quanser 2-DOF Helicopter's +-0.70 rad): ``"rig-tracking"``,
``theta_r = 0.35 sin t`` (about +-20 deg) and ``alpha_r = cos t``, and
``"rig-regulation"``, the set-point (0.3, 1.0) rad. The helicopter starts at
rest on its lower pitch stop, x(0) = :data:`RIG_X0` = (-0.7, 0, 0, 0), and a
rig's observer cannot start from the true state: it starts from the first
encoder reading with zero rates (:func:`initial_estimates`;
:meth:`Scenario.observer_start` gives every tool the right start per case).
``"aero-step"`` is the Quanser Aero's task, the reference of the thesis whose
logs identified it: from rest at (0, 0) -- no source states a pitch range, and the
restoring gravity holds the beam level -- a step to :data:`AERO_TARGET` = (0.524,
0.785) rad (30 deg, 45 deg), over 12 s: long enough to settle behind rotors
that lag the voltage by 0.16-0.34 s. Its disturbance bound, 0.04 rad/s^2, is the
share of the pitch authority that the 2-DOF cases' 2 rad/s^2 is on the Quanser 2-DOF
Helicopter (3.5 % of 24 V K_pp / (J_p + m l_cm^2) = 57 rad/s^2); the Aero's main rotor
gives 24 V K_pp = 1.1 rad/s^2 per unit inertia, where 2 rad/s^2 would exceed it. Its
LQR+I is designed about the target pitch (``design_pitch``).
The random initial states of the 2-DOF rig cases fill :data:`RIG_IC_BOX`: pitch within 0.1 rad above
the stop, yaw within +-0.3 rad, yaw rate within +-0.1 rad/s, and a pitch rate
in [0, 0.1] rad/s -- never downwards, because a beam resting on its stop cannot
be moving into it, and a downward start would leave the pitch range (a failure
of every summary) before any controller could act.

Random samples. Sample ``i`` of a draw from ``key`` is a pure function of
``fold_in(key, i)``, split at once into three named subkeys: the disturbance,
the initial state and the plant perturbation (:func:`sample_keys`). A sample is
therefore the same whatever the batch around it, and replayable alone. The
uniform variates are drawn in float32 and then cast, so a seed names the same
samples in float32 and float64.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from ..sim import references, sensors

__all__ = ["Scenario", "SCENARIOS", "CASES", "PAPER_CASES", "RIG_CASES", "PAPER_X0", "RIG_X0",
           "RIG_IC_BOX", "AERO_CASES", "AERO_TARGET", "AERO_IC_BOX", "SEED_LIMIT", "get", "reference", "check_seed", "sample_keys",
           "uniform", "initial_states", "initial_estimates"]

PAPER_X0 = (2.0, 2.0, 3.0, 3.0)  # Section 4's x(0) = (theta, theta_dot, alpha, alpha_dot)
RIG_X0 = (-0.7, 0.0, 0.0, 0.0)   # at rest on the lower pitch stop [rad, rad/s, rad, rad/s]
# (low, high) of the rig cases' random x(0): inside the stops, never moving into the lower one.
RIG_IC_BOX = ((-0.70, 0.0, -0.3, -0.1), (-0.60, 0.1, 0.3, 0.1))
AERO_TARGET = (0.524, 0.785)     # the thesis's step [rad]: (30, 45) deg
# The Aero's hand gains (T, kappa, l, D) of the TSC + NSO. T an order above the paper's
# 0.08 s, about four times the main rotor's 0.16-s lag, so that the terminal-sliding
# transient is slower than the rotors; kappa the paper's 2; l = 10, a quarter of the
# paper's 40, so that the observer feeds less encoder noise into the voltages; D = 0.5
# rad/s^2, above the identified Coulomb friction (0.27 on yaw, 0.035 on pitch). The
# paper's gains chatter against both +-24 V limits on this rig, where a tuner's
# Jacobian is noise; a tuner starts here instead (Scenario.start).
AERO_HAND_GAINS = (0.6, 2.0, 10.0, 0.5)
# At rest near level: within 0.01 rad (about 3 pitch counts) and 0.1 rad of yaw.
AERO_IC_BOX = ((-0.01, -0.01, -0.1, -0.01), (0.01, 0.01, 0.1, 0.01))
SEED_LIMIT = 2 ** 32             # a seed is an integer in [0, 2^32): what jax.random.key takes


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A closed-loop task: reference, initial states and disturbance (hashable).

    Attributes:
      name: the name every tool uses (``--case NAME``).
      title: a one-line description for tables and plots.
      kind: ``"setpoint"`` or ``"sinusoid"``: the reference family.
      ref_args: the reference factory's arguments (:mod:`heli_jax.sim.references`).
      x0: nominal initial plant state (4,) [rad, rad/s, rad, rad/s].
      ic_spread: without ``ic_box``, random initial states are
        ``x0 + U(-ic_spread, ic_spread)`` per component.
      ic_box: ``None`` or the explicit box ``(low, high)`` (each (4,)) of the
        random initial states; it replaces ``ic_spread``.
      dist_bound: bound of the piecewise-constant random disturbance [rad/s^2].
      dist_hold: its hold time [s].
      paper_case: the paper's case number, or ``None`` for a scenario of ours.
      rig: a rig case: the observer starts from the first encoder reading
        (:meth:`observer_start`), and the task fits a real rig's stops.
      horizon: the case's evaluation horizon [s], or ``None`` (the tool's default).
      design_pitch: the pitch [rad] about which a linear design (the lab's
        LQR+I) is linearised for this case.
      start_gains: ``None`` (the paper's gains of Section 4) or the case's hand
        gains ``(T, kappa, l, D)``, scalars: where a tuner starts (:meth:`start`).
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
    ic_box: tuple | None = None
    rig: bool = False
    horizon: float | None = None
    design_pitch: float = 0.0
    start_gains: tuple | None = None

    def start(self, dtype: Any = None):
        """The case's starting gains (:class:`~heli_jax.Gains`): the paper's, or its hand gains."""
        from ..model.params import make_gains, paper_gains
        return (paper_gains(dtype) if self.start_gains is None
                else make_gains(*self.start_gains, dtype=dtype))

    @property
    def start_label(self) -> str:
        """What :meth:`start` is, for tables: ``"paper gains"`` or ``"hand gains"``."""
        return "paper gains" if self.start_gains is None else "hand gains"

    def reference(self):
        """A fresh reference object (a pytree of arrays, so it can be traced)."""
        if self.kind == "setpoint":
            return references.setpoint(*self.ref_args)
        return references.sinusoid(*self.ref_args)

    @property
    def ic_low(self) -> tuple:
        """Lower corner (4,) of the random initial states' box."""
        if self.ic_box is not None:
            return tuple(self.ic_box[0])
        return tuple(v - self.ic_spread for v in self.x0)

    @property
    def ic_high(self) -> tuple:
        """Upper corner (4,) of the random initial states' box."""
        if self.ic_box is not None:
            return tuple(self.ic_box[1])
        return tuple(v + self.ic_spread for v in self.x0)

    def observer_start(self, x0: Any, config: Any) -> jnp.ndarray:
        """The observer's initial state for plant states ``x0`` (4,) or (B, 4).

        The paper's cases start it at zero (Section 4); a rig case from the
        first encoder reading with zero rates (:func:`initial_estimates`).
        """
        if self.rig:
            return initial_estimates(x0, config)
        return jnp.zeros_like(jnp.asarray(x0, jnp.result_type(x0, float)))


SCENARIOS = {
    "tracking": Scenario("tracking", "Case 2: tracking (sin t, cos t)", "sinusoid", (),
                         paper_case=2),
    "regulation": Scenario("regulation", "Case 1: regulation to (θ, α) = (1, 2) rad",
                           "setpoint", (1.0, 2.0), paper_case=1),
    "rig-tracking": Scenario("rig-tracking", "Rig: tracking (0.35 sin t, cos t) from the stop",
                             "sinusoid", ((0.35, 1.0),), x0=RIG_X0, ic_box=RIG_IC_BOX,
                             rig=True),
    "rig-regulation": Scenario("rig-regulation",
                               "Rig: regulation to (θ, α) = (0.3, 1) rad from the stop",
                               "setpoint", (0.3, 1.0), x0=RIG_X0, ic_box=RIG_IC_BOX, rig=True),
    "aero-step": Scenario("aero-step", "Aero: step from rest to (θ, α) = (0.524, 0.785) rad",
                          "setpoint", AERO_TARGET, x0=(0.0, 0.0, 0.0, 0.0), ic_box=AERO_IC_BOX,
                          dist_bound=0.04, rig=True, horizon=12.0,
                          design_pitch=AERO_TARGET[0],
                          start_gains=AERO_HAND_GAINS),
}
CASES = tuple(SCENARIOS)
PAPER_CASES = tuple(n for n, sc in SCENARIOS.items() if sc.paper_case is not None)
# The Aero's cases; RIG_CASES are the 2-DOF Helicopter's (its rig study runs them all).
AERO_CASES = ("aero-step",)
RIG_CASES = tuple(n for n, sc in SCENARIOS.items() if sc.rig and n not in AERO_CASES)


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


# sample_keys and uniform are jitted: eagerly, their vmapped splits and draws are
# several compiled programs each (about 0.1-0.3 s apiece). Both are bit operations
# and, for the ranges drawn here ([0, 1) and [-1, 1): power-of-two widths), exact
# scalings, so jit changes no bit. initial_states' affine map stays eager, where
# XLA cannot fuse it into a differently rounded FMA.
@jax.jit
def sample_keys(key: Any, index: Any):
    """Per-sample subkeys ``(disturbance, initial state, plant)``, each of shape (B,).

    Args:
      key: a JAX PRNG key (``jax.random.key(seed)``).
      index: (B,) integer sample indices.
    """
    index = jnp.asarray(index, jnp.uint32)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i), 3))(index)
    return keys[:, 0], keys[:, 1], keys[:, 2]


@functools.partial(jax.jit, static_argnames=("n", "dtype", "low", "high"))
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


def sample_set(name: str, n: int, key: Any, config: Any) -> tuple:
    """``(x0 (n, 4), disturbance, x_hat0 (n, 4))``: ``n`` samples of scenario ``name`` under ``key``.

    Sample ``i`` comes from ``fold_in(key, i)`` (:func:`sample_keys`): a set of ``n``
    is the first ``n`` of any larger set under the same key. The disturbance is the
    scenario's bounded random one, one key per sample; the observer starts as the
    scenario says (on a rig, from the first encoder reading).
    """
    from ..sim import disturbances
    sc = get(name)
    k_dist, k_ic, _ = sample_keys(key, jnp.arange(n))
    x0 = initial_states(k_ic, sc.ic_low, sc.ic_high)
    dist = disturbances.bounded_random(k_dist, sc.dist_bound, sc.dist_hold)
    return x0, dist, sc.observer_start(x0, config)


def initial_estimates(x0: Any, config: Any) -> jnp.ndarray:
    """The observer's start on a rig: the first encoder reading, zero rates.

    A rig's code knows nothing at start-up but the encoders. The angles of
    ``x0`` are read through :func:`heli_jax.sim.sensors.measure` without noise
    (quantised to counts when ``config.encoder_step`` is set, exact
    otherwise); the rate estimates start at zero.

    Args:
      x0: plant states (4,) or (B, 4) (theta, theta_dot, alpha, alpha_dot).
      config: the loop's :class:`~heli_jax.SimConfig`.

    Returns:
      ``(y_theta, 0, y_alpha, 0)`` shaped like ``x0``.
    """
    x0 = jnp.asarray(x0, jnp.result_type(x0, float))
    y = sensors.measure(jnp.stack([x0[..., 0], x0[..., 2]]), config)    # (2, ...)
    z = jnp.zeros_like(y[0])
    return jnp.stack([y[0], z, y[1], z], axis=-1)
