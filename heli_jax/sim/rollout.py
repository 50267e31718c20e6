"""The closed loop (plant eq. 4 + TSC eqs. 5-13/32 + NSO eq. 25) in one ``lax.scan``.

Public entry points, one batch convention: a *leading* batch axis.

* :func:`simulate` -- one trajectory, its inputs validated; users jit, vmap, grad
  and jacfwd it (``jax.vmap(simulate)``: a :class:`Trajectory` of shape (B, n, ...)).
* :func:`heli_jax.sim.batch.simulate_batch` -- the same batch, ``x0`` of shape
  (B, n_state), the same (B, n, ...) :class:`Trajectory`, computed by one
  batch-last rollout (faster on CPU than ``vmap``, see ``docs/performance.md``);
  :func:`heli_jax.sim.batch.rollout_batch` is its unvalidated core.
* :func:`rollout` -- the internal fast path behind them: unvalidated, jitted
  with the config static, states component-first (``x`` of shape (n_state, ...))
  with *trailing* batch axes (``x0`` (4, B), gains ``T`` (4, B) and so on),
  so that every operation is a plain elementwise loop over the batch.

The plant, its model, the law and the observer are arguments, each a pytree
with a small protocol (``docs/architecture.md``, :mod:`heli_jax.model.protocol`);
the loop is an object of :mod:`heli_jax.sim.loop`, which the step dispatches on.
Time loop: an outer scan over saved points and an inner scan over
``save_every`` steps, so long horizons need not store every step. The
:class:`Metrics` are accumulated online at every step (left Riemann sums),
the slew of the sampled loop's held voltages at its control instants.

The sampled-data loop (``SimConfig(control="sampled")``), the digital
controller of a real rig. At every control instant ``t_j = j * control_period``
(``control_period = control_every * dt``):

1. the angles are read through the sensors (:func:`heli_jax.sim.sensors.measure`:
   noise, then encoder quantisation);
2. the law runs on the reading and the observer's estimate ``x_hat_j``; its
   voltages are clipped per channel and held until ``t_{j+1}`` (zero-order hold);
3. the observer takes one step of length ``control_period`` of eq. (25) with
   the reading and the applied voltages held over it: one RK4 step (Euler with
   ``integrator="euler"``), the discretisation a rig's code runs.

The plant integrates at ``dt`` in between (against the held loop:
:mod:`heli_jax.sim.loop`). The observer's discretisation is
stable when its linear-zone error modes ``lambda`` (:func:`heli_jax.laws.observer.error_modes`,
rates up to ``kappa / eps_o``) satisfy ``|R(control_period * lambda)| <= 1`` for the
integrator's amplification ``R`` (the tuner's ``kappa`` box is built from it). A stateful law
(``init``/``step``, such as the lab's LQR+I in :mod:`heli_jax.laws.lqr_i`) keeps its
discrete state in the carry and runs only here.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from . import actuators, adjoint, sensors
from .config import SimConfig
from .disturbances import Disturbance
from .loop import ZeroOrderHold
from .loop_inputs import (as_law, check_law_for, check_noise_key, check_stable,
                          check_model, check_state, is_stateful, state_size,
                          validated)
from ..laws.observer import NSO, as_observer
from ..model.params import Gains
from .trajectory import (Accumulators, Carry, LawState, Metrics, PlantState, Snapshot,
                         Trajectory)

__all__ = ["simulate", "rollout", "Trajectory", "Metrics", "Carry"]


class _Loop(NamedTuple):
    """Everything a step reads besides the carry (trace-time constants and arrays)."""

    gains: Any
    reference: Any
    plant: Any
    model: Any
    config: SimConfig
    law: Any
    observer: Any
    noise_key: Any
    knots: Any
    hold_steps: Any
    disturbance: Disturbance
    dtype: Any
    batch: tuple

    def ref(self, t):
        return _as_dtype(self.reference(t), self.dtype)     # a closure may hold float64

    def integrator(self, vf, h):
        return self.config.solver(vf, h)


def _outside(theta: Any, config: SimConfig) -> Any:
    """1 where the pitch is outside the rig's range, else 0 (0 without a range)."""
    if config.pitch_range is None:
        return 0.0
    low, high = config.pitch_range
    return ((theta < low) | (theta > high)).astype(theta.dtype)


def _as_dtype(tree: Any, dtype: Any) -> Any:
    """``tree`` with its floating leaves (Python floats included) cast to ``dtype``."""
    def cast(v):
        if isinstance(v, float) or (hasattr(v, "dtype") and jnp.issubdtype(v.dtype, jnp.floating)):
            return jnp.asarray(v, dtype)
        return v
    return jax.tree_util.tree_map(cast, tree)


def _bcast(v: Any, like: Any) -> Any:
    """Broadcast a component-first ``v`` of shape (2, ...) to the batch shape of ``like``."""
    batch = jnp.shape(like)[1:]
    v = jnp.reshape(v, jnp.shape(v) + (1,) * (len(batch) + 1 - jnp.ndim(v)))
    return jnp.broadcast_to(v, (2,) + batch)


def _mechanical(x: Any) -> Any:
    """The mechanical 4-state of a plant state (the state itself for eq. 1: no slice)."""
    return x if x.shape[0] == 4 else x[:4]


def _angles(x: Any) -> Any:
    """The measured angles ``(theta, alpha)`` of a plant state (its components 0 and 2)."""
    return jnp.stack([x[0], x[2]])


# --- the continuous and the held loop: plant and observer in one integrator step ---

def _vector_field(lp: _Loop, d: Any, hold: Any):
    """Vector field of the augmented state ``z = (x, x_hat)`` for fixed ``d``.

    The plant integrates with ``lp.plant``; the law and the observer use their
    internal ``lp.model`` (the same unless mismatch is studied). ``hold`` is
    ``None`` (the law at every stage) or a held ``(V_cmd, psi, ref_angles)``.
    Returns ``vf(t, z) -> (z_dot, (V_cmd, V, psi, ref_angles))``.
    """
    def vf(t, z):
        x, x_hat = z
        y = _angles(x)
        if hold is None:
            ref = lp.ref(t)
            V_cmd, psi = _as_dtype(lp.law(y, x_hat, ref, lp.gains, lp.model, lp.config), lp.dtype)
            r_ang = ref[0]
        else:
            V_cmd, psi, r_ang = hold
        V = actuators.saturate(V_cmd, lp.config)
        x_dot = lp.plant.vector_field(x, V, d)
        xh_dot = lp.observer.rhs(x_hat, y, V, lp.gains, lp.model, lp.config)
        return (x_dot, xh_dot), (V_cmd, V, psi, r_ang)
    return vf


def _reported(lp: _Loop, t: Any, x: Any, x_hat: Any, d: Any):
    """``(V_cmd, V, psi, ref_angles)`` that the vector field reports at ``(t, x, x_hat)``."""
    return _vector_field(lp, d, None)(t, (x, x_hat))[1]


def _continuous_step(lp: _Loop, c: Carry):
    """One step of the continuous loop (or of the held one): plant and observer together."""
    t = c.k.astype(lp.dtype) * lp.config.dt
    x, x_hat, d = c.plant.x, c.observer, c.plant.d
    hold = None
    if isinstance(lp.config.loop, ZeroOrderHold):
        V_cmd0, _, psi0, r0 = _reported(lp, t, x, x_hat, d)
        hold = (V_cmd0, psi0, r0)
    stepper = lp.integrator(lambda tt, z: _vector_field(lp, d, hold)(tt, z), lp.config.dt)
    (x_new, xh_new), out = stepper(t, (x, x_hat))
    return x_new, xh_new, out, c.law


# --- the sampled loop: a control instant every m steps, the plant at dt in between ---

def _noise(lp: _Loop, j: Any):
    """Standard normal draws (2, *batch) for control instant ``j``, or ``None``."""
    if lp.config.loop.noise is None:
        return None
    return sensors.noise_at(lp.noise_key, j, lp.batch, lp.dtype)


def _control_instant(lp: _Loop, k: Any, x: Any, x_hat: Any, law_state: Any):
    """One control instant: read the sensors, run the law, step the observer."""
    cfg, dtype = lp.config, lp.dtype
    t = k.astype(dtype) * cfg.dt
    y_m = sensors.measure(_angles(x), cfg, _noise(lp, k // cfg.control_every))
    ref = lp.ref(t)
    if is_stateful(lp.law):
        V_cmd, psi, law_state = lp.law.step(law_state, y_m, x_hat, ref, lp.gains, lp.model, cfg)
    else:
        V_cmd, psi = lp.law(y_m, x_hat, ref, lp.gains, lp.model, cfg)
    V_cmd, psi = _as_dtype((V_cmd, psi), dtype)     # the placeholders' dtype
    V_cmd = jnp.broadcast_to(V_cmd, (2,) + lp.batch)
    psi = jnp.broadcast_to(psi, (4,) + lp.batch)
    V = actuators.saturate(V_cmd, cfg)
    obs = lp.integrator(lambda tt, xh: (lp.observer.rhs(xh, y_m, V, lp.gains, lp.model, cfg),
                                        None), cfg.control_period)
    xh_new, _ = obs(t, x_hat)
    return LawState((V_cmd, V, psi), law_state), xh_new


def _sampled_step(lp: _Loop, c: Carry):
    """The plant's step at ``dt`` under the held voltages (and a control instant every m)."""
    m = lp.config.loop.every
    if m == 1:
        law, xh_new = _control_instant(lp, c.k, c.plant.x, c.observer, c.law.state)
    else:
        law, xh_new = jax.lax.cond(
            c.k % m == 0,
            lambda: _control_instant(lp, c.k, c.plant.x, c.observer, c.law.state),
            lambda: (c.law, c.observer))
    V_cmd, V, psi = law.held
    t = c.k.astype(lp.dtype) * lp.config.dt
    d = c.plant.d
    step = lp.integrator(lambda tt, xx: (lp.plant.vector_field(xx, V, d), None), lp.config.dt)
    x_new, _ = step(t, c.plant.x)
    return x_new, xh_new, (V_cmd, V, psi, lp.ref(t)[0]), law


# --- one step, the accumulators, the time loop ---

def _accumulate(lp: _Loop, c: Carry, out: Any, law: LawState, x_new: Any, xh_new: Any):
    """The accumulators after step ``c.k`` (left Riemann sums of the online metrics)."""
    cfg, dtype, dt = lp.config, lp.dtype, lp.config.dt
    V_cmd, V, psi, r_ang = out
    k, x, x_hat, acc = c.k, c.plant.x, c.observer, c.acc.metrics
    t = k.astype(dtype) * dt
    e2 = (x[0] - r_ang[0]) ** 2 + (x[2] - r_ang[1]) ** 2
    w = (t >= cfg.metric_start - 0.5 * dt).astype(dtype)
    sat_ex, sat_on = actuators.excess(V_cmd, cfg)
    # The held voltages move only at control instants (step 0 jumps from the placeholder).
    slew = ((law.held[1] - c.law.held[1]) ** 2 * (w * (k > 0) / cfg.control_period)
            if cfg.sampled else (0.0, 0.0))
    metrics = Metrics(
        ise=acc.ise + dt * w * e2,
        effort=acc.effort + dt * jnp.sum(V ** 2, axis=0),
        obs_err=acc.obs_err + dt * jnp.sum((_mechanical(x) - x_hat) ** 2, axis=0),
        v_peak=jnp.maximum(acc.v_peak, jnp.max(jnp.abs(V_cmd), axis=0)),
        sat_excess=acc.sat_excess + dt * sat_ex,
        sat_time=acc.sat_time + dt * sat_on,
        t_out=acc.t_out + dt * _outside(x[0], cfg),
        slew_p=acc.slew_p + slew[0], slew_y=acc.slew_y + slew[1])
    finite = jnp.all(jnp.isfinite(x_new), axis=0) & jnp.all(jnp.isfinite(xh_new), axis=0)
    div_at = c.acc.diverged_at
    div_at = jnp.where((div_at < 0) & ~finite, k + 1, div_at)
    # Keep the outputs of the first step of each saved block (a select, cheap).
    snap = Snapshot(t, x, x_hat, V, _bcast(r_ang, x), psi, _bcast(c.plant.d, x))
    first = jax.tree_util.tree_map(lambda f, s_: jnp.where(k % cfg.save_every == 0, s_, f),
                                   c.acc.first, snap)
    return Accumulators(metrics, div_at, first)


def _step(lp: _Loop, c: Carry) -> Carry:
    """One integration step of the closed loop."""
    stepper = _sampled_step if lp.config.sampled else _continuous_step
    x_new, xh_new, out, law = stepper(lp, c)
    acc = _accumulate(lp, c, out, law, x_new, xh_new)
    # The next step's disturbance is looked up here and carried. Looked up at
    # the top of the step, a per-sample (2, B) slice of the knots was fused
    # into every stage's loops, and XLA:CPU ran the Monte Carlo loop (one
    # key per sample) at less than half the speed of a shared disturbance.
    d_next = lp.disturbance.at(lp.knots, lp.hold_steps, c.k + 1)
    return Carry(c.k + 1, PlantState(x_new, d_next), xh_new, law, acc)


def _time_loop(lp: _Loop, carry0: Carry):
    """An outer scan over the saved points, an inner one over ``save_every`` steps."""
    cfg = lp.config
    step = lambda c, _: (_step(lp, c), None)
    # Plain reverse mode saves hundreds of intermediates per step, stacked once per
    # scan level; a checkpointed step saves its carry and recomputes the rest on
    # the way back (``experiments.benchmark``, batch 256, 10 000 steps: 10.6 s
    # instead of 17.2 s, compiled in 23 s instead of 34 s). Forward passes are
    # unchanged. Under ``remat`` the block is checkpointed instead (both: 1.25x slower).
    step_ad = step if cfg.remat else jax.checkpoint(step, prevent_cse=False)

    def block(carry, _):
        if cfg.adjoint == "recompute":
            carry = adjoint.scan(lambda c: _step(lp, c), carry, cfg.save_every)
        else:
            carry, _ = jax.lax.scan(step_ad, carry, None, length=cfg.save_every)
        return carry, carry.acc.first

    if cfg.remat:
        block = jax.checkpoint(block)
    return jax.lax.scan(block, carry0, None, length=cfg.n_steps // cfg.save_every)


def _initial_carry(lp: _Loop, x0: Any, x_hat0: Any) -> Carry:
    """The carry at step 0, with placeholders that step 0 overwrites."""
    dtype, batch, cfg = lp.dtype, lp.batch, lp.config
    acc0 = Metrics(*(jnp.zeros(batch, dtype),) * len(Metrics._fields))
    k0 = jnp.zeros((), jnp.int32)
    d0 = lp.disturbance.at(lp.knots, lp.hold_steps, k0)
    law_state0 = None
    if cfg.sampled and is_stateful(lp.law):
        y0 = sensors.measure(_angles(x0), cfg, _noise(lp, k0))
        law_state0 = lp.law.init(y0, lp.ref(jnp.zeros((), dtype)), lp.model, cfg)
    # Placeholders, which step 0 overwrites (it starts a saved block and is a control
    # instant): evaluated here, the outputs would add a copy of the loop to the program.
    z2, z4 = jnp.zeros((2,) + batch, dtype), jnp.zeros((4,) + batch, dtype)
    held0 = (z2, z2, z4) if cfg.sampled else None
    first0 = Snapshot(jnp.zeros((), dtype), x0, x_hat0, z2, z2, z4, _bcast(d0, x0))
    # One policy for runs that cannot be trusted: non-finite (first bad step) or,
    # from the start, integrated outside the stability region (step 0).
    stable = getattr(lp.observer, "stable", None)
    ok = True if stable is None else stable(lp.gains, cfg)
    div0 = jnp.where(ok, -1, 0) + jnp.zeros(batch, jnp.int32)
    carry0 = Carry(k0, PlantState(x0, d0), x_hat0, LawState(held0, law_state0),
                   Accumulators(acc0, div0, first0))
    return adjoint.seed_tangents(carry0, (lp.gains, lp.reference, x0, x_hat0, lp.knots, lp.plant,
                                          lp.model, lp.law, lp.observer), cfg)


def _last(lp: _Loop, c: Carry) -> Snapshot:
    """The outputs at the final step, reported without advancing the loop."""
    t = c.k.astype(lp.dtype) * lp.config.dt
    x, x_hat, d = c.plant.x, c.observer, c.plant.d
    if lp.config.sampled:
        law, _ = _control_instant(lp, c.k, x, x_hat, c.law.state)
        (_, V, psi), r = law.held, lp.ref(t)[0]
    else:
        _, V, psi, r = _reported(lp, t, x, x_hat, d)
    return Snapshot(t, x, x_hat, V, _bcast(r, x), psi, _bcast(d, x))


def _prepared(gains, reference, x0, x_hat0, disturbance, params, config, controller,
              model_params, noise_key, observer):
    """The loop's constants, cast to the loop's dtype, and ``x0``, ``x_hat0`` in it."""
    controller, observer = as_law(controller), as_observer(observer)
    model = params if model_params is None else model_params
    dtype = jnp.result_type(x0, x_hat0, float)
    gains, params, model, reference, controller, observer = _as_dtype(
        (gains, params, model, reference, controller, observer), dtype)
    # Table 1 values usually arrive as Python floats. Closed over by an outer jit
    # (``jit(vmap(simulate))`` with the default params) they become literals, and
    # XLA's constant folding then reshapes the fusions of the step into larger
    # ones that it splits over threads inside the time loop: measured 3-5x slower
    # on CPU. The barrier keeps them opaque values, as when they are jit arguments;
    # it is the identity for values, vmap and autodiff. The same holds for arrays
    # that a reference or a control law built inside an outer jit carries.
    params, model, reference, controller, observer = jax.lax.optimization_barrier(
        (params, model, reference, controller, observer))
    x0 = jnp.asarray(x0, dtype)
    x_hat0 = jnp.broadcast_to(jnp.asarray(x_hat0, dtype), (4,) + x0.shape[1:])
    knots, hold_steps = disturbance.table(config.n_steps, config.dt)
    lp = _Loop(gains, reference, params, model, config, controller, observer, noise_key,
               knots.astype(dtype), hold_steps, disturbance, dtype, x0.shape[1:])
    return lp, x0, x_hat0


@functools.partial(jax.jit, static_argnames=("config",))
def rollout(gains: Gains, reference: Any, x0: Any, x_hat0: Any, disturbance: Disturbance,
            params: Any, config: SimConfig, controller: Any = None,
            model_params: Any = None, noise_key: Any = None,
            observer: Any = None) -> Trajectory:
    """Unvalidated closed-loop rollout; see :func:`simulate` for the arguments.

    Accepts trailing batch axes on any array input (broadcast together);
    ``noise_key`` is one key or one per sample (shape ``batch``). The loop runs
    in the floating dtype of ``x0`` and ``x_hat0``; floating gains, parameters,
    disturbances, arrays held by the reference, the law or the observer, and the
    law's outputs are cast to it (gradients flow back in their own dtype).
    """
    lp, x0, x_hat0 = _prepared(gains, reference, x0, x_hat0, disturbance, params, config,
                               controller, model_params, noise_key, observer)
    carry, saved = _time_loop(lp, _initial_carry(lp, x0, x_hat0))
    last = _last(lp, carry)
    t, x, xh, V, ref, psi, d = jax.tree_util.tree_map(
        lambda s, l: jnp.concatenate([s, l[None]], axis=0), saved, last)
    return Trajectory(t=t, x=x, x_hat=xh, V=V, ref=ref, psi=psi, d=d, metrics=carry.acc.metrics,
                      diverged_at=carry.acc.diverged_at)


def simulate(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
             disturbance: Disturbance | None = None, params: Any = None,
             config: SimConfig | None = None, controller: Any = None,
             model_params: Any = None, noise_key: Any = None,
             observer: Any = None) -> Trajectory:
    """Simulate the TSC + NSO closed loop on the 2-DOF helicopter: one trajectory.

    Args:
      gains: :class:`Gains` (e.g. :func:`paper_gains`).
      reference: a reference from :mod:`heli_jax.sim.references`, or any callable
        ``t -> (r, r_dot, r_ddot)`` returning three (2,) arrays (a plain function
        is static under jit, like a plain control law).
      x0: initial plant state, shape (n_state,): (theta, theta_dot, alpha,
        alpha_dot) for eq. (1), those four first for any plant.
      x_hat0: initial observer state, shape (4,); zeros by default (Section 4).
      disturbance: a :class:`~heli_jax.sim.disturbances.Disturbance`; none by default.
      params: the simulated plant: :class:`PlantParams` (eq. 1; Table 1 by
        default) or any :class:`~heli_jax.model.protocol.Plant` (a pytree with
        ``n_state`` and ``vector_field(x, V, d)``).
      config: :class:`SimConfig`; defaults by default.
      controller: the control law, ``None`` for the TSC (:func:`heli_jax.control`);
        any callable ``law(y, x_hat, ref, gains, params, config) -> (V, psi)``
        with ``y`` (2,), ``x_hat`` (4,), ``ref = (r, r_dot, r_ddot)`` each (2,),
        returning voltages (2,) and four diagnostic values (4,) (the baselines
        in :mod:`heli_jax.laws.baselines` are examples). Arrays held by a pytree law
        (``jax.tree_util.Partial``) are traced, so changing them does not recompile.
      model_params: the plant model inside the control law and the observer
        (eqs. 13, 25: f, g and b1): a :class:`PlantParams` or any
        :class:`~heli_jax.model.protocol.Model`, for studies of model mismatch
        and for plants that are not models themselves; ``None`` means the model
        is exact (``params``).
      noise_key: the ``jax.random`` key of the measurement noise, needed
        exactly when ``config.noise_std`` is set.
      observer: ``None`` for the NSO of eq. (25) (:class:`heli_jax.laws.observer.NSO`),
        or a pytree with ``rhs(x_hat, y, V, gains, model, config) -> x_hat_dot``
        (or such a function) estimating the mechanical 4-state.

    With ``SimConfig(control="sampled")`` the controller may also be a
    stateful law (methods ``init(y, ref, params, config) -> state`` and
    ``step(state, y, x_hat, ref, gains, params, config) -> (V, psi, state)``,
    a pytree such as :func:`heli_jax.laws.lqr_i.lqr_i`), run once per control period.

    Returns:
      A :class:`Trajectory` with ``n = n_steps / save_every + 1`` saved points:
      ``t`` (n,), ``x`` (n, 4), ``V`` (n, 2)..., the online :class:`Metrics`
      and a divergence flag. Under ``jax.vmap`` every leaf gains a leading
      batch axis, as :func:`simulate_batch` returns it.

    Raises:
      ValueError: on invalid concrete inputs, naming the offending field.
    """
    reference, disturbance, params, config = validated(gains, reference, disturbance, params,
                                                        config, model_params, batch=())
    gains.validate()
    law, obs = as_law(controller), as_observer(observer)
    check_model(params, model_params, controller, obs)
    if isinstance(obs, NSO):
        check_stable(gains, config)
    check_state("x0", x0, (state_size(params),))
    x0 = jnp.asarray(x0, jnp.result_type(float))
    x_hat0 = jnp.zeros((4,), x0.dtype) if x_hat0 is None else x_hat0
    check_state("x_hat0", x_hat0)
    if isinstance(x_hat0, (list, tuple)):       # the loop's dtype is x0's: no change of values
        x_hat0 = jnp.asarray(x_hat0, x0.dtype)
    check_law_for(law, gains, params if model_params is None else model_params, config,
                   jnp.result_type(x0, x_hat0, float))
    check_noise_key(noise_key, config, ())
    return rollout(gains, reference, x0, x_hat0, disturbance, params, config, law,
                   model_params, noise_key, obs)
