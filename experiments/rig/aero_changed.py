"""A changed Quanser Aero re-identified from its closed-loop logs alone (synthetic study).

    python -m experiments.rig.aero_changed [--out results/rig/quanser_aero/changed]

The lab's PD and PID laws estimated from the real ``nominal_pd`` / ``nominal_pid`` logs;
an added mass and an added yaw brake built from the identified nominal plant; their
logs under both laws; each re-identified from its PID log alone (and from its PD log
alone) starting from the nominal plant, as ``tuning.identify_aero --start`` does, and
validated on the other (:mod:`heli_jax.studies.aero_changed`). Writes into ``--out``:

* ``table.md`` -- the laws' gains and R^2, the held-out fits, the recovered coefficients;
* ``aero_changed.json`` -- the same numbers, the truth and every stage;
* ``overlay.png`` -- each condition's held-out log against the nominal and the
  re-identified plant's predictions at H = 2 s;
* ``logs/<condition>_<law>.csv`` -- the synthetic logs in the project's CSV columns,
  what ``tuning.identify_aero --data`` reads (not committed: they are regenerated).

Exit status: 0, or 2 on bad input or missing logs.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from heli_jax.cli.io import ArgumentParser

PLANT = "results/rig/quanser_aero/identified_plant.toml"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m experiments.rig.aero_changed",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--plant", default=PLANT, help="the nominal plant (a plant TOML)")
    p.add_argument("--root", default=None, help="the folder of the real logs")
    p.add_argument("--out", default="results/rig/quanser_aero/changed", help="output folder")
    p.add_argument("--prior", type=float, default=None, help="the re-identification's prior "
                   "weight (tuning.identify_aero --prior); default: aero_fit.DEFAULT_PRIOR")
    p.add_argument("--free-rotors", action="store_true",
                   help="fit the rotors' coefficients one by one (tuning.identify_aero "
                        "--free-rotors)")
    p.add_argument("--t-final", type=float, default=30.0, help="log length [s]")
    p.add_argument("--seed", type=int, default=0, help="the measurement noise's seed")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from heli_jax.cli.runtime import configure
    configure()
    import jax
    jax.config.update("jax_enable_x64", True)
    from heli_jax.cli.io import OutputError, one_line, prepare_output_dir
    from heli_jax.identify import aero_data, aero_fit, lab_laws
    from heli_jax.model import aero
    from heli_jax.studies import aero_changed as study
    if args.prior is None:
        args.prior = aero_fit.DEFAULT_PRIOR
    try:
        if not args.prior >= 0 or not args.t_final > 6.0:
            raise ValueError(f"--prior must be >= 0 and --t-final > 6 s (the step is at 5 s), "
                             f"got {args.prior}, {args.t_final}")
        nominal = aero.load(args.plant)
        root = Path(args.root) if args.root else aero_data.find()
        if root is None:
            raise ValueError(aero_data.where_to_get())
        out = prepare_output_dir(args.out, writes=("table.md", "aero_changed.json",
                                                   "overlay.png", "logs"),
                                 reads=(args.plant, str(root)))
        fits = {law: lab_laws.fit_law(lab_laws.read_closed_loop(root / f"nominal_{law}"),
                                      law == "pid") for law in ("pid", "pd")}
    except (ValueError, OSError, OutputError) as e:
        print(f"experiments.rig.aero_changed: error: {one_line(e)}", file=sys.stderr)
        return 2
    laws = {k: lab_laws.law_of(f) for k, f in fits.items()}
    t0 = time.perf_counter()
    results = {}
    keys = jax.random.split(jax.random.key(args.seed), len(study.CONDITIONS))
    for cond, key in zip(study.CONDITIONS, keys):
        truth = study.changed_plant(nominal, cond)
        res = study.run_condition(nominal, truth, laws, key, t_final=args.t_final,
                                  prior=args.prior, scale_rotors=not args.free_rotors)
        results[cond.name] = (cond, truth, res)
        print(f"{cond.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    wall = time.perf_counter() - t0
    from . import aero_changed_report as report
    report.write(out, args, nominal, fits, results, wall)
    print(f"wrote {out}/table.md, aero_changed.json, overlay.png, logs/ in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    from heli_jax.cli.interrupt import run_main
    run_main(main, "experiments.rig.aero_changed", complete=(0,))
