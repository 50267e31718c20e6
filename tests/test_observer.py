"""heli_jax.laws.observer: eq. (25) as a copy of the plant plus its correction, and its linear error dynamics.

The observer's model part is ``plant_vf`` at the estimate with d = 0 (tested
against an independent transcription of eq. (1) in test_plant.py), so the
correction term is what is left: ``kappa sat(e/eps_o)`` in the angle rows and
``l kappa sat(e/eps_o)`` in the rate rows.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

CONFIG = hj.SimConfig()
GAINS = hj.make_gains(T=0.08, kappa=[2.0, 3.0], l=[40.0, 25.0])


def _rhs(x_hat, y, V):
    with jax.enable_x64(True):
        return np.asarray(hj.observer_rhs(jnp.asarray(x_hat, jnp.float64), jnp.asarray(y),
                                          jnp.asarray(V), GAINS, hj.PlantParams(), CONFIG))


def _model(x_hat, V):
    with jax.enable_x64(True):
        return np.asarray(hj.plant_vf(jnp.asarray(x_hat, jnp.float64), jnp.asarray(V),
                                      jnp.zeros(2), hj.PlantParams()))


@pytest.mark.parametrize("e", [(0.0, 0.0), (0.004, -0.002), (0.5, -3.0), (-0.01, 0.01)])
def test_observer_is_the_plant_model_plus_the_correction(e):
    x_hat = np.array([0.7, -1.2, 2.1, 0.4])
    V = np.array([35.0, -12.0])
    y = x_hat[[0, 2]] + np.asarray(e)
    k, l = np.array([2.0, 3.0]), np.array([40.0, 25.0])
    s = k * np.clip(np.asarray(e) / CONFIG.eps_o, -1, 1)
    want = _model(x_hat, V) + np.array([s[0], l[0] * s[0], s[1], l[1] * s[1]])
    np.testing.assert_allclose(_rhs(x_hat, y, V), want, rtol=1e-13, atol=1e-13)


def test_exact_estimate_is_a_copy_of_the_undisturbed_plant():
    """x_hat = x and d = 0: the observer moves exactly as the plant does."""
    x = np.array([2.0, 2.0, 3.0, 3.0])
    V = np.array([120.0, 40.0])
    np.testing.assert_array_equal(_rhs(x, x[[0, 2]], V), _model(x, V))


def test_linear_error_dynamics_at_rest():
    """Inside the linear zone the error of a constant d settles at e_angle = d eps_o/(l kappa)."""
    d, k, l, eps = 0.8, 2.0, 40.0, CONFIG.eps_o
    # With e1 = d eps/(l k) and e2 = d/l the error rates e' = x' - x_hat' vanish.
    e1, e2 = d * eps / (l * k), d / l
    x = np.array([1.0, 0.3, 2.0, -0.2])
    V = np.array([50.0, 10.0])
    x_hat = x - np.array([e1, e2, 0.0, 0.0])
    with jax.enable_x64(True):
        x_dot = np.asarray(hj.plant_vf(jnp.asarray(x), jnp.asarray(V), jnp.array([d, 0.0]),
                                       hj.PlantParams()))
    e_dot = x_dot - _rhs(x_hat, x[[0, 2]], V)
    # e1' = e2 - kappa e1/eps_o = 0, and in e2' the disturbance cancels the correction
    # l kappa e1/eps_o: what remains is the model's own difference at x and x_hat.
    assert abs(e_dot[0]) < 1e-12
    model_gap = (_model(x, V) - _model(x_hat, V))[1]
    assert abs(e_dot[1] - model_gap) < 1e-12 and abs(model_gap) < 0.1 * d
    np.testing.assert_allclose(e_dot[2:], (_model(x, V) - _model(x_hat, V))[2:], atol=1e-12)


def test_trailing_batch_axes():
    rng = np.random.default_rng(1)
    xh = rng.uniform(-2, 2, size=(4, 5))
    y = xh[[0, 2]] + rng.uniform(-0.03, 0.03, size=(2, 5))
    V = rng.uniform(-50, 50, size=(2, 5))
    batched = _rhs(xh, y, V)
    for b in range(5):
        np.testing.assert_allclose(batched[:, b], _rhs(xh[:, b], y[:, b], V[:, b]),
                                   rtol=1e-14, atol=1e-14)
