"""The Aero's tuner (experiments.rig.aero_lag_tune): its chattering budget is the cost
module's hinge, per plant, and its gains file is what the Monte Carlo and the comparison
read as the Aero's one tuned set."""
from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.rig import aero, aero_lag, aero_lag_tune


@pytest.mark.slow
def test_a_budget_below_the_start_gains_slew_prices_it(tmp_path):
    out = tmp_path / "g.json"
    args = ["--batch", "2", "--steps", "1", "--t-final", "1.0", "--metric-start", "0.5",
            "--no-progress", "--out", str(out)]
    assert aero_lag_tune.main(args + ["--chatter-budget", "1,2"]) == 0
    tight = json.loads(out.read_text())
    assert tight["chatter_budget"] == [1.0, 2.0] and tight["compensation"] is None
    assert aero_lag_tune.main(args) == 0
    free = json.loads(out.read_text())
    assert free["chatter_budget"] is None
    # The hand gains move their voltages by hundreds of V/s: a budget of 1-2 V/s adds
    # W_CHATTER (S / B^2 - 1)^2 ~ 1e8 per plant to the start's loss, O(1) without it.
    assert abs(free["history"][0]["loss"]) < 1.0
    assert tight["history"][0]["loss"] > 1e6
    assert np.isclose(tight["history"][0]["slew_median"], free["history"][0]["slew_median"])
    for bad in ("0", "-1", "a", "1,2,3"):
        with pytest.raises(SystemExit):
            aero_lag_tune.main(["--chatter-budget", bad])


def test_the_one_tuned_set_is_read_by_both_experiments():
    # aero_lag_tune writes aero_lag.TUNED by default; the comparison reads the same file
    # in its --tuned-dir (the rig's results folder by default).
    assert aero_lag_tune.TUNED is aero_lag.TUNED
    assert aero_lag.TUNED == "results/rig/quanser_aero/" + aero.TUNED
    assert aero_lag._label(aero_lag.TUNED) == "tuned"
    assert aero_lag._label("x/front/budget_400.json") == "budget_400"
    assert aero_lag._label("results/rig/quanser_aero/aero-step/gains.json") == "aero-step"
    from heli_jax.evaluation import scenarios
    assert tuple(aero_lag.GAIN_SETS["aero-step hand"].values()) == scenarios.AERO_HAND_GAINS
