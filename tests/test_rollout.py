"""The public batch convention of heli_jax.sim.rollout: a leading batch axis everywhere.

* ``simulate_batch`` (one batch-last rollout inside) equals ``vmap(simulate)``,
  leaf for leaf, with shared or per-sample gains, parameters and disturbance keys;
* ``vmap(simulate)`` output goes straight into every function of heli_jax.evaluation.metrics,
  and a batch gives what each trajectory gives alone;
* a control law is any callable: a plain function, a ``Partial``, a pytree
  class; arrays it holds are traced (new values, no recompile).

Float32, a 0.3 s horizon saved every 10 steps.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import metrics as hm

from conftest import TOL, _count_compiles

CONFIG = hj.SimConfig(t_final=0.3, save_every=10)
B = 3
REF = hj.references.sinusoid()


def _batch_inputs():
    keys = jax.random.split(jax.random.key(3), B)
    x0 = jnp.asarray(hj.PAPER_X0) + 0.2 * jax.random.normal(jax.random.key(4), (B, 4))
    scale = jnp.array([1.0, 0.7, 1.4])
    gains = hj.paper_gains()
    per_sample = gains._replace(T=gains.T[None, :] * scale[:, None],
                                kappa=jnp.broadcast_to(gains.kappa, (B, 2)),
                                l=jnp.broadcast_to(gains.l, (B, 2)),
                                D=jnp.broadcast_to(gains.D, (B, 2)))
    masses = jnp.array([1.075, 1.0, 1.2])
    return keys, x0, per_sample, masses


@pytest.fixture(scope="module")
def vmapped():
    """``vmap(simulate)`` over per-sample keys, x0, gains and masses (B samples)."""
    keys, x0, gains_b, masses = _batch_inputs()

    def one(g, x, k, m):
        return hj.simulate(g, REF, x, disturbance=hj.disturbances.bounded_random(k, 2.0),
                           params=hj.PlantParams(m=m), config=CONFIG)

    return jax.vmap(one)(gains_b, x0, keys, masses)


def test_simulate_batch_equals_vmap_of_simulate(vmapped):
    keys, x0, gains_b, masses = _batch_inputs()
    dist = hj.disturbances.bounded_random(keys, 2.0)
    got = hj.simulate_batch(gains_b, REF, x0, disturbance=dist,
                            params=hj.PlantParams(m=masses), config=CONFIG)
    want = vmapped
    n = CONFIG.n_steps // CONFIG.save_every + 1
    assert got.x.shape == want.x.shape == (B, n, 4)
    assert got.t.shape == want.t.shape == (B, n)
    assert got.V.shape == (B, n, 2) and got.metrics.ise.shape == (B,)
    tol = TOL[np.dtype("float32")]
    for g_leaf, w_leaf in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g_leaf.shape == w_leaf.shape
        # The voltage goes through W'(psi) ~ |psi|^(-2/17): relative tolerance on its scale.
        scale = float(jnp.max(jnp.abs(w_leaf))) if w_leaf.dtype.kind == "f" else 0.0
        np.testing.assert_allclose(g_leaf, w_leaf, rtol=10 * tol["rtol"],
                                   atol=10 * tol["atol"] * max(scale, 1.0))


def test_simulate_batch_shared_inputs_and_errors():
    _, x0, _, _ = _batch_inputs()
    tr = hj.simulate_batch(hj.paper_gains(), REF, x0, config=CONFIG)
    alone = hj.simulate(hj.paper_gains(), REF, x0[1], config=CONFIG)
    np.testing.assert_allclose(tr.x[1], alone.x, **TOL[np.dtype("float32")])
    with pytest.raises(ValueError, match=r"x0 must have shape \(B, 4\)"):
        hj.simulate_batch(hj.paper_gains(), REF, x0[0], config=CONFIG)
    with pytest.raises(ValueError, match="Gains.T must have shape"):
        hj.simulate_batch(hj.paper_gains()._replace(T=jnp.ones((B + 1, 4))), REF, x0,
                          config=CONFIG)
    with pytest.raises(ValueError, match="PlantParams.m must be a scalar or have shape"):
        hj.simulate_batch(hj.paper_gains(), REF, x0, params=hj.PlantParams(m=jnp.ones(B + 1)),
                          config=CONFIG)
    with pytest.raises(ValueError, match="disturbance key"):
        keys = jax.random.split(jax.random.key(0), B + 1)
        hj.simulate_batch(hj.paper_gains(), REF, x0,
                          disturbance=hj.disturbances.bounded_random(keys), config=CONFIG)


def test_every_metric_takes_vmapped_trajectories(vmapped):
    batch_jax = vmapped
    # The comparisons run on NumPy copies (the NumPy path: no compiles); the
    # JAX path is checked on the batch at the end.
    batch = jax.tree_util.tree_map(np.asarray, batch_jax)
    singles = [jax.tree_util.tree_map(lambda a, i=i: a[i], batch) for i in range(B)]
    e_b = hm.tracking_error(batch)
    assert e_b.shape == batch.ref.shape
    calls = {
        "settling_time": lambda tr: hm.settling_time(tr.t, hm.tracking_error(tr), band=0.05),
        "steady_state_error": lambda tr: hm.steady_state_error(tr.t, hm.tracking_error(tr), 0.1),
        "ise": lambda tr: hm.ise(tr.t, hm.tracking_error(tr)),
        "rms": lambda tr: hm.rms(tr.t, hm.tracking_error(tr), 0.1),
        "peak_abs": lambda tr: hm.peak_abs(tr.t, tr.V),
        "rms_abs": lambda tr: hm.rms_abs(tr.t, tr.V),
        "chattering_index": lambda tr: hm.chattering_index(tr.t, tr.V, 0.1),
        "estimation_error": lambda tr: hm.estimation_error(tr),
        "rms_voltage": lambda tr: hm.rms_voltage(tr.metrics.effort, CONFIG.t_final),
    }
    for name, f in calls.items():
        got = np.asarray(f(batch))
        want = np.stack([np.asarray(f(s)) for s in singles])
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7, err_msg=name)
    got = hm.trajectory_metrics(batch)
    for i, s in enumerate(singles):
        for k, v in hm.trajectory_metrics(s).items():
            np.testing.assert_allclose(got[k][i], v, rtol=1e-6, atol=1e-7, err_msg=k)
    # JAX inputs take the JAX path, with the same convention.
    got_jax = jax.jit(lambda tr: hm.trajectory_metrics(tr)["settling_time"])(batch_jax)
    assert isinstance(got_jax, jax.Array)
    np.testing.assert_allclose(got_jax, got["settling_time"], rtol=1e-6)


def test_rms_voltage_is_the_quadratic_mean_of_the_channels():
    t = np.linspace(0.0, 1.0, 1001)
    V = np.stack([3.0 * np.ones_like(t), 4.0 * np.ones_like(t)], axis=1)    # (n, 2)
    effort = np.sum(V[:-1] ** 2, axis=1).sum() * (t[1] - t[0])             # 25 V^2 s
    np.testing.assert_allclose(hm.rms_voltage(effort, 1.0), np.sqrt(12.5))
    per_channel = hm.rms_abs(t, V)
    np.testing.assert_allclose(np.sqrt(np.mean(per_channel ** 2)), np.sqrt(12.5))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _ScaledTSC:
    """A pytree control law: the TSC with its voltages scaled by an array."""

    scale: jax.Array

    def __call__(self, y, x_hat, ref, gains, params, config):
        V, psi = hj.control(y, x_hat, ref, gains, params, config)
        return self.scale * V, psi


def test_a_controller_is_any_callable():
    x0 = jnp.asarray(hj.PAPER_X0)
    base = hj.simulate(hj.paper_gains(), REF, x0, config=CONFIG)

    def plain(y, x_hat, ref, gains, params, config):
        return hj.control(y, x_hat, ref, gains, params, config)

    for law in (plain, jax.tree_util.Partial(plain)):
        tr = hj.simulate(hj.paper_gains(), REF, x0, config=CONFIG, controller=law)
        np.testing.assert_allclose(tr.x, base.x, **TOL[np.dtype("float32")])
    # A pytree law under an outer jit: its array leaves are traced, so new values
    # do not recompile.
    sim = jax.jit(lambda law: hj.simulate(hj.paper_gains(), REF, x0, config=CONFIG,
                                          controller=law))
    t1 = sim(_ScaledTSC(jnp.asarray(1.0)))
    np.testing.assert_allclose(t1.x, base.x, **TOL[np.dtype("float32")])
    with _count_compiles() as compiled:
        t2 = sim(_ScaledTSC(jnp.asarray(0.5)))
    assert compiled == [], compiled
    assert float(t2.metrics.effort) != float(t1.metrics.effort)
    with pytest.raises(ValueError, match="controller must be None or a callable"):
        hj.simulate(hj.paper_gains(), REF, x0, config=CONFIG, controller=3.0)


def test_observer_error_modes_match_the_linearised_matrix():
    g = hj.make_gains(T=0.08, kappa=(2.0, 7.0), l=(40.0, 3.0))
    lam = np.asarray(hj.laws.observer.error_modes(g, CONFIG))          # (2 roots, 2 channels)
    for ch in range(2):
        a = float(g.kappa[ch]) / CONFIG.eps_o
        A = np.array([[-a, 1.0], [-float(g.l[ch]) * a, 0.0]])   # (e1, e2)' in the linear zone
        np.testing.assert_allclose(np.sort_complex(lam[:, ch]),
                                   np.sort_complex(np.linalg.eigvals(A)), rtol=1e-5)


def test_unstable_gains_are_refused_when_concrete_and_flagged_when_traced():
    x0 = jnp.asarray(hj.PAPER_X0)
    bad = hj.paper_gains()._replace(kappa=jnp.array([30.0, 2.0]))   # dt kappa/eps_o = 3 > 2.785
    with pytest.raises(ValueError, match="outside the rk4 stability region"):
        hj.simulate(bad, REF, x0, config=CONFIG)
    with pytest.raises(ValueError, match="outside the rk4 stability region"):
        hj.simulate_batch(bad, REF, x0[None], config=CONFIG)
    run = jax.jit(lambda k: hj.simulate(hj.paper_gains()._replace(kappa=k), REF, x0,
                                        config=CONFIG))
    tr = run(bad.kappa)
    assert bool(tr.unstable) and bool(tr.diverged) and int(tr.diverged_at) == 0
    tr = run(hj.paper_gains().kappa)
    assert not bool(tr.unstable) and int(tr.diverged_at) == -1
    # Euler's region is smaller: |1 + z| <= 1 needs dt kappa/eps_o <= 2 on the real axis.
    euler = CONFIG.replace(integrator="euler")
    g = hj.paper_gains()._replace(kappa=jnp.array([23.0, 2.0]), l=jnp.array([2.0, 40.0]))
    assert bool(hj.laws.observer.integration_stable(g, CONFIG))
    assert not bool(hj.laws.observer.integration_stable(g, euler))


def test_the_tuners_box_is_inside_the_stability_region():
    box = hj.cost.bounds(CONFIG)
    corners = [hj.make_gains(T=0.08, kappa=k, l=l) for k in box.kappa for l in box.l]
    assert all(bool(hj.laws.observer.integration_stable(g, CONFIG)) for g in corners)
