"""``heli_jax.sim.trajectory``: which runs a Trajectory calls diverged, unstable, out of range or failed."""
from __future__ import annotations

import jax
import numpy as np

from heli_jax.sim.trajectory import Metrics, Trajectory


def _batch(diverged_at, t_out):
    """Four runs that differ only in ``diverged_at`` and the time spent outside the pitch range."""
    b = len(diverged_at)
    z = np.zeros(b)
    arr = np.zeros((3, 4, b))
    return Trajectory(t=np.zeros(3), x=arr, x_hat=arr, V=arr[:, :2], ref=arr[:, :2],
                      psi=arr, d=arr[:, :2],
                      metrics=Metrics(ise=z, effort=z, obs_err=z, v_peak=z, sat_excess=z,
                                      t_out=np.asarray(t_out, float)),
                      diverged_at=np.asarray(diverged_at, np.int32))


def test_flags_follow_one_policy():
    # a clean run; unstable gains (step 0); non-finite at step 5; left the stops
    traj = _batch([-1, 0, 5, -1], [0.0, 0.0, 0.0, 0.1])
    np.testing.assert_array_equal(traj.diverged, [False, True, True, False])
    np.testing.assert_array_equal(traj.unstable, [False, True, False, False])
    np.testing.assert_array_equal(traj.left_range, [False, False, False, True])
    np.testing.assert_array_equal(traj.failed, [False, True, True, True])


def test_metrics_without_hardware_default_to_zero_and_trajectories_are_pytrees():
    m = Metrics(ise=1.0, effort=2.0, obs_err=3.0, v_peak=4.0, sat_excess=0.0)
    assert m.sat_time == 0.0 and m.t_out == 0.0
    traj = _batch([-1, 3], [0.0, 0.0])
    # a NamedTuple of arrays: tree utilities (and so jit, vmap, grad) see every field
    leaves = jax.tree_util.tree_leaves(traj)
    assert len(leaves) == len(Trajectory._fields) - 1 + len(Metrics._fields)
    doubled = jax.tree_util.tree_map(lambda a: 2 * a, traj)
    assert isinstance(doubled, Trajectory) and isinstance(doubled.metrics, Metrics)
    np.testing.assert_array_equal(doubled.diverged_at, [-2, 6])
