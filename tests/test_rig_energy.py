"""The open-loop optimum under an energy budget (experiments.rig.energy, rig_shooting): rollout, squash, front, CLI."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from experiments.rig import energy as re_
from experiments.rig import shooting as rs

T_FINAL, KNOT = 0.5, 0.05     # a short horizon and coarse knots: 10 knots of 50 steps
CASE = "rig-tracking"


@pytest.fixture(scope="module")
def rig():
    return hj.get_rig("quanser_2dof")


@pytest.fixture(scope="module")
def setup(rig):
    return rs.make_setup(rig, CASE, T_FINAL, KNOT)


@pytest.fixture(scope="module")
def history(setup):
    """Pre-activations (K, 2) of a history that climbs off the stop and moves the yaw."""
    K = setup.ref.shape[0]
    t = np.arange(K) * KNOT
    return jnp.asarray(np.stack([1.2 - 0.8 * t, 0.6 * np.cos(6 * t)], axis=-1), setup.x0.dtype)


@pytest.fixture(scope="module")
def shot(setup, history):
    return jax.jit(lambda z: rs.shoot(z, setup, trajectory=True))(history)


def test_shooting_reproduces_simulate(rig, setup, history, shot):
    """The shooting rollout against the library's sampled loop, the history replayed as a law."""
    config = re_.loop_config(rig, T_FINAL)
    out, x, V = shot
    tr = re_.replay(np.asarray(V), rig, CASE, config)
    tol = dict(rtol=1e-5, atol=1e-6) if x.dtype == jnp.float32 else dict(rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(x, tr.x, **tol)
    np.testing.assert_allclose(out.ise, tr.metrics.ise, **tol)
    np.testing.assert_allclose(out.energy, tr.metrics.effort, **tol)
    assert float(out.t_out) == float(tr.metrics.t_out) == 0.0
    # the delivered voltages are the history's, knot by knot (no clip acts)
    np.testing.assert_allclose(tr.V[:-1], np.repeat(np.asarray(V), round(KNOT / config.dt),
                                                    axis=0), **tol)
    # the optimiser's path (no trajectory, the recomputing reverse loop) gives the same numbers
    fast = jax.jit(rs.shoot)(history, setup)
    for a, b in zip(fast, out):
        np.testing.assert_allclose(a, b, **tol)


def test_squash_never_exceeds_the_limits(setup):
    z = jnp.asarray(np.concatenate([np.linspace(-1e4, 1e4, 201)[:, None].repeat(2, 1),
                                    [[np.inf, -np.inf]]]), setup.x0.dtype)
    V = np.asarray(rs.squash(z, setup.v_lim))
    assert np.all(np.abs(V) <= np.asarray(setup.v_lim))
    assert np.all(np.isfinite(V))
    # unsquash inverts it inside the limits (the closed loops' histories start from it)
    V0 = np.array([[23.0, -14.0], [0.0, 3.0], [24.0, -15.0]])
    back = np.asarray(rs.squash(jnp.asarray(rs.unsquash(V0, setup.v_lim)), setup.v_lim))
    np.testing.assert_allclose(back[:2], V0[:2], rtol=1e-5)
    assert np.all(np.abs(back[2]) < np.asarray(setup.v_lim))


def test_reported_numbers_are_the_trajectorys(setup, shot):
    """ISE, energy and time outside recomputed from the returned trajectory."""
    out, x, V = shot
    dt = float(setup.dt)
    x = np.asarray(x, float)[:-1]                      # left Riemann sums: every step's start
    r = np.asarray(setup.ref, float).reshape(-1, 2)
    ise = dt * np.sum((x[:, 0] - r[:, 0]) ** 2 + (x[:, 2] - r[:, 1]) ** 2)
    V_steps = np.repeat(np.asarray(V, float), setup.ref.shape[1], axis=0)
    energy = dt * np.sum(V_steps ** 2)
    low, high = np.asarray(setup.pitch, float)
    t_out = dt * np.sum((x[:, 0] < low) | (x[:, 0] > high))
    np.testing.assert_allclose(float(out.ise), ise, rtol=1e-5)
    np.testing.assert_allclose(float(out.energy), energy, rtol=1e-5)
    assert float(out.t_out) == pytest.approx(t_out, abs=1e-9)
    assert ise > 0 and energy > 0


def test_leaving_the_range_is_seen(setup):
    """No voltage: the beam falls off its stop, flagged and penalised."""
    out = jax.jit(rs.shoot)(jnp.zeros(setup.ref.shape[:1] + (2,), setup.x0.dtype), setup)
    assert float(out.energy) == 0.0
    assert float(out.t_out) > 0.4 * T_FINAL and float(out.outside) > 0


def _front(points) -> None:
    """The sweep's ends behave: as lam grows, energy falls and ISE rises, strictly."""
    ise, energy = (np.asarray(v) for v in points)
    assert np.all(np.diff(ise) > 0) and np.all(np.diff(energy) < 0)


LAMS = np.array([0.0, 1e-3, 1e2])     # energy free, the front's slope at the LQR+I, energy dear


def test_cost_trades_ise_for_energy(rig):
    """Fast: plain gradient descent on the cost that :func:`solve` minimises, a tiny case."""
    import optax
    s = rs.make_setup(rig, CASE, T_FINAL, KNOT, dt=KNOT / 5)
    z = jnp.full((3, s.ref.shape[0], 2), 0.5, s.x0.dtype)
    opt = optax.adam(0.05)
    loss = lambda z: jnp.sum(jax.vmap(rs.cost, in_axes=(0, 0, None, None))(z, LAMS, jnp.inf, s))

    @jax.jit
    def run(z):
        def it(c, _):
            z, st = c
            u, st = opt.update(jax.grad(loss)(z), st)
            return (optax.apply_updates(z, u), st), None
        (z, _), _ = jax.lax.scan(it, (z, opt.init(z)), None, length=300)
        return jax.vmap(rs.shoot, in_axes=(0, None))(z, s)
    o = run(z)
    _front((o.ise, o.energy))
    assert np.all(np.asarray(o.t_out)[:2] == 0)
    # energy dear: hardly any voltage (the beam may then sink off its stop, a failure)
    assert float(o.energy[2]) < 0.01 * float(o.energy[0])


@pytest.mark.slow
def test_front_ends_are_monotone(rig):
    """The L-BFGS solver on a tiny case: the front's points trade ISE for energy."""
    coarse = rs.make_setup(rig, CASE, T_FINAL, KNOT, dt=KNOT / 5)
    z0 = jnp.full((3, coarse.ref.shape[0], 2), 0.5, coarse.x0.dtype)
    z, o, found = rs.solve(z0, LAMS, np.full(3, np.inf), coarse, 50, progress=False)
    assert found[:2].all() and np.all(np.asarray(o.t_out)[:2] == 0)
    _front((o.ise, o.energy))
    # energy is free at lam = 0: the optimum pushes pitch to its limit at the start
    assert np.asarray(rs.squash(jnp.asarray(z[0]), coarse.v_lim))[0, 0] > 23.0


def test_pareto_keeps_the_undominated():
    pts = [dict(energy=e, ise=i) for e, i in ((3, 1.0), (1, 3.0), (2, 2.5), (2.5, 2.6), (4, 1.1))]
    assert [(p["energy"], p["ise"]) for p in re_.pareto(pts)] == [(1, 3.0), (2, 2.5), (3, 1.0)]


@pytest.mark.parametrize("argv, match", [
    (["--knot", "0.0037"], "--knot must be a positive whole number"),
    (["--knot", "0.3"], "--knot must divide the horizon"),
    (["--lambdas", "1e-3,abc"], "--lambdas must be comma-separated numbers"),
    (["--lambdas", "-1"], "--lambdas must be finite and >= 0"),
    (["--seed", "-1"], "--seed must be an integer"),
    (["--case", "tracking"], "--case must be a rig case"),
    (["--iterations", "0"], "--iterations must be >= 1 and --polish >= 0"),
    (["--rig", "nope"], "nope"),
])
def test_cli_bad_input_is_one_line(tmp_path, capsys, argv, match):
    assert re_.cli(["--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_cli_bad_out_is_one_line(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert re_.cli(["--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and err.count("\n") == 1


@pytest.mark.slow
def test_cli_tiny_run_writes_every_output(tmp_path):
    out = tmp_path / "o"
    assert re_.cli(["--out", str(out), "--t-final", "0.5", "--knot", "0.05", "--iterations", "25",
                    "--polish", "25", "--lambdas", "0,1e-3", "--no-progress"]) == 0
    for name in ("energy_front.json", "energy_front.csv", "energy_front.md",
                 "energy_front.png"):
        assert (out / name).stat().st_size > 0
    res = json.loads((out / "energy_front.json").read_text())
    assert set(res["closed_loop"]) >= {"lqr_i", "paper"}
    lq = res["at_energy"]["lqr_i"]
    assert lq["least_ise"] is not None and lq["least_energy"] <= lq["energy"]
    assert lq["target_reached"] == (lq["least_ise"] <= 0.5 * res["closed_loop"]["lqr_i"]["ise"])
    assert len(res["optimum_voltages"]) == 10


def test_writer_writes_every_output(tmp_path):
    """Fast: the report's files from a small result of the study's shape (the slow test runs it)."""
    from experiments.rig import energy_report as rep
    point = lambda ise, e: dict(ise=ise, energy=e, rms_voltage=(e / 2 / T_FINAL) ** 0.5,
                                left_range=False, failed=False)
    closed = {"lqr_i": dict(label="lab LQR+I", **point(0.6, 100.0)),
              "paper": dict(label="paper gains", **point(0.3, 120.0))}
    probs = [dict(kind="sweep", lam=0.0, budget=np.inf, target=None, init="paper", found=True,
                  shoot_ise=0.25, shoot_energy=130.0, **point(0.25, 130.0)),
             dict(kind="budget", lam=0.0, budget=100.0, aim=99.0, target="lqr_i", init="zero",
                  found=True, shoot_ise=0.35, shoot_energy=99.5, **point(0.35, 99.5))]
    at = {n: dict(energy=c["energy"], rms_voltage=c["rms_voltage"], ise=c["ise"],
                  least_ise=0.35, least_energy=99.5, from_problem=1, ratio=c["ise"] / 0.35)
          for n, c in closed.items()}
    at["lqr_i"].update(half_ise=0.3, target_reached=False)
    res = dict(rig="quanser_2dof", case=CASE, knot=KNOT, t_final=T_FINAL, dt=1e-3, seed=0,
               iterations=1, polish=0, closed_loop=closed, problems=probs,
               front=re_.pareto(probs), at_energy=at, load_average=[0.0, 0.0, 0.0],
               wall_s=dict(closed_loop=0, coarse=0, fine=0, replay=0, total=0),
               histories=dict(knot_voltages=np.zeros((10, 2)).tolist(),
                              closed_loop={"lqr_i": np.zeros((51, 2)).tolist()}))
    paths = rep.write(res, tmp_path, "python -m experiments.rig.energy --out X")
    assert [p.name for p in paths] == ["energy_front.json", "energy_front.csv",
                                       "energy_front.md", "energy_front.png"]
    assert all(p.stat().st_size > 0 for p in paths)
    md = (tmp_path / "energy_front.md").read_text()
    assert "0.3500" in md and "no: the least ISE found is above it" in md
    assert json.loads((tmp_path / "energy_front.json").read_text())["optimum_voltages"]
