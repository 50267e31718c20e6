"""The Monte Carlo engine on a rig: the rig's nominal plant, the sampled loop, a stateful
law, the first-reading observer start, and pitch-range exits counted as failures."""
from __future__ import annotations

import jax
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.studies import monte_carlo as mc
from heli_jax.studies.dispatch import make_mesh

RIG = hj.get_rig("quanser_2dof")
# a lower stop inside the start box, so that some samples start out of range
CONFIG = RIG.config(hj.SimConfig(t_final=0.2)).replace(pitch_range=(-0.65, 0.7))
SPEC = mc.MCSpec(n=32, seed=1, case="rig-tracking", plant=tuple(RIG.params), band=0.5)


def test_rig_study_matches_replay_and_counts_range_exits():
    one = make_mesh(jax.devices()[:1])
    law = hj.lqr_i.lqr_i(RIG.params)
    study = mc.evaluate(hj.paper_gains(), SPEC, CONFIG, chunk=32, mesh=one, controller=law)
    # the replay of one sample (simulate, observer from the first encoder reading,
    # the rig's plant as the nominal model) gives the study's numbers
    tr = mc.replay(hj.paper_gains(), SPEC, 3, CONFIG, controller=law)
    np.testing.assert_allclose(float(tr.metrics.ise), study.stats.ise[3], rtol=1e-4)
    sc = hj.scenarios.get("rig-tracking")
    np.testing.assert_array_equal(np.asarray(tr.x_hat[0]),
                                  np.asarray(sc.observer_start(tr.x[0], CONFIG)))
    assert not study.stats.diverged.any()
    # samples that start below the stop left the range: failures, never successes
    starts = np.array([float(mc.sample_one(SPEC, i)[1][0]) for i in range(SPEC.n)])
    np.testing.assert_array_equal(study.stats.left_range[starts < -0.65], True)
    assert 0 < study.stats.left_range.sum() < SPEC.n
    assert not study.stats.success[study.stats.left_range].any()


def test_spec_plant_is_validated():
    with pytest.raises(ValueError, match="MCSpec.plant"):
        mc.MCSpec(plant=(1.0, 2.0))
    with pytest.raises(ValueError, match="J_p"):
        mc.MCSpec(plant=(-1.0,) + tuple(RIG.params)[1:])
    assert mc.MCSpec(plant=tuple(RIG.params)).plant == tuple(float(v) for v in RIG.params)
