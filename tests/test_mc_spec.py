"""heli_jax.studies.mc_spec: what a Monte Carlo study samples, drawn per index, validated per field."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.studies import monte_carlo as mc

SPEC = mc.MCSpec(n=40, seed=3, param_uncertainty=20.0, success_by=1.1)
CONFIG = hj.SimConfig(t_final=1.2, integrator="euler")


def test_samples_are_a_function_of_the_index_only():
    draw = jax.jit(mc.sample, static_argnums=0)
    big = draw(SPEC, jnp.arange(256))
    d, x0, params = mc.sample_one(SPEC, 7)
    np.testing.assert_array_equal(np.asarray(x0), np.asarray(big.x0[:, 7]))
    for f in hj.PlantParams._fields:
        np.testing.assert_array_equal(np.asarray(getattr(params, f)), np.asarray(
            jnp.broadcast_to(getattr(big.params, f), (256,))[7]))
    # the disturbance knots of the first 0.2 s (a function of the key alone)
    table = jax.jit(lambda dd: dd.table(200, CONFIG.dt)[0])
    assert d.hold == big.disturbance.base.hold == SPEC.disturbance_hold
    np.testing.assert_array_equal(np.asarray(table(big.disturbance)[..., 7]),
                                  np.asarray(table(d)))
    # Ranges: x(0) in the box, parameters within +-20 %, g untouched, samples differ.
    lo, hi = np.asarray(SPEC.ic_low)[:, None], np.asarray(SPEC.ic_high)[:, None]
    assert np.all((np.asarray(big.x0) >= lo) & (np.asarray(big.x0) <= hi))
    for f in mc.PERTURBED_FIELDS:
        rel = np.asarray(getattr(big.params, f)) / getattr(hj.PlantParams(), f) - 1.0
        assert np.all(np.abs(rel) <= 0.2 + 1e-6) and rel.std() > 0.1, f
    assert float(big.params.g) == np.float32(hj.PlantParams().g)


def test_spec_defaults_come_from_the_scenario():
    for case in hj.scenarios.CASES:
        sc, spec = hj.scenarios.get(case), mc.MCSpec(case=case)
        assert spec.ic_low == sc.ic_low and spec.ic_high == sc.ic_high
        assert (spec.disturbance_bound, spec.disturbance_hold) == (sc.dist_bound, sc.dist_hold)


def test_spec_validation_names_the_field():
    with pytest.raises(ValueError, match="MCSpec.case"):
        mc.MCSpec(case="hover")
    with pytest.raises(ValueError, match="MCSpec.ic_low must have 4 entries"):
        mc.MCSpec(ic_low=(0.0, 0.0))
    with pytest.raises(ValueError, match="chunk must be an integer >= 1"):
        mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=0)
