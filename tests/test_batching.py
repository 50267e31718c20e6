"""Batching and compile reuse.

* vmap over seeds, initial states, gains and params equals a Python loop;
* heli_jax.sim.rollout's trailing-batch-axis layout equals vmap;
* new values of gains (and keys, x0, params) reuse the compiled rollout.

Float32, a 0.5 s horizon (ten 0.05 s disturbance holds) saved every 50 steps.
"Equal" is up to rounding (per-dtype TOL in conftest): XLA may fuse a batched
loop differently from a single trajectory.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import heli_jax as hj

CONFIG = hj.SimConfig(t_final=0.5, save_every=50)
B = 3


def _inputs():
    keys = jax.random.split(jax.random.key(42), B)
    rng = np.random.default_rng(7)
    x0s = hj.PAPER_X0 + rng.uniform(-0.5, 0.5, size=(B, 4))
    t_scale = np.array([1.0, 0.8, 1.3])
    masses = np.array([1.075, 1.0, 1.2])
    return keys, jnp.asarray(x0s, jnp.float32), t_scale, masses


def _one(key, x0, t_scale, mass):
    gains = hj.paper_gains()
    return hj.simulate(gains._replace(T=gains.T * t_scale), hj.references.sinusoid(), x0,
                       disturbance=hj.disturbances.bounded_random(key, 2.0),
                       params=hj.PlantParams(m=mass), config=CONFIG)


# One compile, shared by the three tests below.
_batched = jax.jit(jax.vmap(_one))


def _assert_close(got, want, tol, name):
    """allclose with atol scaled by the field's magnitude: the voltages (~1000 V) come out
    of a 2x2 solve with det K ~ 8e-6, which amplifies rounding differences."""
    scale = max(1.0, float(np.max(np.abs(want)))) if np.size(want) else 1.0
    np.testing.assert_allclose(got, want, rtol=tol["rtol"], atol=tol["atol"] * scale,
                               err_msg=name)


def _assert_trajectories_close(a, b, tol, what):
    for (path, la), lb in zip(jax.tree_util.tree_flatten_with_path(a)[0],
                              jax.tree_util.tree_leaves(b)):
        name = f"{what}{jax.tree_util.keystr(path)}"
        la, lb = np.asarray(la), np.asarray(lb)
        assert la.shape == lb.shape, name
        if la.dtype.kind == "f":
            _assert_close(la, lb, tol(la.dtype), name)
        else:
            np.testing.assert_array_equal(la, lb, err_msg=name)


def test_vmap_over_keys_x0_gains_params_equals_loop(tol):
    keys, x0s, t_scale, masses = _inputs()
    batched = _batched(keys, x0s, jnp.asarray(t_scale, jnp.float32),
                       jnp.asarray(masses, jnp.float32))
    # The disturbances differ between seeds, so the loop really visits distinct inputs.
    assert not np.allclose(batched.d[0], batched.d[1])
    for i in range(B):
        single = _one(keys[i], x0s[i], float(t_scale[i]), float(masses[i]))
        _assert_trajectories_close(jax.tree_util.tree_map(lambda a: a[i], batched), single, tol,
                                   f"sample {i}")


def test_rollout_trailing_batch_axes_equals_vmap(tol):
    """rollout with x0, T and m batched along a trailing axis == vmap of simulate."""
    _, x0s, t_scale, masses = _inputs()
    key = jax.random.key(3)  # rollout's layout shares one disturbance across the batch
    gains = hj.paper_gains()
    t_b = gains.T[:, None] * jnp.asarray(t_scale, jnp.float32)[None, :]    # (4, B)
    m_b = jnp.asarray(masses, jnp.float32)                                  # (B,)
    trailing = hj.rollout(gains._replace(T=t_b), hj.references.sinusoid(), x0s.T,
                          jnp.zeros((4, B)), hj.disturbances.bounded_random(key, 2.0),
                          hj.PlantParams(m=m_b), CONFIG)
    mapped = _batched(jnp.stack([key] * B), x0s, jnp.asarray(t_scale, jnp.float32), m_b)
    n = CONFIG.n_steps // CONFIG.save_every + 1
    assert trailing.x.shape == (n, 4, B) and mapped.x.shape == (B, n, 4)
    # t is shared by the batch in rollout's layout (shape (n,)), per sample in vmap's.
    np.testing.assert_array_equal(np.asarray(trailing.t), np.asarray(mapped.t[0]))
    for field in ("x", "x_hat", "V", "ref", "psi", "d"):
        got = np.moveaxis(np.asarray(getattr(trailing, field)), -1, 0)
        _assert_close(got, np.asarray(getattr(mapped, field)), tol(np.float32), field)
    for field in hj.Metrics._fields:
        _assert_close(np.asarray(getattr(trailing.metrics, field)),
                      np.asarray(getattr(mapped.metrics, field)), tol(np.float32), field)
    np.testing.assert_array_equal(np.asarray(trailing.diverged_at), np.asarray(mapped.diverged_at))


def test_counter_sees_compiles(count_compiles):
    """Positive control for the recompile test: a fresh jitted function does compile."""
    x = jnp.ones(5)
    with count_compiles() as compiled:
        jax.block_until_ready(jax.jit(lambda x: x * 3.0 + 1.0)(x))
    assert len(compiled) == 1


def test_new_gain_values_do_not_recompile(count_compiles):
    keys, x0s, t_scale, masses = _inputs()
    ref = hj.references.sinusoid()

    def run(gains, key, x0, mass):
        return hj.simulate(gains, ref, x0, disturbance=hj.disturbances.bounded_random(key, 2.0),
                           params=hj.PlantParams(m=mass), config=CONFIG)

    first = run(hj.paper_gains(), keys[0], x0s[0], 1.075)   # compiles (or hits the cache)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    batched = _batched(keys, x0s, f32(t_scale), f32(masses))   # test 1's compile
    # New values of every input, prepared outside the counted block.
    new = hj.make_gains(T=[0.05, 0.1, 0.07, 0.09], kappa=[3.0, 2.5], l=[30.0, 50.0],
                        D=[1.0, 1.5])
    key1, x01 = keys[1], x0s[1]
    keys_r, x0s_r = keys[::-1], x0s[::-1]
    scales, masses = f32([1.1, 0.9, 0.7]), f32([1.0, 1.1, 1.2])
    jax.block_until_ready((first, batched, new, key1, x01, keys_r, x0s_r, scales, masses))
    with count_compiles() as compiled:
        second = run(new, key1, x01, 1.2)
        batched2 = _batched(keys_r, x0s_r, scales, masses)
        jax.block_until_ready((second, batched2))
    assert compiled == [], f"compiled for new values: {compiled}"
    # The new values were really used.
    assert not np.allclose(np.asarray(first.x), np.asarray(second.x))
    assert not np.allclose(np.asarray(batched.x), np.asarray(batched2.x))


def _scaled_sinusoid(amp, t):
    return jax.tree.map(lambda a: amp * a, hj.references.sinusoid()(t))


@jax.enable_x64(True)
def test_rollout_runs_in_the_state_dtype_whatever_the_other_inputs():
    """float32 states with float64 gains, params, disturbance, a float64-closing
    reference and a law that answers in float64 (possible only under x64) run in
    float32 and equal the all-float32 run; gradients come back in the gains' own dtype."""
    wide = jnp.float64
    g64 = jax.tree.map(lambda a: jnp.asarray(a, wide), hj.paper_gains())
    g32 = jax.tree.map(lambda a: a.astype(jnp.float32), g64)
    ref64 = jax.tree_util.Partial(_scaled_sinusoid, jnp.asarray(1.0, wide))
    dist = hj.disturbances.bounded_random(jax.random.key(3), 2.0)
    x0 = jnp.asarray(hj.PAPER_X0, jnp.float32)
    cfg = hj.SimConfig(t_final=0.05, save_every=50)

    def wide_law(*args):
        return jax.tree.map(lambda a: a.astype(wide), hj.control(*args))

    def run(g, ref, law=None):
        return hj.rollout(g, ref, x0, jnp.zeros(4, jnp.float32), dist, hj.PlantParams(), cfg,
                          law)

    mixed = run(g64, ref64, jax.tree_util.Partial(wide_law))
    same = run(g32, hj.references.sinusoid())
    assert mixed.x.dtype == jnp.float32 and mixed.metrics.ise.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(mixed.x), np.asarray(same.x), rtol=1e-6, atol=1e-6)
    # tracing the gradient is where mixed dtypes used to fail (scan carry types)
    grads = jax.eval_shape(jax.grad(lambda g: run(g, ref64).metrics.ise), g64)
    assert all(leaf.dtype == wide for leaf in jax.tree.leaves(grads))


def test_rollout_batch_takes_and_gives_batches_first_and_equals_vmap(tol):
    """rollout_batch: gains (B, k), x0 (B, 4), one disturbance key per sample, in and out
    batch first, the numbers of vmap(simulate) (and of simulate_batch, bit for bit)."""
    keys, x0s, t_scale, masses = _inputs()
    gains = hj.paper_gains()
    t_rows = jnp.asarray(t_scale, jnp.float32)[:, None] * gains.T[None, :]     # (B, 4)
    m_b = jnp.asarray(masses, jnp.float32)
    args = (gains._replace(T=t_rows), hj.references.sinusoid(), x0s)
    dist = hj.disturbances.bounded_random(keys, 2.0)
    got = hj.rollout_batch(*args, jnp.zeros((B, 4), jnp.float32), dist, hj.PlantParams(m=m_b),
                           CONFIG)
    mapped = _batched(keys, x0s, jnp.asarray(t_scale, jnp.float32), m_b)
    _assert_trajectories_close(got, mapped, tol, "rollout_batch")
    checked = hj.simulate_batch(*args, disturbance=dist, params=hj.PlantParams(m=m_b),
                                config=CONFIG)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(checked)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
