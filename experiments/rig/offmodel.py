"""Gains on the rig's test set in plants with what eq. (1) leaves out: rotor lag and Coulomb friction.

    python -m experiments.rig.offmodel                       # paper, tuned, LQR+I on quanser_2dof
    python -m experiments.rig.offmodel --gains robust=results/rig/quanser_2dof/robust/gains.json

The plants (:func:`plants`) are the rig's eq. (1) constants plus, through
:class:`heli_jax.model.aero.AeroPlant`, a first-order lag ``tau w' = V - w`` of
both rotors (``lag``, :data:`LAGS`) and Coulomb friction ``c tanh(v / eps)`` on
both axes (``coulomb``, :func:`tuning.samples.aero_coulomb`); the law and the observer keep
the rig's nominal model, so every controller meets an error it cannot see.
Every controller runs on the rig study's test set (:func:`experiments.rig.study.test_set`:
the same x(0), disturbances and observer start), encoders on, and is summarised by
:func:`experiments.rig.study.summarise` (the rig report's columns).

**Coulomb levels** are :func:`tuning.samples.aero_coulomb`: the Quanser Aero's
identified Coulomb accelerations (0.035 pitch, 0.267 rad/s^2 yaw, per unit inertia)
times the rig's own inertias (the 2-DOF rig has no published friction identification).
The lagged rotors start at the voltages that hold x(0) (:func:`tuning.samples.start_state`).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

LAGS = (0.05, 0.1)                 # [s] the rotor lags of the off-model plants


def plants(rig: Any, lags: tuple = LAGS) -> dict:
    """``{label: plant}``: the nominal rig, and per lag the rig with that lag and Coulomb friction."""
    from heli_jax.model.aero import AeroPlant
    from tuning.samples import aero_coulomb
    c_p, c_y = aero_coulomb(rig.params)
    out = {"nominal": rig.params}
    for tau in lags:
        out[f"lag {tau:g} s + Coulomb"] = AeroPlant.create(
            ["lag", "coulomb"], base=rig.params, tau_p=tau, tau_y=tau, c_p=c_p, c_y=c_y)
    return out


def summarise_in(plant: Any, gains: Any, law: Any, case: str, x0, dist, x_hat0, rig: Any,
                 cfg: Any) -> dict:
    """The rig study's summary of one ``(gains, law)`` on the samples ``(x0, dist, x_hat0)``
    in ``plant``: the law and the observer keep the rig's nominal model, and the lagged
    rotors start at the voltages that hold ``x0``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import heli_jax as hj
    from ..paper.setup import reference
    from tuning.samples import start_state
    from .study import summarise
    nominal = plant is rig.params
    tr = hj.simulate_batch(gains, reference(case),
                           np.asarray(start_state(jnp.asarray(x0), plant, hold=True)),
                           x_hat0=x_hat0, disturbance=dist, params=plant, config=cfg,
                           controller=law, model_params=None if nominal else rig.params)
    return summarise(jax.tree_util.tree_map(np.asarray, tr), rig, cfg, True)["summary"]


def evaluate(laws: dict, case: str, rig: Any, n_test: int = 128, seed: int = 0,
             t_final: float = 10.0, lags: tuple = LAGS) -> dict:
    """``{plant label: {controller: summary}}`` of every ``(gains, law)`` of ``laws`` on the
    test set of ``case``, encoders on, in every plant of :func:`plants`."""
    import heli_jax as hj
    from .study import test_set
    cfg = rig.config(hj.SimConfig(t_final=t_final, save_every=1), encoders=True)
    x0, dist, xh0 = test_set(case, n_test, seed, cfg)
    return {label: {name: summarise_in(plant, gains, law, case, x0, dist, xh0, rig, cfg)
                    for name, (gains, law) in laws.items()}
            for label, plant in plants(rig, lags).items()}


COLUMNS = (("ISE [rad²s]", lambda s: f"{s['ise']:.4f}"),
           ("RMS e θ / α from 2 s [mrad]", lambda s: _pair(s["rms_error"], 1e3, ".2f")),
           ("chatter p / y [V/s]", lambda s: _pair(s["chattering"], 1, ".3g")),
           ("RMS dV/dt p / y [V/s]", lambda s: _pair(s["slew_rms"], 1, ".3g")),
           ("RMS \\|V\\| [V]", lambda s: _num(s["rms_voltage"], ".2f")),
           ("ss [counts]", lambda s: _num(s.get("ss_counts_max"), ".2f")),
           ("fail", lambda s: f"{s['failed']}/{s['n']}"))


def _num(v, spec) -> str:
    return "–" if v is None else format(v, spec)


def _pair(v, scale, spec) -> str:
    return "–" if v is None else " / ".join(format(x * scale, spec) for x in v)


def table(res: dict, labels: dict) -> list[str]:
    """Markdown lines: one row per plant and controller."""
    lines = ["| plant | controller | " + " | ".join(c for c, _ in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for plant, by_name in res.items():
        for name, s in by_name.items():
            lines.append(f"| {plant} | {labels.get(name, name)} | "
                         + " | ".join(f(s) for _, f in COLUMNS) + " |")
    return lines


def ratios(res: dict, ref: str = "paper", other: str = "tuned") -> dict:
    """Per plant: ``ref``'s RMS error from 2 s over ``other``'s per channel (above 1: ``other``
    better), and ``other``'s chattering over ``ref``'s per channel (at most 1: no more)."""
    out = {}
    for plant, by_name in res.items():
        a, b = by_name.get(ref), by_name.get(other)
        if a is None or b is None or a["rms_error"] is None or b["rms_error"] is None:
            continue
        out[plant] = {"rms_error_reduction": [x / y for x, y in zip(a["rms_error"],
                                                                   b["rms_error"])],
                      "chattering_ratio": [y / x for x, y in zip(a["chattering"],
                                                                b["chattering"])]}
    return out


def _parser():
    from heli_jax.cli.io import ArgumentParser
    p = ArgumentParser(prog="python -m experiments.rig.offmodel",
                       description="Gains on a rig's test set in plants with a rotor lag and "
                                   "Coulomb friction that the model leaves out.")
    p.add_argument("--rig", default="quanser_2dof", help="a rig preset (default %(default)s)")
    p.add_argument("--case", default="rig-tracking", help="the rig case (default %(default)s)")
    p.add_argument("--tuned-dir", default=None,
                   help="where <case>/gains.json is (default results/rig/<rig>)")
    p.add_argument("--gains", action="append", default=[], metavar="NAME=PATH",
                   help="more gain sets to evaluate (repeatable); a file's lag_compensation "
                        "entry (experiments.rig.dominance --filter) filters its voltages")
    p.add_argument("--lags", default=",".join(map(str, LAGS)),
                   help="rotor lags [s] of the off-model plants (default %(default)s)")
    p.add_argument("--n-test", type=int, default=128, help="test samples (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="test-set seed (default %(default)s)")
    p.add_argument("--t-final", type=float, default=10.0, help="horizon [s] (default 10)")
    p.add_argument("--mc-n", type=int, default=500,
                   help="samples of the rig study's +-10 %% Monte Carlo per controller, on the "
                        "nominal plant's family (experiments.rig.study.monte_carlo); 0 skips "
                        "it (default %(default)s)")
    p.add_argument("--out", default=None, help="output folder (default results/rig/<rig>)")
    return p


MC_COLUMNS = ("controller", "n", "failed", "ise_mean", "ise_p95", "ss_error_mean",
              "ss_error_p95", "rms_voltage")


def mc_table(rows: list, labels: dict) -> list[str]:
    """Markdown lines of the Monte Carlo rows (steady-state errors in mrad)."""
    lines = ["| controller | N | fail | ISE mean | ISE P95 | ss mean [mrad] | ss P95 [mrad] | "
             "RMS \\|V\\| [V] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {labels.get(r['controller'], r['controller'])} | {r['n']} | "
                     f"{r['failed']} | {_num(r['ise_mean'], '.4f')} | {_num(r['ise_p95'], '.4f')} | "
                     f"{_num(r['ss_error_mean'] and 1e3 * r['ss_error_mean'], '.2f')} | "
                     f"{_num(r['ss_error_p95'] and 1e3 * r['ss_error_p95'], '.2f')} | "
                     f"{_num(r['rms_voltage'], '.2f')} |")
    return lines


def cli(argv=None) -> int:
    args = _parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()
    import heli_jax as hj
    from heli_jax.laws import lag
    from .report import LABELS
    from .study import controllers
    try:
        rig = hj.get_rig(args.rig)
        lags = tuple(float(v) for v in args.lags.split(","))
        if args.n_test < 1 or args.mc_n < 0 or not all(v > 0 for v in lags):
            raise ValueError("--n-test must be >= 1, --mc-n >= 0 and every lag > 0")
        extra = {}
        for item in args.gains:
            name, sep, path = item.partition("=")
            if not sep or not name:
                raise ValueError(f"--gains takes NAME=PATH, got {item!r}")
            # with a voltage filter searched with the gains (experiments.rig.dominance)
            extra[name] = (hj.io.load_gains(path), lag.from_gains_file(path))
        out = hj.io.prepare_output_dir(Path("results") / "rig" / rig.name if args.out is None
                                       else args.out, writes=("offmodel.md", "offmodel.json"))
    except (ValueError, OSError) as e:
        print(f"error: {hj.io.one_line(e)}", file=sys.stderr)
        return 2
    notes: list = []
    tuned_dir = Path("results") / "rig" / rig.name if args.tuned_dir is None else args.tuned_dir
    laws = {n: by_case[args.case] for n, by_case in controllers(rig, tuned_dir, notes).items()
            if args.case in by_case}
    laws.update(extra)
    t0 = time.perf_counter()
    res = evaluate(laws, args.case, rig, args.n_test, args.seed, args.t_final, lags)
    mc_rows = []
    if args.mc_n:
        from .study import monte_carlo
        cfg = rig.config(hj.SimConfig(t_final=args.t_final, save_every=1), encoders=True)
        mc_rows = [monte_carlo(args.case, n, g, law, args.mc_n, args.seed, rig, cfg)
                   for n, (g, law) in laws.items()]
    wall = time.perf_counter() - t0
    import os
    command = " ".join(["python -m experiments.rig.offmodel", *(argv if argv is not None
                                                                else sys.argv[1:])])
    from tuning.samples import aero_coulomb
    c_p, c_y = aero_coulomb(rig.params)
    head = [f"# Off-model plants: {rig.name}, {args.case}", "",
            f"Generated by `{command}` ({args.n_test} test samples, seed {args.seed}, "
            f"{args.t_final:g} s, encoders on; {wall:.0f} s at a load of "
            f"{os.getloadavg()[0]:.2f}). Plants: the rig's eq. (1), and with a first-order "
            f"rotor lag of both rotors plus Coulomb friction c_p = {c_p:.4f}, c_y = {c_y:.4f} "
            "N m (`experiments/rig/offmodel.py`); the controllers keep the nominal model.",
            *[f"Note: {n}" for n in notes], ""]
    hj.io.write_json(out / "offmodel.json", {"results": res, "ratios_paper_over": {
        n: ratios(res, "paper", n) for n in laws if n != "paper"}, "lags": lags,
        "coulomb": [c_p, c_y], "monte_carlo": mc_rows, "command": command, "wall_s": wall,
        "load_average": os.getloadavg()})
    mc = ([f"Monte Carlo: ±10 % on every rig parameter but g, {args.mc_n} samples, the "
           "controllers on the nominal model (`experiments.rig.study.monte_carlo`):", "",
           *mc_table(mc_rows, LABELS), ""] if mc_rows else [])
    lines = head + table(res, LABELS) + [""] + mc
    hj.io.atomic_write_bytes(out / "offmodel.md", "\n".join(lines).encode())
    print("\n".join(table(res, LABELS) + [""] + mc))
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(cli, "experiments.rig.offmodel")
