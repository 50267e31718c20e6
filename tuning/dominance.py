"""Dominance over the paper gains on a rig: the worst ratio ``f``, and a CMA-ES polish on it.

A lab loads tuned gains that beat the paper's on every number it checks
(``rig-tracking``, encoders on): the total ISE; the chattering per channel from
2 s, as the total variation per second
(:func:`heli_jax.evaluation.metrics.chattering_index`) and as the RMS dV/dt
(:func:`heli_jax.evaluation.metrics.rms_slew`, which punishes steps the most);
the RMS |V| (:func:`heli_jax.evaluation.metrics.rms_voltage`); and an RMS error
from 2 s at least ``factor`` (1.5) times below theirs per channel. ``f`` is the
worst of those ratios to the paper gains' numbers on the same samples::

    f(g) = max(ISE / ISE_paper, chat_c / chat_c,paper, slew_c / slew_c,paper,
               RMS|V| / RMS|V|_paper, factor e_c / e_c,paper   for c in (p, y)),

so ``f <= 1`` meets every one of them. In a plant the model leaves out (a rotor
lag, Coulomb friction) only the chattering and the errors enter, as in the
off-model target. The ratios are paired, the same samples under both gain sets,
so they vary far less between sample sets than the numbers do.

``f`` is a maximum of ratios, one of them a total variation through the
encoders' steps: it is not smooth, and the gains that reach ``f <= 1`` sit where
ISE and RMS |V| bind together (the paper gains lie within about 2 % of the least
ISE that any open-loop voltage history reaches at their energy,
``results/rig/quanser_2dof/energy_front.md``). :func:`polish` therefore
minimises it with CMA-ES (pycma) over the log-gains in the tuner's box, each
generation's candidates in one jitted, vmapped program whose samples are
arguments: new gains or new sample sets never recompile.

The samples are the rig study's sampler (:func:`heli_jax.evaluation.scenarios.sample_set`)
under a key of the polish's own, so the rig study's test set (seed 0) stays unseen.

**A voltage filter in the search** (``Numbers(..., filtered=True)``). The law can also
be the TSC followed by the lead-lag of :mod:`heli_jax.laws.lag`, per channel
``(tau s + 1) / (tau_f s + 1)`` discretised exactly at the control period; here
``tau`` is a constant of the filter, searched, not a measured rotor lag.
Its four coordinates follow the ten log-gains: ``log(tau / tau_f)`` per channel, then
``log tau_f`` per channel (:data:`FILTER_BOUNDS`). A low-pass (``tau < tau_f``) smooths
the encoders' steps out of the voltage, which is most of its chattering; a lead
(``tau > tau_f``) answers a rotor lag sooner and multiplies those steps by ``tau / tau_f``.
``-inf`` in all four is the TSC alone, bit for bit (:data:`NO_FILTER`).
"""
from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["NAMES", "OFF_MODEL", "FACTOR", "T_START", "labels", "worst_ratio", "numbers_of_summaries",
           "POPSIZE", "FILTER_BOUNDS", "FILTER_START", "FILTER_STD", "NO_FILTER", "filter_law",
           "filter_coords", "Numbers", "polish", "polish_key", "polish_stage"]

NAMES = ("ISE", "chattering p", "chattering y", "RMS dV/dt p", "RMS dV/dt y", "RMS |V|",
         "error θ from 2 s", "error α from 2 s")           # the nominal plant's numbers
OFF_MODEL = ("chattering p", "chattering y", "RMS dV/dt p", "RMS dV/dt y",
             "error θ from 2 s", "error α from 2 s")       # each other plant's
FACTOR = 1.5      # how many times below the paper gains' the errors from 2 s must be
POPSIZE = 10      # CMA-ES candidates per generation: the compiled program's K
# The voltage filter's search box, per channel: the lead tau / tau_f and the low-pass tau_f [s].
# Below 0.5 ms (half the 2-DOF rig's control period) tau_f filters nothing.
FILTER_BOUNDS = ((0.05, 10.0), (5e-4, 0.2))
FILTER_START = (0.1, 0.01)   # a 10-ms low-pass with a tenth of its lead: where searches begin
FILTER_STD = 6.0  # CMA-ES's first step in the filter's log coordinates, in log-gain steps: they
                  # span 5 and 6 e-folds where a log-gain's box spans about 2 to 5
NO_FILTER = np.full(4, -np.inf)   # tau = tau_f = 0: the TSC's own voltages, bit for bit
T_START = 2.0     # the chattering's and the errors' window starts here [s] (the rig study's;
                  # at half the horizon in one shorter than 4 s, as its windows())


def labels(plants) -> list[str]:
    """What each entry of the numbers is, ``"<plant>: <number>"`` (nominal first)."""
    return [f"{p}: {n}" for p in plants for n in (NAMES if p == "nominal" else OFF_MODEL)]


def filter_coords(tau: Any, tau_f: Any) -> np.ndarray:
    """The filter's four search coordinates of ``tau`` and ``tau_f`` (each a number or a
    pair [s]): ``log(tau / tau_f)`` per channel, then ``log tau_f`` per channel."""
    tau, tau_f = (np.broadcast_to(np.asarray(v, float), (2,)) for v in (tau, tau_f))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.concatenate([np.log(tau / tau_f), np.log(tau_f)])


def filter_law(c: Any):
    """The TSC with the filter of coordinates ``c`` (..., 4): a
    :class:`heli_jax.laws.lag.LagCompensated` whose ``tau``, ``tau_f`` are (..., 2)."""
    from heli_jax.laws.controller import control
    from heli_jax.laws.lag import LagCompensated
    c = jnp.asarray(c)
    tau_f = jnp.exp(c[..., 2:4])
    return LagCompensated(jnp.exp(c[..., 0:2]) * tau_f, tau_f, jax.tree_util.Partial(control))


def _columns(n_plants: int) -> tuple[list[int], list[int]]:
    """``(errors, RMS-type)`` column indices of the numbers of ``n_plants`` plants: the errors
    are each plant's last two; the RMS-type ones (means of squares in :meth:`Numbers.on`) are
    the slews, the RMS |V| and the errors."""
    err, rms = [6, 7], [3, 4, 5, 6, 7]
    for k in range(n_plants - 1):
        base = len(NAMES) + len(OFF_MODEL) * k
        err += [base + 4, base + 5]
        rms += [base + 2, base + 3, base + 4, base + 5]
    return err, rms


def worst_ratio(nums: np.ndarray, paper: np.ndarray, factor: float = FACTOR,
                n_plants: int = 1) -> tuple[float, int]:
    """``(f, index of the binding number)``: the ratios of the numbers to the paper's,
    the errors (the last two of each plant's) times ``factor``."""
    r = np.asarray(nums, float) / np.asarray(paper, float)
    r[_columns(n_plants)[0]] *= factor
    r = np.where(np.isfinite(r), r, np.inf)
    j = int(np.argmax(r))
    return float(r[j]), j


def numbers_of_summaries(summaries: dict) -> np.ndarray:
    """The numbers of ``f`` from the rig study's ``{plant: summary}``
    (:func:`experiments.rig.study.summarise`): inf for a plant with a failed run."""
    out = []
    for label, s in summaries.items():
        nominal = label == "nominal"
        if s["failed"]:
            out.append(np.full(len(NAMES if nominal else OFF_MODEL), np.inf))
            continue
        chat = [*s["chattering"], *s["slew_rms"]]
        head = [s["ise"], *chat, s["rms_voltage"]] if nominal else chat
        out.append(np.array(head + list(s["rms_error"]), float))
    return np.concatenate(out)


class Numbers:
    """The numbers of ``f`` for ``K`` flat log-gain vectors at once, on sample sets of ``n``.

    One jitted program per ``(K, n)``: the candidates, the samples and the plants
    are its arguments. ``plants`` is ``{label: PlantParams}`` with ``"nominal"``
    first (the rig's own parameters); the others are simulated with the rig's
    nominal model in the law and the observer, their lagged rotors started at the
    voltages that hold ``x0`` (as :func:`experiments.rig.offmodel.summarise_in`).
    Means over the samples are returned as the squares' means where the number is
    an RMS, so that chunks of a larger set average exactly (:meth:`on`).
    """

    def __init__(self, rig: Any, case: str, config: Any, plants: dict | None = None,
                 filtered: bool = False):
        import heli_jax as hj
        self.rig, self.case, self.filtered = rig, case, filtered
        self.config = config
        self.plants = dict(plants) if plants else {"nominal": rig.params}
        if next(iter(self.plants)) != "nominal":
            raise ValueError("the first plant of a dominance check is the nominal one")
        self.reference = hj.scenarios.reference(case)
        self.t_start = min(T_START, 0.5 * config.t_final)
        self._means = jax.jit(self._means_of)

    def bounds(self, problem: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of a candidate vector: the problem's log-gain box, then
        :data:`FILTER_BOUNDS` in the filter's coordinates."""
        from . import population as tpop
        lo, hi = tpop.log_bounds(problem)
        if not self.filtered:
            return lo, hi
        (r_lo, r_hi), (t_lo, t_hi) = FILTER_BOUNDS
        return (np.concatenate([lo, filter_coords(r_lo * t_lo, t_lo)]),
                np.concatenate([hi, filter_coords(r_hi * t_hi, t_hi)]))

    def sample_set(self, n: int, key: Any) -> tuple:
        """``(x0, disturbance, x_hat0)`` of ``n`` samples of the case under ``key``."""
        from heli_jax.evaluation import scenarios
        return scenarios.sample_set(self.case, n, key, self.config)

    def _means_of(self, vs, x0, dist, xh0, plants: tuple):
        import heli_jax as hj
        from heli_jax.evaluation import cost, metrics as hm
        from tuning import population as tpop
        from tuning.samples import start_state
        k = vs.shape[0]
        gains = cost.from_log(tpop.unflatten(vs[:, :10]))                   # (K, ...) leaves
        laws = filter_law(vs[:, 10:]) if self.filtered else None             # (K, 2) leaves
        out, failed = [], jnp.zeros(k, bool)
        # A tuple in the plants' order: a dict argument would come back with sorted keys.
        for label, plant in zip(self.plants, plants):
            nominal = label == "nominal"
            start = x0 if nominal else start_state(x0, plant, hold=True)
            # Candidates on the outside, the samples inside: trajectories (K, n, ...).
            tr = jax.vmap(lambda g, law: hj.simulate_batch(
                g, self.reference, start, x_hat0=xh0, disturbance=dist, params=plant,
                config=self.config, controller=law,
                model_params=None if nominal else self.rig.params))(gains, laws)
            n = x0.shape[0]
            tr = jax.tree_util.tree_map(lambda a: a.reshape((k * n,) + a.shape[2:]), tr)
            per = lambda a: a.reshape((k, n) + a.shape[1:])
            bad = per(tr.failed)
            failed = failed | bad.any(axis=1)
            ok = lambda a: jnp.where(bad.reshape(bad.shape + (1,) * (a.ndim - 2)), 0.0, a)
            chat = ok(per(hm.chattering_index(tr.t, tr.V, self.t_start))).mean(axis=1)
            slew2 = ok(per(hm.rms_slew(tr.t, tr.V, self.t_start) ** 2)).mean(axis=1)
            err2 = ok(per(hm.rms(tr.t, hm.tracking_error(tr), self.t_start) ** 2)).mean(axis=1)
            if nominal:
                ise = ok(per(tr.metrics.ise)).mean(axis=1)
                v2 = ok(per(hm.rms_voltage(tr.metrics.effort, self.config.t_final) ** 2)
                        ).mean(axis=1)
                out.append(jnp.concatenate([ise[:, None], chat, slew2, v2[:, None], err2],
                                           axis=1))
            else:
                out.append(jnp.concatenate([chat, slew2, err2], axis=1))
        return jnp.concatenate(out, axis=1), failed

    def on(self, vs: np.ndarray, chunks: list) -> np.ndarray:
        """``(K, m)`` numbers of ``vs`` (K, 10; filtered, K, 14) over the sample ``chunks``
        (each a :meth:`sample_set` of one size); inf for a vector with a failed run."""
        means, failed = 0.0, np.zeros(len(vs), bool)
        for x0, dist, xh0 in chunks:
            m, f = self._means(jnp.asarray(vs, jnp.float32), x0, dist, xh0,
                               tuple(self.plants.values()))
            means, failed = means + np.asarray(m, float) / len(chunks), failed | np.asarray(f)
        rms = _columns(len(self.plants))[1]
        means[:, rms] = np.sqrt(means[:, rms])
        means[failed] = np.inf
        return means


def polish(numbers: Numbers, chunks: list, v0: np.ndarray, paper: np.ndarray, problem: Any,
           generations: int, popsize: int = POPSIZE, sigma0: float = 0.3, seed: int = 0,
           factor: float = FACTOR, bar: Any = None, on_best: Any = None) -> dict:
    """CMA-ES on ``f`` from the flat log-gains ``v0`` (10,), in the problem's box and tuned
    coordinates, or with a filtered ``numbers`` from ``v0`` (14,) in :meth:`Numbers.bounds`;
    ``paper`` the paper gains' numbers on ``chunks``.

    Returns ``{"v", "f", "binding", "trace", "generations", "interrupted", "wall_s"}``: the best
    vector it evaluated (``v0`` itself if nothing beat it). ``on_best(v, f)`` is called at every
    improvement, so that a caller keeps the best so far. Ctrl-C ends the search and returns
    what it found (``interrupted``).
    """
    from . import population as tpop
    from .gradient_free import CMAES
    t0 = time.perf_counter()
    # A start on the box's edge, rounded through float32, can sit outside it by an ulp.
    filtered = numbers.filtered
    lo, hi = numbers.bounds(problem) if filtered else tpop.log_bounds(problem)
    v0 = np.clip(np.asarray(v0, float), lo, hi)
    n_plants = len(numbers.plants)
    score = lambda nums: [worst_ratio(r, paper, factor, n_plants) for r in nums]
    f0, j0 = score(numbers.on(np.repeat(v0[None], popsize, axis=0), chunks)[:1])[0]
    best = {"v": v0, "f": f0, "binding": j0}
    trace, done, interrupted = [f0], 0, False
    es = (CMAES(v0, problem, popsize=popsize, sigma0=sigma0, seed=seed, bounds=(lo, hi),
                stds=np.r_[np.ones(10), np.full(4, FILTER_STD)]) if filtered else
          CMAES(v0, problem, popsize=popsize, sigma0=sigma0, seed=seed))
    try:
        for _ in range(generations):
            cands = es.ask()
            scored = score(numbers.on(cands, chunks))
            fs = np.array([s[0] for s in scored])
            es.tell(fs)
            j = int(np.argmin(fs))
            if fs[j] < best["f"]:
                best = {"v": np.asarray(cands[j], float), "f": float(fs[j]),
                        "binding": scored[j][1]}
                if on_best is not None:
                    on_best(best["v"], best["f"])
            trace.append(best["f"])
            done += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(f=f"{best['f']:.4f}")
    except KeyboardInterrupt:
        interrupted = True
    return dict(best, binding=labels(numbers.plants)[best["binding"]], trace=trace,
                generations=done, interrupted=interrupted, wall_s=time.perf_counter() - t0)


_STREAMS = {"search": 1, "test": 2}


def polish_key(seed: int, stream: str):
    """The key of the polish's ``stream`` (search or test) sets for base ``seed``: a fold of
    ``key(seed)``, so no seed names the same samples as the rig study's test set (``key(0)``)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), 0x9D0), _STREAMS[stream])


def polish_stage(ctx: Any, state: Any) -> None:
    """The tuning run's stage after its gradient steps (:func:`tuning.run.run`;
    ``ctx``, ``state``: its ``Context`` and ``State``). ``--polish dominance``: CMA-ES on the worst ratio ``f`` to the paper gains
    (:mod:`tuning.dominance`) from the better on ``f`` of the paper gains and the gradient
    steps' best; its best, if it beats that start, becomes the run's gains. The verdict on
    the polish's own test set (twice its search set, never searched) goes to the summary."""
    opts = ctx.opts
    if opts.polish == "none" or state.polish.get("done"):
        return
    import dataclasses
    from tqdm.auto import tqdm
    import heli_jax as hj
    from heli_jax.evaluation import cost
    from . import population as tpop
    problem = ctx.problem
    # Every saved step, from t = 0: the rig study's loop and numbers.
    numbers = Numbers(problem.rig_spec, problem.case,
                         problem.eval_config.replace(save_every=1, metric_start=0.0))
    n = opts.polish_samples
    search = [numbers.sample_set(n, polish_key(opts.seed, "search"))]
    test_key = polish_key(opts.seed, "test")
    test = [numbers.sample_set(n, jax.random.fold_in(test_key, i)) for i in (0, 1)]
    flat = lambda theta: np.asarray(tpop.flatten(theta), float)
    v_paper = flat(cost.to_log(hj.paper_gains(), problem.box))
    v_grad = flat(state.best_theta)
    rows = np.stack([v_paper, v_grad] + [v_paper] * (POPSIZE - 2))
    paper, grad = numbers.on(rows, search)[:2]
    f_grad = worst_ratio(grad, paper)[0]
    from_grad = f_grad < FACTOR                      # the paper gains' own f is FACTOR
    v0, f0 = (v_grad, f_grad) if from_grad else (v_paper, FACTOR)
    theta_of = lambda v: tpop.unflatten(np.asarray(v, np.float32))

    def keep(v, f):            # Ctrl-C from here on still leaves the best so far
        state.best_theta = theta_of(v)

    bar = tqdm(total=opts.polish_generations, desc="dominance polish",
               disable=not opts.progress, unit="gen")
    try:
        res = polish(numbers, search, v0, paper, dataclasses.replace(problem, tune_D=True),
                        opts.polish_generations,
                        seed=opts.seed, bar=bar, on_best=keep)
    finally:
        bar.close()
    kept = res["f"] < f0
    best = res["v"] if kept else v0
    state.best_theta = theta_of(best)
    state.best_heldout = ctx.heldout(state.best_theta)[0]["cost"]
    both = np.stack([v_paper, best] + [v_paper] * (POPSIZE - 2))
    t_paper, t_best = numbers.on(both, test)[:2]
    f_test, j = worst_ratio(t_best, t_paper)
    names = labels(numbers.plants)
    state.polish = {
        "done": not res["interrupted"], "interrupted": res["interrupted"],
        "method": "CMA-ES (pycma) on f, all ten log-gains in the box",
        "generations": res["generations"], "popsize": POPSIZE, "samples": n,
        "test_samples": 2 * n, "factor": FACTOR,
        "start": "gradient steps" if from_grad else "paper gains",
        "f_gradient": f_grad, "f_search": res["f"], "binding_search": res["binding"],
        "f_test": f_test, "binding_test": names[j], "dominates_test": bool(f_test <= 1.0),
        "kept": "polish" if kept else "start",
        "numbers": {"names": names, "paper_test": t_paper.tolist(), "tuned_test": t_best.tolist()},
        "trace": res["trace"], "wall_s": res["wall_s"]}
    if res["interrupted"]:
        raise KeyboardInterrupt
