"""Identify the Quanser Aero from its published logs and validate on a held-out log.

The fit and the validation are :mod:`heli_jax.identify.aero_fit` (its docstring gives the
model, the staging and the measure); the logs are read from ``../shared/data/quanser_aero``
(:mod:`heli_jax.identify.aero_data` says where they come from) and never copied.

    python scripts/aero_fit.py                              # train open loop + PD, validate PID
    python scripts/aero_fit.py --train open_loop,nominal_pid --validate nominal_pd
    python scripts/aero_fit.py --terms lag,gravity,tilt     # a smaller structure
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
jax.config.update("jax_enable_x64", True)

from heli_jax.identify import aero_data, aero_fit  # noqa: E402
from heli_jax.model.aero import TERMS, dumps  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", default="open_loop,nominal_pd")
    ap.add_argument("--validate", default="nominal_pid")
    ap.add_argument("--window", type=float, default=2.0, help="fit window [s]")
    ap.add_argument("--terms", default=",".join(aero_fit.FIT_TERMS),
                    help=f"comma-separated, from {','.join(TERMS)}")
    ap.add_argument("--max-nfev", default="40,120", help="evaluations: lags held, all free")
    ap.add_argument("--hold", default="tau_p",
                    help="lags kept at the rotor speeds' values in the last stage "
                         "(comma-separated: tau_p, tau_y; '' frees both)")
    ap.add_argument("--write", metavar="PATH", help="write the identified plant (TOML)")
    args = ap.parse_args(argv)
    if aero_data.find() is None:
        print(f"aero_fit: {aero_data.where_to_get()}", file=sys.stderr)
        return 2
    terms = [t for t in args.terms.split(",") if t]
    if set(terms) - set(TERMS):
        ap.error(f"--terms: unknown {sorted(set(terms) - set(TERMS))}")
    if set(args.hold.split(",")) - {"tau_p", "tau_y", ""}:
        ap.error("--hold: tau_p, tau_y or ''")
    if "reaction" in terms and "lag" not in terms:
        ap.error("--terms: reaction needs lag")
    train = args.train.split(",")
    runs = aero_fit.load_runs(train + [args.validate])
    t0 = time.perf_counter()
    final, stages = aero_fit.identify([runs[n] for n in train], terms, args.window,
                                      tuple(int(v) for v in args.max_nfev.split(",")),
                                      hold=tuple(h for h in args.hold.split(",") if h))
    print(f"identification: {time.perf_counter() - t0:.0f} s (compile included); terms: "
          f"{', '.join(sorted(terms))}")
    for name, st in stages:
        if not isinstance(st, aero_fit.FitResult):
            print(f"  {name}: tau_p {st[0]:.4f} s, tau_y {st[1]:.4f} s")
        else:
            verdict = "converged" if st.converged else "NOT converged (evaluation budget spent)"
            bounds = f"; at a bound: {', '.join(st.at_bounds)}" if st.at_bounds else ""
            print(f"  {name}: {verdict}, {st.nfev} evaluations, cost {st.cost:.5g}, "
                  f"{st.wall_s:.0f} s: {st.message}{bounds}")
    print("parameters (per unit inertia):",
          ", ".join(f"{k} {final.values[k]:.4g}" for k in aero_fit.free_names(terms)))
    print("| log | role | " + " | ".join(f"fit θ / ψ at {h:g} s [%]" for h in aero_fit.HORIZONS)
          + " |")
    print("|---|---|" + "---|" * len(aero_fit.HORIZONS))
    for name, run in runs.items():
        role = "validation (held out)" if name == args.validate else "training"
        cells = [" / ".join(f"{v:.1f}" for v in aero_fit.nrmse_fit(final.plant, run, h))
                 for h in aero_fit.HORIZONS]
        print(f"| {name} | {role} | " + " | ".join(cells) + " |")
    if "open_loop" in runs:
        run = runs["open_loop"]
        whole = aero_fit.nrmse_fit(final.plant, run, (len(run.y) - 1) * run.dt - run.dt)
        print(f"whole open-loop run: θ {whole[0]:.1f} %, ψ {whole[1]:.1f} %")
    if args.write:
        status = "converged" if final.converged else "not converged"
        at = f", at a bound: {', '.join(final.at_bounds)}" if final.at_bounds else ""
        source = (f"scripts/aero_fit.py --train {args.train} --validate {args.validate} "
                  f"--hold '{args.hold}' on the Quanser Aero logs of {aero_data.REPOSITORY} "
                  f"(commit {aero_data.COMMIT[:12]}); per unit inertia; {status}{at}")
        Path(args.write).parent.mkdir(parents=True, exist_ok=True)
        Path(args.write).write_text(dumps(final.plant, source))
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
