"""The closed loop (plant eq. 4 + TSC eqs. 5-13/32 + NSO eq. 25) in one ``lax.scan``.

:func:`simulate` is the public entry point: it validates its inputs (when they
are concrete) and calls :func:`rollout`, which is jitted with the config static.
Users jit, vmap, grad and jacfwd it from outside.

Layout: states are component-first, ``x`` of shape (4, ...). :func:`simulate`
takes one trajectory (users vmap it); :func:`rollout` also accepts trailing
batch axes (``x0`` of shape (4, B), gains ``T`` of shape (4, B) and so on),
which is the fastest layout on CPU because every operation is then a plain
elementwise loop over the batch.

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
from .disturbances import Disturbance, zero
from .observer import observer_rhs
from .params import Gains, PlantParams, SimConfig, concrete
from .plant import plant_vf

__all__ = ["simulate", "rollout", "Trajectory", "Metrics"]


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
    diverged_at: Any  # () int32: first step whose state is non-finite, -1 if none

    @property
    def diverged(self) -> Any:
        """True where the trajectory produced a non-finite state."""
        return self.diverged_at >= 0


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
        sincos = trig.sincos(x[0])
        if V_hold is None:
            ref = _as_dtype(reference(t), jnp.result_type(t))  # a closure may hold float64
            V_cmd, psi = controller(y, x_hat, ref, gains, model, config,
                                    sincos=sincos if config.angles == "measured" else None)
            r_ang = ref[0]
        else:
            V_cmd, psi, r_ang = V_hold
        V = V_cmd if config.v_max is None else jnp.clip(V_cmd, -config.v_max, config.v_max)
        x_dot = plant_vf(x, V, d, params, sincos=sincos)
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
    controller = jax.tree_util.Partial(control) if controller is None else controller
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

    def step(carry, _):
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
        snap = (t, x, x_hat, V, _bcast(r_ang, x), psi, _bcast(d, x))
        first = jax.tree_util.tree_map(lambda f, s_: jnp.where(k % every == 0, s_, f),
                                       first, snap)
        # The next step's disturbance is looked up here and carried. Looked up at
        # the top of the step, a per-sample (2, B) slice of the knots was fused
        # into every stage's loops, and XLA:CPU ran the Monte Carlo loop (one
        # key per sample) at less than half the speed of a shared disturbance.
        d_next = disturbance.at(knots, hold_steps, k + 1)
        return (k + 1, x_new, xh_new, acc, div_at, first, d_next), None

    def block(carry, _):
        if config.adjoint == "recompute":
            carry = adjoint.scan(lambda c: step(c, None)[0], carry, every)
        else:
            carry, _ = jax.lax.scan(step, carry, None, length=every)
        return carry, carry[-2]

    if config.remat:
        block = jax.checkpoint(block)

    batch = x0.shape[1:]
    zeros = jnp.zeros(batch, dtype)
    acc0 = Metrics(zeros, zeros, zeros, zeros, zeros)
    d0 = disturbance.at(knots, hold_steps, jnp.zeros((), jnp.int32))
    _, Vapp0, psi0, r0 = aux_at(jnp.zeros((), dtype), x0, x_hat0, d0)
    first0 = (jnp.zeros((), dtype), x0, x_hat0, Vapp0 + zeros, _bcast(r0, x0), psi0 + zeros,
              _bcast(d0, x0))
    div0 = jnp.full(batch, -1, jnp.int32)
    carry0 = (jnp.zeros((), jnp.int32), x0, x_hat0, acc0, div0, first0, d0)
    carry, saved = jax.lax.scan(block, carry0, None, length=n // every)
    k_end, x_end, xh_end, acc, div_at, _, d_end = carry

    _, V_end, psi_end, r_end = aux_at(k_end.astype(dtype) * dt, x_end, xh_end, d_end)
    last = (k_end.astype(dtype) * dt, x_end, xh_end, V_end, _bcast(r_end, x_end), psi_end,
            _bcast(d_end, x_end))
    t, x, xh, V, ref, psi, d = jax.tree_util.tree_map(
        lambda s, l: jnp.concatenate([s, l[None]], axis=0), saved, last)
    return Trajectory(t=t, x=x, x_hat=xh, V=V, ref=ref, psi=psi, d=d, metrics=acc,
                      diverged_at=div_at)


def _check_state(name: str, value: Any) -> None:
    arr = concrete(value)
    if arr is None:
        return
    if arr.shape != (4,):
        raise ValueError(f"{name} must have shape (4,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")


def simulate(gains: Gains, reference: Any, x0: Any, *, xhat0: Any = None,
             disturbance: Disturbance | None = None, params: PlantParams | None = None,
             config: SimConfig | None = None, controller: Any = None,
             model_params: PlantParams | None = None) -> Trajectory:
    """Simulate the TSC + NSO closed loop on the 2-DOF helicopter.

    Args:
      gains: :class:`Gains` (e.g. :func:`paper_gains`).
      reference: a reference from :mod:`heli_jax.references` (``t -> (r, r', r'')``).
      x0: initial plant state (theta, theta_dot, alpha, alpha_dot), shape (4,).
      xhat0: initial observer state, shape (4,); zeros by default (Section 4).
      disturbance: a :class:`~heli_jax.disturbances.Disturbance`; none by default.
      params: :class:`PlantParams` of the simulated plant; Table 1 by default.
      config: :class:`SimConfig`; defaults by default.
      controller: the control law, ``None`` for the TSC (:func:`heli_jax.control`).
        Any ``jax.tree_util.Partial`` of a function with the signature
        ``law(y, x_hat, ref, gains, params, config, sincos=None) -> (V, psi)``
        can stand in (the baselines do); arrays bound in the Partial are traced.
      model_params: the plant model inside the control law and the observer
        (eqs. 13, 25: f, g and b1), for studies of model mismatch; ``None``
        means the model is exact (``params``).

    Returns:
      A :class:`Trajectory` with ``n_steps / save_every + 1`` saved points, the
      online :class:`Metrics` and a divergence flag.

    Raises:
      ValueError: on invalid concrete inputs, naming the offending field.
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
    if not callable(reference):
        raise ValueError(f"reference must be callable t -> (r, r_dot, r_ddot), "
                         f"got {type(reference).__name__}")
    gains.validate()
    params.validate()
    if model_params is not None:
        if not isinstance(model_params, PlantParams):
            raise ValueError(f"model_params must be a PlantParams, "
                             f"got {type(model_params).__name__}")
        model_params.validate()
    _check_state("x0", x0)
    x0 = jnp.asarray(x0, jnp.result_type(float))
    xhat0 = jnp.zeros_like(x0) if xhat0 is None else xhat0
    _check_state("xhat0", xhat0)
    if disturbance.kind == "array" and disturbance.values.shape[0] != config.n_steps:
        raise ValueError(f"disturbance array must have n_steps={config.n_steps} rows, "
                         f"got {disturbance.values.shape[0]}")
    if controller is not None and not isinstance(controller, jax.tree_util.Partial):
        raise ValueError("controller must be None or a jax.tree_util.Partial, "
                         f"got {type(controller).__name__}")
    return rollout(gains, reference, x0, xhat0, disturbance, params, config, controller,
                   model_params)
