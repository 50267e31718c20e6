"""Forward throughput and the grad/forward ratio of two checkouts, measured in one run.

    python scripts/ab_speed.py OLD_CHECKOUT NEW_CHECKOUT [--rounds 3]

Each round runs one fresh process per checkout, alternately, on the same
workload (the benchmark's: paper gains, tracking, batch 256, 2 s at dt = 1 ms,
float32, Eigen single-threaded) and reports the best round of each: a comparison on a
shared machine needs the two measured side by side, not against a stored file.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, time, sys
import jax, jax.numpy as jnp
import heli_jax as hj
from experiments.benchmark.workload import workload
w = workload(256, "float32", 2.0)
args = (w["gains"], w["reference"], w["x0"], w["x_hat0"], w["disturbance"], w["params"])
cfg = w["config"]
fwd = jax.jit(lambda g: hj.rollout(g, *args[1:], cfg).metrics.ise.sum())
grad = jax.jit(jax.grad(lambda g: hj.rollout(g, *args[1:], cfg.replace(adjoint="recompute")).metrics.ise.sum()))
out = {}
for name, f in (("forward", fwd), ("grad", grad)):
    jax.block_until_ready(f(args[0]))
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter(); jax.block_until_ready(f(args[0])); best = min(best, time.perf_counter() - t0)
    out[name] = best
steps = 256 * cfg.n_steps
print(json.dumps({"steps_per_s": steps / out["forward"], "grad_over_forward": out["grad"] / out["forward"]}))
"""


def measure(checkout: str) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(checkout), HELI_JAX_COMPILE_CACHE="0",
               XLA_FLAGS="--xla_cpu_multi_thread_eigen=false")
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=checkout,
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    runs = {"old": [], "new": []}
    for _ in range(a.rounds):
        for name in ("old", "new"):
            runs[name].append(measure(getattr(a, name)))
    best = {k: {"steps_per_s": max(r["steps_per_s"] for r in v),
                "grad_over_forward": min(r["grad_over_forward"] for r in v)} for k, v in runs.items()}
    for k, v in best.items():
        print(f"{k}: {v['steps_per_s'] / 1e6:.2f} M trajectory-steps/s forward, "
              f"grad/forward {v['grad_over_forward']:.2f}")
    print(f"new/old: throughput {best['new']['steps_per_s'] / best['old']['steps_per_s']:.3f}, "
          f"grad/forward {best['new']['grad_over_forward'] / best['old']['grad_over_forward']:.3f}"
          f" (load {open('/proc/loadavg').read().split()[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
