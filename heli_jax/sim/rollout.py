"""The closed loop (plant eq. 4 + TSC eqs. 5-13/32 + NSO eq. 25) in one ``lax.scan``.

Public entry points, one batch convention: a *leading* batch axis.

* :func:`simulate` -- one trajectory; validates its inputs (when they are
  concrete). Users jit, vmap, grad and jacfwd it from outside;
  ``jax.vmap(simulate)`` gives a :class:`Trajectory` of shape (B, n, ...).
* :func:`simulate_batch` -- the same batch, ``x0`` of shape (B, 4), the same
  (B, n, ...) :class:`Trajectory`, computed by one batch-last rollout (faster
  on CPU than ``vmap``, see ``docs/performance.md``).
* :func:`rollout` -- the internal fast path behind both: unvalidated, jitted
  with the config static, states component-first (``x`` of shape (4, ...))
  with *trailing* batch axes (``x0`` (4, B), gains ``T`` (4, B) and so on),
  so that every operation is a plain elementwise loop over the batch.

A control law is any callable ``law(y, x_hat, ref, gains, params, config) ->
(V, psi)`` (shapes as in :func:`heli_jax.control`). A pytree (a
``jax.tree_util.Partial``, an equinox Module...) has its arrays traced; a plain
function is wrapped in a ``Partial``.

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

The plant integrates at ``dt`` in between. With ``control_every=1`` this is
the ``"zoh"`` loop for a law that does not read the observer, step for step;
with the TSC the two differ only in the observer's input, held over the step
here and the continuous angles inside the RK4 stages there: a difference of
first order in ``dt`` (``tests/test_sampled.py``). The observer's discretisation is
stable when its linear-zone error modes ``lambda`` (:func:`heli_jax.laws.observer.error_modes`,
rates up to ``kappa / eps_o``) satisfy ``|R(control_period * lambda)| <= 1`` for the
integrator's amplification ``R`` (the continuous loop's check with the control period
for ``dt``; the tuner's ``kappa`` box is built from it). A stateful law
(``init``/``step``, such as the lab's LQR+I in :mod:`heli_jax.laws.lqr_i`) keeps its
discrete state in the carry and runs only here.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from . import adjoint, integrators, sensors
from ..model import trig
from .disturbances import BatchedDisturbance, Disturbance, key_shape
from .loop_inputs import (
    as_law, check_batch, check_law_for, check_noise_key, check_stable, check_state, is_stateful,
    validated)
from ..laws.observer import integration_stable, observer_rhs
from ..model.params import Gains, PlantParams, SimConfig, concrete, numeric
from ..model.plant import plant_vf
from .trajectory import Metrics, Trajectory

__all__ = ["simulate", "simulate_batch", "rollout", "Trajectory", "Metrics", "Carry"]


class Snapshot(NamedTuple):
    """The outputs saved at one point (one row of a :class:`Trajectory`)."""

    t: Any
    x: Any
    x_hat: Any
    V: Any
    ref: Any
    psi: Any
    d: Any


class Carry(NamedTuple):
    """The carry of the time loop (trailing batch axes on every per-sample leaf)."""

    k: Any              # () int32 step index
    x: Any              # (4, ...) plant state
    x_hat: Any          # (4, ...) observer state
    metrics: Metrics    # online costs so far
    diverged_at: Any    # (...) int32 first non-finite step, -1 if none
    first: Snapshot     # outputs of the first step of the current saved block
    d: Any              # (2, ...) disturbance held over step k
    held: Any = None    # "sampled": (V_cmd, V, psi) held since the last control instant
    law_state: Any = None  # "sampled": the discrete state of a stateful law


def _closed_loop(gains, reference, params, model, config, controller):
    """Vector field of the augmented state ``z = (x, x_hat)`` for fixed ``d``.

    The plant integrates with ``params``; the control law and the observer use
    their internal ``model`` of the plant (the same unless mismatch is studied).

    Returns ``vf(t, z, d, V_hold) -> (z_dot, aux)`` with
    ``aux = (V_cmd, V, psi, ref_angles)``; ``V_hold`` (or ``None``) is a
    zero-order-held command for the ``"zoh"`` mode.
    """
    def vf(t, z, d, V_hold):
        x, x_hat = z
        y = jnp.stack([x[0], x[2]])
        if V_hold is None:
            dtype = jnp.result_type(t)
            ref = _as_dtype(reference(t), dtype)               # a closure may hold float64
            V_cmd, psi = _as_dtype(controller(y, x_hat, ref, gains, model, config), dtype)
            r_ang = ref[0]
        else:
            V_cmd, psi, r_ang = V_hold
        V = _saturate(V_cmd, config)
        x_dot = plant_vf(x, V, d, params, sincos=trig.sincos(x[0]))
        xh_dot = observer_rhs(x_hat, y, V, gains, model, config)
        return (x_dot, xh_dot), (V_cmd, V, psi, r_ang)
    return vf


def _limits(config: SimConfig, like: Any) -> Any:
    """The per-channel limits as a (2, 1, ...) column that broadcasts against ``like``."""
    v = jnp.asarray(config.v_limits, jnp.result_type(like))
    return jnp.reshape(v, (2,) + (1,) * (jnp.ndim(like) - 1))


def _saturate(V: Any, config: SimConfig) -> Any:
    """The voltages the amplifiers deliver: ``V`` clipped to each channel's limit."""
    if config.v_max is None:
        return V
    lim = _limits(config, V)
    return jnp.clip(V, -lim, lim)


def _excess(V_cmd: Any, config: SimConfig):
    """``(sum relu(|V_cmd| - v_max)^2, any channel beyond its limit)`` per sample."""
    if config.v_max is None:
        return 0.0, 0.0
    over = jnp.abs(V_cmd) - _limits(config, V_cmd)
    return (jnp.sum(jnp.maximum(over, 0.0) ** 2, axis=0),
            jnp.any(over > 0, axis=0).astype(V_cmd.dtype))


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


@functools.partial(jax.jit, static_argnames=("config",))
def rollout(gains: Gains, reference: Any, x0: Any, x_hat0: Any, disturbance: Disturbance,
            params: PlantParams, config: SimConfig, controller: Any = None,
            model_params: PlantParams | None = None, noise_key: Any = None) -> Trajectory:
    """Unvalidated closed-loop rollout; see :func:`simulate` for the arguments.

    Accepts trailing batch axes on any array input (broadcast together);
    ``noise_key`` is one key or one per sample (shape ``batch``). The loop runs
    in the floating dtype of ``x0`` and ``x_hat0``; floating gains, parameters,
    disturbances, arrays held by the reference or the law, and the law's outputs
    are cast to it (gradients flow back in their own dtype).
    """
    controller = as_law(controller)
    model = params if model_params is None else model_params
    dtype = jnp.result_type(x0, x_hat0, float)
    gains, params, model, reference, controller = _as_dtype(
        (gains, params, model, reference, controller), dtype)
    # Table 1 values usually arrive as Python floats. Closed over by an outer jit
    # (``jit(vmap(simulate))`` with the default params) they become literals, and
    # XLA's constant folding then reshapes the fusions of the step into larger
    # ones that it splits over threads inside the time loop: measured 3-5x slower
    # on CPU. The barrier keeps them opaque values, as when they are jit arguments;
    # it is the identity for values, vmap and autodiff. The same holds for arrays
    # that a reference or a control law built inside an outer jit carries.
    params, model, reference, controller = jax.lax.optimization_barrier(
        (params, model, reference, controller))
    n, dt, every = config.n_steps, config.dt, config.save_every
    x0 = jnp.asarray(x0, dtype)
    x_hat0 = jnp.broadcast_to(jnp.asarray(x_hat0, dtype), x0.shape)
    knots, hold_steps = disturbance.table(n, dt)
    knots = knots.astype(dtype)
    vf = _closed_loop(gains, reference, params, model, config, controller)
    integrator = integrators.get(config.integrator)
    t_metric = config.metric_start
    batch = x0.shape[1:]
    sampled = config.control == "sampled"
    m = config.control_every
    stateful = is_stateful(controller)

    def aux_at(t, x, x_hat, d):
        """What the vector field reports at ``(t, x, x_hat)`` (no integration)."""
        _, aux = vf(t, (x, x_hat), d, None)
        return aux

    def noise_at(j):
        """Standard normal draws (2, *batch) for control instant ``j``, or ``None``."""
        if noise_key is None or config.noise_std is None:
            return None
        if key_shape(noise_key) in (None, ()):
            return sensors.noise_draw(noise_key, j, (2,) + batch, dtype)
        z = jax.vmap(lambda kk: sensors.noise_draw(kk, j, (2,), dtype))(
            jnp.reshape(noise_key, (-1,) + noise_key.shape[len(key_shape(noise_key)):]))
        return jnp.reshape(z.T, (2,) + batch)

    def control_update(k, x, x_hat, law_state):
        """One control instant of the sampled loop: read, run the law, step the observer."""
        t = k.astype(dtype) * dt
        y_m = sensors.measure(jnp.stack([x[0], x[2]]), config, noise_at(k // m))
        ref = _as_dtype(reference(t), dtype)
        if stateful:
            V_cmd, psi, law_state = controller.step(law_state, y_m, x_hat, ref, gains, model,
                                                    config)
        else:
            V_cmd, psi = controller(y_m, x_hat, ref, gains, model, config)
        V_cmd, psi = _as_dtype((V_cmd, psi), dtype)     # the placeholders' dtype
        V_cmd = jnp.broadcast_to(V_cmd, (2,) + batch)
        psi = jnp.broadcast_to(psi, (4,) + batch)
        V = _saturate(V_cmd, config)
        obs = integrator(lambda tt, xh: (observer_rhs(xh, y_m, V, gains, model, config), None),
                         config.control_period)
        xh_new, _ = obs(t, x_hat)
        return (V_cmd, V, psi), xh_new, law_state

    def sampled_step(carry: Carry):
        """The plant's step at ``dt`` under the held voltages (and a control instant every m)."""
        if m == 1:
            held, xh_new, law_state = control_update(carry.k, carry.x, carry.x_hat,
                                                     carry.law_state)
        else:
            held, xh_new, law_state = jax.lax.cond(
                carry.k % m == 0,
                lambda: control_update(carry.k, carry.x, carry.x_hat, carry.law_state),
                lambda: (carry.held, carry.x_hat, carry.law_state))
        V_cmd, V, psi = held
        t = carry.k.astype(dtype) * dt
        plant = integrator(lambda tt, xx: (plant_vf(xx, V, carry.d, params), None), dt)
        x_new, _ = plant(t, carry.x)
        r_ang = _as_dtype(reference(t), dtype)[0]
        return x_new, xh_new, (V_cmd, V, psi, r_ang), held, law_state

    def step(carry: Carry, _):
        k, x, x_hat, acc, div_at, first, d = carry[:7]
        t = k.astype(dtype) * dt
        held, law_state = carry.held, carry.law_state
        if sampled:
            x_new, xh_new, (V_cmd, V, psi, r_ang), held, law_state = sampled_step(carry)
        else:
            if config.control == "zoh":
                V_cmd0, _, psi0, r0 = aux_at(t, x, x_hat, d)
                hold = (V_cmd0, psi0, r0)
            else:
                hold = None
            stepper = integrator(lambda tt, z: vf(tt, z, d, hold), dt)
            (x_new, xh_new), (V_cmd, V, psi, r_ang) = stepper(t, (x, x_hat))

        e2 = (x[0] - r_ang[0]) ** 2 + (x[2] - r_ang[1]) ** 2
        w = (t >= t_metric - 0.5 * dt).astype(dtype)
        sat_ex, sat_on = _excess(V_cmd, config)
        # The held voltages move only at control instants (step 0 jumps from the placeholder).
        slew = ((held[1] - carry.held[1]) ** 2 * (w * (k > 0) / config.control_period)
                if sampled else (0.0, 0.0))
        acc = Metrics(
            ise=acc.ise + dt * w * e2,
            effort=acc.effort + dt * jnp.sum(V ** 2, axis=0),
            obs_err=acc.obs_err + dt * jnp.sum((x - x_hat) ** 2, axis=0),
            v_peak=jnp.maximum(acc.v_peak, jnp.max(jnp.abs(V_cmd), axis=0)),
            sat_excess=acc.sat_excess + dt * sat_ex,
            sat_time=acc.sat_time + dt * sat_on,
            t_out=acc.t_out + dt * _outside(x[0], config),
            slew_p=acc.slew_p + slew[0], slew_y=acc.slew_y + slew[1])
        finite = jnp.all(jnp.isfinite(x_new), axis=0) & jnp.all(jnp.isfinite(xh_new), axis=0)
        div_at = jnp.where((div_at < 0) & ~finite, k + 1, div_at)
        # Keep the outputs of the first step of each saved block (a select, cheap).
        snap = Snapshot(t, x, x_hat, V, _bcast(r_ang, x), psi, _bcast(d, x))
        first = jax.tree_util.tree_map(lambda f, s_: jnp.where(k % every == 0, s_, f),
                                       first, snap)
        # The next step's disturbance is looked up here and carried. Looked up at
        # the top of the step, a per-sample (2, B) slice of the knots was fused
        # into every stage's loops, and XLA:CPU ran the Monte Carlo loop (one
        # key per sample) at less than half the speed of a shared disturbance.
        d_next = disturbance.at(knots, hold_steps, k + 1)
        return Carry(k + 1, x_new, xh_new, acc, div_at, first, d_next, held, law_state), None

    # Plain reverse mode saves hundreds of intermediates per step, stacked once per
    # scan level; a checkpointed step saves its carry and recomputes the rest on
    # the way back (``experiments.benchmark``, batch 256, 10 000 steps: 10.6 s
    # instead of 17.2 s, compiled in 23 s instead of 34 s). Forward passes are
    # unchanged. Under ``remat`` the block is checkpointed instead (both: 1.25x slower).
    step_ad = step if config.remat else jax.checkpoint(step, prevent_cse=False)

    def block(carry, _):
        if config.adjoint == "recompute":
            carry = adjoint.scan(lambda c: step(c, None)[0], carry, every)
        else:
            carry, _ = jax.lax.scan(step_ad, carry, None, length=every)
        return carry, carry.first

    if config.remat:
        block = jax.checkpoint(block)

    def outputs_at(k, x, x_hat, d, law_state):
        """``(V, psi, r_angles)`` reported at step ``k`` without advancing the loop."""
        t = k.astype(dtype) * dt
        if sampled:
            (_, V, psi), _, _ = control_update(k, x, x_hat, law_state)
            return V, psi, _as_dtype(reference(t), dtype)[0]
        _, V, psi, r = aux_at(t, x, x_hat, d)
        return V, psi, r

    acc0 = Metrics(*(jnp.zeros(batch, dtype),) * len(Metrics._fields))
    k0 = jnp.zeros((), jnp.int32)
    d0 = disturbance.at(knots, hold_steps, k0)
    law_state0 = None
    if sampled and stateful:
        y0 = sensors.measure(jnp.stack([x0[0], x0[2]]), config, noise_at(k0))
        law_state0 = controller.init(y0, _as_dtype(reference(jnp.zeros((), dtype)), dtype),
                                     model, config)
    # Placeholders, which step 0 overwrites (it starts a saved block and is a control
    # instant): evaluated here, the outputs would add a copy of the loop to the program.
    z2, z4 = jnp.zeros((2,) + batch, dtype), jnp.zeros((4,) + batch, dtype)
    held0 = (z2, z2, z4) if sampled else None
    first0 = Snapshot(jnp.zeros((), dtype), x0, x_hat0, z2, z2, z4, _bcast(d0, x0))
    # One policy for runs that cannot be trusted: non-finite (first bad step) or,
    # from the start, integrated outside the stability region (step 0).
    div0 = jnp.where(integration_stable(gains, config), -1, 0) + jnp.zeros(batch, jnp.int32)
    carry0 = adjoint.seed_tangents(Carry(k0, x0, x_hat0, acc0, div0, first0, d0, held0, law_state0),
                            (gains, reference, x0, x_hat0, knots, params, model, controller),
                            config)
    carry, saved = jax.lax.scan(block, carry0, None, length=n // every)
    k_end, x_end, xh_end, acc, div_at, _, d_end = carry[:7]

    V_end, psi_end, r_end = outputs_at(k_end, x_end, xh_end, d_end, carry.law_state)
    last = Snapshot(k_end.astype(dtype) * dt, x_end, xh_end, V_end, _bcast(r_end, x_end),
                    psi_end, _bcast(d_end, x_end))
    t, x, xh, V, ref, psi, d = jax.tree_util.tree_map(
        lambda s, l: jnp.concatenate([s, l[None]], axis=0), saved, last)
    return Trajectory(t=t, x=x, x_hat=xh, V=V, ref=ref, psi=psi, d=d, metrics=acc,
                      diverged_at=div_at)


def simulate(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
             disturbance: Disturbance | None = None, params: PlantParams | None = None,
             config: SimConfig | None = None, controller: Any = None,
             model_params: PlantParams | None = None, noise_key: Any = None) -> Trajectory:
    """Simulate the TSC + NSO closed loop on the 2-DOF helicopter: one trajectory.

    Args:
      gains: :class:`Gains` (e.g. :func:`paper_gains`).
      reference: a reference from :mod:`heli_jax.sim.references`, or any callable
        ``t -> (r, r_dot, r_ddot)`` returning three (2,) arrays (a plain function
        is static under jit, like a plain control law).
      x0: initial plant state (theta, theta_dot, alpha, alpha_dot), shape (4,).
      x_hat0: initial observer state, shape (4,); zeros by default (Section 4).
      disturbance: a :class:`~heli_jax.sim.disturbances.Disturbance`; none by default.
      params: :class:`PlantParams` of the simulated plant; Table 1 by default.
      config: :class:`SimConfig`; defaults by default.
      controller: the control law, ``None`` for the TSC (:func:`heli_jax.control`);
        any callable ``law(y, x_hat, ref, gains, params, config) -> (V, psi)``
        with ``y`` (2,), ``x_hat`` (4,), ``ref = (r, r_dot, r_ddot)`` each (2,),
        returning voltages (2,) and four diagnostic values (4,) (the baselines
        in :mod:`heli_jax.laws.baselines` are examples). Arrays held by a pytree law
        (``jax.tree_util.Partial``) are traced, so changing them does not recompile.
      model_params: the plant model inside the control law and the observer
        (eqs. 13, 25: f, g and b1), for studies of model mismatch; ``None``
        means the model is exact (``params``).
      noise_key: the ``jax.random`` key of the measurement noise, needed
        exactly when ``config.noise_std`` is set.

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
    check_stable(gains, config)
    check_state("x0", x0)
    x0 = jnp.asarray(x0, jnp.result_type(float))
    x_hat0 = jnp.zeros_like(x0) if x_hat0 is None else x_hat0
    check_state("x_hat0", x_hat0)
    if isinstance(x_hat0, (list, tuple)):       # the loop's dtype is x0's: no change of values
        x_hat0 = jnp.asarray(x_hat0, x0.dtype)
    law = as_law(controller)
    check_law_for(law, gains, params if model_params is None else model_params, config,
                   jnp.result_type(x0, x_hat0, float))
    check_noise_key(noise_key, config, ())
    return rollout(gains, reference, x0, x_hat0, disturbance, params, config, law,
                   model_params, noise_key)


def simulate_batch(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
                   disturbance: Disturbance | None = None, params: PlantParams | None = None,
                   config: SimConfig | None = None, controller: Any = None,
                   model_params: PlantParams | None = None,
                   noise_key: Any = None) -> Trajectory:
    """A batch of closed-loop trajectories, leading batch axis in and out.

    The same numbers as ``jax.vmap(simulate)`` (up to rounding), from one
    batch-last :func:`rollout`, which XLA:CPU runs faster. Jit, grad and vmap
    it like :func:`simulate`.

    Args:
      gains: :class:`Gains` shared by the batch (``T`` (4,)...) or one set per
        sample (``T`` (B, 4), ``kappa`` (B, 2)...).
      reference: one reference for the whole batch.
      x0: initial plant states, shape (B, 4).
      x_hat0: initial observer states, (B, 4) or (4,); zeros by default.
      disturbance: one disturbance for the whole batch, or a random one with
        one key per sample (``bounded_random(jax.random.split(key, B))``).
      params: :class:`PlantParams` with scalar fields or fields of shape (B,).
      config, controller, model_params: as :func:`simulate`.
      noise_key: one key (shared) or B keys (one per sample, reproducible
        sample by sample) for the measurement noise; as :func:`simulate`.

    Returns:
      A :class:`Trajectory` with leading batch axis: ``t`` (B, n), ``x`` (B, n, 4),
      ``V`` (B, n, 2)..., ``metrics`` fields (B,), ``diverged_at`` (B,).
    """
    shape = x0.shape if isinstance(x0, jax.core.Tracer) else numeric("x0", x0).shape
    if len(shape) != 2 or shape[1] != 4 or shape[0] < 1:
        raise ValueError(f"x0 must have shape (B, 4) with B >= 1, got {shape}")
    n = shape[0]
    reference, disturbance, params, config = validated(gains, reference, disturbance, params,
                                                        config, model_params, batch=(n,))
    check_state("x0", x0, shape)
    x0 = jnp.asarray(x0, jnp.result_type(float)) if concrete(x0) is not None else x0
    if x_hat0 is None:
        x_hat0 = jnp.zeros_like(x0)
    else:
        check_batch("x_hat0", x_hat0, [(4,), (n, 4)])
        x_hat0 = jnp.broadcast_to(x_hat0, jnp.shape(x0))
    gains.validate(batch=n)
    check_stable(gains, config)
    g = Gains(*(jnp.asarray(v) for v in gains))
    g = Gains(*(v.T if jnp.ndim(v) == 2 else v[:, None] for v in g))  # (k, B) or (k, 1)
    if disturbance.key is not None and key_shape(disturbance.key) == (n,):
        disturbance = BatchedDisturbance(disturbance)
    law = as_law(controller)
    check_law_for(law, g, params if model_params is None else model_params, config,
                   jnp.result_type(x0, x_hat0, float), batch=(n,))
    check_noise_key(noise_key, config, (n,))
    tr = rollout(g, reference, x0.T, x_hat0.T, disturbance, params, config, law,
                 model_params, noise_key)
    lead = lambda a: jnp.moveaxis(a, -1, 0)            # (n, c, B) -> (B, n, c)
    return Trajectory(t=jnp.broadcast_to(tr.t, (n,) + tr.t.shape), x=lead(tr.x),
                      x_hat=lead(tr.x_hat), V=lead(tr.V), ref=lead(tr.ref), psi=lead(tr.psi),
                      d=lead(tr.d), metrics=tr.metrics, diverged_at=tr.diverged_at)
