"""heli_jax.laws.baselines: the Riccati solver against SciPy, the trim, validation, and the law switch."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.laws import baselines


def test_care_matches_scipy_and_stabilises():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    A, B, V = baselines.linearize(hj.PlantParams(), theta=1.0)
    Q, R = baselines.BRYSON_Q, baselines.BRYSON_R
    P = baselines.care(A, B, Q, R)
    np.testing.assert_allclose(P, scipy_linalg.solve_continuous_are(A, B, Q, R), rtol=1e-8,
                               atol=1e-10)
    K = baselines.lqr_gain(theta=1.0)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
    # A random stabilisable problem too.
    rng = np.random.default_rng(0)
    A2, B2 = rng.normal(size=(5, 5)), rng.normal(size=(5, 2))
    np.testing.assert_allclose(baselines.care(A2, B2, np.eye(5), np.eye(2)),
                               scipy_linalg.solve_continuous_are(A2, B2, np.eye(5), np.eye(2)),
                               rtol=1e-7, atol=1e-9)


def test_linearize_trim_holds_the_beam():
    p = hj.PlantParams()
    A, B, V = baselines.linearize(p, theta=1.0, alpha=2.0)
    x = jnp.array([1.0, 0.0, 2.0, 0.0])
    np.testing.assert_allclose(hj.plant_vf(x, jnp.asarray(V, jnp.float32), jnp.zeros(2), p),
                               0.0, atol=1e-5)
    a1 = p.J_p + p.m * p.l_cm ** 2
    np.testing.assert_allclose(B[1], [p.K_pp / a1, p.K_py / a1], rtol=1e-6)
    assert A[1, 0] == pytest.approx(p.m * p.g * p.l_cm * np.sin(1.0) / a1, rel=1e-5)


def test_baseline_validation():
    with pytest.raises(ValueError, match="SMC lam must be > 0"):
        baselines.sliding_mode(lam=0.0)
    with pytest.raises(ValueError, match="SMC K must be finite"):
        baselines.sliding_mode(K=-1.0)
    with pytest.raises(ValueError, match="LQR Q must be"):
        baselines.lqr_gain(Q=np.eye(3))
    with pytest.raises(ValueError, match="no stabilising solution"):
        baselines.care(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.eye(1))


def _law_inputs(batch=()):
    y = jnp.broadcast_to(jnp.array([1.3, 2.4]).reshape((2,) + (1,) * len(batch)), (2,) + batch)
    x_hat = jnp.broadcast_to(jnp.array([1.3, 0.2, 2.4, -0.1]).reshape((4,) + (1,) * len(batch)),
                             (4,) + batch)
    ref = hj.references.sinusoid()(0.7)
    return y, x_hat, ref, hj.paper_gains(), hj.PlantParams(), hj.SimConfig()


def _laws(theta_lin=0.0):
    """The TSC, conventional synergetic control, SMC and LQR, as the paper experiment runs them."""
    return (jax.tree_util.Partial(hj.control), jax.tree_util.Partial(hj.synergetic_control),
            baselines.sliding_mode(), baselines.lqr(hj.PlantParams(), theta=theta_lin))


def test_switch_selects_the_law():
    laws = _laws()
    args = _law_inputs()
    for i, law in enumerate(laws):
        want = law(*args)
        got = baselines.switch(jnp.int32(i), laws)(*args)
        for w, g in zip(want, got):
            np.testing.assert_allclose(g, w, rtol=1e-6)


def test_baselines_broadcast_batch_last():
    for law in _laws(theta_lin=1.0)[2:]:
        V1, psi1 = law(*_law_inputs())
        Vb, psib = law(*_law_inputs((3,)))
        assert Vb.shape == (2, 3) and psib.shape == (4, 3)
        np.testing.assert_allclose(Vb[:, 1], V1, rtol=1e-6)
