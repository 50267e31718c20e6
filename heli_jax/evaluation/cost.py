"""Tracking cost, gain parameterisation and the robust gradient used by the tuner.

The tuner works on ``theta = log(gains)``: positive gains stay positive, steps
are relative (a learning rate of 0.05 changes a gain by about 5 %), and the
box :data:`BOUNDS` is a projection (a clip of ``theta``).

Cost of one closed-loop sample ``i`` (all terms dimensionless)::

    c_i = ISE_i / ISE_ref
        + rho   * (effort_i / t_f) / MSV_ref                      (mean squared voltage)
        + w_sat * sat_excess_i / (t_f v_max^2)                    (only with saturation;
                                                                   the largest limit if per channel)
        + w_obs * obs_err_i / OBS_ref                             (optional)
        + W_BUDGET * relu(effort_i / t_f - 2 v_budget^2)^2 / MSV_ref^2   (optional)
        + W_CHATTER * sum_ch relu(S_i,ch / s_budget,ch^2 - 1)^2          (optional)

where ``ISE``, ``effort``, ``sat_excess`` and ``obs_err`` are the online
:class:`~heli_jax.Metrics` and the ``*_ref`` constants are the batch means of
the paper's gains on a calibration batch, so the paper's gains score
``1 + rho (+ w_obs)`` there. Without the effort term the optimum is ``T -> 0``
and unbounded voltage.

The voltage budget (off by default: ``v_budget = inf``) is a one-sided
quadratic penalty on a sample's RMS delivered |V| over the training window
(the quadratic mean over both channels, :func:`heli_jax.evaluation.metrics.rms_voltage`)
above ``v_budget`` [V]: a constraint "no more voltage than this", where
``rho`` only prices voltage at a fixed exchange rate. Below the budget it is
zero, so it leaves the ISE free to fall; above it, ``W_BUDGET`` makes a 10 %
excess of mean squared voltage cost as much as the paper's whole ISE (the
penalty is (0.1)^2 W_BUDGET = 1 at ``MSV_ref``). Off, it adds an exact 0, so
every run without it is unchanged. What it buys on the Quanser rig is measured
in docs/rigs.md ("Voltage against the lab controller").

The chattering budget (off by default: ``s_budget = (inf, inf)``) is the
same one-sided quadratic on each channel's mean squared slew of the held
voltages, ``S_i,ch = slew_ch / (t_f - metric_start)`` (the online
:attr:`heli_jax.Metrics.slew_p` / ``slew_y`` of the sampled-data loop: the
squared RMS dV/dt of :func:`heli_jax.evaluation.metrics.rms_slew` at the control period,
over the ISE's window), relative to the squared budget ``s_budget`` [V/s]. A
smooth hinge: zero with a zero gradient below the budget, continuously
differentiable at it, and a 10 % excess of mean squared slew on one channel
costs as much as the paper's whole ISE (``W_CHATTER = 100``). The squared slew
is the one of the chattering measures with a gradient everywhere (the total
variation's ``|dV|`` has none at 0) and the one that punishes jumps most,
such as the encoder steps that a fast observer passes on. Off, ``1 / inf^2 = 0``
makes the term an exact 0; outside the sampled loop the slew is 0 too.

The gradient: per-sample gradients are heavy-tailed on long horizons
(median ~1, maximum ~1e10). :func:`robust_mean` clips each sample's gradient
to ``clip_factor`` times the batch median norm and drops non-finite samples
before averaging, a trimmed-mean style estimator whose bias is small when the
tail is rare and whose variance no longer depends on the largest sample.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .metrics import N_CHANNELS
from ..model.params import Gains

__all__ = ["BOUNDS", "W_BUDGET", "W_CHATTER", "bounds", "CostWeights", "CostRefs", "to_log",
           "from_log", "project", "sample_cost", "budget_excess", "chatter_excess",
           "mean_square_slew", "robust_mean"]

# Weight of the voltage-budget term (module docstring): a 10 % excess of mean squared
# voltage over the budget costs as much as the paper's whole ISE.
W_BUDGET = 100.0
# Weight of the chattering budget: a 10 % excess of one channel's mean squared slew
# over its budget costs as much as the paper's whole ISE.
W_CHATTER = 100.0
# Box bounds of the tuned gains (projected in log space); see :func:`bounds`.
BOUNDS = Gains(T=(0.01, 1.0), kappa=(0.5, 100.0), l=(2.0, 500.0), D=(0.05, 10.0))
# Inside its linear zone the observer's angle error obeys e' = -(kappa/eps_o) e, a
# stiff mode; RK4 is stable for dt*kappa/eps_o < 2.78. The tuner keeps
# kappa <= KAPPA_STIFF * eps_o / dt so that it cannot win by exploiting an
# integration artefact (at the defaults: kappa <= 25).
KAPPA_STIFF = 2.5


def bounds(config: Any) -> Gains:
    """:data:`BOUNDS` with kappa's upper bound capped by RK4 stability for ``config``."""
    # The observer steps at the control period in the sampled loop (dt otherwise).
    k_hi = min(BOUNDS.kappa[1], KAPPA_STIFF * config.eps_o / config.control_period)
    return BOUNDS._replace(kappa=(BOUNDS.kappa[0], k_hi))


class CostWeights(NamedTuple):
    """Weights of the cost terms (floats; arrays allowed, so changing them never recompiles)."""

    rho: Any = 0.1    # effort (mean squared voltage relative to the paper's)
    w_sat: Any = 1.0  # commanded voltage beyond v_max (only when saturation is on)
    w_obs: Any = 0.0  # observer error (off by default)
    v_budget: Any = float("inf")  # RMS delivered |V| budget over the window [V]; inf: off
    # (2,) RMS dV/dt budget of the held voltages per channel over the ISE's window [V/s];
    # inf: off (a channel at a time).
    chatter_budget: Any = (float("inf"), float("inf"))


class CostRefs(NamedTuple):
    """Normalisation constants: batch means of the paper's gains on a calibration batch."""

    ise: Any     # [rad^2 s]
    msv: Any     # mean squared voltage effort / t_f [V^2]
    obs_err: Any


def to_log(gains: Gains, box: Gains = BOUNDS) -> Gains:
    """``theta = log(gains)``, clipped into ``box``."""
    return project(jax.tree_util.tree_map(jnp.log, gains), box)


def from_log(theta: Gains) -> Gains:
    """Gains from log-parameters."""
    return jax.tree_util.tree_map(jnp.exp, theta)


def project(theta: Gains, box: Gains = BOUNDS) -> Gains:
    """Clip log-parameters into ``box`` (a :class:`Gains` of ``(lo, hi)`` pairs)."""
    return Gains(*(jnp.clip(t, np.log(lo), np.log(hi)) for t, (lo, hi) in zip(theta, box)))


def sample_cost(metrics: Any, refs: CostRefs, weights: CostWeights, t_final: float,
                v_max: float | tuple | None = None, metric_start: float = 0.0) -> Any:
    """Per-sample cost ``c_i`` from a trajectory's :class:`~heli_jax.Metrics` (see module doc).

    ``v_max`` is one limit or a per-channel pair (then the largest scales the term);
    ``metric_start`` is the start of the ISE's (and the slew's) window [s].
    """
    msv = metrics.effort / t_final
    c = metrics.ise / refs.ise + weights.rho * msv / refs.msv
    if v_max is not None:
        v = max(v_max) if isinstance(v_max, tuple) else v_max
        c = c + weights.w_sat * metrics.sat_excess / (t_final * v ** 2)
    c = c + weights.w_obs * metrics.obs_err / refs.obs_err
    c = c + W_BUDGET * jnp.square(budget_excess(metrics, refs, weights, t_final))
    return c + W_CHATTER * jnp.sum(jnp.square(
        chatter_excess(metrics, weights, t_final - metric_start)), axis=0)


def mean_square_slew(metrics: Any, duration: float) -> Any:
    """(2, ...) mean squared dV/dt of the held voltages per channel over the window [V^2/s^2]."""
    return jnp.stack([metrics.slew_p, metrics.slew_y]) / duration


def chatter_excess(metrics: Any, weights: CostWeights, duration: float) -> Any:
    """(2, ...) per-channel excess of mean squared slew over the squared budget, relative to it.

    ``relu(S / s_budget^2 - 1)`` with ``S`` from :func:`mean_square_slew` over the
    window of length ``duration``; ``sqrt(W_CHATTER) * excess`` is its residual.
    """
    s = mean_square_slew(metrics, duration)
    b = jnp.asarray(weights.chatter_budget)
    inv = 1.0 / jnp.square(b.reshape(b.shape + (1,) * (s.ndim - b.ndim)))   # inf: exactly 0
    return jnp.maximum(s * inv - 1.0, 0.0)


def budget_excess(metrics: Any, refs: CostRefs, weights: CostWeights, t_final: float) -> Any:
    """Per-sample excess of mean squared voltage over the budget, relative to ``MSV_ref``.

    The budget term of :func:`sample_cost` is ``W_BUDGET * excess^2``, so
    ``sqrt(W_BUDGET) * excess`` is its residual (a least-squares tuner's view of it).
    """
    # effort sums both channels, so an RMS |V| of v_budget is a msv of 2 v_budget^2;
    # with v_budget = inf the excess is exactly 0 (and so is its gradient).
    msv = metrics.effort / t_final
    return jnp.maximum(msv - N_CHANNELS * jnp.square(weights.v_budget), 0.0) / refs.msv


def robust_mean(per_sample: Any, clip_factor: float = 3.0):
    """Median-clipped mean of per-sample gradients (a pytree with a leading batch axis).

    Each sample's gradient is scaled down to at most ``clip_factor`` times the
    median of the finite per-sample norms; non-finite samples are dropped.

    Returns:
      ``(mean_grad, norms, n_finite)``: the aggregated pytree (no batch axis),
      the per-sample norms (B,), and the number of finite samples used.
    """
    leaves = jax.tree_util.tree_leaves(per_sample)
    flat = jnp.concatenate([leaf.reshape(leaf.shape[0], -1) for leaf in leaves], axis=1)
    norms = jnp.sqrt(jnp.sum(flat ** 2, axis=1))
    finite = jnp.isfinite(norms)
    n_finite = jnp.sum(finite)
    med = jnp.nanmedian(jnp.where(finite, norms, jnp.nan))
    scale = jnp.where(finite, jnp.minimum(1.0, clip_factor * med / jnp.maximum(norms, 1e-30)),
                      0.0)

    def agg(leaf):
        s = scale.reshape((-1,) + (1,) * (leaf.ndim - 1))
        return jnp.sum(jnp.where(s > 0, leaf * s, 0.0), axis=0) / jnp.maximum(n_finite, 1)

    return jax.tree_util.tree_map(agg, per_sample), norms, n_finite
