"""heli_jax.studies.dispatch: device order, per-device slices, distributed settings (no closed loop)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from heli_jax.studies import dispatch


def test_mesh_and_device_order_cover_every_device_once():
    mesh = dispatch.make_mesh()
    order = dispatch.device_order(mesh)
    assert sorted(d.id for d in order) == sorted(d.id for d in jax.devices())
    assert [d.process_index for d in order] == sorted(d.process_index for d in order)


def test_run_slices_hands_each_device_its_contiguous_indices_and_mask():
    devices = dispatch.device_order(dispatch.make_mesh())
    per = 8
    fn = jax.jit(lambda scale, index, mask: (scale * index.astype(jnp.float32), mask))
    outs = dispatch.run_slices(fn, devices, start=16, per=per, end=16 + per * len(devices) - 3,
                               args=(jnp.float32(2.0),))
    got = np.concatenate([np.asarray(o[0]) for o in outs])
    mask = np.concatenate([np.asarray(o[1]) for o in outs])
    want = np.arange(16, 16 + per * len(devices))
    np.testing.assert_array_equal(got, 2.0 * want)
    np.testing.assert_array_equal(mask, want < 16 + per * len(devices) - 3)


def test_gather_and_sum_are_identities_in_one_process():
    a = np.arange(5.0)
    np.testing.assert_array_equal(dispatch.gather(a), a)
    np.testing.assert_array_equal(dispatch.sum_over_processes(a), a)


@pytest.mark.parametrize("kwargs, match", [
    (dict(coordinator="localhost:1234", num_processes=2, process_id=None), "together"),
    (dict(coordinator="localhost", num_processes=2, process_id=0), "HOST:PORT"),
    (dict(coordinator="localhost:70000", num_processes=2, process_id=0), "HOST:PORT"),
    (dict(coordinator="h:1", num_processes=0, process_id=0), "num_processes"),
    (dict(coordinator="h:1", num_processes=2, process_id=2), r"process_id must be .* \[0, 2\)"),
    (dict(coordinator="h:1", num_processes=2, process_id=True), "process_id"),
    (dict(coordinator=None, num_processes=None, process_id=None, timeout_s=0.0), "timeout"),
])
def test_distributed_settings_are_checked_before_anything_starts(kwargs, match):
    with pytest.raises(ValueError, match=match):
        dispatch.check_distributed(**kwargs)
    dispatch.check_distributed("h:1", 2, 1)            # a good set passes
    dispatch.check_distributed(None, None, None)        # and so does "detect the cluster"
