"""Direct single shooting of a rig's voltage history: the rollout, the cost, L-BFGS on many problems.

The core of :mod:`experiments.rig.energy` (the notation and the cost are in
its docstring). A history is ``K`` knots of ``m`` steps ``dt``, the voltages
``v_max tanh(z)`` held over each knot; :func:`shoot` integrates eq. (1) with
the library's RK4 and accumulates the left Riemann sums of
:class:`heli_jax.Metrics` (``ise``, ``effort``, ``t_out``) and the squared
distance outside the pitch range. :func:`solve` runs optax's L-BFGS on
``P`` problems at once (``jax.vmap``), each with its energy price and budget,
and keeps each one's best feasible iterate. :class:`OpenLoop` replays a
history in :func:`heli_jax.simulate`.
"""
from __future__ import annotations

import math
import sys
from typing import Any, NamedTuple

__all__ = ["Setup", "Outcome", "OpenLoop", "knots", "make_setup", "squash", "unsquash",
           "shoot", "cost", "solve", "CHUNK", "MU", "W_OUT"]

CHUNK = 25           # iterations per compiled call (one progress-bar tick)
MU = 1e-3            # [rad^2 s / (V^2 s)^2] weight of the budget's one-sided quadratic penalty
W_OUT = 1e4          # [1/s] weight of the squared distance outside the pitch range


class Setup(NamedTuple):
    """A shooting problem's data (arrays; the step counts are static, kept apart)."""

    x0: Any          # (4,) initial state [rad, rad/s, rad, rad/s]
    ref: Any         # (K, m, 2) reference angles at each step, knot by knot [rad]
    v_lim: Any       # (2,) per-channel limits [V]
    pitch: Any       # (2,) pitch range (low, high) [rad]
    params: Any      # PlantParams
    dt: Any          # () integration step [s]


class Outcome(NamedTuple):
    """What one voltage history does (per problem)."""

    ise: Any         # int |e|^2 dt [rad^2 s]
    energy: Any      # int V_p^2 + V_y^2 dt [V^2 s]
    t_out: Any       # time outside the pitch range [s]
    outside: Any     # int dist(theta, range)^2 dt [rad^2 s]


class OpenLoop(NamedTuple):
    """A voltage history as a stateful law of the sampled loop (:mod:`heli_jax.sim.rollout`).

    It ignores the readings: at its ``j``-th control instant it commands row
    ``j`` of ``table`` (the last row after the end). Its state is ``j``.
    """

    table: Any       # (n_control, 2) voltages per control instant [V]

    def init(self, y, ref, params, config):
        import jax.numpy as jnp
        return jnp.zeros((), jnp.int32)

    def step(self, state, y, x_hat, ref, gains, params, config):
        import jax.numpy as jnp
        V = self.table[jnp.minimum(state, self.table.shape[0] - 1)]
        return V, jnp.zeros((4,), V.dtype), state + 1


def knots(t_final: float, dt: float, knot: float) -> tuple[int, int]:
    """``(K, m)``: the number of knots and of ``dt`` steps per knot.

    Raises:
      ValueError: if ``knot`` is not a whole number of steps or the horizon of knots.
    """
    m = round(knot / dt)
    if not (knot > 0 and m >= 1 and math.isclose(m * dt, knot, rel_tol=1e-9)):
        raise ValueError(f"--knot must be a positive whole number of dt = {dt:g} s steps, "
                         f"got {knot!r}")
    K = round(t_final / knot)
    if not math.isclose(K * knot, t_final, rel_tol=1e-9):
        raise ValueError(f"--knot must divide the horizon {t_final:g} s, got {knot!r}")
    return K, m


def make_setup(rig: Any, case: str, t_final: float, knot: float, dt: float | None = None,
               dtype: Any = None) -> Setup:
    """The :class:`Setup` of ``case`` on ``rig``: nominal x(0), the reference on the step grid.

    Args:
      rig, case: the rig and the case (:mod:`heli_jax.evaluation.scenarios`).
      t_final: horizon [s].
      knot: knot length [s].
      dt: the integration step [s]; the rig's loop step (``SimConfig().dt``) by
        default. A coarser one (a whole fraction of the knot) serves as a warm start.
      dtype: floating dtype (JAX's default float by default).
    """
    import jax.numpy as jnp
    import heli_jax as hj
    dtype = jnp.result_type(float) if dtype is None else dtype
    dt = hj.SimConfig().dt if dt is None else dt
    K, m = knots(t_final, dt, knot)
    sc = hj.scenarios.get(case)
    t = jnp.arange(K * m, dtype=dtype) * dt
    r = jnp.asarray(sc.reference()(t[:, None])[0], dtype)                # (n, 2)
    return Setup(x0=jnp.asarray(sc.x0, dtype), ref=r.reshape(K, m, 2),
                 v_lim=jnp.asarray(rig.v_max, dtype), pitch=jnp.asarray(rig.pitch_range, dtype),
                 params=hj.PlantParams(*(jnp.asarray(v, dtype) for v in rig.params)),
                 dt=jnp.asarray(dt, dtype))


def squash(z: Any, v_lim: Any) -> Any:
    """Voltages ``v_lim tanh(z)`` (``z`` (..., 2)), strictly inside the limits in exact arithmetic."""
    import jax.numpy as jnp
    return v_lim * jnp.tanh(z)


def unsquash(V: Any, v_lim: Any, margin: float = 1e-3) -> Any:
    """Pre-activations of voltages ``V`` (..., 2), clipped to ``1 - margin`` of the limits."""
    import numpy as np
    u = np.clip(np.asarray(V) / np.asarray(v_lim), -1 + margin, 1 - margin)
    return np.arctanh(u)


def shoot(z: Any, setup: Setup, trajectory: bool = False):
    """Roll the plant out under the piecewise-constant history ``squash(z)``.

    Args:
      z: (K, 2) pre-activations, or (K, 2, P) for ``P`` problems at once
        (trailing batch axis, the layout XLA:CPU runs fastest).
      setup: the :class:`Setup`.
      trajectory: also return the states at every step (forward only); without
        it the time loop is :func:`heli_jax.sim.adjoint.scan`, whose reverse pass
        saves only one carry per knot.

    Returns:
      The :class:`Outcome` (each field () or (P,)); with ``trajectory``,
      ``(Outcome, x (K m + 1, 4, ...), V (K, 2, ...))``.
    """
    import jax
    import jax.numpy as jnp
    from heli_jax.sim import adjoint, integrators
    from heli_jax.model.plant import plant_vf
    v_lim = jnp.reshape(setup.v_lim, (2,) + (1,) * (jnp.ndim(z) - 2))
    V = squash(z, v_lim)
    batch = jnp.shape(z)[2:]
    dt = setup.dt
    K, m = setup.ref.shape[:2]
    ref = jnp.reshape(setup.ref, (K * m, 2))
    low, high = setup.pitch[0], setup.pitch[1]
    zero_d = jnp.zeros((2,) + batch, V.dtype)

    def one(c):
        """One RK4 step of eq. (1) under the knot's voltages, the left Riemann sums at its start."""
        k, x, ise, out, t_out = c
        v, r = V[k // m], ref[k]
        e2 = (x[0] - r[0]) ** 2 + (x[2] - r[1]) ** 2
        dist = jnp.maximum(low - x[0], 0.0) + jnp.maximum(x[0] - high, 0.0)
        flag = ((x[0] < low) | (x[0] > high)).astype(x.dtype)
        x_new, _ = integrators.rk4(lambda t, xx: (plant_vf(xx, v, zero_d, setup.params), None),
                                   dt)(0.0, x)
        return k + 1, x_new, ise + dt * e2, out + dt * dist ** 2, t_out + dt * flag

    zero = jnp.zeros(batch, V.dtype)
    c0 = (jnp.zeros((), jnp.int32),
          jnp.broadcast_to(setup.x0.reshape((4,) + (1,) * len(batch)), (4,) + batch),
          zero, zero, zero)
    if trajectory:
        c, xs = jax.lax.scan(lambda c, _: (one(c), c[1]), c0, None, length=K * m)
    else:
        c = adjoint.scan(one, c0, K * m)
    _, x_end, ise, out, t_out = c
    energy = m * dt * jnp.sum(V ** 2, axis=(0, 1))
    res = Outcome(ise=ise, energy=energy, t_out=t_out, outside=out)
    if trajectory:
        return res, jnp.concatenate([xs, x_end[None]], axis=0), V
    return res


def cost(z: Any, lam: Any, budget: Any, setup: Setup, mu: float = MU,
         w_out: float = W_OUT) -> Any:
    """One problem's cost ``ISE + lam E + mu max(0, E - budget)^2 + w_out outside``."""
    import jax.numpy as jnp
    o = shoot(z, setup)
    return (o.ise + lam * o.energy + mu * jnp.maximum(o.energy - budget, 0.0) ** 2
            + w_out * o.outside)


def _lbfgs_chunk(z, state, lam, aim, setup, n):
    """``n`` L-BFGS iterations of one problem, then the outcome of the last iterate."""
    import jax
    import optax
    opt = optax.lbfgs()
    fn = lambda zz: cost(zz, lam, aim, setup)
    value_and_grad = optax.value_and_grad_from_state(fn)

    def it(c, _):
        z, state = c
        v, g = value_and_grad(z, state=state)
        updates, state = opt.update(g, state, z, value=v, grad=g, value_fn=fn)
        return (optax.apply_updates(z, updates), state), v
    (z, state), _ = jax.lax.scan(it, (z, state), None, length=n)
    return z, state, shoot(z, setup)


def solve(z0: Any, lam: Any, budget: Any, setup: Setup, iterations: int, aim: Any = None,
          chunk: int = CHUNK, progress: bool = True, desc: str = "shooting"):
    """L-BFGS on every problem at once (vmapped); each one's best feasible iterate.

    An iterate is *feasible* when it stays inside the pitch range (``t_out = 0``)
    and within its budget; it is scored by ``ISE + lam E``. The iterates are
    checked at the end of every chunk of ``chunk`` iterations (the line search
    makes the penalised cost monotone, so the last one is the best of it).

    Args:
      z0: (P, K, 2) initial pre-activations.
      lam: (P,) energy prices [rad^2 s / (V^2 s)].
      budget: (P,) energy budgets [V^2 s] (``inf``: none): what a feasible iterate spends
        at most.
      setup: the :class:`Setup`.
      iterations: L-BFGS iterations (rounded up to whole chunks).
      aim: (P,) where the cost's penalty starts [V^2 s], ``budget`` by default; a
        little below it, so that the penalised optimum (above its aim by about
        ``lam* / (2 mu)``) lies within the budget.
      chunk: iterations per compiled call (one tick of the progress bar).
      progress: a progress bar on stderr.
      desc: its label.

    Returns:
      ``(z (P, K, 2), Outcome of each (P,), found (P,) bool)``: the best feasible
      iterate of each problem (its start where none was feasible, ``found`` False).
    """
    import functools
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from tqdm.auto import tqdm
    z = jnp.asarray(z0)
    lam = jnp.asarray(lam, z.dtype)
    budget = jnp.asarray(budget, z.dtype)
    aim = budget if aim is None else jnp.asarray(aim, z.dtype)
    n_chunks = max(1, -(-int(iterations) // chunk))
    step = jax.jit(jax.vmap(functools.partial(_lbfgs_chunk, n=chunk),
                            in_axes=(0, 0, 0, 0, None)))
    state = jax.vmap(optax.lbfgs().init)(z)
    o0 = jax.jit(jax.vmap(shoot, in_axes=(0, None)))(z, setup)

    def feasible(o):
        return np.asarray((o.t_out == 0) & (o.energy <= budget) & jnp.isfinite(o.ise))

    def score(o):
        return np.where(feasible(o), np.asarray(o.ise + lam * o.energy), np.inf)

    best_z, best_o, best_s = np.asarray(z), jax.tree_util.tree_map(np.asarray, o0), score(o0)
    with tqdm(total=n_chunks * chunk, desc=desc, unit="it", disable=not progress,
              file=sys.stderr) as bar:
        for _ in range(n_chunks):
            z, state, o = step(z, state, lam, aim, setup)
            s = score(o)
            better = s < best_s
            best_z = np.where(better[:, None, None], np.asarray(z), best_z)
            best_o = jax.tree_util.tree_map(lambda new, old: np.where(better, new, old),
                                            jax.tree_util.tree_map(np.asarray, o), best_o)
            best_s = np.where(better, s, best_s)
            bar.update(chunk)
    return best_z, Outcome(*best_o), np.isfinite(best_s)
