"""The chattering budget (binds when tight, inactive when loose, an exact 0 when off), its
option, and the box-edge flags of the summary."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.evaluation import cost
from tuning import constraints, optimize, options, problem as tp

T_F, START = 3.0, 1.0


def _metrics(slew_p, slew_y):
    z = jnp.zeros_like(jnp.asarray(slew_p, jnp.float32))
    return hj.Metrics(ise=z + 2.0, effort=z + 100.0, obs_err=z + 1.0, v_peak=z, sat_excess=z,
                      slew_p=jnp.asarray(slew_p, jnp.float32),
                      slew_y=jnp.asarray(slew_y, jnp.float32))


def test_chatter_budget_binds_when_tight_and_is_inactive_when_loose():
    refs = cost.CostRefs(ise=2.0, msv=100.0 / T_F, obs_err=1.0)
    # Mean squared slew S = slew / (T_F - START): (100 V/s)^2 and (200 V/s)^2.
    m = _metrics([2e4], [8e4])
    c = lambda b: float(cost.sample_cost(m, refs, cost.CostWeights(chatter_budget=b), T_F,
                                         metric_start=START)[0])
    base = c((np.inf, np.inf))
    assert base == pytest.approx(1.1)                           # 1 + rho: the budget adds 0
    assert c((150.0, 250.0)) == base                            # loose on both: inactive
    assert c((100.0, 200.0)) == base                            # at the budget: still 0
    # Tight on pitch only: W (S / b^2 - 1)^2 with S / b^2 = 100^2 / 80^2.
    assert c((80.0, 250.0)) - base == pytest.approx(cost.W_CHATTER * (1e4 / 6400 - 1) ** 2,
                                                    rel=1e-5)
    # Its gradient: zero below the budget, positive above, continuous at it.
    g = jax.grad(lambda s, b: cost.sample_cost(
        _metrics(s, 8e4), refs, cost.CostWeights(chatter_budget=b), T_F, metric_start=START))
    assert float(g(jnp.float32(2e4), jnp.array([150.0, 250.0]))) == 0.0
    assert float(g(jnp.float32(2e4), jnp.array([100.0, 250.0]))) == 0.0
    assert float(g(jnp.float32(2e4), jnp.array([80.0, 250.0]))) > 0.0
    ex = cost.chatter_excess(m, cost.CostWeights(chatter_budget=(80.0, 250.0)), T_F - START)
    np.testing.assert_allclose(np.asarray(ex)[:, 0], [1e4 / 6400 - 1, 0.0], rtol=1e-6)


def test_chatter_budget_option():
    o = options.TuneOptions.create(rig="quanser_2dof")
    assert o.chatter_budget is None and o.chatter_setting is None
    assert options.TuneOptions.create(rig="quanser_2dof", chatter_budget="300").chatter_setting \
        == (300.0, 300.0)
    assert options.TuneOptions.create(rig="quanser_2dof",
                                      chatter_budget="300,450").chatter_setting == (300.0, 450.0)
    for off in ("off", "none", "OFF"):
        assert options.TuneOptions.create(rig="quanser_2dof",
                                          chatter_budget=off).chatter_setting == "off"
    assert options.TuneOptions.create(rig="quanser_2dof",
                                      chatter_budget="0.5x").chatter_setting == 0.5
    for bad in ("0x", "-1x", "nanx", "x", "ax"):
        with pytest.raises(options.UsageError, match="Kx needs a number K > 0"):
            options.TuneOptions.create(rig="quanser_2dof", chatter_budget=bad)
    for bad in ("-1", "0", "nan", "inf", "abc", "1,2,3", ""):
        with pytest.raises(options.UsageError, match="--chatter-budget must be a number > 0"):
            options.TuneOptions.create(rig="quanser_2dof", chatter_budget=bad)
    with pytest.raises(options.UsageError, match="needs a sampled-data loop"):
        options.TuneOptions.create(chatter_budget="100")
    assert options.TuneOptions.create(chatter_budget="off").chatter_setting == "off"
    assert "chatter_budget" in options.RESUME_KEYS
    # The budget is an array of the weights: a new value is no new program.
    w = [tp.cost_weights(o, jnp.float32, b) for b in (None, (10.0, 20.0))]
    assert [jax.tree_util.tree_structure(x) for x in w] == [jax.tree_util.tree_structure(w[0])] * 2
    assert all(x.chatter_budget.shape == (2,) and x.chatter_budget.dtype == jnp.float32
               for x in w)


def test_bad_chatter_budget_exits_2_with_one_line(capsys):
    assert optimize.main(["--rig", "quanser_2dof", "--chatter-budget", "-3",
                          "--out", "/tmp/heli-jax-never-written"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--chatter-budget must be a number > 0" in err


def test_box_edges_flag_gains_at_a_bound():
    p = tp.Problem()
    box = p.box
    g = hj.paper_gains()
    assert constraints.box_edges(g._replace(l=np.array([100.0, 100.0]),
                                            kappa=np.array([10.0, 10.0])), p) == []
    at = g._replace(l=np.array([100.0, box.l[1] * (1 - 1e-4)]),
                    kappa=np.array([box.kappa[0], 10.0]),
                    D=np.array([box.D[1], box.D[1]]))            # D is not tuned: no flag
    edges = constraints.box_edges(at, p)
    assert [(e["gain"], e["bound"]) for e in edges] == [("kappa_1", "lower"), ("l_2", "upper")]
    assert edges[1]["limit"] == box.l[1]
    assert constraints.edges_phrase(edges) == ("kappa_1 = 0.5 (lower bound), "
                                               "l_2 = 499.9 (upper bound)")
    assert constraints.edges_phrase([]) == "none"
    # Tuned D: flagged too.
    assert ("D_1", "upper") in [(e["gain"], e["bound"])
                                for e in constraints.box_edges(at, tp.Problem(tune_D=True))]


def test_relative_chatter_budget_is_k_times_the_paper_level(monkeypatch):
    """``Kx``: K times the paper gains' training slew, for training and for each set."""
    from types import SimpleNamespace
    monkeypatch.setattr(constraints, "train_slew", lambda ctx, theta, opt_state: [200.0, 350.0])
    ctx = SimpleNamespace(problem=tp.Problem(case="rig-tracking", rig=hj.get_rig("quanser_2dof")),
                          theta0=None)
    b = constraints.chatter_budget(0.5, ctx, SimpleNamespace(opt_state=None))
    assert b["budget"] == [100.0, 175.0] and b["paper_train"] == [200.0, 350.0]
    assert b["scale"] == 0.5 and b["source"].startswith("0.5x the paper gains' level")
    default = constraints.chatter_budget(None, ctx, SimpleNamespace(opt_state=None))
    assert default["scale"] == 1.0 and default["budget"] == [200.0, 350.0]
    fixed = constraints.chatter_budget((300.0, 400.0), ctx, SimpleNamespace(opt_state=None))
    assert "scale" not in fixed and fixed["budget"] == [300.0, 400.0]
