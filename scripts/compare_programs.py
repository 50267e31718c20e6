"""Whether two checkouts compile the same forward and gradient programs of the loop.

    python scripts/compare_programs.py OLD_CHECKOUT NEW_CHECKOUT

Each checkout, in a fresh process, compiles the workload of ``scripts/ab_speed.py``
(paper gains, tracking, batch 256, 2 s, float32: the batch-last ``rollout``'s ISE and
its gradient with the recomputing adjoint) and prints XLA's compiled text without
names, metadata and source locations. The same text means the same instructions,
hence the same run time whatever a timing on a loaded machine says.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile

CHILD = r"""
import re, sys, jax
import heli_jax as hj
from experiments.benchmark.workload import workload
w = workload(256, "float32", 2.0)
args = (w["gains"], w["reference"], w["x0"], w["x_hat0"], w["disturbance"], w["params"])
cfg = w["config"]
fwd = jax.jit(lambda g: hj.rollout(g, *args[1:], cfg).metrics.ise.sum())
grad = jax.jit(jax.grad(lambda g: hj.rollout(g, *args[1:],
                                              cfg.replace(adjoint="recompute")).metrics.ise.sum()))
def clean(text):
    text = re.sub(r", metadata=\{[^}]*\}", "", text)
    text = re.sub(r"%[\w.\-]+", "%v", text)
    return "\n".join(l for l in text.splitlines()
                     if not re.match(r'^\s*\d+ ("/|\{)', l)
                     and not any(k in l for k in ("FileNames", "FunctionNames",
                                                  "FileLocations", "StackFrames")))
with open(sys.argv[1], "w") as f:
    for name, fn in (("forward", fwd), ("gradient", grad)):
        f.write(f"### {name}\n" + clean(fn.lower(args[0]).compile().as_text()) + "\n")
"""


def programs(checkout: str, path: str) -> None:
    env = dict(os.environ, PYTHONPATH=checkout, JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", CHILD, path], cwd=checkout, env=env, check=True)


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        texts = []
        for i, checkout in enumerate(sys.argv[1:]):
            programs(os.path.abspath(checkout), f"{tmp}/{i}.txt")
            with open(f"{tmp}/{i}.txt") as f:
                texts.append(f.read().split("### ")[1:])
    for (a, b) in zip(*texts):
        name = a.split("\n", 1)[0]
        same = a == b
        print(f"{name}: {'the same' if same else 'DIFFERENT'} compiled program "
              f"({a.count(chr(10))} and {b.count(chr(10))} lines)")
    return 0 if all(a == b for a, b in zip(*texts)) else 1


if __name__ == "__main__":
    sys.exit(main())
