"""The tuning loop behind ``python -m tuning.optimize`` (see that module for the CLI)."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import jax

from heli_jax.io import atomic_write_bytes, write_csv, write_json

HISTORY_FIELDS = ["iteration", "train_cost", "heldout_cost", "grad_norm", "grad_norm_median",
                  "grad_norm_max", "n_finite", "skipped", "lr", "wall_time"]


def _schedule(opts: dict):
    """Learning rate against iteration (evaluated in Python, passed to the step as an array)."""
    import optax
    lr, n = opts["lr"], opts["iterations"]
    if opts["schedule"] == "constant":
        return optax.constant_schedule(lr)
    if opts["schedule"] == "cosine":
        return optax.cosine_decay_schedule(lr, n, alpha=0.1)
    return optax.exponential_decay(lr, transition_steps=n, decay_rate=0.1)


def _finite_gains(gains: Any) -> bool:
    import numpy as np
    return all(np.all(np.isfinite(np.asarray(g))) for g in gains)


def _save_checkpoint(path: Path, state: dict) -> None:
    import io as _io
    import numpy as np
    leaves = jax.tree_util.tree_leaves((state["theta"], state["opt_state"], state["best_theta"]))
    meta = json.dumps({k: state[k] for k in ("iteration", "best_heldout", "best_iteration",
                                             "history", "opts", "norm_samples", "elapsed",
                                             "diagnostics")})
    buf = _io.BytesIO()
    np.savez(buf, meta=np.array(meta), **{f"leaf{i}": np.asarray(x) for i, x in enumerate(leaves)})
    atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path: Path, template: tuple) -> dict:
    import numpy as np
    import jax.numpy as jnp
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        n = len([k for k in z.files if k.startswith("leaf")])
        leaves = [jnp.asarray(z[f"leaf{i}"]) for i in range(n)]
    treedef = jax.tree_util.tree_structure(template)
    theta, opt_state, best_theta = jax.tree_util.tree_unflatten(treedef, leaves)
    return dict(meta, theta=theta, opt_state=opt_state, best_theta=best_theta)


def run(opts: dict) -> dict:
    """Run (or resume) a tuning job; returns the summary dict. See :mod:`tuning.optimize`."""
    if opts["precision"] == "float64":
        jax.config.update("jax_enable_x64", True)
    import numpy as np
    import jax.numpy as jnp
    from tqdm.auto import tqdm

    import heli_jax as hj
    from heli_jax import cost
    from . import plots
    from .problem import (Problem, calibrate, make_evaluate, make_train_step, sample_batch,
                          summarize)
    from .optimize import RESUME_KEYS

    out = Path(opts["out"])
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    problem = Problem(case=opts["case"], horizon=opts["horizon"],
                      eval_horizon=opts["eval_horizon"], dt=opts["dt"], v_max=opts["v_max"],
                      ic_spread=opts["ic_spread"], dist_bound=opts["dist_bound"],
                      tune_D=opts["tune_D"], clip_factor=opts["clip_factor"],
                      estimator=opts["estimator"])
    root = jax.random.key(opts["seed"])
    k_train, k_held, k_test, k_cal = (jax.random.fold_in(root, i) for i in range(4))
    held = sample_batch(k_held, opts["heldout"], problem)
    cal = sample_batch(k_cal, opts["batch"], problem)
    refs = calibrate(cal, problem, problem.train_config)
    held_refs = calibrate(held, problem, problem.eval_config)
    # Strongly typed arrays of one dtype: the jitted step then sees the same
    # abstract types on every call, whatever the values.
    dtype = jnp.result_type(float)
    weights = cost.CostWeights(*(jnp.asarray(opts[k], dtype) for k in ("rho", "w_sat", "w_obs")))
    step_refs = cost.CostRefs(*(jnp.asarray(v, dtype) for v in refs))
    schedule = _schedule(opts)
    from .problem import OPTIMIZER as optimizer
    step = make_train_step(problem, opts["batch"])
    evaluate = make_evaluate(problem)
    box = problem.box
    theta0 = cost.to_log(hj.paper_gains(), box)

    def heldout(theta, batch=held, batch_refs=held_refs):
        traj = evaluate(cost.from_log(theta), batch)
        return summarize(traj, batch_refs, weights, problem), traj

    ckpt_path = out / "checkpoint.npz"
    state = dict(theta=theta0, opt_state=optimizer.init(theta0), best_theta=theta0,
                 iteration=0, best_heldout=math.inf, best_iteration=0, history=[],
                 opts={k: opts[k] for k in RESUME_KEYS}, norm_samples=[], elapsed=0.0,
                 diagnostics={})
    if opts["resume"]:
        if not ckpt_path.exists():
            raise SystemExit(f"tuning.optimize: error: --resume but no checkpoint at {ckpt_path}")
        loaded = _load_checkpoint(ckpt_path, (state["theta"], state["opt_state"],
                                              state["best_theta"]))
        diff = {k: (loaded["opts"].get(k), opts[k]) for k in RESUME_KEYS
                if loaded["opts"].get(k) != opts[k]}
        if diff:
            raise SystemExit(f"tuning.optimize: error: checkpoint settings differ: {diff}")
        state.update(loaded)
        t_start -= state["elapsed"]
        print(f"resuming from iteration {state['iteration']} ({ckpt_path})")

    paper_summary, paper_traj = heldout(theta0)
    diagnostics: dict[str, Any] = state["diagnostics"]
    if opts["fd_check"] != "none" and state["iteration"] == 0:
        diagnostics["start"] = gradient_check(theta0, problem, opts, k_train, refs, weights,
                                              heldout)
    if state["iteration"] == 0:
        state["best_heldout"] = paper_summary["cost"]
        state["history"].append(dict(iteration=0, heldout_cost=paper_summary["cost"],
                                     wall_time=time.time() - t_start))

    theta, opt_state = state["theta"], state["opt_state"]
    interrupted = False
    bar = tqdm(total=opts["iterations"], initial=state["iteration"], desc="tuning",
               disable=not opts["progress"], unit="it")
    try:
        for it in range(state["iteration"], opts["iterations"]):
            lr = jnp.asarray(schedule(it), dtype)
            theta, opt_state, so = step(theta, opt_state, jax.random.fold_in(k_train, it),
                                        step_refs, weights, lr)
            norms = np.asarray(so.norms)
            fin = norms[np.isfinite(norms)]
            row = dict(iteration=it + 1, train_cost=float(so.cost), grad_norm=float(so.grad_norm),
                       grad_norm_median=float(np.median(fin)) if fin.size else math.nan,
                       grad_norm_max=float(np.max(fin)) if fin.size else math.nan,
                       n_finite=int(so.n_finite), skipped=int(so.skipped),
                       lr=float(schedule(it)))
            state["norm_samples"].extend(float(v) for v in norms)
            if row["skipped"]:
                tqdm.write(f"iteration {it + 1}: non-finite gradient, step skipped")
            if (it + 1) % opts["eval_every"] == 0 or it + 1 == opts["iterations"]:
                s, _ = heldout(theta)
                row["heldout_cost"] = s["cost"]
                tqdm.write(f"iteration {it + 1}: held-out cost {s['cost']:.4f}, "
                           f"ISE {s['ise']:.4f}, RMS |V| {s['rms_voltage']:.1f} V")
                if math.isfinite(s["cost"]) and s["cost"] < state["best_heldout"] \
                        and _finite_gains(cost.from_log(theta)):
                    state.update(best_heldout=s["cost"], best_theta=theta, best_iteration=it + 1)
            row["wall_time"] = time.time() - t_start
            state["history"].append(row)
            state.update(theta=theta, opt_state=opt_state, iteration=it + 1,
                         elapsed=time.time() - t_start)
            bar.update(1)
            bar.set_postfix(train=f"{row['train_cost']:.3f}",
                            heldout=f"{state['best_heldout']:.3f}")
            if (it + 1) % opts["checkpoint_every"] == 0:
                _save_checkpoint(ckpt_path, state)
    except KeyboardInterrupt:
        interrupted = True
        tqdm.write("interrupted: saving the best gains so far")
    finally:
        bar.close()
    _save_checkpoint(ckpt_path, state)

    best_theta = state["best_theta"]
    best = cost.from_log(best_theta)
    tuned_summary, tuned_traj = heldout(best_theta)
    if opts["fd_check"] == "both" and not interrupted:
        diagnostics["end"] = gradient_check(theta, problem, opts, k_train, refs, weights, heldout)
    test = sample_batch(k_test, opts["test"], problem)
    test_refs = calibrate(test, problem, problem.eval_config)
    test_paper, _ = heldout(theta0, test, test_refs)
    test_tuned, _ = heldout(best_theta, test, test_refs)

    norms = np.asarray(state["norm_samples"])
    norms = norms[np.isfinite(norms)]
    summary = {
        "case": opts["case"], "interrupted": interrupted,
        "iterations_done": state["iteration"], "best_iteration": state["best_iteration"],
        "wall_time_s": time.time() - t_start,
        "rollouts": state["iteration"] * opts["batch"],
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind} x{len(jax.devices())}",
        "gains": {"paper": hj.paper_gains().to_dict(), "tuned": best.to_dict()},
        "heldout": {"paper": paper_summary, "tuned": tuned_summary,
                    "ise_reduction": paper_summary["ise"] / tuned_summary["ise"],
                    "rms_voltage_ratio": tuned_summary["rms_voltage"] / paper_summary["rms_voltage"]},
        "test": {"paper": test_paper, "tuned": test_tuned,
                 "ise_reduction": test_paper["ise"] / test_tuned["ise"],
                 "rms_voltage_ratio": test_tuned["rms_voltage"] / test_paper["rms_voltage"]},
        "gradient": {
            "estimator": opts["estimator"], "clip_factor": opts["clip_factor"],
            "per_sample_norm": {q: float(np.percentile(norms, p)) if norms.size else None
                                for q, p in (("min", 0), ("median", 50), ("p95", 95),
                                             ("max", 100))},
            "skipped_steps": int(sum(r.get("skipped", 0) for r in state["history"])),
            "fd_check": diagnostics,
        },
        "cost": {"rho": opts["rho"], "w_sat": opts["w_sat"], "w_obs": opts["w_obs"],
                 "train_refs": refs._asdict(), "heldout_refs": held_refs._asdict()},
        "settings": opts,
    }
    if _finite_gains(best):
        write_json(out / "gains.json", dict(best.to_dict(), case=opts["case"],
                                            source="tuning.optimize",
                                            heldout_cost=state["best_heldout"]))
    write_csv(out / "history.csv", state["history"], HISTORY_FIELDS)
    write_json(out / "summary.json", summary)
    plots.trajectories(out / "trajectories.png", paper_traj, tuned_traj, opts["case"])
    plots.cost_history(out / "cost.png", state["history"])
    _print_summary(summary, out)
    return summary


def gradient_check(theta, problem, opts, k_train, refs, weights, heldout) -> dict:
    """Cosine between the training gradient and central FDs of the held-out cost.

    The training gradient is taken on the first training batch (truncated
    horizon); the finite differences are of the held-out cost on the full
    horizon, i.e. of what the tuner is meant to lower.
    """
    import numpy as np
    from heli_jax import cost
    from .problem import per_sample_grads

    grads = per_sample_grads(theta, jax.random.fold_in(k_train, 0), refs, weights, problem,
                             opts["batch"])
    robust, _, _ = cost.robust_mean(grads, opts["clip_factor"])
    plain, _, _ = cost.robust_mean(grads, float("inf"))
    mask = np.concatenate([np.ravel(m) for m in problem.mask]) > 0
    flat = lambda g: np.concatenate([np.ravel(np.asarray(x)) for x in g])[mask]
    base = [np.asarray(x) for x in theta]
    sizes = [b.size for b in base]
    fd = []
    h = opts["fd_step"]
    for j in np.flatnonzero(mask):
        vals = []
        for sgn in (1.0, -1.0):
            vec = np.concatenate([b.ravel() for b in base])
            vec[j] += sgn * h
            parts = np.split(vec, np.cumsum(sizes)[:-1])
            th = type(theta)(*(jax.numpy.asarray(p) for p in parts))
            vals.append(heldout(th)[0]["cost"])
        fd.append((vals[0] - vals[1]) / (2 * h))
    fd = np.asarray(fd)
    cos = lambda a, b: float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))
    return {"cos_robust_vs_fd": cos(flat(robust), fd), "cos_mean_vs_fd": cos(flat(plain), fd),
            "fd_heldout_grad": fd.tolist(), "robust_train_grad": flat(robust).tolist(),
            "fd_step": h}


def _print_summary(s: dict, out: Path) -> None:
    h, t = s["heldout"], s["test"]
    print(f"\n{s['case']}: {s['iterations_done']} iterations in {s['wall_time_s']:.0f} s "
          f"(best at {s['best_iteration']})")
    print(f"{'':18s}{'paper':>12s}{'tuned':>12s}")
    for k, label in (("ise", "held-out ISE"), ("rms_voltage", "RMS |V| [V]"),
                     ("peak_voltage", "peak |V| [V]"), ("settling_time", "settling [s]"),
                     ("ss_error", "ss error [rad]")):
        print(f"{label:18s}{h['paper'][k]:12.4g}{h['tuned'][k]:12.4g}")
    print(f"ISE reduction: held-out {h['ise_reduction']:.2f}x, test {t['ise_reduction']:.2f}x; "
          f"RMS voltage ratio {h['rms_voltage_ratio']:.2f}")
    fd = s["gradient"]["fd_check"].get("start")
    if fd:
        print(f"gradient vs finite differences (cosine): robust {fd['cos_robust_vs_fd']:.3f}, "
              f"plain mean {fd['cos_mean_vs_fd']:.3f}")
    print(f"results written to {out}/")
