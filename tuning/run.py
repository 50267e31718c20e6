"""The tuning run behind ``python -m tuning.optimize``: set up, loop, save, report.

:func:`run` is four phases. :func:`setup` checks the output directory and
builds everything that needs no simulation (the problem, the keys, the jitted
functions, the state, loaded from ``checkpoint.npz`` on ``--resume``).
:func:`start` simulates what the loop needs (calibration, the paper gains'
held-out cost, the finite-difference check) and :func:`loop` runs the
optimiser steps. Whatever stops these two (the last step, Ctrl-C, an error),
:func:`save` then writes ``checkpoint.npz``, ``gains.json`` (the best gains
so far) and ``history.csv``. :func:`report` evaluates the best gains on the
held-out and test sets and writes ``summary.json`` and the figures; Ctrl-C
there leaves the saved files as they are. From the command line the files but
``checkpoint.npz`` are staged and moved into place only when the run
finishes (:func:`heli_jax.cli.io.output_session`): after Ctrl-C the folder keeps
the previous results and the checkpoint the best gains so far. On a rig the
lab's LQR+I runs on the same samples and loop beside the paper's and the tuned
gains, and :mod:`tuning.rig_report` writes ``table.md`` and prints the
side-by-side table.

The checkpoint stores each array under its pytree path
(``jax.tree_util.keystr``), so a state whose layout changed (a new optax, say)
fails to load with one line naming the paths, instead of loading in the wrong
order.
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from heli_jax.cli.io import atomic_write_bytes, prepare_output_dir, write_csv, write_json

from . import constraints, methods
from .dominance import polish_stage
from .evaluations import Evaluations
from .options import TuneOptions, UsageError, flag
from .reporting import print_summary

HISTORY_FIELDS = ["iteration", "train_cost", "heldout_cost", "grad_norm", "grad_norm_median",
                  "grad_norm_max", "n_finite", "skipped", "lr", "wall_time"]
CHECKPOINT_FORMAT = "heli-jax tuner checkpoint: arrays keyed by pytree path"
META_FIELDS = ("iteration", "best_heldout", "best_iteration", "history", "norm_samples",
               "elapsed", "diagnostics", "polish")
_META_TYPES = dict(iteration=int, best_heldout=(int, float), best_iteration=int, history=list,
                   norm_samples=list, elapsed=(int, float), diagnostics=dict, polish=dict)
# What a checkpoint written before a field existed holds for it.
_META_DEFAULTS = {"polish": {}}


class CheckpointError(UsageError):
    """A checkpoint that cannot be read or does not fit this run (one line, exit code 2)."""


@dataclasses.dataclass
class State:
    """What the loop changes and the checkpoint holds."""

    theta: Any                  # log-gains (Gains pytree)
    opt_state: Any              # optimiser state (its learning rate included)
    best_theta: Any             # best held-out log-gains so far
    iteration: int = 0          # optimiser steps done
    best_heldout: float = math.inf
    best_iteration: int = 0
    history: list = dataclasses.field(default_factory=list)       # rows of history.csv
    norm_samples: list = dataclasses.field(default_factory=list)  # per-sample gradient norms
    elapsed: float = 0.0        # wall time of the run so far [s]
    diagnostics: dict = dataclasses.field(default_factory=dict)   # finite-difference checks
    polish: dict = dataclasses.field(default_factory=dict)        # --polish: what it found


@dataclasses.dataclass
class Context:
    """What stays fixed during a run; ``start`` fills in the simulated part."""

    opts: TuneOptions           # read here for the run's own settings only
    out: Path
    problem: Any                # tuning.problem.Problem.from_options(opts)
    keys: dict                  # train, heldout, test, calibration
    dtype: Any
    method: Any                 # tuning.methods.from_options(opts): optimiser, batch, schedule
    step: Any
    evaluate: Any               # tuning.evaluations.Evaluations: each (gains, set, law) once
    theta0: Any                 # the case's start (the paper's gains, or its hand gains), log
    t_start: float
    held: Any = None            # held-out batch and its normalisation
    test: Any = None            # the test batch, evaluated by the report
    held_refs: Any = None
    held_weights: Any = None    # the held-out set's weights (its own chattering budget)
    refs: Any = None            # training normalisation (calibration batch)
    step_refs: Any = None
    weights: Any = None
    paper: Any = None           # (held-out summary, trajectories) of the paper's gains
    lab_law: Any = None         # the lab's LQR+I on a rig with a sampled loop, else None
    lab: Any = None             # (held-out summary, trajectories) of the LQR+I
    chatter: Any = None         # the chattering budget: source, budget, paper's level

    def heldout(self, theta, batch=None, refs=None, weights=None) -> tuple[dict, Any]:
        """Summary and trajectories of ``theta`` on ``batch`` (default: the held-out set)."""
        from heli_jax.evaluation import cost
        from . import problem as tp
        batch, refs, weights = self._set(batch, refs, weights)
        traj = self.evaluate(cost.from_log(theta), batch)
        return tp.summarize(traj, refs, weights, self.problem), traj

    def lab_heldout(self, batch=None, refs=None, weights=None) -> tuple[dict, Any]:
        """Summary and trajectories of the lab's LQR+I on ``batch`` (same samples, same loop)."""
        import heli_jax as hj
        from . import problem as tp
        batch, refs, weights = self._set(batch, refs, weights)
        traj = self.evaluate(hj.paper_gains(), batch, self.lab_law)   # the gains are unused
        return tp.summarize(traj, refs, weights, self.problem), traj

    def _set(self, batch, refs, weights) -> tuple:
        """``(batch, refs, weights)`` of an evaluation, the held-out set's by default."""
        return (self.held if batch is None else batch, self.held_refs if refs is None else refs,
                (self.held_weights or self.weights) if weights is None else weights)


def run(opts: TuneOptions) -> dict:
    """Run (or resume) a tuning job; returns the summary dict (see :mod:`tuning.optimize`).

    Raises:
      heli_jax.cli.io.OutputError: if the output directory cannot be written
        (before any simulation).
      UsageError: for a checkpoint that is missing, unreadable or made with
        other settings (with ``--resume``).
    """
    ctx, state = setup(opts)
    interrupted = False
    try:
        start(ctx, state)
        loop(ctx, state)
        polish_stage(ctx, state)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: saving the best gains so far in checkpoint.npz "
              "(--resume continues from it)", flush=True)
    finally:
        save(ctx, state)
    brief = {"case": ctx.problem.case, "interrupted": True, "iterations_done": state.iteration,
             "best_iteration": state.best_iteration}
    if ctx.paper is None:   # stopped before the paper's gains were evaluated
        return brief
    try:
        return report(ctx, state, interrupted)
    except KeyboardInterrupt:
        print(f"interrupted during the final evaluation: {ctx.out}/checkpoint.npz holds the "
              f"best gains; --resume writes the results", flush=True)
        return brief


def setup(opts: TuneOptions) -> tuple[Context, State]:
    """Everything that needs no simulation, and the (fresh or resumed) state."""
    out = prepare_output_dir(opts.out_dir)
    if opts.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from heli_jax.evaluation import cost
    from . import problem as tp
    from .samples import run_keys

    problem = tp.Problem.from_options(opts)
    method = methods.from_options(opts)
    theta0 = cost.to_log(start_gains(opts, problem)[0], problem.box)
    state = State(theta=theta0, opt_state=method.init_state(theta0), best_theta=theta0)
    ckpt = out / "checkpoint.npz"
    if opts.resume:
        if not ckpt.exists():
            raise CheckpointError(f"--resume but no checkpoint at {ckpt}")
        state = load_checkpoint(ckpt, state, opts)
        print(f"resuming from iteration {state.iteration} ({ckpt})")
    ctx = Context(opts=opts, out=out, problem=problem, keys=run_keys(opts.seed),
                  dtype=jnp.result_type(float), method=method, step=method.make_step(problem),
                  evaluate=Evaluations(tp.make_evaluate(problem)), theta0=theta0,
                  t_start=time.time() - state.elapsed)
    return ctx, state


def start(ctx: Context, state: State) -> None:
    """Calibration, the paper's held-out cost and (on a fresh start) the gradient check."""
    import jax.numpy as jnp
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from . import problem as tp

    opts, problem = ctx.opts, ctx.problem
    ctx.held = tp.sample_batch(ctx.keys["heldout"], opts.heldout, problem)
    ctx.test = tp.sample_batch(ctx.keys["test"], opts.test, problem)
    ctx.lab_law = tp.lab_controller(problem)
    # What the start gains and the lab's law score is known before the loop: those
    # evaluations compile and run in the background, beside the step's compile below.
    for batch in (ctx.held, ctx.test):
        ctx.evaluate.prefetch(cost.from_log(ctx.theta0), batch)
    for batch in (ctx.held, ctx.test) if ctx.lab_law is not None else ():
        ctx.evaluate.prefetch(hj.paper_gains(), batch, ctx.lab_law)
    if problem.on_rig or ctx.method.name != "adam":
        # The same numbers as calibrate() without its two compiles (the budget of a rig run,
        # and of every run of a method other than Adam, whose paper results stay as they were):
        # the training batch through the compiled step, the held-out through evaluate.
        ctx.refs = tp.calibrate_with_step(ctx.step, ctx.theta0, state.opt_state,
                                          ctx.keys["calibration"], ctx.dtype)
        ctx.held_refs = _refs_of(ctx, ctx.held)
    else:
        cal = tp.sample_batch(ctx.keys["calibration"], ctx.method.batch, problem)
        ctx.refs = tp.calibrate(cal, problem, problem.train_config)
        ctx.held_refs = tp.calibrate(ctx.held, problem, problem.eval_config)
    # The paper gains' training slew (the default chattering budget) is measured with
    # the weights without a budget; the run's weights then carry the one resolved.
    ctx.weights = tp.cost_weights(opts, ctx.dtype)
    ctx.step_refs = cost.CostRefs(*(jnp.asarray(v, ctx.dtype) for v in ctx.refs))
    ctx.chatter = constraints.chatter_budget(opts.chatter_setting, ctx, state)
    ctx.weights = constraints.with_chatter_budget(ctx.weights, ctx.chatter["budget"])
    ctx.held_weights = constraints.set_weights(ctx, ctx.held, "heldout")
    ctx.paper = ctx.heldout(ctx.theta0)
    if ctx.lab_law is not None:
        ctx.lab = ctx.lab_heldout()
    if state.iteration == 0:
        if opts.fd_check != "none":
            state.diagnostics["start"] = _gradient_check(ctx, ctx.theta0)
        state.best_heldout = ctx.paper[0]["cost"]
        state.history = [dict(iteration=0, heldout_cost=ctx.paper[0]["cost"],
                              wall_time=time.time() - ctx.t_start)]


def loop(ctx: Context, state: State) -> None:
    """The optimiser steps from ``state.iteration`` to ``--iterations`` (updates ``state``)."""
    from tqdm.auto import tqdm
    from heli_jax.evaluation import cost
    from .reporting import failures

    opts = ctx.opts
    bar = tqdm(total=opts.iterations, initial=state.iteration, desc="tuning",
               disable=not opts.progress, unit="it")
    try:
        for it in range(state.iteration, opts.iterations):
            opt_state = ctx.method.prepare(state.opt_state, it)
            theta, opt_state, so = ctx.step(state.theta, opt_state,
                                            ctx.method.batch_key(ctx.keys["train"], it),
                                            ctx.step_refs, ctx.weights)
            norms = np.asarray(so.norms)
            fin = norms[np.isfinite(norms)]
            row = dict(iteration=it + 1, train_cost=float(so.cost), grad_norm=float(so.grad_norm),
                       grad_norm_median=float(np.median(fin)) if fin.size else math.nan,
                       grad_norm_max=float(np.max(fin)) if fin.size else math.nan,
                       n_finite=int(so.n_finite), skipped=int(so.skipped),
                       lr=ctx.method.rate(opt_state))
            state.norm_samples.extend(float(v) for v in norms)
            if not math.isfinite(row["train_cost"]):
                tqdm.write(f"iteration {it + 1}: no training sample has a finite cost "
                           f"(train_cost logged as NaN)")
            if row["skipped"]:
                tqdm.write(f"iteration {it + 1}: {ctx.method.skip_note}")
            if (it + 1) % opts.eval_every == 0 or it + 1 == opts.iterations:
                s, _ = ctx.heldout(theta)
                row["heldout_cost"] = s["cost"]
                ise = f"{s['ise']:.4g}" if ctx.problem.on_rig else f"{s['ise']:.4f}"
                failed = failures(s)
                tqdm.write(f"iteration {it + 1}: held-out cost {s['cost']:.4f}, "
                           f"ISE {ise}, RMS |V| {s['rms_voltage']:.1f} V"
                           + (f" ({failed}/{s['n']} runs failed)" if failed else ""))
                if math.isfinite(s["cost"]) and s["cost"] < state.best_heldout \
                        and _finite(cost.from_log(theta)):
                    state.best_heldout, state.best_theta = s["cost"], theta
                    state.best_iteration = it + 1
            row["wall_time"] = time.time() - ctx.t_start
            state.history.append(row)
            state.theta, state.opt_state, state.iteration = theta, opt_state, it + 1
            state.elapsed = time.time() - ctx.t_start
            bar.update(1)
            bar.set_postfix(train=f"{row['train_cost']:.3f}",
                            heldout=f"{state.best_heldout:.3f}")
            if (it + 1) % opts.checkpoint_every == 0:
                save_checkpoint(ctx.out / "checkpoint.npz", state, opts)
    finally:
        bar.close()


def save(ctx: Context, state: State) -> None:
    """``checkpoint.npz``, ``gains.json`` (best gains so far, if finite) and ``history.csv``."""
    from heli_jax.evaluation import cost
    save_checkpoint(ctx.out / "checkpoint.npz", state, ctx.opts)
    best = cost.from_log(state.best_theta)
    if _finite(best):
        rig = {} if not ctx.problem.on_rig else {"rig": ctx.problem.rig_spec.name}
        write_json(ctx.out / "gains.json",
                   dict(best.to_dict(), case=ctx.problem.case, source="tuning.optimize",
                        iteration=state.best_iteration, heldout_cost=state.best_heldout,
                        at_bounds=constraints.box_edges(best, ctx.problem), **rig,
                        **({"dominance": {k: state.polish[k] for k in
                                          ("f_search", "f_test", "dominates_test", "kept")}}
                           if state.polish else {})))
    write_csv(ctx.out / "history.csv", state.history, HISTORY_FIELDS)


def report(ctx: Context, state: State, interrupted: bool) -> dict:
    """Best gains vs the paper's on the held-out and test sets; ``summary.json`` and figures."""
    from heli_jax.evaluation import cost
    from . import plots, rig_report
    from . import problem as tp

    opts, problem = ctx.opts, ctx.problem
    paper_summary, paper_traj = ctx.paper
    best_theta = state.best_theta
    tuned_summary, tuned_traj = ctx.heldout(best_theta)
    if opts.fd_check == "both" and not interrupted:
        state.diagnostics["end"] = _gradient_check(ctx, state.theta)
    test = ctx.test
    test_refs = _refs_of(ctx, test)           # the compiled evaluation: no program of its own
    test_weights = constraints.set_weights(ctx, test, "test")
    test_paper, _ = ctx.heldout(ctx.theta0, test, test_refs, test_weights)
    test_tuned, _ = ctx.heldout(best_theta, test, test_refs, test_weights)
    lab_held = lab_test = lab_traj = None
    if ctx.lab is not None:
        lab_held, lab_traj = ctx.lab
        lab_test, _ = ctx.lab_heldout(test, test_refs, test_weights)

    norms = np.asarray(state.norm_samples)
    norms = norms[np.isfinite(norms)]
    rows = [r for r in state.history if "train_cost" in r]
    dev = jax.devices()
    summary = {
        "case": problem.case, "interrupted": interrupted,
        "method": ctx.method.name,
        "iterations_done": state.iteration, "best_iteration": state.best_iteration,
        "wall_time_s": time.time() - ctx.t_start,
        "rollouts": state.iteration * ctx.method.rollouts_per_step(),
        "device": f"{dev[0].platform}:{dev[0].device_kind} x{len(dev)}",
        "start": start_gains(opts, problem)[1],
        "gains": {"paper": cost.from_log(ctx.theta0).to_dict(),
                  "tuned": cost.from_log(best_theta).to_dict()},
        "heldout": _compare(paper_summary, tuned_summary, lab_held),
        "test": _compare(test_paper, test_tuned, lab_test),
        "gradient": {
            "estimator": problem.estimator, "clip_factor": problem.clip_factor,
            "per_sample_norm": {q: float(np.percentile(norms, p)) if norms.size else None
                                for q, p in (("min", 0), ("median", 50), ("p95", 95),
                                             ("max", 100))},
            "skipped_steps": int(sum(r["skipped"] for r in rows)),
            "steps_without_finite_cost": int(sum(not math.isfinite(r["train_cost"])
                                                 for r in rows)),
            "fd_check": state.diagnostics,
        },
        "at_bounds": constraints.box_edges(cost.from_log(best_theta), problem),
        "cost": {"rho": opts.rho, "w_sat": opts.w_sat, "w_obs": opts.w_obs,
                 "train_refs": ctx.refs._asdict(), "heldout_refs": ctx.held_refs._asdict(),
                 "chatter_budget": constraints.chatter_report(ctx, state)},
        "settings": opts.to_dict(),
    }
    if state.polish:
        summary["polish"] = state.polish
    if problem.on_rig:
        summary["rig"] = problem.rig_spec.to_dict()
        summary["quantisation_floor"] = tp.quantisation_floor(problem)
        summary["loop"] = rig_report.loop_settings(problem)
    write_json(ctx.out / "summary.json", summary)
    plots.trajectories(ctx.out / "trajectories.png", paper_traj, tuned_traj, problem.case,
                       lab=lab_traj, start_label=start_gains(opts, problem)[1])
    plots.cost_history(ctx.out / "cost.png", state.history)
    if problem.on_rig:
        rig_report.write_table(ctx.out / "table.md", summary)
        rig_report.print_table(summary, ctx.out)
    else:
        print_summary(summary, ctx.out)
    return summary


def start_gains(opts: Any, problem: Any) -> tuple:
    """``(gains, label)`` where the run starts: ``--start case`` the case's own
    (:meth:`heli_jax.evaluation.scenarios.Scenario.start`), ``--start paper`` the paper's."""
    import heli_jax as hj
    if opts.start == "paper":
        return hj.paper_gains(), "paper gains"
    return problem.scenario.start(), problem.scenario.start_label


def _refs_of(ctx: Context, batch: Any):
    """The start gains' normalisation on ``batch`` (the paper gains', or the case's hand
    gains'), from the compiled evaluation."""
    from heli_jax.evaluation import cost
    from . import problem as tp
    traj = ctx.evaluate(cost.from_log(ctx.theta0), batch)
    return tp.refs_from_metrics(traj.metrics, ctx.problem.eval_config)


def _compare(paper: dict, tuned: dict, lab: dict | None = None) -> dict:
    """Both (three) set summaries and their ratios; a ratio over failed runs is None."""
    from .reporting import ratio
    out = {"paper": paper, "tuned": tuned,
           "ise_reduction": ratio(paper["ise"], tuned["ise"], paper, tuned),
           "rms_voltage_ratio": ratio(tuned["rms_voltage"], paper["rms_voltage"], paper, tuned)}
    if lab is not None:
        from .rig_report import compare_rig
        out.update(compare_rig(paper, tuned, lab))
    return out


def _gradient_check(ctx: Context, theta: Any) -> dict:
    from . import problem as tp
    key = ctx.method.batch_key(ctx.keys["train"], 0)
    method_grad = (None if ctx.method.name == "adam" else
                   ctx.method.gradient(theta, key, ctx.step_refs, ctx.weights, ctx.problem))
    return tp.gradient_check(theta, key, ctx.refs, ctx.weights, ctx.problem, ctx.method.batch,
                             ctx.opts.fd_step, lambda th: ctx.heldout(th)[0]["cost"],
                             method_grad)


def _finite(gains: Any) -> bool:
    return all(np.all(np.isfinite(np.asarray(g))) for g in gains)


def _arrays(state: State) -> dict:
    return {"theta": state.theta, "opt_state": state.opt_state, "best_theta": state.best_theta}


def save_checkpoint(path: Path, state: State, opts: TuneOptions) -> None:
    """Write ``state`` atomically: each array under its pytree path, the rest as JSON."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(_arrays(state))
    meta = {"format": CHECKPOINT_FORMAT, "settings": opts.resume_settings(),
            **{k: getattr(state, k) for k in META_FIELDS}}
    buf = io.BytesIO()
    # Python's json writes NaN and Infinity, so non-finite costs round-trip.
    np.savez(buf, meta=np.array(json.dumps(meta)),
             **{jax.tree_util.keystr(p): np.asarray(x) for p, x in leaves})
    atomic_write_bytes(path, buf.getvalue(), staged=False)   # resume state: outlives a Ctrl-C


def load_checkpoint(path: Path, template: State, opts: TuneOptions) -> State:
    """The state saved at ``path``, checked against ``template`` and ``opts``.

    Raises:
      CheckpointError: one line, if the file is not a readable checkpoint, its
        array names, shapes or dtypes differ from ``template``'s, or it was
        made with other resume settings (:data:`tuning.options.RESUME_KEYS`).
    """
    import jax.numpy as jnp
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
        fields = {k: meta[k] if k in meta else _META_DEFAULTS[k] for k in META_FIELDS}
        settings, fmt = dict(meta["settings"]), meta["format"]
    except Exception as e:   # any failure to read the file is a bad file
        raise CheckpointError(f"cannot read checkpoint {path} ({type(e).__name__}: {e}); "
                              f"delete it or start without --resume") from None
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a tuner checkpoint of this format ({fmt!r})")
    # A setting newer than the checkpoint was made with its default then.
    defaults = {f.name: f.default for f in dataclasses.fields(TuneOptions)}
    diff = [f"{flag(k)} {settings.get(k, defaults[k])!r}, not {v!r}"
            for k, v in opts.resume_settings().items() if settings.get(k, defaults[k]) != v]
    if diff:
        why = (" (iterations is a resume key: the learning-rate schedule spans them)"
               if settings.get("iterations") != opts.iterations else "")
        raise CheckpointError(f"checkpoint settings differ: {path} was made with "
                              f"{'; '.join(diff)}{why}; resume with its settings or choose "
                              f"another --out")
    leaves, treedef = jax.tree_util.tree_flatten_with_path(_arrays(template))
    want = {jax.tree_util.keystr(p): x for p, x in leaves}
    missing, extra = sorted(set(want) - set(arrays)), sorted(set(arrays) - set(want))
    if missing or extra:
        raise CheckpointError(f"checkpoint {path} does not match this tuner's state (a changed "
                              f"optax?): missing {_few(missing)}, unexpected {_few(extra)}")
    for name, x in want.items():
        a = arrays[name]
        if a.shape != np.shape(x) or a.dtype != np.asarray(x).dtype:
            raise CheckpointError(f"checkpoint {path}: {name} is {a.dtype}{list(a.shape)}, "
                                  f"this run needs {np.asarray(x).dtype}{list(np.shape(x))}")
    for k, v in fields.items():
        if not isinstance(v, _META_TYPES[k]) or isinstance(v, bool):
            raise CheckpointError(f"checkpoint {path}: {k} has the wrong type "
                                  f"({type(v).__name__})")
    if not 0 <= fields["iteration"] <= opts.iterations:
        raise CheckpointError(f"checkpoint {path}: iteration {fields['iteration']} is not "
                              f"within 0..{opts.iterations}")
    tree = jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(arrays[jax.tree_util.keystr(p)]) for p, _ in leaves])
    return dataclasses.replace(template, **tree, **fields)


def _few(names: list[str]) -> str:
    return "none" if not names else ", ".join(names[:3]) + (" ..." if len(names) > 3 else "")
