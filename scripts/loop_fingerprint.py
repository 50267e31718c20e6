"""Fingerprint of the closed loop: trajectories and gradients of every loop option, to compare two checkouts.

    python scripts/loop_fingerprint.py OUT.npz              # in each checkout (PYTHONPATH=it)
    python scripts/loop_fingerprint.py --compare A.npz B.npz

The continuous, held and sampled loops (encoders, noise, saturation, both
adjoints), Euler with estimated angles and remat, a batch with one noise key per
sample, the lab's LQR+I, the SMC baseline and a mismatched model: the states,
voltages, ISE and slew, and d ISE / d (T, kappa). ``--compare`` lists every
array that differs, with its largest difference.
"""
import sys

import numpy as np


def fingerprint(path: str) -> None:
    import jax
    import jax.numpy as jnp
    import heli_jax as hj
    out = {}
    g = hj.paper_gains()
    ref = hj.references.sinusoid()
    x0 = jnp.array([0.3, 0.0, 0.2, 0.0])
    cfgs = {
     "cont": hj.SimConfig(t_final=0.5, save_every=5),
     "zoh": hj.SimConfig(t_final=0.5, control="zoh", v_max=(24.0, 15.0)),
     "samp": hj.SimConfig(t_final=0.5, control="sampled", control_every=2, encoder_step=(0.0015, 0.0008),
                           noise_std=(0.001, 0.001), v_max=(24.0, 15.0)),
     "samp_rc": hj.SimConfig(t_final=0.5, control="sampled", control_every=2, encoder_step=(0.0015, 0.0008), v_max=(24.0, 15.0), adjoint="recompute"),
     "euler": hj.SimConfig(t_final=0.2, integrator="euler", angles="estimated", remat=True, save_every=10),
    }
    for name, c in cfgs.items():
        kw = dict(noise_key=jax.random.key(1)) if c.noise_std else {}
        t = hj.simulate(g, ref, x0, config=c, **kw)
        out[name + "_x"] = np.asarray(t.x); out[name + "_V"] = np.asarray(t.V); out[name + "_ise"] = np.asarray(t.metrics.ise)
        out[name + "_slew"] = np.asarray(t.metrics.slew_p)
        f = lambda gg: hj.simulate(gg, ref, x0, config=c, **kw).metrics.ise
        gr = jax.grad(f)(g)
        out[name + "_gT"] = np.asarray(gr.T); out[name + "_gk"] = np.asarray(gr.kappa)
    tb = hj.simulate_batch(g, ref, jnp.stack([x0, 2 * x0, -x0]), config=cfgs["samp"], noise_key=jax.random.split(jax.random.key(2), 3))
    out["batch_x"] = np.asarray(tb.x)
    law = hj.lqr_i.lqr_i(hj.PlantParams()) if hasattr(hj.lqr_i, "lqr_i") else None
    if law is not None:
        c = hj.SimConfig(t_final=0.3, control="sampled", v_max=(24.0, 15.0))
        t = hj.simulate(g, ref, x0, config=c, controller=law)
        out["lqri_x"] = np.asarray(t.x)
    t = hj.simulate(g, ref, x0, config=cfgs["cont"], controller=hj.baselines.sliding_mode())
    out["smc_x"] = np.asarray(t.x)
    t = hj.simulate(g, ref, x0, config=cfgs["cont"], model_params=hj.PlantParams(m=1.2))
    out["mis_x"] = np.asarray(t.x)
    np.savez(path, **out)


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    diff = [k for k in a if k not in b or not np.array_equal(a[k], b[k])]
    for k in diff:
        print(f"{k}: differs" + (f" by up to {np.max(np.abs(a[k] - b[k])):.3g}" if k in b else " (missing)"))
    print(f"{len(a) - len(diff)} of {len(a)} arrays bit-identical")
    return 1 if diff else 0


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    fingerprint(sys.argv[1])
