"""Robust training, a first step: each sample's own plant (--param-spread), drawn per key, the
model nominal, and still one compile per tuner step."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from heli_jax.studies import mc_spec
from tuning import options, problem as tp


def test_plants_are_drawn_per_key_and_spread():
    p = tp.Problem(param_spread=0.1)
    a, b = tp.sample_batch(jax.random.key(0), 16, p), tp.sample_batch(jax.random.key(1), 16, p)
    nominal = hj.PlantParams()
    for f in mc_spec.PERTURBED_FIELDS:
        va, vb = np.asarray(getattr(a.params, f)), np.asarray(getattr(b.params, f))
        ratio = va / getattr(nominal, f)
        assert va.shape == (16,) and np.all(np.abs(ratio - 1) <= 0.1 + 1e-6), f
        assert len(np.unique(va)) == 16 and not np.allclose(va, vb), f     # per sample, per key
    assert float(a.params.g) == pytest.approx(nominal.g)
    # The same initial states and disturbances as without a spread; sample j is the same
    # in a batch of any size.
    nom = tp.sample_batch(jax.random.key(0), 16, tp.Problem())
    assert nom.params is None
    np.testing.assert_array_equal(np.asarray(a.x0), np.asarray(nom.x0))
    small = tp.sample_batch(jax.random.key(0), 4, p)
    np.testing.assert_array_equal(np.asarray(small.params.J_p), np.asarray(a.params.J_p)[:4])
    # The law and the observer keep the nominal model; without a spread, the nominal plant.
    plant, model = tp.plants(a, p)
    assert plant is a.params and model == p.params
    assert tp.plants(nom, tp.Problem()) == (hj.PlantParams(), None)


def test_param_spread_option():
    o = options.TuneOptions.create(param_spread=0.1)
    assert tp.Problem.from_options(o).param_spread == 0.1
    assert tp.Problem.from_options(options.TuneOptions.create()).param_spread == 0.0
    assert "param_spread" in options.RESUME_KEYS
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(options.UsageError, match="--param-spread must lie in"):
            options.TuneOptions.create(param_spread=bad)


@pytest.mark.slow
def test_robust_step_compiles_once_and_sees_other_plants():
    p, p0 = tp.Problem(horizon=0.3, eval_horizon=0.5, param_spread=0.2), \
        tp.Problem(horizon=0.3, eval_horizon=0.5)
    theta = cost.to_log(hj.paper_gains(), p.box)
    f = lambda v: jnp.asarray(v, jnp.float32)
    refs = cost.CostRefs(f(1.0), f(100.0), f(1.0))
    w = cost.CostWeights(f(0.1), f(1.0), f(0.0), f(np.inf), f([np.inf, np.inf]))
    step, step0 = tp.make_train_step(p, 4), tp.make_train_step(p0, 4)
    state = tp.init_opt_state(theta, 0.05)
    costs = [float(step(theta, state, jax.random.key(i), refs, w)[2].cost) for i in range(3)]
    assert step._cache_size() == 1 and len(set(costs)) == 3
    c0 = float(step0(theta, state, jax.random.key(0), refs, w)[2].cost)
    assert np.isfinite(c0) and c0 != costs[0]          # the same samples on other plants
