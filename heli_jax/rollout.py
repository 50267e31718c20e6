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
:class:`Metrics` are accumulated online at every step (left Riemann sums).
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import adjoint, integrators, trig
from .controller import control
from .disturbances import BatchedDisturbance, Disturbance, key_shape, zero
from .observer import integration_stable, observer_rhs
from .params import Gains, PlantParams, SimConfig, concrete, is_real_dtype, numeric, show
from .plant import plant_vf
from .references import as_pytree, check as check_reference, describe, traced_shapes

__all__ = ["simulate", "simulate_batch", "rollout", "Trajectory", "Metrics", "Carry"]


class Metrics(NamedTuple):
    """Costs accumulated online over the whole horizon (each shape ``batch``)."""

    ise: Any         # int (theta-theta_r)^2 + (alpha-alpha_r)^2 dt over [metric_start, T] [rad^2 s]
    effort: Any      # int V_p^2 + V_y^2 dt (applied voltages) [V^2 s]
    obs_err: Any     # int |x - x_hat|^2 dt [mixed rad^2 s, rad^2/s]
    v_peak: Any      # max_t max(|V_p|, |V_y|) of the commanded voltages [V]
    sat_excess: Any  # int sum relu(|V_cmd| - v_max)^2 dt, 0 without saturation [V^2 s]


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
    def unstable(self) -> Any:
        """True where the gains put the observer's error mode outside the integrator's
        stability region (:func:`heli_jax.observer.integration_stable`): the run is an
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


class Carry(NamedTuple):
    """The carry of the time loop (trailing batch axes on every per-sample leaf)."""

    k: Any              # () int32 step index
    x: Any              # (4, ...) plant state
    x_hat: Any          # (4, ...) observer state
    metrics: Metrics    # online costs so far
    diverged_at: Any    # (...) int32 first non-finite step, -1 if none
    first: Snapshot     # outputs of the first step of the current saved block
    d: Any              # (2, ...) disturbance held over step k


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
            ref = _as_dtype(reference(t), jnp.result_type(t))  # a closure may hold float64
            V_cmd, psi = controller(y, x_hat, ref, gains, model, config)
            r_ang = ref[0]
        else:
            V_cmd, psi, r_ang = V_hold
        V = V_cmd if config.v_max is None else jnp.clip(V_cmd, -config.v_max, config.v_max)
        x_dot = plant_vf(x, V, d, params, sincos=trig.sincos(x[0]))
        xh_dot = observer_rhs(x_hat, y, V, gains, model, config)
        return (x_dot, xh_dot), (V_cmd, V, psi, r_ang)
    return vf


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
            model_params: PlantParams | None = None) -> Trajectory:
    """Unvalidated closed-loop rollout; see :func:`simulate` for the arguments.

    Accepts trailing batch axes on any array input (broadcast together). The
    loop runs in the floating dtype of ``x0`` and ``x_hat0``; floating gains,
    parameters, disturbances and arrays held by the reference or the control
    law are cast to it (gradients flow back in their own dtype).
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

    def aux_at(t, x, x_hat, d):
        """What the vector field reports at ``(t, x, x_hat)`` (no integration)."""
        _, aux = vf(t, (x, x_hat), d, None)
        return aux

    def step(carry: Carry, _):
        k, x, x_hat, acc, div_at, first, d = carry
        t = k.astype(dtype) * dt
        if config.control == "zoh":
            V_cmd0, _, psi0, r0 = aux_at(t, x, x_hat, d)
            held = (V_cmd0, psi0, r0)
        else:
            held = None
        stepper = integrator(lambda tt, z: vf(tt, z, d, held), dt)
        (x_new, xh_new), (V_cmd, V, psi, r_ang) = stepper(t, (x, x_hat))

        e2 = (x[0] - r_ang[0]) ** 2 + (x[2] - r_ang[1]) ** 2
        w = (t >= t_metric - 0.5 * dt).astype(dtype)
        sat_ex = (0.0 if config.v_max is None else
                  jnp.sum(jnp.maximum(jnp.abs(V_cmd) - config.v_max, 0.0) ** 2, axis=0))
        acc = Metrics(
            ise=acc.ise + dt * w * e2,
            effort=acc.effort + dt * jnp.sum(V ** 2, axis=0),
            obs_err=acc.obs_err + dt * jnp.sum((x - x_hat) ** 2, axis=0),
            v_peak=jnp.maximum(acc.v_peak, jnp.max(jnp.abs(V_cmd), axis=0)),
            sat_excess=acc.sat_excess + dt * sat_ex)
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
        return Carry(k + 1, x_new, xh_new, acc, div_at, first, d_next), None

    def block(carry, _):
        if config.adjoint == "recompute":
            carry = adjoint.scan(lambda c: step(c, None)[0], carry, every)
        else:
            carry, _ = jax.lax.scan(step, carry, None, length=every)
        return carry, carry.first

    if config.remat:
        block = jax.checkpoint(block)

    batch = x0.shape[1:]
    zeros = jnp.zeros(batch, dtype)
    acc0 = Metrics(zeros, zeros, zeros, zeros, zeros)
    d0 = disturbance.at(knots, hold_steps, jnp.zeros((), jnp.int32))
    _, Vapp0, psi0, r0 = aux_at(jnp.zeros((), dtype), x0, x_hat0, d0)
    first0 = Snapshot(jnp.zeros((), dtype), x0, x_hat0, Vapp0 + zeros, _bcast(r0, x0),
                      psi0 + zeros, _bcast(d0, x0))
    # One policy for runs that cannot be trusted: non-finite (first bad step) or,
    # from the start, integrated outside the stability region (step 0).
    div0 = jnp.where(integration_stable(gains, config), -1, 0) + jnp.zeros(batch, jnp.int32)
    carry0 = Carry(jnp.zeros((), jnp.int32), x0, x_hat0, acc0, div0, first0, d0)
    carry, saved = jax.lax.scan(block, carry0, None, length=n // every)
    k_end, x_end, xh_end, acc, div_at, _, d_end = carry

    _, V_end, psi_end, r_end = aux_at(k_end.astype(dtype) * dt, x_end, xh_end, d_end)
    last = Snapshot(k_end.astype(dtype) * dt, x_end, xh_end, V_end, _bcast(r_end, x_end),
                    psi_end, _bcast(d_end, x_end))
    t, x, xh, V, ref, psi, d = jax.tree_util.tree_map(
        lambda s, l: jnp.concatenate([s, l[None]], axis=0), saved, last)
    return Trajectory(t=t, x=x, x_hat=xh, V=V, ref=ref, psi=psi, d=d, metrics=acc,
                      diverged_at=div_at)


def _check_state(name: str, value: Any, shape: tuple = (4,)) -> None:
    """A real array of ``shape``, finite in the loop's float dtype (tracers: shape and dtype)."""
    if isinstance(value, jax.core.Tracer):
        if value.shape != shape or not is_real_dtype(value.dtype):
            raise ValueError(f"{name} must be a real array of shape {shape}, "
                             f"got {describe(value)}")
        return
    arr = numeric(name, value)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {show(arr)}")
    dtype = jnp.result_type(float)
    with np.errstate(over="ignore"):
        if not np.all(np.isfinite(arr.astype(dtype))):
            raise ValueError(f"{name} must be finite in {np.dtype(dtype).name}, "
                             f"got {show(arr)}")


def _check_law(law: Any, gains: Any, model: Any, config: SimConfig, dtype: Any,
               batch: tuple = ()) -> None:
    """The control law must trace to ``(V, psi)`` of shapes (2, *batch) and (4, *batch).

    ``batch`` is the trailing batch shape the rollout calls it with; an axis of
    length 1 broadcasts.
    """
    y = jax.ShapeDtypeStruct((2,) + batch, dtype)
    x_hat = jax.ShapeDtypeStruct((4,) + batch, dtype)
    ref = (jax.ShapeDtypeStruct((2,), dtype),) * 3
    out = traced_shapes("controller", law, y, x_hat, ref, gains, model, static=(config,))

    def fits(o, k):
        return (isinstance(o, jax.ShapeDtypeStruct) and is_real_dtype(o.dtype)
                and len(o.shape) == 1 + len(batch) and o.shape[0] == k
                and all(n in (1, b) for n, b in zip(o.shape[1:], batch)))
    if not (isinstance(out, (tuple, list)) and len(out) == 2 and fits(out[0], 2)
            and fits(out[1], 4)):
        want = f"(V {(2,) + batch}, psi {(4,) + batch})"
        raise ValueError(f"controller must return {want}, real arrays, got {describe(out)}")


def _check_stable(gains: Gains, config: SimConfig) -> None:
    """Refuse concrete gains whose observer error mode the integrator cannot follow."""
    kappa, l = concrete(gains.kappa), concrete(gains.l)
    if kappa is None or l is None:
        return                                  # traced: the rollout flags it instead
    with jax.ensure_compile_time_eval():        # concrete gains inside an outer jit
        ok = np.asarray(integration_stable(Gains(gains.T, kappa, l, gains.D), config))
    if not np.all(ok):
        a = np.max(kappa) / config.eps_o
        raise ValueError(
            f"Gains.kappa={np.asarray(kappa).tolist()}, Gains.l={np.asarray(l).tolist()}: the "
            f"observer's error mode (rate up to kappa/eps_o = {a:.4g} /s) is outside the "
            f"{config.integrator} stability region at dt={config.dt} (RK4 needs dt*rate < "
            f"2.785 on the real axis); lower kappa or l, or dt")


def as_law(controller: Any) -> Any:
    """``controller`` as a pytree control law (``None`` is the TSC, :func:`heli_jax.control`).

    Raises:
      ValueError: if it is not callable.
    """
    if controller is None:
        return jax.tree_util.Partial(control)
    if not callable(controller):
        raise ValueError("controller must be None or a callable "
                         "law(y, x_hat, ref, gains, params, config) -> (V, psi), "
                         f"got {type(controller).__name__}")
    return as_pytree(controller)


def _validated(gains, reference, disturbance, params, config, model_params, batch):
    """The inputs that :func:`simulate` and :func:`simulate_batch` share, validated.

    ``batch`` is ``()`` for one trajectory, ``(B,)`` for a batch of B.
    """
    config = SimConfig() if config is None else config
    if not isinstance(config, SimConfig):
        raise ValueError(f"config must be a SimConfig, got {type(config).__name__}")
    params = PlantParams() if params is None else params
    if not isinstance(params, PlantParams):
        raise ValueError(f"params must be a PlantParams, got {type(params).__name__}")
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a Gains, got {type(gains).__name__}")
    disturbance = zero() if disturbance is None else disturbance
    if not isinstance(disturbance, Disturbance):
        raise ValueError(f"disturbance must be a Disturbance, got {type(disturbance).__name__}")
    params.validate(batch)
    if model_params is not None:
        if not isinstance(model_params, PlantParams):
            raise ValueError(f"model_params must be a PlantParams, "
                             f"got {type(model_params).__name__}")
        try:
            model_params.validate(batch)
        except ValueError as err:
            raise ValueError(f"model_params: {err}") from None
    check_reference(reference)
    reference = as_pytree(reference)
    disturbance.validate(batch)
    if disturbance.kind == "array" and disturbance.values.shape[0] != config.n_steps:
        raise ValueError(f"disturbance array must have n_steps={config.n_steps} rows, "
                         f"got {disturbance.values.shape[0]}")
    return reference, disturbance, params, config


def simulate(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
             disturbance: Disturbance | None = None, params: PlantParams | None = None,
             config: SimConfig | None = None, controller: Any = None,
             model_params: PlantParams | None = None) -> Trajectory:
    """Simulate the TSC + NSO closed loop on the 2-DOF helicopter: one trajectory.

    Args:
      gains: :class:`Gains` (e.g. :func:`paper_gains`).
      reference: a reference from :mod:`heli_jax.references`, or any callable
        ``t -> (r, r_dot, r_ddot)`` returning three (2,) arrays (a plain function
        is static under jit, like a plain control law).
      x0: initial plant state (theta, theta_dot, alpha, alpha_dot), shape (4,).
      x_hat0: initial observer state, shape (4,); zeros by default (Section 4).
      disturbance: a :class:`~heli_jax.disturbances.Disturbance`; none by default.
      params: :class:`PlantParams` of the simulated plant; Table 1 by default.
      config: :class:`SimConfig`; defaults by default.
      controller: the control law, ``None`` for the TSC (:func:`heli_jax.control`);
        any callable ``law(y, x_hat, ref, gains, params, config) -> (V, psi)``
        with ``y`` (2,), ``x_hat`` (4,), ``ref = (r, r_dot, r_ddot)`` each (2,),
        returning voltages (2,) and four diagnostic values (4,) (the baselines
        in :mod:`heli_jax.baselines` are examples). Arrays held by a pytree law
        (``jax.tree_util.Partial``) are traced, so changing them does not recompile.
      model_params: the plant model inside the control law and the observer
        (eqs. 13, 25: f, g and b1), for studies of model mismatch; ``None``
        means the model is exact (``params``).

    Returns:
      A :class:`Trajectory` with ``n = n_steps / save_every + 1`` saved points:
      ``t`` (n,), ``x`` (n, 4), ``V`` (n, 2)..., the online :class:`Metrics`
      and a divergence flag. Under ``jax.vmap`` every leaf gains a leading
      batch axis, as :func:`simulate_batch` returns it.

    Raises:
      ValueError: on invalid concrete inputs, naming the offending field.
    """
    reference, disturbance, params, config = _validated(gains, reference, disturbance, params,
                                                        config, model_params, batch=())
    gains.validate()
    _check_stable(gains, config)
    _check_state("x0", x0)
    x0 = jnp.asarray(x0, jnp.result_type(float))
    x_hat0 = jnp.zeros_like(x0) if x_hat0 is None else x_hat0
    _check_state("x_hat0", x_hat0)
    if isinstance(x_hat0, (list, tuple)):       # the loop's dtype is x0's: no change of values
        x_hat0 = jnp.asarray(x_hat0, x0.dtype)
    law = as_law(controller)
    _check_law(law, gains, params if model_params is None else model_params, config,
               jnp.result_type(x0, x_hat0, float))
    return rollout(gains, reference, x0, x_hat0, disturbance, params, config, law,
                   model_params)


def _check_batch(name: str, value: Any, shapes: list[tuple]) -> tuple:
    """A real array whose shape is one of ``shapes``, checked like :func:`_check_state`."""
    shape = value.shape if isinstance(value, jax.core.Tracer) else numeric(name, value).shape
    if shape not in shapes:
        raise ValueError(f"{name} must have shape {' or '.join(map(str, shapes))}, got {shape}")
    _check_state(name, value, shape)
    return shape


def simulate_batch(gains: Gains, reference: Any, x0: Any, *, x_hat0: Any = None,
                   disturbance: Disturbance | None = None, params: PlantParams | None = None,
                   config: SimConfig | None = None, controller: Any = None,
                   model_params: PlantParams | None = None) -> Trajectory:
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

    Returns:
      A :class:`Trajectory` with leading batch axis: ``t`` (B, n), ``x`` (B, n, 4),
      ``V`` (B, n, 2)..., ``metrics`` fields (B,), ``diverged_at`` (B,).
    """
    shape = x0.shape if isinstance(x0, jax.core.Tracer) else numeric("x0", x0).shape
    if len(shape) != 2 or shape[1] != 4 or shape[0] < 1:
        raise ValueError(f"x0 must have shape (B, 4) with B >= 1, got {shape}")
    n = shape[0]
    reference, disturbance, params, config = _validated(gains, reference, disturbance, params,
                                                        config, model_params, batch=(n,))
    _check_state("x0", x0, shape)
    x0 = jnp.asarray(x0, jnp.result_type(float)) if concrete(x0) is not None else x0
    if x_hat0 is None:
        x_hat0 = jnp.zeros_like(x0)
    else:
        _check_batch("x_hat0", x_hat0, [(4,), (n, 4)])
        x_hat0 = jnp.broadcast_to(x_hat0, jnp.shape(x0))
    gains.validate(batch=n)
    _check_stable(gains, config)
    g = Gains(*(jnp.asarray(v) for v in gains))
    g = Gains(*(v.T if jnp.ndim(v) == 2 else v[:, None] for v in g))  # (k, B) or (k, 1)
    if disturbance.key is not None and key_shape(disturbance.key) == (n,):
        disturbance = BatchedDisturbance(disturbance)
    law = as_law(controller)
    _check_law(law, g, params if model_params is None else model_params, config,
               jnp.result_type(x0, x_hat0, float), batch=(n,))
    tr = rollout(g, reference, x0.T, x_hat0.T, disturbance, params, config, law,
                 model_params)
    lead = lambda a: jnp.moveaxis(a, -1, 0)            # (n, c, B) -> (B, n, c)
    return Trajectory(t=jnp.broadcast_to(tr.t, (n,) + tr.t.shape), x=lead(tr.x),
                      x_hat=lead(tr.x_hat), V=lead(tr.V), ref=lead(tr.ref), psi=lead(tr.psi),
                      d=lead(tr.d), metrics=tr.metrics, diverged_at=tr.diverged_at)
