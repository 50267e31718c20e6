"""What a closed-loop run returns (the saved :class:`Trajectory`, its online :class:`Metrics`)
and what its time loop carries from step to step (the :class:`Carry`, in named groups)."""
from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["Metrics", "Trajectory", "Snapshot", "Carry", "PlantState", "LawState",
           "Accumulators"]


class Metrics(NamedTuple):
    """Costs accumulated online over the whole horizon (each shape ``batch``)."""

    ise: Any         # int (theta-theta_r)^2 + (alpha-alpha_r)^2 dt over [metric_start, T] [rad^2 s]
    effort: Any      # int V_p^2 + V_y^2 dt (applied voltages) [V^2 s]
    obs_err: Any     # int |x - x_hat|^2 dt [mixed rad^2 s, rad^2/s]
    v_peak: Any      # max_t max(|V_p|, |V_y|) of the commanded voltages [V]
    sat_excess: Any  # int sum relu(|V_cmd| - v_max)^2 dt, 0 without saturation [V^2 s]
    sat_time: Any = 0.0  # time during which some channel's command exceeded its limit [s]
    t_out: Any = 0.0     # time with theta outside SimConfig.pitch_range, 0 without one [s]
    # Slew of the held voltages in the sampled-data loop, per channel: the sum over the
    # control instants t_j in [metric_start, T] (after the first) of (V_j - V_{j-1})^2 / T_c,
    # the discrete int (dV/dt)^2 dt at the loop's period T_c; 0 in the other loops [V^2/s].
    slew_p: Any = 0.0
    slew_y: Any = 0.0


class Trajectory(NamedTuple):
    """A saved closed-loop trajectory; index 0 is the initial condition.

    With ``n = n_steps / save_every + 1`` saved points (and trailing batch axes
    when :func:`rollout` is given batched inputs):
    """

    t: Any            # (n,) time [s]
    x: Any            # (n, 4) plant state (theta, theta_dot, alpha, alpha_dot)
    x_hat: Any        # (n, 4) observer state
    V: Any            # (n, 2) applied voltages (after saturation, if any) [V]
    ref: Any          # (n, 2) reference angles (theta_r, alpha_r) [rad]
    psi: Any          # (n, 4) macro variables psi_1..psi_4 (eqs. 5-6)
    d: Any            # (n, 2) disturbance held over the step [rad/s^2]
    metrics: Metrics  # online costs over the full horizon
    diverged_at: Any  # () int32: first step whose state is non-finite, -1 if none; 0 if unstable

    @property
    def diverged(self) -> Any:
        """True where the trajectory cannot be trusted: a non-finite state, or :attr:`unstable`."""
        return self.diverged_at >= 0

    @property
    def left_range(self) -> Any:
        """True where the pitch left ``SimConfig.pitch_range`` (the rig's stops) at some step."""
        return self.metrics.t_out > 0

    @property
    def failed(self) -> Any:
        """True where the run counts as a failure in a summary: :attr:`diverged` or :attr:`left_range`."""
        return self.diverged | self.left_range

    @property
    def unstable(self) -> Any:
        """True where the gains put the observer's error mode outside the integrator's
        stability region (:func:`heli_jax.laws.observer.integration_stable`): the run is an
        integration artefact from step 0, so ``diverged_at`` is 0."""
        return self.diverged_at == 0


class Snapshot(NamedTuple):
    """The outputs saved at one point (one row of a :class:`Trajectory`)."""

    t: Any
    x: Any
    x_hat: Any
    V: Any
    ref: Any
    psi: Any
    d: Any


class PlantState(NamedTuple):
    """The plant's group of the carry."""

    x: Any              # (n_state, ...) plant state
    d: Any              # (2, ...) disturbance held over the current step


class LawState(NamedTuple):
    """The law's group of the carry (the sampled loop only; ``None`` elsewhere)."""

    held: Any = None    # (V_cmd, V, psi) held since the last control instant
    state: Any = None   # the discrete state of a stateful law


class Accumulators(NamedTuple):
    """What the loop accumulates over the steps."""

    metrics: Metrics    # online costs so far
    diverged_at: Any    # (...) int32 first non-finite step, -1 if none
    first: Snapshot     # outputs of the first step of the current saved block


class Carry(NamedTuple):
    """The carry of the time loop, in named groups (trailing batch axes on every leaf).

    The sensors hold no state: the noise of control instant ``j`` is drawn from
    the key and ``j`` (:func:`heli_jax.sim.sensors.noise_draw`).
    """

    k: Any              # () int32 step index
    plant: PlantState
    observer: Any       # (4, ...) the observer's estimate x_hat
    law: LawState
    acc: Accumulators
