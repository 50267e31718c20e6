"""What a tuning run's summary says about its constraints.

* The chattering budget (:mod:`heli_jax.evaluation.cost`): :func:`chatter_budget`
  resolves ``--chatter-budget`` at the start of a run (by default, in a
  sampled-data loop, the paper gains' RMS dV/dt per channel on the first
  training batch, measured through the compiled step, so no other program
  compiles), :func:`set_weights` gives each evaluation set its own (the paper
  gains' level on that set), and :func:`chatter_report` says at the end
  whether it binds.
* The box (:func:`heli_jax.evaluation.cost.bounds`): :func:`box_edges` lists the tuned
  gains that end at one of its bounds.

:func:`constraint_notes` says both, and :func:`summary_notes` adds the chattering family
(:func:`heli_jax.evaluation.metrics.chattering_family`) per channel.
"""
from __future__ import annotations

from typing import Any

import numpy as np

import heli_jax as hj

EDGE_RTOL = 1e-3   # a gain within 0.1 % of a bound of its box ends "at" it


def box_edges(gains: hj.Gains, problem: Any, rtol: float = EDGE_RTOL) -> list[dict]:
    """The tuned gains that end at (within ``rtol``, relative) a bound of the problem's box.

    Returns one ``{"gain": "l_2", "value", "bound": "lower" | "upper", "limit"}``
    per such gain (1-based indices, as in the paper), fixed gains left out.
    """
    out = []
    for name, g, (lo, hi), m in zip(hj.Gains._fields, gains, problem.box, problem.mask):
        for i, (v, on) in enumerate(zip(np.ravel(np.asarray(g, float)), np.ravel(m))):
            for bound, lim in (("lower", lo), ("upper", hi)):
                if on and abs(v - lim) <= rtol * abs(lim):
                    out.append({"gain": f"{name}_{i + 1}", "value": float(v), "bound": bound,
                                "limit": float(lim)})
    return out


def edges_phrase(edges: list[dict]) -> str:
    """``"l_2 = 500 (upper bound), kappa_2 = 0.5 (lower bound)"``, or ``"none"``."""
    return ", ".join(f"{e['gain']} = {e['value']:.4g} ({e['bound']} bound)" for e in edges) \
        or "none"



def train_slew(ctx: Any, theta: Any, opt_state: Any, weights: Any = None) -> list:
    """RMS dV/dt per channel [V/s] of ``theta`` on the first training batch, through the step.

    The batch mean of the mean squared slew (``StepOut.slew``), square-rooted; the
    update the step computes is discarded.
    """
    key = ctx.method.batch_key(ctx.keys["train"], 0)
    so = ctx.step(theta, opt_state, key, ctx.step_refs,
                  ctx.weights if weights is None else weights)[2]
    return np.sqrt(np.asarray(so.slew, float)).tolist()


def chatter_budget(setting: tuple | str | None, ctx: Any, state: Any) -> dict:
    """The run's chattering budget (:mod:`heli_jax.evaluation.cost`) for ``setting``
    (:attr:`tuning.options.TuneOptions.chatter_setting` of ``--chatter-budget``).

    Default: in a sampled-data loop (a rig), the paper gains' RMS dV/dt per
    channel on the first training batch (the batch LM trains on); off in the
    continuous loop, where the held-voltage slew is 0. A float ``K`` (``Kx``) is K
    times that level (the sampled loop checked by the options). Returns ``{"source",
    "budget": [p, y] or None, "paper_train": [p, y] or None}``, and ``"scale"`` for a
    budget relative to the paper gains' level.
    """
    problem = ctx.problem
    sampled = problem.train_config.control == "sampled"   # the loop whose slew the cost sees
    paper = train_slew(ctx, ctx.theta0, state.opt_state) if sampled else None
    if setting == "off" or (setting is None and not sampled):
        return {"source": "off", "budget": None, "paper_train": paper}
    if setting is None:
        return {"source": "the paper gains' level on the training batch", "budget": paper,
                "paper_train": paper, "scale": 1.0}
    if isinstance(setting, float):
        return {"source": f"{setting:g}x the paper gains' level on the training batch",
                "budget": [setting * v for v in paper], "paper_train": paper, "scale": setting}
    return {"source": "--chatter-budget", "budget": list(setting), "paper_train": paper}


def set_weights(ctx: Any, batch: Any, name: str) -> Any:
    """The cost weights of an evaluation set (held-out, test).

    With the default budget, the set's own: the paper gains' RMS dV/dt per channel
    on that set over its window (times ``K`` for a budget ``Kx``), as the set's normalisation is the paper gains' on
    it (so they score ``1 + rho`` there, and the budget binds where the training
    budget does); the run's weights otherwise. Records the value under ``name``
    in ``ctx.chatter``.
    """
    from heli_jax.evaluation import cost
    if "scale" not in ctx.chatter:
        return ctx.weights
    cfg = ctx.problem.eval_config
    m = ctx.evaluate(hj.paper_gains(), batch).metrics
    ok = np.isfinite(np.asarray(m.slew_p)) & np.isfinite(np.asarray(m.slew_y))
    level = np.sqrt(np.mean(np.asarray(cost.mean_square_slew(m, cfg.t_final - cfg.metric_start),
                                       float)[:, ok], axis=1))
    ctx.chatter[name] = level.tolist()
    return with_chatter_budget(ctx.weights, ctx.chatter["scale"] * level)


def with_chatter_budget(weights: Any, budget: Any) -> Any:
    """``weights`` with the per-channel chattering budget ``budget`` [V/s] in their dtype
    (as they are for ``None``)."""
    import jax.numpy as jnp
    if budget is None:
        return weights
    return weights._replace(chatter_budget=jnp.asarray(budget, weights.v_budget.dtype))


def chatter_report(ctx: Any, state: Any) -> dict:
    """The budget, and whether it binds at the end: the best gains' training slew on each
    channel within 2 % of its budget (or above it)."""
    out = dict(ctx.chatter)
    if ctx.chatter["paper_train"] is None:       # no slew to see: the continuous loop
        return dict(out, tuned_train=None, active=None)
    tuned = train_slew(ctx, state.best_theta, state.opt_state)
    active = (None if out["budget"] is None else
              [bool(v >= 0.98 * b) for v, b in zip(tuned, out["budget"])])
    return dict(out, tuned_train=tuned, active=active)


def summary_notes(s: dict) -> list[str]:
    """The chattering family per channel, the chattering budget and the gains at the box's edges."""
    h = s["heldout"]
    lines = [f"held-out chattering from {h['paper']['chattering_from']:g} s, p / y "
             f"(saved every {1e3 * h['paper']['chattering_interval']:g} ms):"]
    for key, label, f in (("chattering", "total variation [V/s]", "{:.3g}"),
                          ("slew_rms", "RMS dV/dt [V/s]", "{:.3g}"),
                          ("high_band_share", f"power above {h['paper']['high_band_hz']:g} Hz",
                           "{:.3f}")):
        cells = [" / ".join(f.format(v) for v in h[c][key]) for c in ("paper", "tuned")]
        lines.append(f"  {label:26s} paper {cells[0]:>15s}   tuned {cells[1]:>15s}")
    return lines + constraint_notes(s)


def constraint_notes(s: dict) -> list[str]:
    """The chattering budget (binding or not) and the gains at the box's edges of summary ``s``."""
    lines = []
    b = s["cost"]["chatter_budget"]
    if b["budget"] is None:
        lines.append("chattering budget: off")
    else:
        lines.append("chattering budget (RMS dV/dt, p / y): {} V/s ({}); tuned on the training "
                     "batch {} V/s: {}".format(
                         " / ".join(f"{v:.3g}" for v in b["budget"]), b["source"],
                         " / ".join(f"{v:.3g}" for v in b["tuned_train"]),
                         "active (binding) on " + ", ".join(
                             ch for ch, a in zip(("pitch", "yaw"), b["active"]) if a)
                         if any(b["active"]) else "inactive"))
    lines.append(f"gains at a bound of their box: {edges_phrase(s['at_bounds'])}")
    return lines
