"""What the closed loop costs to compile against what it costs to run: RK4 inline or in a loop,
and the scans unrolled.

    python scripts/compile_cost.py                   # 3 alternating rounds, about 4 minutes
    python scripts/compile_cost.py --rounds 1 --batch 64

Every forward closed-loop program holds the vector field (TSC + plant + NSO)
once per RK4 stage, and its gradient more; compiles are most of the test
suite's time. This script measures two structural alternatives beside the
library (inline RK4, every ``lax.scan`` rolled): ``loop``, RK4's three later
stages in a ``lax.fori_loop`` (one copy of the vector field in place of three,
the same arithmetic in the same order), and ``unroll2``, every ``lax.scan``
unrolled by two (``unroll=2``: two steps per loop trip, the loop overhead halved
and the program's loop body twice as large). Each measurement runs in a fresh
interpreter, the variants alternate round by round (the machine's speed
drifts), and the table gives the median of the rounds and each variant's ratio
to the library:

* ``compile``: XLA backend seconds (JAX's ``backend_compile_duration`` event)
  of the largest program of the README's forward ``simulate`` and of its
  8-sample ``value_and_grad`` of the mean ISE (0.5 s horizon);
* ``run``: seconds per call, best of 5, of one 20 000-step trajectory, of a
  ``simulate_batch`` of ``--batch`` samples over 2 000 steps, and of that
  batch's ``value_and_grad`` with the recompute adjoint (the tuner's).

The XLA flags are the caller's (``XLA_FLAGS``): the test suite compiles with
``--xla_cpu_use_fusion_emitters=false`` (``tests/conftest.py``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

WORKER = r"""
import json, sys, time
import jax, jax.monitoring, jax.numpy as jnp
import heli_jax as hj
from heli_jax import integrators

compiled = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, d, **k: compiled.append(d) if e == "/jax/core/compile/backend_compile_duration" else None)


def rk4_loop(vf, dt):
    # The library's rk4 with k2..k4 in a loop: acc = ((k1 + 2 k2) + 2 k3) + k4, as inline.
    def step(t, z):
        k1, aux = vf(t, z)
        dtype = jnp.result_type(t)

        def body(i, c):
            k, acc = c
            h = jnp.where(i == 2, 1.0, 0.5).astype(dtype) * dt
            w = jnp.where(i == 2, 1.0, 2.0).astype(dtype)
            kn, _ = vf(t + h, jax.tree_util.tree_map(lambda ki, zi: zi + h * ki, k, z))
            return kn, jax.tree_util.tree_map(lambda a, b: a + w * b, acc, kn)

        _, acc = jax.lax.fori_loop(0, 3, body, (k1, k1))
        return jax.tree_util.tree_map(lambda zi, a: zi + (dt / 6.0) * a, z, acc), aux
    return step


variant, batch = sys.argv[1], int(sys.argv[2])
if variant == "loop":
    integrators.rk4 = rk4_loop          # what RK4() calls
elif variant.startswith("unroll"):
    _scan, _by = jax.lax.scan, int(variant[len("unroll"):])
    def scan(f, init, xs=None, length=None, **kw):
        kw.setdefault("unroll", _by)    # every scan: the rollout's steps and blocks, the adjoint's
        return _scan(f, init, xs, length=length, **kw)
    jax.lax.scan = scan                 # looked up at each call by heli_jax.sim
gains, ref, x0 = hj.paper_gains(), hj.scenarios.reference("tracking"), jnp.array(hj.PAPER_X0)
out = {}

# The README example's programs: forward and 8-sample value_and_grad.
cfg = hj.SimConfig(t_final=0.5, save_every=10)
keys = jax.random.split(jax.random.key(0), 8)
x0s = x0 + 0.1 * jax.random.normal(jax.random.key(1), (8, 4))
def ise(g, key, x):
    return hj.simulate(g, ref, x, config=cfg,
                       disturbance=hj.disturbances.bounded_random(key, bound=2.0)).metrics.ise
mean_ise = lambda g: jnp.mean(jax.vmap(ise, in_axes=(None, 0, 0))(g, keys, x0s))
for name, f in (("compile forward", jax.jit(lambda g: hj.simulate(g, ref, x0, config=cfg))),
                ("compile value_and_grad", jax.jit(jax.value_and_grad(mean_ise)))):
    compiled.clear()
    value = jax.block_until_ready(f(gains))
    out[name] = max(compiled)         # the closed loop (the rest: small helpers)
out["state"] = value[0].tolist()      # the README's ISE, to compare the variants

def best(f):
    jax.block_until_ready(f(gains))
    times = []
    for _ in range(5):
        t = time.perf_counter(); jax.block_until_ready(f(gains)); times.append(time.perf_counter() - t)
    return min(times)

long = hj.SimConfig(t_final=20.0, save_every=10)
out["run one, 20 000 steps"] = best(jax.jit(lambda g: hj.simulate(g, ref, x0, config=long)))
xb = x0 + 0.1 * jax.random.normal(jax.random.key(1), (batch, 4))
dist = hj.disturbances.bounded_random(jax.random.split(jax.random.key(0), batch), bound=2.0)
short = hj.SimConfig(t_final=2.0, save_every=10)
out[f"run batch {batch}, 2 000 steps"] = best(jax.jit(
    lambda g: hj.simulate_batch(g, ref, xb, config=short, disturbance=dist)))
adj = short.replace(adjoint="recompute")
out[f"run value_and_grad, batch {batch}"] = best(jax.jit(jax.value_and_grad(
    lambda g: jnp.mean(hj.simulate_batch(g, ref, xb, config=adj, disturbance=dist).metrics.ise))))
print(json.dumps(out))
"""


VARIANTS = {"library": "library", "loop": "RK4 in a loop", "unroll2": "scans unrolled x2"}


def measure(variant: str, batch: int) -> dict:
    """One fresh interpreter's numbers for ``variant`` (one of :data:`VARIANTS`)."""
    res = subprocess.run([sys.executable, "-c", WORKER, variant, str(batch)], env=os.environ,
                         capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        raise SystemExit(f"the {variant} worker failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    ap.add_argument("--batch", type=int, default=256, help="batch of the run rows (default 256)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.batch < 1:
        ap.error("--rounds and --batch must be positive")
    rows: dict = {v: [] for v in VARIANTS}
    for r in range(args.rounds):
        for variant in rows:
            rows[variant].append(measure(variant, args.batch))
            print(f"round {r + 1}/{args.rounds}: {variant} done", file=sys.stderr)
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, median of {args.rounds} round(s)")
    others = [v for v in VARIANTS if v != "library"]
    print("| seconds | " + " | ".join(VARIANTS.values()) + " | "
          + " | ".join(f"{v} / library" for v in others) + " |")
    print("|---|" + "---:|" * (len(VARIANTS) + len(others)))
    states = {v: [m.pop("state") for m in ms] for v, ms in rows.items()}
    for key in rows["library"][0]:
        med = {v: statistics.median(m[key] for m in ms) for v, ms in rows.items()}
        print(f"| {key} | " + " | ".join(f"{med[v]:.3f}" for v in VARIANTS) + " | "
              + " | ".join(f"{med[v] / med['library']:.2f}" for v in others) + " |")
    ref = states["library"][0]
    for v, ss in states.items():
        spread = max(abs(a - ref) / abs(ref) for a in ss)
        print(f"the README's mean ISE, {v}: {ss[0]:.9g}, largest relative difference from the "
              f"library's {spread:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
