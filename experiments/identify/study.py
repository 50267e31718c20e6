"""The identify -> tune -> validate demonstration on a known "true" rig (``python -m experiments.identify``).

A true rig differs from the Quanser preset: ``l_cm = 0.017 m`` (the
independent identifications' value, against Quanser's 0.186) and the other
entries of eq. (1) off by up to 20 % (:data:`TRUE_SCALE`). Its logs are three
closed-loop experiments of 20 s each (60 s in all, :data:`EXPERIMENTS`): the
TSC with the paper's gains, whose internal model is the published one (what a
rig user has), tracks a reference designed to excite eq. (1)'s terms
(:func:`experiment_reference`), through the rig's sampled loop at 1 kHz, its
voltage limits and its encoders, with 0.5 mrad of Gaussian noise before the
quantiser. Two experiments spin the yaw (the slip ring makes it a free
integrator) while the pitch swings, which excites the inertia ratios: the
centrifugal term ``c_p alpha_dot^2 sin cos`` in pitch, and in yaw the
``cos^2 theta`` and Coriolis terms, ``-r d/dt(alpha_dot cos^2 theta)``. The
third tracks a multisine with no sustained spin, so that the spin-free
terms are told apart from the spin's. Then:

1. ``tuning.identify`` identifies the rig from ``log.csv``, starting from the preset;
2. the tuner (:func:`tuning.run.run`) tunes the gains for ``rig-tracking`` on
   the published, the identified and the true rig, with one modest budget;
3. each set of gains runs on the TRUE rig, with the model it was tuned on inside
   the controller and the observer (what a user deploys), and the paper's gains
   with the published model as the baseline, over the same samples (initial
   states and disturbances); the ISE improvements over the baseline are compared.

Outputs under ``--out`` (default ``results/identify``): ``log.csv``,
``true_rig.toml``, ``identified/`` (the identifier's outputs), ``tune_*/``
(the tuner's), ``summary.json`` and ``table.md``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from heli_jax.cli.io import ArgumentParser

TRUE_SCALE = {"J_p": 1.2, "J_y": 0.85, "m": 1.1, "D_p": 0.8, "D_y": 1.15, "K_pp": 0.9,
              "K_py": 1.2, "K_yp": 0.8, "K_yy": 1.1}
TRUE_L_CM = 0.017
NOISE_STD = (5e-4, 5e-4)     # [rad] before the encoders' quantiser
# (theta amplitude, alpha amplitude, omega, phase) of the multisine added to the reference.
MULTISINE = ((0.10, 1.2, 0.7, 0.0), (0.08, 0.5, 2.3, 1.0), (0.06, 0.15, 5.3, 2.0),
             (0.04, 0.05, 9.1, 0.5))
# The spin experiments' reference: the yaw ramps to a sustained rate (as fast as the yaw's
# +-15 V allow against its damping: 2.9 rad/s saturates the yaw voltage a fifth of the time)
# while the pitch swings about a slightly negative offset, which keeps the published-model
# controller's overshoot inside the +-0.7 rad stops.
SPIN = {"rate": 2.9,          # [rad/s] the yaw's sustained rate
        "ramp_tau": 1.0,      # [s] the rate is reached as 1 - exp(-t / tau): a smooth start
        "pitch_offset": -0.12, "pitch_amp": 0.42,   # [rad] the swing
        "pitch_tone": 0.04,   # [rad] a 5.3 rad/s tone on the pitch
        "yaw_wobble": 0.3}    # [rad] a 1.1 rad/s tone on the yaw
# Per experiment: ("spin", direction, pitch swing frequency [rad/s]) or ("multisine",).
# A fast swing moves cos^2(theta) fastest, for r; a slow swing gives the centrifugal torque
# the longest pitch response, for c_p (measured: each lowers that one's standard deviation).
EXPERIMENTS = (("spin", 1.0, 2.0), ("spin", -1.0, 1.0), ("multisine",))
# --design: the experiments above ("spin"), or three multisine experiments with no
# sustained spin ("multisine"), to measure what the spin adds.
DESIGNS = {"spin": EXPERIMENTS, "multisine": (("multisine",),) * 3}
X0 = ((-0.6, 0.0, 0.0, 0.0), (-0.4, 0.0, 1.0, 0.0), (0.0, 0.0, -1.0, 0.0))
SEGMENT = 20.0               # [s] per experiment


def true_rig():
    """The demonstration's true rig: the Quanser preset with :data:`TRUE_SCALE` and l_cm."""
    from heli_jax import Rig, get_rig
    base = get_rig("quanser_2dof")
    p = base.params
    values = {k: getattr(p, k) * s for k, s in TRUE_SCALE.items()}
    return Rig(name="true_2dof", source="experiments.identify: the Quanser preset with "
               f"l_cm = {TRUE_L_CM} m and the other entries scaled by {TRUE_SCALE}",
               units=base.units, params=p._replace(l_cm=TRUE_L_CM, **values),
               v_max=base.v_max, encoder_counts=base.encoder_counts,
               pitch_range=base.pitch_range, control_rate=base.control_rate)


def excitation(t, phase_shift=0.0):
    """The rig-tracking reference (0.2 sin t, cos t) plus a multisine."""
    import jax.numpy as jnp
    th = 0.2 * jnp.sin(t)
    al = jnp.cos(t)
    for a_th, a_al, w, ph in MULTISINE:
        th = th + a_th * jnp.sin(w * t + ph + phase_shift)
        al = al + a_al * jnp.sin(w * t + 0.5 * ph + phase_shift)
    return jnp.stack([th, al])


def spin(t, direction, pitch_omega, phase_shift=0.0):
    """A sustained yaw spin (:data:`SPIN`) in ``direction`` (+-1) under a pitch swing."""
    import jax.numpy as jnp
    s = SPIN
    th = (s["pitch_offset"] + s["pitch_amp"] * jnp.sin(pitch_omega * t + phase_shift)
          + s["pitch_tone"] * jnp.sin(5.3 * t + phase_shift) + 0.05 * jnp.sin(0.7 * t))
    tau = s["ramp_tau"]
    al = (direction * s["rate"] * (t - tau * (1.0 - jnp.exp(-t / tau)))
          + s["yaw_wobble"] * jnp.sin(1.1 * t))
    return jnp.stack([th, al])


def experiment_reference(i: int, design: str = "spin"):
    """The reference ``t -> (theta_r, alpha_r)`` of experiment ``i`` of :data:`DESIGNS`."""
    import functools
    kind, *args = DESIGNS[design][i]
    if kind == "spin":
        return functools.partial(spin, direction=args[0], pitch_omega=args[1],
                                 phase_shift=1.3 * i)
    return functools.partial(excitation, phase_shift=1.3 * i)


def make_logs(rig, seed: int, design: str = "spin"):
    """The closed-loop logs ``(t, V, y, experiment)`` of :data:`X0`, one segment each."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    from heli_jax.sim import references, sensors
    from heli_jax.evaluation import scenarios

    published = hj.get_rig("quanser_2dof").params
    config = rig.config(hj.SimConfig(dt=1e-3, t_final=SEGMENT)).replace(noise_std=NOISE_STD)
    root = jax.random.key(seed)
    ts, Vs, ys, es = [], [], [], []
    for i, x0 in enumerate(X0):
        key = jax.random.fold_in(root, i)
        ref = references.from_function(experiment_reference(i, design))
        x0 = jnp.asarray(x0, jnp.float64)
        tr = hj.simulate(hj.paper_gains(jnp.float64), ref, x0,
                         x_hat0=scenarios.initial_estimates(x0, config), params=rig.params,
                         config=config, model_params=published, noise_key=key)
        if bool(tr.diverged) or bool(tr.left_range):
            raise RuntimeError(f"experiment {i} left the rig's range or diverged")
        n = tr.t.shape[0] - 1                   # the last row has no held step after it
        # The encoders' readings, drawn from the loop's own noise stream of this key.
        z = jax.vmap(lambda j: sensors.noise_draw(key, j, (2,), jnp.float64))(jnp.arange(n))
        y = sensors.measure(jnp.stack([tr.x[:n, 0], tr.x[:n, 2]]), config, z.T).T
        ts.append(np.asarray(tr.t[:n]) + i * (SEGMENT + 1.0))
        Vs.append(np.asarray(tr.V[:n]))
        ys.append(np.asarray(y))
        es += [f"run{i + 1}"] * n
    return np.concatenate(ts), np.concatenate(Vs), np.concatenate(ys), es


def log_stats(t, V, y, experiment, v_max) -> dict:
    """Per experiment: the pitch range, the mean yaw rate, the yaw voltage's time at its limit."""
    import numpy as np
    e = np.asarray(experiment)
    out = {}
    for name in dict.fromkeys(experiment):
        k = np.flatnonzero(e == name)
        th, al = y[k, 0], y[k, 1]
        out[name] = {"theta_min": float(th.min()), "theta_max": float(th.max()),
                     "mean_yaw_rate": float((al[-1] - al[0]) / (t[k[-1]] - t[k[0]])),
                     "yaw_saturated_fraction": float(np.mean(
                         np.abs(V[k, 1]) >= 0.999 * v_max[1]))}
    return out


def evaluate(rig, runs: dict, n: int, seed: int) -> dict:
    """Each run's mean ISE (from 1 s to 10 s) on ``rig``'s loop over ``n`` samples.

    ``runs`` maps a name to ``(gains, model)``: the gains run with ``model`` as
    the controller's and the observer's internal model (the model they were
    tuned on, which is what a user deploys), on the plant ``rig.params``. The
    samples are the rig-tracking case's: initial states from its box and its
    bounded random disturbance, the same for every run.
    """
    import jax
    import numpy as np
    import heli_jax as hj
    from heli_jax.sim import disturbances
    from heli_jax.evaluation import scenarios

    sc = scenarios.get("rig-tracking")
    config = rig.config(hj.SimConfig(dt=1e-3, t_final=10.0, metric_start=1.0, save_every=100))
    k_dist, k_ic, _ = scenarios.sample_keys(jax.random.key(seed), np.arange(n))
    x0 = scenarios.initial_states(k_ic, sc.ic_low, sc.ic_high)
    dist = disturbances.bounded_random(k_dist, sc.dist_bound, sc.dist_hold)
    out = {}
    for name, (gains, model) in runs.items():
        tr = hj.simulate_batch(gains, sc.reference(), x0, x_hat0=sc.observer_start(x0, config),
                               disturbance=dist, params=rig.params, config=config,
                               model_params=model)
        ise = np.asarray(tr.metrics.ise)
        out[name] = {"ise_mean": float(np.mean(ise)), "ise_median": float(np.median(ise)),
                     "rms_voltage": float(np.mean(np.asarray(hj.metrics.rms_voltage(
                         tr.metrics.effort, config.t_final)))),
                     "failed": int(np.sum(np.asarray(tr.failed)))}
    return out


def tuned_gains(opts, run):
    """``(gains, the tuning run's wall time)`` for ``opts``; a finished run is reused.

    A run that finished (``summary.json``, not interrupted) with exactly these
    settings on exactly this rig gives the same gains again; anything else is
    (re)tuned by ``run(opts)``.
    """
    import heli_jax as hj
    path = Path(opts.out_dir) / "summary.json"
    if path.exists():
        old = json.loads(path.read_text())
        if (not old.get("interrupted") and old.get("settings") == json.loads(json.dumps(
                opts.to_dict())) and old.get("rig") == json.loads(json.dumps(
                opts.rig_spec.to_dict()))):
            print(f"reusing the finished tuning run in {opts.out_dir}")
            return hj.Gains.from_dict(old["gains"]["tuned"]), old["wall_time_s"]
    summary = run(opts)
    return hj.Gains.from_dict(summary["gains"]["tuned"]), summary["wall_time_s"]


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m experiments.identify", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/identify", help="output directory")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and the samples")
    p.add_argument("--iterations", type=int, default=40, help="tuner steps per tuning run")
    p.add_argument("--eval", type=int, default=32, help="initial states of the evaluation")
    p.add_argument("--design", choices=sorted(DESIGNS), default="spin",
                   help="the logs' excitation: yaw spins under pitch swings, or multisines only")
    p.add_argument("--window", type=float, default=5.0, help="the identifier's shooting window [s]")
    p.add_argument("--no-reweight", action="store_true",
                   help="the identifier without its second, channel-reweighted pass")
    p.add_argument("--identify-only", action="store_true",
                   help="stop after the identification (no tuning, no evaluation)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Generate the logs, identify, tune three times, evaluate on the true rig."""
    args = build_parser().parse_args(argv)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir
    from heli_jax.evaluation.scenarios import check_seed
    try:
        check_seed(args.seed)
        out = prepare_output_dir(args.out)
    except (ValueError, OutputError) as e:
        print(f"experiments.identify: error: {one_line(e)}", file=sys.stderr)
        return 2
    from heli_jax.cli.runtime import configure
    configure()  # before JAX starts: CPU settings, compile cache (heli_jax/cli/runtime.py)
    import jax
    jax.config.update("jax_enable_x64", True)   # the logs are generated in float64
    import heli_jax as hj

    rig = true_rig()
    hj.save_rig(rig, out / "true_rig.toml")
    code, summary = _identify(out, args, rig)
    if code:
        return code
    if args.identify_only:
        return _write_summary(out, summary)
    jax.config.update("jax_enable_x64", False)  # the tuner's float32
    summary.update(_tune_and_evaluate(out, args, rig))
    return _write_summary(out, summary)


def _identify(out: Path, args, rig) -> tuple[int, dict]:
    """The logs and the identification: ``(the identifier's exit code, the summary so far)``."""
    from heli_jax.cli.io import staged_path   # the log is read back before the outputs move in place
    from heli_jax.identify import identification as idf
    from heli_jax.identify.logs import write_log
    from tuning import identify as cli
    t0 = time.time()
    t, V, y, exp = make_logs(rig, args.seed, args.design)
    write_log(out / "log.csv", t, V, y, exp)
    t_logs = time.time() - t0
    print(f"logs: {t.size} samples in {t_logs:.1f} s")
    t0 = time.time()
    code = cli.main(["--data", str(staged_path(out / "log.csv")), "--rig", "quanser_2dof",
                     "--out", str(out / "identified"), "--window", str(args.window)]
                    + ["--no-reweight"] * args.no_reweight)
    t_ident = time.time() - t0
    if code:
        return code, {}
    ident = json.loads(staged_path(out / "identified" / "identify.json").read_text())
    truth = idf.combinations(rig.params)
    recovery = {n: {"true": float(truth[i]), "identified": ident["combinations"][n]["value"],
                    "rel_error": ident["combinations"][n]["value"] / float(truth[i]) - 1.0,
                    "rel_std": ident["combinations"][n]["rel_std"],
                    "identified_flag": ident["combinations"][n]["identified"]}
                for i, n in enumerate(idf.NAMES)}
    return 0, {"true_rig": rig.to_dict(), "recovery": recovery,
               "max_rel_error_identified": max(abs(r["rel_error"]) for r in recovery.values()
                                               if r["identified_flag"]),
               "identify_wall_s": ident["wall_time_s"], "identify_cli_wall_s": t_ident,
               "logs_wall_s": t_logs, "settings": vars(args), "noise_std": NOISE_STD,
               "multisine": MULTISINE, "spin": SPIN, "experiments": DESIGNS[args.design],
               "experiments_x0": X0, "segment_s": SEGMENT,
               "log_stats": log_stats(t, V, y, exp, rig.v_max)}


def _tune_and_evaluate(out: Path, args, rig) -> dict:
    """Tune on the published, the identified and the true model; evaluate all on the true rig."""
    import heli_jax as hj
    from heli_jax.cli.io import staged_path
    from tuning.options import TuneOptions
    from tuning.run import run
    tuned, t_tune = {}, {}
    # This run's own rig files, read back before its outputs move into place.
    identified_file = staged_path(out / "identified" / "rig.toml")
    models = {"published": hj.get_rig("quanser_2dof").params,
              "identified": hj.load_rig(identified_file).params,
              "true": rig.params}
    for name, source in (("published", {"rig": "quanser_2dof"}),
                         ("identified", {"rig_file": str(identified_file)}),
                         ("true", {"rig_file": str(staged_path(out / "true_rig.toml"))})):
        t0 = time.time()
        # The gradient steps' own answer on each model (no dominance polish): what the
        # identification's error costs the tuner, not the paper gains' dominance.
        opts = TuneOptions.create(case="rig-tracking", out=str(out / f"tune_{name}"),
                                  iterations=args.iterations, heldout=16, test=16,
                                  seed=args.seed, polish="none", **source)
        tuned[name], wall = tuned_gains(opts, run)
        t_tune[name] = {"this_invocation_s": time.time() - t0, "tuning_run_s": wall}
    runs = {"paper gains, published model": (hj.paper_gains(), models["published"]),
            **{f"tuned on {k}": (g, models[k]) for k, g in tuned.items()}}
    ev = evaluate(rig, runs, args.eval, args.seed + 1)
    base = ev["paper gains, published model"]["ise_mean"]
    gain_true = base - ev["tuned on true"]["ise_mean"]
    for k, v in ev.items():
        v["improvement"] = base - v["ise_mean"]
        v["fraction_of_true_improvement"] = (v["improvement"] / gain_true if gain_true > 0
                                             else None)
    return {"tune_wall_s": t_tune, "evaluation": ev,
            "evaluation_settings": {"case": "rig-tracking", "horizon_s": 10.0,
                                    "metric_start_s": 1.0, "samples": args.eval,
                                    "disturbance": "the case's bounded random one",
                                    "model": "each run's controller and observer use the "
                                             "model its gains were tuned on",
                                    "loop": "the true rig's (limits, encoders, 1 kHz)"},
            "gains": {k: g.to_dict() for k, (g, _) in runs.items()}}


def _write_summary(out: Path, summary: dict) -> int:
    from heli_jax.cli.io import atomic_write_bytes, write_json
    write_json(out / "summary.json", summary)
    atomic_write_bytes(out / "table.md", _table(summary).encode())
    print(_table(summary))
    return 0


def _table(s: dict) -> str:
    lines = ["| combination | true | identified | rel. error | rel. std | identified |",
             "| --- | --- | --- | --- | --- | --- |"]
    for n, r in s["recovery"].items():
        std = "-" if r["rel_std"] is None else f"{100 * r['rel_std']:.2f} %"
        lines.append(f"| {n} | {r['true']:.5g} | {r['identified']:.5g} | "
                     f"{100 * r['rel_error']:+.2f} % | {std} | {r['identified_flag']} |")
    lines += ["", "| experiment | reference | theta range [rad] | mean yaw rate [rad/s] | "
              "yaw voltage at its limit |", "| --- | --- | --- | --- | --- |"]
    for (name, st), spec in zip(s["log_stats"].items(), s["experiments"]):
        ref = (f"spin {spec[1]:+g}, pitch swing at {spec[2]:g} rad/s" if spec[0] == "spin"
               else "rig-tracking + multisine")
        lines.append(f"| {name} | {ref} | [{st['theta_min']:.3f}, {st['theta_max']:.3f}] | "
                     f"{st['mean_yaw_rate']:+.3f} | {100 * st['yaw_saturated_fraction']:.1f} % |")
    lines += ["", f"identification: {s['identify_wall_s']:.1f} s (compile included)"]
    if "evaluation" not in s:
        return "\n".join(lines) + "\n"
    lines += ["", "| gains (on the true rig) | mean ISE | improvement | share of the true-tuned "
              "improvement | failed |", "| --- | --- | --- | --- | --- |"]
    for k, v in s["evaluation"].items():
        frac = v["fraction_of_true_improvement"]
        frac = "-" if frac is None else f"{100 * frac:.1f} %"
        lines.append(f"| {k} | {v['ise_mean']:.5g} | {v['improvement']:.4g} | {frac} | "
                     f"{v['failed']} |")
    return "\n".join(lines) + "\n"

