"""The tuning problem: sample batches, the optimiser, the jitted tuner step and evaluation.

Everything physical comes from :mod:`heli_jax`; this module only wires the
closed loop into a training objective. The samples (:mod:`tuning.samples`)
are drawn from explicit keys: sample ``j`` of a batch uses
``fold_in(batch_key, j)``, so a batch is the same whatever its size around it.

The optimiser is optax's own: Adam whose learning rate is a hyperparameter
held in the optimiser state (``inject_hyperparams``), wrapped in
``apply_if_finite`` (a step whose aggregated gradient is not finite is
skipped and counted), followed by ``optax.projections.projection_box`` onto
the log-gain box.

On a rig (:attr:`Problem.rig`, a :class:`heli_jax.Rig`) the plant is the
rig's, every config is ``rig.config(base)`` (its voltage limits, encoders,
sampled-data loop and pitch range), the observer starts where the case says
(:meth:`heli_jax.evaluation.scenarios.Scenario.observer_start`: the first encoder reading
on the rig cases) and :func:`summarize` adds the rig's figures (RMS error from
2 s on, steady-state error in counts, per-channel delivered voltages, time
saturated, failures). The paper rig changes nothing.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import heli_jax as hj
from heli_jax.evaluation import cost
from heli_jax.evaluation import metrics as hm
from heli_jax.model.rigid import designable

from .options import TuneOptions
from .samples import Batch, hold_rotors, plants, sample_batch, start_state

CASES = hj.scenarios.CASES
SETTLE_BAND = 0.02  # [rad] tracking-error band for the settling time (2 % of a 1 rad step)
SS_WINDOW = 2.0     # [s] steady-state error: mean |e| over the last 2 s, worse channel
RMS_START = 2.0     # [s] the rig's RMS tracking error is taken from here on (after the transient)
CHATTER_START = RMS_START  # [s] the chattering family of the summaries, from here on
reference = hj.scenarios.reference


@dataclasses.dataclass(frozen=True)
class Problem:
    """Static description of a tuning run (hashable, so it can close over jit)."""

    case: str = "tracking"
    horizon: float = 4.0          # training horizon [s]
    eval_horizon: float = 10.0    # held-out horizon [s]
    dt: float = 1e-3
    v_max: float | None = None
    ic_spread: float = 0.5        # x0 = paper x0 + U(-ic_spread, ic_spread) per component
    dist_bound: float = 2.0       # bounded random disturbance bound [rad/s^2]
    tune_D: bool = False
    clip_factor: float = 3.0
    estimator: str = "clip"       # "clip" (median-clipped mean) or "mean"
    remat: bool = True
    metric_start: float = 0.0     # the cost's tracking ISE starts here [s]
    param_spread: float = 0.0     # each sample's plant: p (1 + s U(-1, 1)), the model nominal
    rig: Any = None               # a heli_jax.Rig (hashable); None: the paper rig
    lag_bounds: tuple | None = None       # each sample's rotor lags ~ U(lo, hi) [s]
    coulomb_torques: tuple | None = None  # each sample's Coulomb torques ~ U(0, c) [N m]

    @property
    def rig_spec(self) -> hj.Rig:
        return hj.get_rig("paper") if self.rig is None else self.rig

    @property
    def on_rig(self) -> bool:
        """True when the rig has hardware (limits, encoders, a range or a loop rate)."""
        r = self.rig_spec
        return any(v is not None for v in (r.v_max, r.encoder_counts, r.pitch_range,
                                           r.control_rate))

    @property
    def params(self) -> hj.PlantParams:
        """The rig's eq. (1) constants (the simulated plant and the model of an eq. (1) rig)."""
        return self.rig_spec.params

    @property
    def scenario(self):
        return hj.scenarios.get(self.case)

    def _config(self, base: hj.SimConfig) -> hj.SimConfig:
        if self.metric_start:
            base = base.replace(metric_start=self.metric_start)
        return self.rig_spec.config(base)   # the paper rig: ``base`` itself

    @property
    def train_config(self) -> hj.SimConfig:
        n = int(round(self.horizon / self.dt))
        # Only the online metrics are needed for training: save the endpoints only,
        # and checkpoint blocks of 100 steps so reverse-mode memory stays small.
        # The tuner only runs reverse mode, so it takes the faster adjoint.
        every = 100 if (self.remat and n % 100 == 0) else n
        return self._config(hj.SimConfig(dt=self.dt, t_final=self.horizon, save_every=every,
                                         v_max=self.v_max, remat=self.remat and every < n,
                                         adjoint="recompute"))

    @property
    def eval_config(self) -> hj.SimConfig:
        n = int(round(self.eval_horizon / self.dt))
        every = 10 if n % 10 == 0 else 1
        cfg = self._config(hj.SimConfig(dt=self.dt, t_final=self.eval_horizon,
                                        save_every=every, v_max=self.v_max))
        # A sampled loop is saved at its control period: the chattering family then
        # reads the held voltages at their own rate (heli_jax.evaluation.metrics).
        if cfg.control == "sampled" and n % cfg.control_every == 0:
            cfg = cfg.replace(save_every=cfg.control_every)
        return cfg

    @classmethod
    def from_options(cls, opts: TuneOptions) -> "Problem":
        """The problem ``opts`` describes: its fields or properties of the same names, the rig."""
        values = {f.name: getattr(opts, f.name) for f in dataclasses.fields(cls)
                  if f.name not in ("remat", "rig")}
        rig = opts.rig_spec
        problem = cls(**values, rig=None if rig == hj.get_rig("paper") else rig)
        # A rig run's short window needs no checkpointed blocks: reverse mode keeps
        # 3000 small carries, and the step compiles 10 % and runs 1.5x faster.
        return dataclasses.replace(problem, remat=False) if problem.on_rig else problem

    @property
    def box(self) -> hj.Gains:
        """Bounds of the gains, ``(lo, hi)`` per field (:func:`heli_jax.evaluation.cost.bounds`)."""
        return cost.bounds(self.train_config)

    @property
    def log_box(self) -> tuple[hj.Gains, hj.Gains]:
        """``(lower, upper)`` bounds of the log-gains, for ``projection_box``."""
        return (hj.Gains(*(float(np.log(lo)) for lo, _ in self.box)),
                hj.Gains(*(float(np.log(hi)) for _, hi in self.box)))

    @property
    def mask(self) -> hj.Gains:
        """1 for tuned gains, 0 for fixed ones (D unless ``tune_D``)."""
        return hj.Gains(T=jnp.ones(4), kappa=jnp.ones(2), l=jnp.ones(2),
                        D=jnp.full(2, 1.0 if self.tune_D else 0.0))


def project(theta: hj.Gains, problem: Problem) -> hj.Gains:
    """``theta`` projected onto the problem's log-gain box."""
    return optax.projections.projection_box(theta, *problem.log_box)


def cost_weights(opts: TuneOptions, dtype: Any = None,
                 chatter_budget: Any = None) -> cost.CostWeights:
    """The cost weights of ``opts`` (its fields of the same names) as strongly typed arrays.

    One dtype and no weak types: the jitted step then sees the same abstract
    types on every call, whatever the values. ``chatter_budget`` is the resolved
    per-channel budget [V/s] (:func:`tuning.constraints.chatter_budget`), off if ``None``.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    off = cost.CostWeights()
    values = {k: getattr(opts, k) for k in cost.CostWeights._fields if k != "chatter_budget"}
    if values["v_budget"] is None:            # no budget: the term's own "off"
        values["v_budget"] = off.v_budget
    values["chatter_budget"] = off.chatter_budget if chatter_budget is None else chatter_budget
    return cost.CostWeights(*(jnp.asarray(values[k], dtype) for k in cost.CostWeights._fields))


def _rollout(gains, x0, key, params, problem: Problem, config: hj.SimConfig, controller=None):
    dist = hj.disturbances.bounded_random(key, problem.dist_bound)
    plant, model = plants(Batch(x0, key, params), problem)
    return hj.rollout(gains, reference(problem.case),
                      start_state(x0, plant, hold_rotors(problem)),
                      problem.scenario.observer_start(x0, config), dist, plant,
                      config, controller, model)


def _vmap_samples(f, batch: Batch):
    """``f(x0, key, params)`` over the samples of ``batch`` (params ``None`` when nominal)."""
    if batch.params is None:
        return jax.vmap(lambda x0, k: f(x0, k, None))(batch.x0, batch.keys)
    axes = jax.tree_util.tree_map(lambda v: 0 if jnp.ndim(v) else None, batch.params)
    return jax.vmap(f, in_axes=(0, 0, axes))(batch.x0, batch.keys, batch.params)


@functools.partial(jax.jit, static_argnums=(2, 3))
def batch_metrics(gains: hj.Gains, batch: Batch, problem: Problem, config: hj.SimConfig,
                  controller: Any = None):
    """Per-sample :class:`heli_jax.Metrics` of ``gains`` (or of ``controller``) on ``batch``."""
    return _vmap_samples(lambda x0, k, p: _rollout(gains, x0, k, p, problem, config,
                                                   controller).metrics, batch)


def lab_controller(problem: Problem):
    """The lab's LQR+I for the problem's rig (:func:`heli_jax.laws.lqr_i.lqr_i`), or ``None``:
    sampled loop only (a rig with a loop rate or encoders). Designed on the TSC's 4-state
    model (:meth:`heli_jax.Rig.model`: no rotor lag) about the case's ``design_pitch``."""
    if problem.eval_config.control != "sampled":
        return None
    model = designable(problem.rig_spec.model())
    return hj.lqr_i.lqr_i(model, theta=problem.scenario.design_pitch)


def refs_from_metrics(m: Any, config: hj.SimConfig) -> cost.CostRefs:
    """The normalisation constants of per-sample metrics ``m`` (the paper gains' batch means)."""
    return cost.CostRefs(ise=float(jnp.mean(m.ise)),
                         msv=float(jnp.mean(m.effort)) / config.t_final,
                         obs_err=float(jnp.mean(m.obs_err)))


def calibrate_with_step(step: Any, theta: hj.Gains, opt_state: Any, key: Any,
                        dtype: Any) -> cost.CostRefs:
    """:func:`calibrate` on the training batch of ``key``, through the compiled tuner step.

    The step's mean cost with unit normalisations and weights that select one
    term is that term's batch mean (a huge ISE normalisation silences the ISE
    term). Three calls of an already compiled step replace the compile of a
    forward rollout of their own (about 20 s of a rig run's budget). The
    update they compute is discarded.
    """
    big = 1e30                                 # ISE / big: below float32's resolution of 1
    def mean(refs, weights):
        args = [cost.CostRefs(*(jnp.asarray(v, dtype) for v in refs)),
                cost.CostWeights(*(jnp.asarray(v, dtype) for v in cost.CostWeights(*weights)))]
        return float(step(theta, opt_state, key, *args)[2].cost)
    ise = mean((1.0, 1.0, 1.0), (0.0, 0.0, 0.0))
    msv = mean((big, 1.0, 1.0), (1.0, 0.0, 0.0))
    obs = mean((big, 1.0, 1.0), (0.0, 0.0, 1.0))
    return cost.CostRefs(ise=ise, msv=msv, obs_err=obs)


def calibrate(batch: Batch, problem: Problem, config: hj.SimConfig) -> cost.CostRefs:
    """Normalisation constants: the paper's gains' batch means on ``batch``."""
    return refs_from_metrics(batch_metrics(hj.paper_gains(), batch, problem, config), config)


class StepOut(NamedTuple):
    cost: Any         # () mean training cost before the update; NaN if no sample is finite
    grad_norm: Any    # () norm of the aggregated gradient
    norms: Any        # (B,) per-sample gradient norms
    n_finite: Any     # () samples with a finite gradient
    skipped: Any      # () True if the update was skipped (non-finite gradient)
    slew: Any = None  # (2,) mean squared slew per channel before the update [V^2/s^2]


def mean_slew(metrics: Any, config: hj.SimConfig, ok: Any) -> Any:
    """(2,) batch mean over the samples ``ok`` of the mean squared slew per channel."""
    s = cost.mean_square_slew(metrics, config.t_final - config.metric_start)   # (2, B)
    return jnp.sum(jnp.where(ok, s, 0.0), axis=1) / jnp.maximum(jnp.sum(ok), 1)


# Adam in log-gain space (b1, b2, eps are optax's defaults, fixed). Its learning
# rate lives in the optimiser state as a hyperparameter: the loop writes each
# step's scheduled value there (set_learning_rate), so a schedule changes an
# array, never the compiled step. apply_if_finite never gives up (the count
# saturates below the limit), so a non-finite gradient can never reach the gains.
OPTIMIZER = optax.apply_if_finite(
    optax.inject_hyperparams(optax.adam, static_args=("b1", "b2", "eps", "eps_root"))(
        learning_rate=0.0),
    max_consecutive_errors=int(np.iinfo(np.int32).max))


def init_opt_state(theta: hj.Gains, lr: float) -> Any:
    """:data:`OPTIMIZER`'s state for ``theta``, with learning rate ``lr``."""
    return set_learning_rate(OPTIMIZER.init(theta), lr)


def set_learning_rate(opt_state: Any, lr: float) -> Any:
    """``opt_state`` with its learning-rate hyperparameter set to ``lr``.

    The value is cast to the state's dtype, so the step's abstract types (and
    its compiled program) never change.
    """
    inner = opt_state.inner_state
    old = inner.hyperparams["learning_rate"]
    hyper = dict(inner.hyperparams, learning_rate=jnp.asarray(lr, old.dtype))
    return opt_state._replace(inner_state=inner._replace(hyperparams=hyper))


def learning_rate(opt_state: Any) -> float:
    """The learning rate held in ``opt_state``."""
    return float(opt_state.inner_state.hyperparams["learning_rate"])


def _batch_costs(theta_b, batch, refs, weights, problem):
    """Per-sample costs (B,) of one batched rollout; ``theta_b`` leaves are (B, n_i)."""
    config = problem.train_config
    dist = hj.disturbances.bounded_random(batch.keys, problem.dist_bound)
    plant, model = plants(batch, problem)
    tr = hj.rollout_batch(cost.from_log(theta_b), reference(problem.case),
                          start_state(batch.x0, plant, hold_rotors(problem)),
                          problem.scenario.observer_start(batch.x0, config), dist, plant,
                          config, model_params=model)
    c = cost.sample_cost(tr.metrics, refs, weights, config.t_final, config.v_max,
                         config.metric_start)
    return jnp.sum(c), (c, mean_slew(tr.metrics, config, jnp.isfinite(c)))


def _per_sample_grads(theta, batch, refs, weights, problem):
    """Per-sample costs and gradients, ``((vals (B,), mean slew (2,)), grads, leaves (B, n_i))``.

    One batched rollout (batch-last inside, the fast layout on CPU) with each
    sample's own copy of the gains: sample ``i``'s cost depends only on copy
    ``i``, so the gradient of the summed cost with respect to the copies is the
    per-sample gradient, the same numbers ``vmap(grad)`` gives (up to rounding).
    """
    n = batch.x0.shape[0]
    theta_b = jax.tree_util.tree_map(lambda t: jnp.broadcast_to(t, (n,) + t.shape), theta)
    (_, aux), grads = jax.value_and_grad(_batch_costs, has_aux=True)(
        theta_b, batch, refs, weights, problem)
    return aux, jax.tree_util.tree_map(lambda g, m: g * m, grads, problem.mask)


@functools.lru_cache(maxsize=None)
def make_train_step(problem: Problem, batch_size: int):
    """One jitted tuner step: sample, per-sample cost and gradient, robust mean, Adam update.

    ``step(theta, opt_state, key, refs, weights) -> (theta, opt_state, StepOut)``,
    with ``opt_state`` from :func:`init_opt_state` (the learning rate is in it).
    Every argument is an array pytree, so new values never recompile, and the
    step is cached per ``(problem, batch_size)``.
    """

    @jax.jit
    def step(theta, opt_state, key, refs, weights):
        batch = sample_batch(key, batch_size, problem)
        (vals, slew), grads = _per_sample_grads(theta, batch, refs, weights, problem)
        clip = problem.clip_factor if problem.estimator == "clip" else jnp.inf
        g, norms, n_finite = cost.robust_mean(grads, clip)
        # No finite sample: the mean is 0/0, made NaN so that apply_if_finite skips it.
        g = jax.tree_util.tree_map(lambda x: jnp.where(n_finite > 0, x, jnp.nan), g)
        updates, opt_state = OPTIMIZER.update(g, opt_state, theta)
        theta = project(optax.apply_updates(theta, updates), problem)
        finite_vals = jnp.isfinite(vals)
        n_vals = jnp.sum(finite_vals)
        mean_cost = jnp.where(n_vals > 0, jnp.sum(jnp.where(finite_vals, vals, 0.0))
                              / jnp.maximum(n_vals, 1), jnp.nan)
        return theta, opt_state, StepOut(mean_cost, optax.tree.norm(g), norms, n_finite,
                                         ~opt_state.last_finite, slew)

    return step


@functools.partial(jax.jit, static_argnums=(4, 5))
def per_sample_grads(theta, key, refs, weights, problem: Problem, batch_size: int):
    """Per-sample gradients of the training cost on the batch drawn from ``key``."""
    return _per_sample_grads(theta, sample_batch(key, batch_size, problem), refs, weights,
                             problem)[1]


@functools.lru_cache(maxsize=None)
def make_evaluate(problem: Problem):
    """Jitted held-out evaluation: per-sample metrics and the saved trajectories.

    ``evaluate(gains, batch, controller=None)``; ``controller`` is another law
    (the lab's LQR+I), a pytree argument: its arrays are traced.
    """
    config = problem.eval_config

    @jax.jit
    def evaluate(gains, batch, controller=None):
        return _vmap_samples(lambda x0, k, p: _rollout(gains, x0, k, p, problem, config,
                                                       controller), batch)

    return evaluate


def summarize(traj: hj.Trajectory, refs: cost.CostRefs, weights: cost.CostWeights,
              problem: Problem) -> dict:
    """Held-out statistics of a batched :class:`heli_jax.Trajectory` (numpy floats).

    A metric whose window the horizon does not hold (the steady-state error's
    last :data:`SS_WINDOW` s, the rig's figures from :data:`RMS_START` s) is
    NaN: undefined, not 0. ``n`` is the number of runs.
    """
    cfg = problem.eval_config
    m = traj.metrics
    c = np.asarray(cost.sample_cost(m, refs, weights, cfg.t_final, cfg.v_max, cfg.metric_start))
    t = np.asarray(traj.t[0])
    err = np.moveaxis(np.asarray(traj.x[..., [0, 2]] - traj.ref), 0, -1)   # (n, 2, B)
    err = np.where(np.isfinite(err), err, np.inf)
    ts = np.max(hm.settling_time(t, err, band=SETTLE_BAND, scale=1.0), axis=0)
    ss = np.max(hm.steady_state_error(t, err, SS_WINDOW), axis=0)
    ss = np.full_like(ss, np.nan) if cfg.t_final < SS_WINDOW else ss
    V = np.asarray(traj.V)
    return {
        "n": int(err.shape[-1]),
        "cost": float(np.mean(c)),
        "ise": float(np.mean(m.ise)),
        "ise_median": float(np.median(m.ise)),
        "rms_voltage": float(hm.rms_voltage(np.mean(np.asarray(m.effort)), cfg.t_final)),
        "peak_voltage": float(np.mean(np.max(np.abs(V), axis=(1, 2)))),
        "peak_voltage_worst": float(np.max(np.abs(V))),
        "settling_time": float(np.mean(ts[np.isfinite(ts)])) if np.isfinite(ts).any()
        else float("nan"),
        "settled_fraction": float(np.mean(np.isfinite(ts))),
        "ss_error": float(np.mean(ss)),
        "diverged": int(np.sum(np.asarray(traj.diverged_at) >= 0)),
    } | _chattering(t, V) | (_rig_figures(traj, t, err, V, problem) if problem.on_rig else {})


def _chattering(t: np.ndarray, V: np.ndarray) -> dict:
    """The chattering family per channel from :data:`CHATTER_START`: means over the samples
    with finite voltages (RMS dV/dt: the quadratic mean); NaN where it cannot be measured."""
    start = CHATTER_START if t[-1] > CHATTER_START else 0.0
    h, ok = float(t[1] - t[0]), np.all(np.isfinite(V), axis=(1, 2))
    fam = {k: np.full((1, 2), np.nan) for k in ("chattering", "slew_rms", "high_band_share")}
    if ok.any():
        tb, v = np.broadcast_to(t, (int(ok.sum()), t.size)), V[ok]
        if hm.HIGH_BAND_HZ < 0.5 / h:            # else above the saved grid's Nyquist: NaN
            fam = hm.chattering_family(tb, v, start)
        else:
            fam.update(chattering=hm.chattering_index(tb, v, start),
                       slew_rms=hm.rms_slew(tb, v, start))
    return {"chattering_from": start, "chattering_interval": h, "high_band_hz": hm.HIGH_BAND_HZ,
            "chattering": np.mean(fam["chattering"], axis=0).tolist(),
            "slew_rms": np.sqrt(np.mean(fam["slew_rms"] ** 2, axis=0)).tolist(),
            "high_band_share": np.mean(fam["high_band_share"], axis=0).tolist()}


def quantisation_floor(problem: Problem) -> list | None:
    """The RMS error of an ideal quantiser, ``step / sqrt(12)`` per channel [rad], or ``None``."""
    step = problem.rig_spec.encoder_step
    return None if step is None else [s / np.sqrt(12.0) for s in step]


def _rig_figures(traj, t, err, V, problem: Problem) -> dict:
    """What a rig user reads off a batch: the issue's figures, per channel where it matters.

    Set-level values: the quadratic mean over the samples for RMS quantities,
    the mean for the others, the worst for ``*_worst``; ``err`` is (n, 2, B).
    """
    cfg = problem.eval_config
    rms2 = np.asarray(hm.rms(t, err, RMS_START))                       # (2, B)
    ss = np.asarray(hm.steady_state_error(t, err, SS_WINDOW))          # (2, B)
    after = t >= RMS_START - 1e-9
    if cfg.t_final <= RMS_START:   # no window after the transient: undefined, not 0
        rms2 = np.full_like(rms2, np.nan)
    ss = np.full_like(ss, np.nan) if cfg.t_final < SS_WINDOW else ss
    step = problem.rig_spec.encoder_step
    counts = np.max(ss / np.asarray(step)[:, None], axis=0) if step is not None else None
    Vabs = np.abs(V)                                                   # (B, n, 2) delivered
    return {
        # The tracking ISE from t = 0 (the ``ise`` above is the cost's, from metric_start),
        # trapezoidal on the saved grid.
        "ise_whole": float(np.mean(np.sum(np.asarray(hm.ise(t, err)), axis=0))),
        "rms_error_2s": np.sqrt(np.mean(rms2 ** 2, axis=1)).tolist(),
        "ss_error_channels": np.mean(ss, axis=1).tolist(),
        "ss_error_counts": None if counts is None else float(np.mean(counts)),
        "ss_error_counts_worst": None if counts is None else float(np.max(counts)),
        "rms_voltage_channels": np.sqrt(np.mean(V ** 2, axis=(0, 1))).tolist(),
        "rms_voltage_channels_2s": (np.sqrt(np.mean(V[:, after] ** 2, axis=(0, 1))).tolist()
                                    if cfg.t_final > RMS_START else [np.nan, np.nan]),
        "peak_voltage_channels": np.max(Vabs, axis=(0, 1)).tolist(),
        "sat_fraction": float(np.mean(np.asarray(traj.metrics.sat_time)) / cfg.t_final),
        "failures": int(np.sum(np.asarray(traj.failed))),
        "left_range": int(np.sum(np.asarray(traj.left_range))),
    }


def gradient_check(theta: hj.Gains, key: Any, refs: cost.CostRefs, weights: cost.CostWeights,
                   problem: Problem, batch_size: int, fd_step: float, heldout_cost,
                   method_grad: Any = None) -> dict:
    """Cosine between the training gradient and central FDs of the held-out cost.

    The training gradient is taken on the batch drawn from ``key`` (truncated
    horizon); the finite differences, of step ``fd_step`` in log-gain space,
    are of ``heldout_cost(theta) -> float`` on the full horizon, i.e. of what
    the tuner is meant to lower. ``method_grad`` (flat over the tuned gains) is
    the gradient another method follows: it is compared instead of Adam's
    robust and plain means (``cos_method_vs_fd``), and no reverse pass is compiled.
    """
    if method_grad is None:
        grads = per_sample_grads(theta, key, refs, weights, problem, batch_size)
        robust, _, _ = cost.robust_mean(grads, problem.clip_factor)
        plain, _, _ = cost.robust_mean(grads, float("inf"))
    mask = np.concatenate([np.ravel(m) for m in problem.mask]) > 0
    flat = lambda g: np.concatenate([np.ravel(np.asarray(x)) for x in g])[mask]
    base = [np.asarray(x) for x in theta]
    sizes = [b.size for b in base]
    fd = []
    for j in np.flatnonzero(mask):
        vals = []
        for sgn in (1.0, -1.0):
            vec = np.concatenate([b.ravel() for b in base])
            vec[j] += sgn * fd_step
            parts = np.split(vec, np.cumsum(sizes)[:-1])
            vals.append(heldout_cost(hj.Gains(*(jnp.asarray(p) for p in parts))))
        fd.append((vals[0] - vals[1]) / (2 * fd_step))
    fd = np.asarray(fd)
    cos = lambda a, b: float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))
    if method_grad is not None:
        g = np.asarray(method_grad, float)
        return {"cos_method_vs_fd": cos(g, fd), "fd_heldout_grad": fd.tolist(),
                "method_train_grad": g.tolist(), "fd_step": fd_step}
    return {"cos_robust_vs_fd": cos(flat(robust), fd), "cos_mean_vs_fd": cos(flat(plain), fd),
            "fd_heldout_grad": fd.tolist(), "robust_train_grad": flat(robust).tolist(),
            "fd_step": fd_step}
