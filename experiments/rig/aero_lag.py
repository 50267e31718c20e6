"""Monte Carlo of the TSC + NSO on the identified Aero, with and without the lag compensation.

    python -m experiments.rig.aero_lag                       # 1000 samples, writes the json + md
    python -m experiments.rig.aero_lag --n 50 --out /tmp/x   # a quick look

The case: from rest at (0, 0) a step to (0.524, 0.785) rad (the thesis's step), 15 s in
the rig's sampled loop (500 Hz: ``dt`` 1 ms, control every 2 steps; encoders of 2048
and 4096 counts per revolution; +-24 V). The plant of each sample is the identified
plant (``results/rig/quanser_aero/identified_plant.toml``) with every identified
quantity scaled by its own factor drawn uniformly in ``1 +- spread`` (eq. (1)'s
``D_p, D_y, K_pp, K_py, K_yp, K_yy`` and every coefficient of the named terms but the
smoothing rate ``eps``; ``J_p = J_y = 1`` are the fit's normalisation, and ``m``,
``l_cm`` are not fitted), and each rotor's lag drawn uniformly in ``--lag-range``
on its own. The controllers keep the nominal rigid model (``plant.rigid_model()``).

A sample *holds* the step when its state stays finite, its pitch never leaves
``|theta| <= pi/2`` (the rig file states no pitch range; this is a generous one,
``SimConfig.pitch_range``), and both angle errors are within 2 degrees from some
saved time (the loop's 2-ms grid) no later than ``--settle-by`` to the end of the horizon
(:func:`heli_jax.evaluation.metrics.settling_time`). The chattering family
(:func:`heli_jax.evaluation.metrics.chattering_family`) is that of the delivered voltages
on the loop's grid over the last 5 s, the grid of ``experiments.rig.aero``'s table
(which holds the logged PID's).

Each gain set runs twice, as the plain TSC and wrapped in
:func:`heli_jax.laws.lag.lag_compensated`; ``--tuned`` adds gains files, by default the
Aero's tuned gains (:data:`TUNED`, :mod:`experiments.rig.aero_lag_tune`), named
"tuned", any other by its stem. The plants are drawn as one batch of ``--n`` from
``--seed`` (sample ``i`` is index ``i`` of that batch), and the json names the samples
that do not hold and those whose rigid-body trim exceeds the amplifiers (:func:`beyond_trim`).
"""
from __future__ import annotations

import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PLANT = "results/rig/quanser_aero/identified_plant.toml"
STEP = (0.524, 0.785)
ENCODER_COUNTS = (2048, 4096)
BAND = math.radians(2.0)
# The Aero's tuned gains, written by experiments.rig.aero_lag_tune (its budget is in
# scripts/regenerate_results.sh); experiments.rig.aero reads them too.
TUNED = "results/rig/quanser_aero/tuned_gains.json"
# The gain sets (T_1..T_4, kappa, l, D). The hand gains: a terminal time of 0.15 s on
# every manifold, the observer at half the paper's kappa and l, and a robust gain of 0.1:
# the per-unit-inertia inversion turns 1 rad/s^2 into about 22 V on pitch, so the
# paper's T = 0.08 and D = 2 drive the amplifiers from rail to rail on the encoder steps.
# "hand, fast observer" doubles kappa and l (the paper's observer gains). "aero-step hand"
# is the case's hand gains (heli_jax.evaluation.scenarios.AERO_HAND_GAINS, where
# tuning.optimize starts; the tests check they agree), the slow manifolds of the comparison.
GAIN_SETS = {
    "hand": dict(T=0.15, kappa=1.0, l=20.0, D=0.1),
    "hand, fast observer": dict(T=0.15, kappa=2.0, l=40.0, D=0.1),
    "paper": dict(T=0.08, kappa=2.0, l=40.0, D=2.0),
    "aero-step hand": dict(T=0.6, kappa=2.0, l=10.0, D=0.5),
}


def perturbed(plant: Any, key: Any, n: int, spread: float, lag_range: tuple) -> Any:
    """``n`` plants around ``plant`` (module docstring, :func:`heli_jax.model.aero.scaled`),
    as one plant with (n,) leaves."""
    import jax
    from heli_jax.model.aero import FITTED_BASE, fitted_coeffs, scaled
    k_base, k_coeff, k_lag = jax.random.split(key, 3)
    u = lambda k, m: jax.random.uniform(k, (m, n), minval=1 - spread, maxval=1 + spread)
    lags = jax.random.uniform(k_lag, (2, n), minval=lag_range[0], maxval=lag_range[1])
    return scaled(plant, u(k_base, len(FITTED_BASE)), u(k_coeff, len(fitted_coeffs(plant.terms))),
                  lags)


def beyond_trim(plants: Any, v_max: float) -> np.ndarray:
    """Indices of the plants whose rigid-body trim at the step exceeds ``v_max`` on a channel:
    the voltages that hold (0.524, 0.785) at rest by eq. (23)/(32) on the sample's own
    rigid model (gravity, offsets, tilt; friction, which can hold a beam too, left out)."""
    import jax.numpy as jnp
    n = np.shape(plants.base.K_pp)[0]
    m = plants.rigid_model()
    x = jnp.stack([jnp.full(n, STEP[0]), jnp.zeros(n), jnp.full(n, STEP[1]), jnp.zeros(n)])
    f2, f4, ctx = m.drift(x)
    V = np.asarray(m.solve_voltages(-f2, -f4, ctx))
    return np.nonzero(np.max(np.abs(V), axis=0) > v_max)[0]


def _chunk(plant, model, gains, law, config, ref):
    """Per-sample results of one chunk of plants (host arrays)."""
    import heli_jax as hj
    from heli_jax.evaluation import metrics
    n = np.shape(plant.base.K_pp)[0]
    x0 = np.zeros((n, plant.n_state))
    tr = hj.simulate_batch(gains, ref, x0, params=plant, model_params=model, config=config,
                           controller=law)
    t = np.asarray(tr.t[0])
    e = np.asarray(metrics.tracking_error(tr))                       # (n, saved, 2)
    settle = np.max(metrics.settling_time(t, np.moveaxis(e, 0, 1), band=1.0, scale=BAND),
                    axis=-1)
    V = np.moveaxis(np.asarray(tr.V), 0, 1)                          # (saved, n, 2)
    t_tail = config.t_final - 5.0
    fam = {k: np.asarray(v) for k, v in metrics.chattering_family(t, V, t_tail).items()}
    finite = np.all(np.isfinite(np.asarray(tr.x)), axis=(1, 2)) & ~np.asarray(tr.diverged)
    ss = np.max(np.abs(e[:, t >= t_tail]).mean(axis=1), axis=-1)
    return dict(settle=settle, finite=finite, left=np.asarray(tr.left_range),
                ise=np.asarray(tr.metrics.ise), v_peak=np.asarray(tr.metrics.v_peak),
                v_rms=np.asarray(metrics.rms_voltage(tr.metrics.effort, config.t_final)),
                chattering_p=fam["chattering"][:, 0], chattering_y=fam["chattering"][:, 1],
                slew_p=fam["slew_rms"][:, 0], slew_y=fam["slew_rms"][:, 1],
                high_band_p=fam["high_band_share"][:, 0],
                high_band_y=fam["high_band_share"][:, 1], ss_error=ss,
                max_pitch=np.max(np.abs(np.asarray(tr.x)[:, :, 0]), axis=1))


def run(name: str, gains, law, plants, model, config, ref, chunk: int, settle_by: float,
        bar) -> tuple:
    """All samples of one controller, chunk by chunk: ``(summary, per-sample arrays)``; the
    settling times and final errors of the summary are over the samples that hold."""
    import jax
    n = np.shape(plants.base.K_pp)[0]
    parts, t0 = [], time.perf_counter()
    for s in range(0, n, chunk):
        sub = jax.tree_util.tree_map(lambda v: v[s:s + chunk], plants)
        parts.append(_chunk(sub, model, gains, law, config, ref))
        bar.update(min(chunk, n - s))
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    hold = out["finite"] & ~out["left"] & (out["settle"] <= settle_by)
    out["hold"] = hold
    ok = lambda v: v[hold] if hold.any() else np.array([np.nan])
    summary = dict(
        controller=name, n=int(n), hold=int(hold.sum()), hold_rate=float(hold.mean()),
        left_range=int(out["left"].sum()), diverged=int((~out["finite"]).sum()),
        not_settled=int((out["finite"] & ~out["left"] & ~(out["settle"] <= settle_by)).sum()),
        settle_median_s=float(np.median(ok(out["settle"]))),
        settle_p95_s=float(np.percentile(ok(out["settle"]), 95)),
        ise_median=float(np.median(out["ise"])), v_rms_median=float(np.median(out["v_rms"])),
        v_peak_median=float(np.median(out["v_peak"])),
        chattering_p_median=float(np.median(out["chattering_p"])),
        chattering_y_median=float(np.median(out["chattering_y"])),
        slew_p_median=float(np.median(out["slew_p"])),
        slew_y_median=float(np.median(out["slew_y"])),
        high_band_p_median=float(np.median(out["high_band_p"])),
        high_band_y_median=float(np.median(out["high_band_y"])),
        ss_error_median_rad=float(np.median(ok(out["ss_error"]))),
        wall_s=round(time.perf_counter() - t0, 1),
        failed_samples=np.nonzero(~hold)[0].tolist())
    return summary, out


def _markdown(meta: dict, rows: list) -> str:
    head = ("| controller | hold | rate | left range | diverged | not settled | settle median / "
            "p95 [s] | ISE median [rad^2 s] | RMS V median | chattering p / y median [V/s] "
            "| RMS dV/dt p / y median [V/s] | power above 10 Hz p / y median "
            "| final error median [mrad] | fails, trim within +-24 V |")
    lines = [f"# TSC + NSO on the identified Quanser Aero: {meta['n']} Monte Carlo samples", "",
             "Written by `" + meta["command"] + "` (" + meta["machine"] + ").", "",
             f"Step (0, 0) -> {STEP} rad, {meta['t_final']} s, 500 Hz sampled loop, encoders "
             f"{ENCODER_COUNTS[0]}/{ENCODER_COUNTS[1]} counts/rev, +-24 V. Every identified "
             f"quantity x U(1 +- {meta['spread']}), each rotor lag U{tuple(meta['lag_range'])} s. "
             f"Holds: finite, |theta| <= pi/2 throughout, both errors within 2 deg from "
             f"t <= {meta['settle_by']} s to the end. Chattering: total variation per second, "
             f"RMS dV/dt and the power share above 10 Hz of the delivered voltage on the "
             f"loop's 2-ms grid over the last 5 s.", "",
             "Gains: " + "; ".join(f"`{k}` = {v}" for k, v in meta["gains"].items()) + ".", "",
             f"{len(meta['trim_beyond_24V'])} samples need a rigid-body trim beyond +-24 V at "
             f"the step (indices in the json).", "", head, "|" + "---|" * 14]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r['hold']} / {r['n']} | {100 * r['hold_rate']:.1f} % | "
            f"{r['left_range']} | {r['diverged']} | {r['not_settled']} | "
            f"{r['settle_median_s']:.2f} / {r['settle_p95_s']:.2f} | {r['ise_median']:.4f} | "
            f"{r['v_rms_median']:.2f} | {r['chattering_p_median']:.0f} / "
            f"{r['chattering_y_median']:.0f} | {r['slew_p_median']:.0f} / "
            f"{r['slew_y_median']:.0f} | {100 * r['high_band_p_median']:.1f} / "
            f"{100 * r['high_band_y_median']:.1f} % | {1e3 * r['ss_error_median_rad']:.1f} | "
            f"{r['failed_with_trim_within_limits']} |")
    return "\n".join(lines) + "\n"


def _label(path: str) -> str:
    """A gains file's row name: "tuned" for :data:`TUNED`, the folder of a
    ``tuning.optimize`` run's ``<out>/gains.json``, else the file's stem."""
    p = Path(path)
    return "tuned" if path == TUNED else p.parent.name if p.name == "gains.json" else p.stem


def _pair(v: tuple) -> str:
    return f"{v[0]:g}" if v[0] == v[1] else f"{v[0]:g}/{v[1]:g}"


def main(argv: list | None = None) -> int:
    from heli_jax.cli import io
    p = io.ArgumentParser(prog="python -m experiments.rig.aero_lag", description=__doc__.split(
        "\n")[0], compile_flags=False)
    p.add_argument("--n", type=int, default=1000, help="samples per controller (default 1000)")
    p.add_argument("--chunk", type=int, default=100, help="samples per batch (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plants (default 0)")
    p.add_argument("--spread", type=float, default=0.2, help="relative spread (default 0.2)")
    p.add_argument("--lag-range", type=float, nargs=2, default=(0.1, 0.25), metavar=("LO", "HI"),
                   help="range of each rotor's lag [s] (default 0.1 0.25)")
    p.add_argument("--tau-c", type=float, nargs=2, default=None, metavar=("PITCH", "YAW"),
                   help="the compensation's lag model [s] (default: LO of --lag-range, both)")
    p.add_argument("--tau-c-identified", action="store_true",
                   help="the compensation's lag model is the plant file's tau_p, tau_y")
    p.add_argument("--tau-f", type=float, default=0.03,
                   help="low-pass of the compensation [s] (default 0.03)")
    p.add_argument("--t-final", type=float, default=15.0, help="horizon [s] (default 15)")
    p.add_argument("--settle-by", type=float, default=10.0,
                   help="latest settling time that holds [s] (default 10)")
    p.add_argument("--gains", nargs="+", default=list(GAIN_SETS), choices=list(GAIN_SETS),
                   metavar="SET", help=f"gain sets, of {list(GAIN_SETS)} (default all)")
    p.add_argument("--tuned", nargs="*", default=[TUNED], metavar="GAINS_JSON",
                   help=f"also these gains files (default {TUNED}, named 'tuned'; any other "
                        f"by its stem; none: --tuned alone)")
    p.add_argument("--plain", action="store_true", help="the plain TSC only (no compensation)")
    p.add_argument("--lqr-i", action="store_true",
                   help="also the lab's LQR+I (Quanser's weights, designed on the rigid model's "
                        "linearisation about the step's pitch; no rotor lag in its design)")
    p.add_argument("--plant", default=PLANT, help=f"the identified plant (default {PLANT})")
    p.add_argument("--out", default="results/rig/quanser_aero",
                   help="output folder (default results/rig/quanser_aero)")
    p.add_argument("--name", default="aero_lag",
                   help="stem of the output files NAME.json, NAME.md (default aero_lag)")
    p.add_argument("--samples", action="store_true",
                   help="also NAME_samples.json, every sample's numbers (about 1.5 MB)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    if a.n < 1 or a.chunk < 1 or not 0 <= a.spread < 1 or not 0 < a.lag_range[0] <= a.lag_range[1]:
        p.error("need --n, --chunk >= 1, 0 <= --spread < 1 and 0 < LO <= HI")
    import jax
    from tqdm import tqdm
    import heli_jax as hj
    from heli_jax.laws.lag import lag_compensated
    from heli_jax.model import aero
    try:
        plant = aero.load(a.plant)
    except ValueError as err:
        p.error(str(err))
    model = plant.rigid_model()
    enc = tuple(2 * math.pi / c for c in ENCODER_COUNTS)
    config = hj.SimConfig(control="sampled", control_every=2, encoder_step=enc, v_max=24.0,
                          dt=1e-3, t_final=a.t_final,
                          save_every=2, pitch_range=(-math.pi / 2, math.pi / 2))
    ref = hj.references.setpoint(*STEP)
    plants = perturbed(plant, jax.random.key(a.seed), a.n, a.spread, tuple(a.lag_range))
    # The compensation's lag model is the *lower* end of the lag's range: a model lag
    # above the rotor's adds lead the rotor does not need, which costs held samples
    # (--tau-c-identified, docs/aero_lag.md); below it, part of the lag is left.
    tau_c = (a.lag_range[0],) * 2 if a.tau_c is None else tuple(a.tau_c)
    if a.tau_c_identified:
        tau_c = (round(float(plant.coeffs.tau_p), 4), round(float(plant.coeffs.tau_y), 4))
    gain_sets = {k: GAIN_SETS[k] for k in a.gains}
    for path in a.tuned:
        try:
            gain_sets[_label(path)] = io.load_gains(path).to_dict()
        except ValueError as err:
            p.error(str(err))
    cases = []
    for gname, gd in gain_sets.items():
        g = hj.make_gains(**gd)
        cases.append((f"TSC {gname} gains", g, None))
        if not a.plain:
            cases.append((f"TSC {gname} gains + lag compensation (tau {_pair(tau_c)} s, "
                          f"tau_f {a.tau_f} s)", g, lag_compensated(tau_c, a.tau_f)))
    if a.lqr_i:
        from heli_jax.model.rigid import designable
        cases.append((f"LQR+I, designed about theta = {STEP[0]} rad", hj.paper_gains(),
                      hj.lqr_i.lqr_i(designable(model), theta=STEP[0])))
    bar = tqdm(total=a.n * len(cases), desc="aero lag MC", unit="sample",
               disable=a.no_progress, file=sys.stderr)
    beyond = np.isin(np.arange(a.n), beyond_trim(plants, 24.0))
    rows, per_sample = [], {}
    for name, g, law in cases:
        summary, out = run(name, g, law, plants, model, config, ref, a.chunk, a.settle_by, bar)
        failed = ~out["hold"]
        summary["failed_with_trim_within_limits"] = int(np.sum(failed & ~beyond))
        summary["lag_mean_of_failed_s"] = [float(np.mean(np.asarray(v)[failed])) if failed.any()
                                           else None for v in (plants.coeffs.tau_p,
                                                               plants.coeffs.tau_y)]
        rows.append(summary)
        per_sample[name] = {k: v.tolist() for k, v in out.items()}
    bar.close()
    meta = dict(n=a.n, seed=a.seed, spread=a.spread, lag_range=list(a.lag_range),
                tau_f=a.tau_f, tau_c=list(tau_c),
                trim_beyond_24V=np.nonzero(beyond)[0].tolist(),
                lag_mean_s=[float(np.mean(np.asarray(plants.coeffs.tau_p))),
                            float(np.mean(np.asarray(plants.coeffs.tau_y)))],
                t_final=a.t_final, settle_by=a.settle_by,
                plant=a.plant, gains={k: v for k, v in gain_sets.items()},
                command="python -m experiments.rig.aero_lag " + shlex.join(
                    sys.argv[1:] if argv is None else argv),
                machine=f"{jax.devices()[0].platform}, {jax.device_count()} device(s)")
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    io.write_json(out_dir / f"{a.name}.json", dict(meta=meta, rows=rows), staged=False)
    if a.samples:
        io.write_json(out_dir / f"{a.name}_samples.json", per_sample, staged=False)
    (out_dir / f"{a.name}.md").write_text(_markdown(meta, rows))
    print(_markdown(meta, rows))
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "experiments.rig.aero_lag")
