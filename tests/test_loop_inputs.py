"""``heli_jax.sim.loop_inputs``: simulate checks its inputs at the API boundary, a ValueError naming the field, before tracing.

The factories' own checks are tested with their modules (test_params.py,
test_disturbances.py, test_references.py); here the same bad values reach
:func:`heli_jax.simulate` without the factory, or are simulate's own arguments.
"""
from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from conftest import BAD_GAINS

X0 = jnp.array(hj.PAPER_X0)
REF = hj.references.sinusoid()
SHORT = hj.SimConfig(t_final=0.01)  # 10 steps


def raises(field):
    return pytest.raises(ValueError, match=re.escape(field))


def _raw_gains(**changes):
    """Gains built without the validating factory, so simulate() must catch them."""
    g = hj.paper_gains()
    return g._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in changes.items()})


@pytest.mark.parametrize("field, value", BAD_GAINS)
def test_non_positive_gains(field, value):
    with raises(f"Gains.{field}"):
        hj.simulate(_raw_gains(**{field: value}), REF, X0, config=SHORT)


@pytest.mark.parametrize("field, value", [
    ("T", np.full(3, 0.08)), ("T", np.full((4, 1), 0.08)), ("kappa", np.full(3, 2.0)),
    ("l", np.full(1, 40.0)), ("D", np.full(4, 2.0)),
])
def test_gain_shapes(field, value):
    with raises(f"Gains.{field} must have shape"):
        hj.simulate(_raw_gains(**{field: value}), REF, X0, config=SHORT)


@pytest.mark.parametrize("x0, message", [
    (np.zeros(3), "x0 must have shape (4,)"), (np.zeros((4, 1)), "x0 must have shape (4,)"),
    ([2.0, np.nan, 3.0, 3.0], "x0 must be finite"), ([2.0, 2.0, np.inf, 3.0], "x0 must be finite"),
    ([-np.inf, 2.0, 3.0, 3.0], "x0 must be finite"),
])
def test_bad_x0(x0, message):
    with raises(message):
        hj.simulate(hj.paper_gains(), REF, x0, config=SHORT)


def test_bad_x_hat0():
    with raises("x_hat0 must have shape (4,)"):
        hj.simulate(hj.paper_gains(), REF, X0, x_hat0=np.zeros(2), config=SHORT)
    with raises("x_hat0 must be finite"):
        hj.simulate(hj.paper_gains(), REF, X0, x_hat0=[0.0, np.nan, 0.0, 0.0], config=SHORT)


@pytest.mark.parametrize("rows", [SHORT.n_steps - 1, SHORT.n_steps + 1, 1])
def test_disturbance_array_wrong_length(rows):
    d = hj.disturbances.from_array(np.zeros((rows, 2)))
    with raises(f"disturbance array must have n_steps={SHORT.n_steps} rows, got {rows}"):
        hj.simulate(hj.paper_gains(), REF, X0, disturbance=d, config=SHORT)


@pytest.mark.parametrize("field, value", [
    ("m", -1.0), ("J_p", 0.0), ("J_y", -0.02), ("l_cm", 0.0), ("g", 0.0), ("D_p", -0.1),
    ("K_pp", np.nan),
])
def test_bad_plant_params(field, value):
    with raises(f"PlantParams.{field}"):
        hj.simulate(hj.paper_gains(), REF, X0, params=hj.PlantParams(**{field: value}),
                    config=SHORT)


def test_wrong_argument_types():
    with raises("config must be a SimConfig"):
        hj.simulate(hj.paper_gains(), REF, X0, config={"dt": 1e-3})
    with raises("gains must be a Gains"):
        hj.simulate((0.08, 2.0, 40.0, 2.0), REF, X0, config=SHORT)
    with raises("reference must be callable"):
        hj.simulate(hj.paper_gains(), np.zeros(2), X0, config=SHORT)
