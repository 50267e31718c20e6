"""Tests of the rig study: the ISE lower bound (closed forms, comparison), a tiny run, bad input."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from scipy import integrate, optimize

from experiments.rig import study as rig, bound as rb


def test_bound_closed_form_undamped():
    """No damping, constant reference, at rest: (8/15) E^2 sqrt(2E/U), either direction."""
    E, U = 0.7, 30.0
    t = np.linspace(0.0, 1.0, 100001)
    push = rb.Push(up=U, down=2 * U, c_min=0.0, c_max=0.0)
    got = rb.channel_bound(t, np.array([-E, E]), np.zeros(2), np.zeros_like(t), push)
    want = [8 / 15 * E ** 2 * math.sqrt(2 * E / U), 8 / 15 * E ** 2 * math.sqrt(E / U)]
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_bound_closed_form_damped():
    """Damping c, at rest: b(t) = -E + (U/c)(t - (1 - e^{-ct})/c), by quad up to its root."""
    E, U, c = 0.7, 37.0, 9.26
    b = lambda s: -E + U / c * (s - (1 - math.exp(-c * s)) / c)
    t_star = optimize.brentq(b, 1e-9, 5.0)
    want = integrate.quad(lambda s: b(s) ** 2, 0.0, t_star, epsabs=1e-14)[0]
    t = np.linspace(0.0, 2.0, 20001)
    got = rb.channel_bound(t, np.array([-E]), np.zeros(1), np.zeros_like(t),
                           rb.Push(U, U, c, c))
    np.testing.assert_allclose(got, [want], rtol=1e-6)


def test_envelope_is_continuous_through_zero_and_solves_its_ode():
    """From w0 < 0 the envelope passes 0 with slope U and obeys z' = U - phi(z) everywhere."""
    U, cmin, cmax = 20.0, 2.0, 5.0
    t = np.linspace(0.0, 1.0, 200001)
    z, P = rb.rate_envelope(t, np.array([-3.0, 0.5]), U, cmin, cmax)
    dz = np.gradient(z, t, axis=1)
    phi = np.where(z >= 0, cmin * z, cmax * z)
    np.testing.assert_allclose(dz[:, 1:-1], (U - phi)[:, 1:-1], atol=2e-3)
    np.testing.assert_allclose(P, integrate.cumulative_trapezoid(z, t, axis=1, initial=0),
                               atol=1e-8)


def test_bound_holds_for_admissible_inputs():
    """Random admissible pushes and dampings (the hypotheses) never beat the bound."""
    rng = np.random.default_rng(0)
    push = rb.Push(up=30.0, down=50.0, c_min=2.0, c_max=6.0)
    h, n = 1e-4, 15001
    t = np.arange(n) * h
    r = 0.35 * np.sin(t)
    y0, w0 = np.array([-0.7, 0.4, -0.1]), np.array([0.1, -1.0, 0.0])
    bound = rb.channel_bound(t, y0, w0, r, push)
    z_up, _ = rb.rate_envelope(t, w0, push.up, push.c_min, push.c_max)
    # 20 random trials side by side (axis 1), so the step loop runs once.
    trials = 20
    knots = rng.uniform(-push.down, push.up, size=(3, trials, n // 500 + 1))
    u = np.repeat(knots, 500, axis=2)[..., :n]
    c = np.repeat(rng.uniform(push.c_min, push.c_max, size=(3, trials, n // 500 + 1)), 500,
                  axis=2)[..., :n]
    y = np.repeat(y0[:, None], trials, axis=1)
    w = np.repeat(w0[:, None], trials, axis=1)
    ys, ws = [y], [w]
    for k in range(n - 1):               # exact for piecewise-constant u, c over a step
        a = np.exp(-c[..., k] * h)
        v = u[..., k] / c[..., k]
        y = y + v * h + (w - v) * (1 - a) / c[..., k]
        w = v + (w - v) * a
        ys.append(y)
        ws.append(w)
    ys, ws = np.moveaxis(np.array(ys), 0, -1), np.moveaxis(np.array(ws), 0, -1)   # (3, trials, n)
    assert np.all(ws <= z_up[:, None] + 1e-9)
    ise = np.trapezoid((ys - r) ** 2, t, axis=-1)
    assert np.all(ise >= bound[:, None] * (1 - 1e-6))


def test_push_bounds_of_the_quanser_rig():
    """The pitch push against gravity is the thrust minus m g l_cm cos(0.7) over a1."""
    import heli_jax as hj
    q = hj.get_rig("quanser_2dof")
    p = q.params
    pitch, yaw = rb.push_bounds(p, q.v_max, 2.0, q.pitch_range, W=0.0, Omega=0.0)
    a1 = p.J_p + p.m * p.l_cm ** 2
    want = (p.K_pp * 24 + p.K_py * 15 - p.m * p.g * p.l_cm * math.cos(0.7)) / a1 + 2.0
    assert pitch.up == pytest.approx(want, rel=1e-9)
    assert pitch.down > pitch.up                 # gravity helps downwards
    assert yaw.c_min < yaw.c_max
    with pytest.raises(ValueError, match="voltage limits"):
        rb.push_bounds(p, None, 2.0, q.pitch_range, 0.0, 0.0)


def test_tracking_voltage_holds_a_setpoint_against_gravity():
    """At rest at pitch theta: K V = (m g l_cm cos theta, 0), by hand (2x2 inverse)."""
    import heli_jax as hj
    p = hj.get_rig("quanser_2dof").params
    th = 0.3
    v = rb.tracking_voltage(hj.references.setpoint(th, 1.0), p, 0.0, 1.0)
    det = p.K_pp * p.K_yy - p.K_py * p.K_yp
    hold = p.m * p.g * p.l_cm * math.cos(th)
    want = np.array([p.K_yy * hold / det, -p.K_yp * hold / det])
    np.testing.assert_allclose(v["v_rms"], np.abs(want), rtol=1e-5)
    assert v["energy"] == pytest.approx(float(np.sum(want ** 2)), rel=1e-5)
    assert v["rms_voltage"] == pytest.approx(math.sqrt(np.sum(want ** 2) / 2), rel=1e-5)


def test_tracking_voltage_drives_the_plant_along_the_reference():
    """The forward model (plant_vf) fed that voltage on the reference's state gives r''."""
    import jax.numpy as jnp
    import heli_jax as hj
    from experiments.paper.setup import reference
    from heli_jax.model.plant import drift, plant_vf, solve_voltages
    p = hj.get_rig("quanser_2dof").params
    ref = reference("rig-tracking")
    t = np.linspace(2.0, 10.0, 33)
    r, rd, rdd = (np.asarray(a, float).T for a in ref(t[:, None]))
    f2, f4, b1 = drift(np.sin(r[0]), np.cos(r[0]), rd[0], rd[1], p)
    V = solve_voltages(rdd[0] - f2, rdd[1] - f4, b1, p)
    x = jnp.stack([r[0], rd[0], r[1], rd[1]])
    xdot = np.asarray(plant_vf(x, V, jnp.zeros((2, t.size)), p))
    np.testing.assert_allclose(xdot[[1, 3]], rdd, atol=1e-4)
    v = rb.tracking_voltage(ref, p, 2.0, 10.0, h=0.25)
    tt = np.arange(2.0, 10.0 - 0.125, 0.25)
    r, rd, rdd = (np.asarray(a, float).T for a in ref(tt[:, None]))
    f2, f4, b1 = drift(np.sin(r[0]), np.cos(r[0]), rd[0], rd[1], p)
    V = np.asarray(solve_voltages(rdd[0] - f2, rdd[1] - f4, b1, p))
    assert v["energy"] == pytest.approx(float(np.sum(V ** 2) * 0.25), rel=1e-6)


def _tiny_run(tmp_path, mc_n: int):
    """n-test 2, a 0.4 s horizon, tuned gains (the paper's values) for rig-tracking only."""
    import heli_jax as hj
    tuned = tmp_path / "tuned"
    (tuned / "rig-tracking").mkdir(parents=True)
    (tuned / "rig-tracking" / "gains.json").write_text(json.dumps(hj.paper_gains().to_dict()))
    out = tmp_path / "out"
    rc = rig.cli(["--n-test", "2", "--t-final", "0.4", "--mc-n", str(mc_n), "--out", str(out),
                  "--tuned-dir", str(tuned), "--no-progress"])
    assert rc == 0
    for f in ("report.md", "results.json", "table.csv", "monte_carlo.csv",
              "trajectories_rig-tracking.png", "trajectories_rig-regulation.png"):
        assert (out / f).stat().st_size > 0, f
    return out, json.loads((out / "results.json").read_text())


def test_end_to_end_writes_every_output(tmp_path):
    """Every file; the tuned column where gains exist, a note where not; the bound holds."""
    out, res = _tiny_run(tmp_path, mc_n=0)
    assert set(res["cases"]["rig-tracking"]["controllers"]) == {"paper", "tuned", "lqr_i"}
    assert set(res["cases"]["rig-regulation"]["controllers"]) == {"paper", "lqr_i"}
    assert any("rig-regulation" in n for n in res["settings"]["notes"])
    for case in res["cases"].values():
        for by_enc in case["controllers"].values():
            assert set(by_enc) == {"encoders_on", "encoders_off"}
            for s in by_enc.values():
                assert s["bound_holds"] and s["bound_ratio"] >= 1.0
                assert s["v_peak"][0] <= 24.0 + 1e-4 and s["v_peak"][1] <= 15.0 + 1e-4
                # the window's split of the delivered voltage adds up to the online effort
                total = (s["energy_transient"] + s["energy_after"]) / (2 * 0.4)
                assert math.sqrt(total) == pytest.approx(s["rms_voltage"], rel=1e-3)
                # and per channel (saved grid) to the same total
                per_ch = sum(s["energy_transient_channels"]) + sum(s["energy_after_channels"])
                assert per_ch == pytest.approx(s["energy_transient"] + s["energy_after"],
                                               rel=2e-2)
                # over the whole 0.4 s, shorter than the budget window: the run's own RMS |V|
                assert s["rms_voltage_budget_window"] == pytest.approx(s["rms_voltage"], rel=2e-2)
                assert len(s["slew_rms"]) == len(s["high_band_share"]) == 2
                assert all(0.0 <= x <= 1.0 for x in s["high_band_share"])
    tr = res["cases"]["rig-tracking"]["controllers"]
    assert tr["tuned"]["encoders_on"]["ise"] == pytest.approx(tr["paper"]["encoders_on"]["ise"])
    assert "tracking_voltage" in res["cases"]["rig-tracking"]["bound"]
    assert "Voltage: exact, disturbance-free tracking" in (out / "report.md").read_text()
    assert "RMS dV/dt p / y [V/s] | power > 10 Hz p / y |" in (out / "report.md").read_text()
    assert re.search(r"; p \d+ / \d+, y \d+ / \d+ V²s\)", (out / "report.md").read_text())
    assert "ise_lqr_i_over_tuned" in res["targets"]["rig-tracking"]
    assert "note" in res["targets"]["rig-regulation"]
    rows = (out / "table.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * (3 + 2)


@pytest.mark.slow
def test_end_to_end_monte_carlo(tmp_path):
    """The +-10 % study of the tuned gains and LQR+I through the engine, per case."""
    out, res = _tiny_run(tmp_path, mc_n=2)
    assert {(r["case"], r["controller"]) for r in res["monte_carlo"]} == {
        ("rig-tracking", "tuned"), ("rig-tracking", "lqr_i"), ("rig-regulation", "lqr_i")}
    assert all(r["failed"] == 0 and r["ise_mean"] > 0 for r in res["monte_carlo"])
    assert len((out / "monte_carlo.csv").read_text().strip().splitlines()) == 4


@pytest.mark.parametrize("content, match", [
    (None, "rig file not found"),
    ('name = "x"\nsource = "s"\nunits = "u"\nv_max = [24, -1]\n', "v_max must be"),
    ('name = "x"\nsource = "s"\nunits = "u"\nbase = "paper"\n', "no voltage limits"),
])
def test_bad_rig_file_is_one_line_and_exit_2(tmp_path, capsys, content, match):
    f = tmp_path / "rig.toml"
    if content is not None:
        f.write_text(content)
    assert rig.cli(["--rig-file", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_flags_are_checked(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        rig.cli(["--rig", "quanser_2dof", "--rig-file", "x.toml"])
    assert e.value.code == 2
    assert rig.cli(["--rig", "nope", "--out", str(tmp_path)]) == 2
    assert rig.cli(["--n-test", "0", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 3
