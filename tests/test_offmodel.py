"""Gains in plants with what eq. (1) leaves out (experiments.rig.offmodel): the plants, the
rotors' start, the summaries."""
from __future__ import annotations

import pytest

import heli_jax as hj
from experiments.rig import offmodel
from tuning import samples


def test_offmodel_plants_and_summaries():
    rig = hj.get_rig("quanser_2dof")
    ps = offmodel.plants(rig, (0.05,))
    assert list(ps) == ["nominal", "lag 0.05 s + Coulomb"]
    lagged = ps["lag 0.05 s + Coulomb"]
    assert lagged.terms == frozenset({"lag", "coulomb"}) and lagged.base == rig.params
    assert (lagged.coeffs.c_p, lagged.coeffs.c_y) == pytest.approx(samples.aero_coulomb(
        rig.params))
    laws = {"paper": (hj.paper_gains(), None)}
    res = offmodel.evaluate(laws, "rig-tracking", rig, n_test=2, t_final=2.5, lags=(0.05,))
    nom, lag = res["nominal"]["paper"], res["lag 0.05 s + Coulomb"]["paper"]
    assert nom["failed"] == lag["failed"] == 0        # the rotors start holding the beam
    assert lag["ise"] != pytest.approx(nom["ise"])    # the lag changes the closed loop
    lines = offmodel.table(res, {"paper": "paper gains"})
    assert len(lines) == 2 + 2 and lines[2].startswith("| nominal | paper gains |")
