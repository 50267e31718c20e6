"""Monte Carlo robustness studies of the TSC + NSO loop, chunked, spread over devices, resumable.

What a sample is (``MCSpec``, :func:`sample`, :func:`sample_one`) is in
:mod:`heli_jax.studies.mc_spec`, re-exported here. Sample ``i`` is a pure function of
``(seed, i)``, so the numbers do not depend on the chunk size or the number of
devices, and any sample can be replayed alone (:func:`replay`).

Per-sample quantities, computed inside the chunk and reduced at once (device
memory is bounded by the chunk, host memory by N scalars per field):

* ``ise``: the online ISE of :class:`heli_jax.Metrics` over the horizon [rad^2 s];
* ``settling_time``: the first saved time (every 0.01 s) after which both
  ``|theta - theta_r|`` and ``|alpha - alpha_r|`` stay within ``band``
  (absolute) to the horizon, ``inf`` if never (:mod:`heli_jax.evaluation.metrics`);
* ``ss_error``: mean ``|e|`` over the final ``ss_fraction`` of the horizon,
  the worse channel [rad];
* ``v_peak``: peak commanded ``max(|V_p|, |V_y|)`` [V];
* ``v_rms``: RMS |V| per channel, :func:`heli_jax.evaluation.metrics.rms_voltage` [V];
* ``obs_err``: ``int |x - x_hat|^2 dt`` [mixed units];
* ``chattering_p``, ``chattering_y``, ``slew_rms_p``, ``slew_rms_y``,
  ``high_band_p``, ``high_band_y`` (:data:`CHATTER_FIELDS`): the chattering
  family of the delivered voltages per channel
  (:func:`heli_jax.evaluation.metrics.chattering_family`: total variation per second and
  RMS dV/dt [V/s], the share of the power above
  :data:`heli_jax.evaluation.metrics.HIGH_BAND_HZ`) over the final ``ss_fraction`` of
  the horizon, on the saved grid (every 0.01 s by default: a coarser view
  than every step, see :mod:`heli_jax.evaluation.metrics`);
* ``success``: finite and ``settling_time <= success_by`` (default half the
  horizon).

Envelopes of theta(t) and alpha(t) over *all* samples come from per-time-point
histograms (bins of ``env_bin`` rad on ``env_range``), accumulated chunk by chunk.

Devices. Each chunk is split into one slice per device, a multiple of
:data:`LANES` samples each, run by :mod:`heli_jax.studies.dispatch`. Every sample thus
runs through the same vectorised loop body, so ISE, settling time,
steady-state error and peak voltage are bit for bit the same whatever the
chunk size or device count; ``v_rms`` and ``obs_err`` too where the slice size
is the same (else within 3.3e-7 relative).

Resume. With a ``checkpoint`` (:class:`heli_jax.studies.mc_checkpoint.Checkpoint`),
:func:`evaluate` saves its progress after every chunk and continues from the
last completed one, with results bit for bit those of an uninterrupted run.

Sensitivity. :func:`sensitivity`: ``d mean-ISE / d log p`` for every
:class:`~heli_jax.PlantParams` field by ``jax.grad``, on samples of the study
in equal groups, whose spread gives a standard error.

Statistics, tables and plots of a :class:`Study` are in
``experiments/monte_carlo/report.py``; the details of the design, and measured
timings, in ``docs/monte_carlo.md``.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from . import dispatch
from ..evaluation import scenarios
from ..evaluation import metrics as hm
from ..laws.controller import control
from .mc_checkpoint import Progress
from .mc_spec import (
    CASES, MODELS, PERTURBED_FIELDS, MCSpec, Sample, _nominal_params, _sample_jit, model_for,
    reference_for, sample, sample_one)
from ..model.params import Gains, PlantParams
from ..sim.config import SimConfig
from ..sim.rollout import Trajectory, rollout, simulate

__all__ = ["MCSpec", "Sample", "SampleStats", "Study", "sample", "sample_one", "evaluate",
           "replay", "trajectories", "sensitivity", "reference_for", "model_for",
           "STAT_FIELDS", "CHATTER_FIELDS", "PERTURBED_FIELDS", "LANES", "CASES", "MODELS"]

LANES = 32  # per-device batch granularity (>= the widest SIMD loop body XLA emits)
STAT_FIELDS = ("ise", "settling_time", "ss_error", "v_peak", "v_rms", "obs_err")
CHATTER_FIELDS = ("chattering_p", "chattering_y", "slew_rms_p", "slew_rms_y", "high_band_p",
                  "high_band_y")


def _settle_stats(traj: Trajectory, spec: MCSpec, config: SimConfig):
    """Settling time and steady-state error from the saved (decimated) points.

    Both come from :mod:`heli_jax.evaluation.metrics` with an absolute band (``scale=1``),
    per channel, then the worse of pitch and yaw. A non-finite error is made
    infinite first, so that a diverged sample never counts as settled.
    """
    t = jnp.asarray(traj.t)
    e = hm.tracking_error(traj)                                  # (n, 2, B)
    e = jnp.where(jnp.isfinite(e), e, jnp.inf)
    settling = jnp.max(hm.settling_time(t, e, band=spec.band, scale=1.0), axis=0)
    ss = jnp.max(hm.steady_state_error(t, e, spec.ss_fraction * config.t_final), axis=0)
    return settling, ss


def _env_hist(traj: Trajectory, spec: MCSpec, stride: int, mask: Any):
    """Histogram counts (n_t, 2, n_bins) of theta and alpha on the envelope grid."""
    lo, hi = spec.env_range
    n_bins = int(round((hi - lo) / spec.env_bin))
    ang = jnp.stack([traj.x[::stride, 0], traj.x[::stride, 2]], axis=1)   # (n_t, 2, B)
    b = jnp.floor((ang - lo) / spec.env_bin)
    b = jnp.where(jnp.isfinite(b), jnp.clip(b, 0, n_bins - 1), n_bins - 1).astype(jnp.int32)
    n_t = ang.shape[0]
    ti = jnp.broadcast_to(jnp.arange(n_t)[:, None, None], b.shape)
    ci = jnp.broadcast_to(jnp.arange(2)[None, :, None], b.shape)
    wts = jnp.broadcast_to(mask.astype(jnp.int32), b.shape)
    return jnp.zeros((n_t, 2, n_bins), jnp.int32).at[ti, ci, b].add(wts)


class SampleStats(NamedTuple):
    """Per-sample results of a study, each of shape (N,) (NumPy, host)."""

    ise: Any
    settling_time: Any
    ss_error: Any
    v_peak: Any
    v_rms: Any
    obs_err: Any
    diverged: Any
    left_range: Any
    success: Any
    chattering_p: Any    # the chattering family per channel (CHATTER_FIELDS)
    chattering_y: Any
    slew_rms_p: Any
    slew_rms_y: Any
    high_band_p: Any
    high_band_y: Any


def _chatter_stats(traj: Trajectory, spec: MCSpec, config: SimConfig) -> tuple:
    """The :data:`CHATTER_FIELDS` of a batch-last trajectory, over the final ``ss_fraction``."""
    # The saved times from the static config: the FFT's length must be concrete.
    t = np.arange(config.n_steps // config.save_every + 1) * (config.dt * config.save_every)
    fam = hm.chattering_family(t, traj.V, (1 - spec.ss_fraction) * config.t_final)
    return tuple(fam[k][j] for k in ("chattering", "slew_rms", "high_band_share")
                 for j in range(2))


def _x_hat0(spec: MCSpec, x0: Any, config: SimConfig) -> Any:
    """The observer's start for batch-last plant states ``x0`` (4, B): the scenario's."""
    return scenarios.get(spec.case).observer_start(x0.T, config).T


def _chunk_fn(spec: MCSpec, config: SimConfig, stride: int):
    """The per-device body: samples -> rollout -> per-sample stats + local histograms.

    Every array the loop reads (gains, nominal model, the law's bound arrays,
    the reference) comes in as an argument. Closed-over concrete arrays become
    XLA constants, and with the nominal model baked in as constants XLA:CPU ran
    the loop about 5x slower (measured: 4.99 s vs 1.04 s for 2048 x 2000 steps).
    """
    t_success = spec.success_time(config)

    def body(gains, seed, nominal, law, reference, index, mask):
        s = sample(spec, index, seed, nominal=nominal)
        traj = rollout(gains, reference, s.x0, _x_hat0(spec, s.x0, config), s.disturbance,
                       s.params, config, law, model_for(spec, nominal))
        m = traj.metrics
        settling, ss = _settle_stats(traj, spec, config)
        diverged = traj.diverged_at >= 0
        finite = ~diverged & jnp.isfinite(m.ise)
        # A run that left the rig's pitch range is a failure, whatever it did after.
        stats = SampleStats(
            ise=m.ise, settling_time=settling, ss_error=ss, v_peak=m.v_peak,
            v_rms=hm.rms_voltage(m.effort, config.t_final), obs_err=m.obs_err,
            diverged=~finite, left_range=traj.left_range,
            success=finite & ~traj.left_range & (settling <= t_success + 1e-9),
            **dict(zip(CHATTER_FIELDS, _chatter_stats(traj, spec, config))))
        return stats, _env_hist(traj, spec, stride, mask)
    return body


@functools.lru_cache(maxsize=16)
def _compiled_chunk(spec: MCSpec, config: SimConfig, stride: int):
    return jax.jit(_chunk_fn(spec, config, stride))


def _saved_config(config: SimConfig, save_dt: float) -> SimConfig:
    """``config`` with ``save_every`` the divisor of n_steps closest below ``save_dt/dt``."""
    want = max(1, int(round(save_dt / config.dt)))
    every = max(d for d in range(1, want + 1) if config.n_steps % d == 0)
    return config.replace(save_every=every)


class Study(NamedTuple):
    """Result of :func:`evaluate` for one gain set."""

    stats: SampleStats       # per-sample scalars, (N,) each
    env_t: Any               # (n_t,) envelope times [s]
    env_counts: Any          # (n_t, 2, n_bins) histogram counts of theta, alpha
    wall_s: float            # wall time of the chunk loop, earlier runs' chunks included [s]
    chunk_s: Any             # wall time of each chunk [s]; a run's first includes compilation
    n_devices: int
    chunk: int               # samples per chunk (a multiple of the device count)
    first_chunk: int = 0     # the chunk this call started at (> 0 when resumed)


def _settings(gains: Gains, spec: MCSpec, config: SimConfig, chunk: int, per_device: int,
              save_dt: float, controller: Any) -> dict:
    """Everything that changes a sample, its numbers or the chunk loop (a resume must match).

    The device count enters only through the per-device slice: ``v_rms`` and
    ``obs_err`` can move in the last float32 bit with the slice size (see
    "Devices" above), everything else not at all.
    """
    law = "control" if controller is None else getattr(controller, "__name__",
                                                       type(controller).__name__)
    return {"n": spec.n, "spec": spec.to_dict(), "config": dataclasses.asdict(config),
            "gains": gains.to_dict(), "chunk": chunk, "per_device": per_device,
            "save_dt": save_dt, "controller": law, "dtype": str(jnp.result_type(float)),
            "platform": jax.default_backend(), "jax": jax.__version__}


def evaluate(gains: Gains, spec: MCSpec, config: SimConfig | None = None, *, chunk: int = 4096,
             controller: Any = None, mesh: Mesh | None = None, save_dt: float = 0.01,
             progress: Callable | None = None, checkpoint: Any = None) -> Study:
    """Run the study ``spec`` for ``gains``, chunk by chunk, spread over ``mesh``'s devices.

    Args:
      gains: unbatched :class:`Gains`.
      spec: the :class:`MCSpec` (N, seed, ranges, judging).
      config: :class:`SimConfig` (horizon, dt...); ``save_every`` is replaced by
        the decimation ``save_dt`` used for settling times and envelopes.
      chunk: samples per chunk; rounded up to a multiple of ``LANES`` times the
        device count. The last chunk is padded (masked) so that the shapes
        never change.
      controller: optional control law (see :func:`heli_jax.simulate`).
      mesh: the devices to use, as a 1-D mesh (:func:`heli_jax.studies.dispatch.make_mesh`:
        all of them).
      save_dt: decimation of the saved trajectory inside a chunk [s].
      progress: optional ``callable(n_done)`` called after each chunk (e.g. a
        tqdm bar's ``update``), and once first with the samples a resume skips.
      checkpoint: optional object with ``resume(settings) -> Progress | None``
        (called once, first) and ``save(progress)`` (after every chunk), e.g.
        :class:`heli_jax.studies.mc_checkpoint.Checkpoint`; the study continues from
        the :class:`~heli_jax.studies.mc_checkpoint.Progress` that ``resume`` returns.

    Returns:
      A :class:`Study`. Host memory: the N-sample arrays (15 fields, 99 bytes a
      sample) and the histograms, plus one chunk's results; device memory: one
      chunk's saved trajectories.

    Raises:
      ValueError: bad gains or chunk; from ``checkpoint.resume``, saved
        settings that differ (:class:`heli_jax.studies.mc_checkpoint.ResumeMismatch`).
    """
    _check_study_args(gains, chunk)
    config = _saved_config(SimConfig() if config is None else config, save_dt)
    devices = dispatch.device_order(dispatch.make_mesh() if mesh is None else mesh)
    n_dev = len(devices)
    # Every device gets a multiple of LANES samples (padding is masked). XLA then
    # runs each sample through the same vectorised loop body whatever the chunk
    # size or device count (see "Devices" above).
    unit = LANES * n_dev
    chunk = -(-min(int(chunk), spec.n) // unit) * unit
    stride = max(1, int(round(spec.env_dt / (config.dt * config.save_every))))
    state = _start(spec, checkpoint, progress,
                   lambda: _settings(gains, spec, config, chunk, chunk // n_dev, save_dt,
                                     controller))
    args = (Gains(*(jnp.asarray(g) for g in gains)), jnp.asarray(spec.seed, jnp.uint32),
            _nominal_params(spec), _law(controller), reference_for(spec.case))
    t0 = time.perf_counter()
    hist, chunk_s = _run_chunks(_compiled_chunk(spec, config, stride), devices, spec, chunk,
                                args, state, checkpoint, progress)
    wall = time.perf_counter() - t0 + sum(state.chunk_s)
    n_saved = config.n_steps // config.save_every + 1
    env_t = (np.arange(n_saved) * config.dt * config.save_every)[::stride]
    return Study(stats=SampleStats(**state.stats), env_t=env_t, env_counts=hist, wall_s=wall,
                 chunk_s=chunk_s, n_devices=n_dev, chunk=chunk, first_chunk=state.next_chunk)


def _check_study_args(gains: Gains, chunk: Any) -> None:
    """:func:`evaluate`'s checks of its gains and chunk, before any tracing."""
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a Gains, got {type(gains).__name__}")
    gains.validate()
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk <= 0:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")


def _law(controller: Any) -> Any:
    """The control law as a loop argument: the TSC unless ``controller`` is given."""
    return jax.tree_util.Partial(control) if controller is None else controller


def _start(spec: MCSpec, checkpoint: Any, progress: Callable | None,
           settings: Callable[[], dict]) -> Progress:
    """Where the chunk loop starts: the checkpoint's progress, or empty per-sample arrays.

    ``settings()`` (:func:`_settings`) is asked for only when there is a
    checkpoint; a resume reports the samples it skips to ``progress`` at once.
    """
    state = None if checkpoint is None else checkpoint.resume(settings())
    if state is None:
        flags = ("diverged", "left_range", "success")
        return Progress(0, 0, {f: np.empty(spec.n, bool if f in flags else np.float64)
                               for f in SampleStats._fields}, None, [])
    if progress is not None:
        progress(state.done)
    return state


def _run_chunks(fn, devices, spec: MCSpec, chunk: int, args: tuple, state: Progress,
                checkpoint: Any, progress: Callable | None) -> tuple[Any, list]:
    """The chunks from ``state.next_chunk`` on: fills ``state.stats`` in place.

    Returns ``(histogram counts, chunk times)``, the earlier runs' included;
    the checkpoint is saved after every chunk.
    """
    out, hist, chunk_s = state.stats, state.env_counts, list(state.chunk_s)
    per_device = chunk // len(devices)
    for ci in range(state.next_chunk, -(-spec.n // chunk)):
        tc, start = time.perf_counter(), ci * chunk
        local = dispatch.run_slices(fn, devices, start, per_device, spec.n, args)
        k = min(chunk, spec.n - start)
        for i, f in enumerate(SampleStats._fields):
            v = dispatch.gather(np.concatenate([np.asarray(st[i]) for st, _ in local]))
            out[f][start:start + k] = v[:k]
        h = dispatch.sum_over_processes(sum(np.asarray(hh, np.int64) for _, hh in local))
        hist = h if hist is None else hist + h
        chunk_s.append(time.perf_counter() - tc)
        if checkpoint is not None:
            checkpoint.save(Progress(ci + 1, start + k, out, hist, chunk_s))
        if progress is not None:
            progress(k)
    return hist, chunk_s


def trajectories(gains: Gains, spec: MCSpec, indices: Sequence[int],
                 config: SimConfig | None = None, controller: Any = None,
                 save_dt: float = 0.01) -> Trajectory:
    """The saved trajectories of a few samples (batch last), for plots.

    Same samples as the study; one small unsharded batched rollout.
    """
    config = _saved_config(SimConfig() if config is None else config, save_dt)
    s = _sample_jit(spec, jnp.asarray(np.asarray(indices, np.uint32)))
    traj = rollout(Gains(*(jnp.asarray(g) for g in gains)), reference_for(spec.case), s.x0,
                   _x_hat0(spec, s.x0, config), s.disturbance, s.params, config,
                   controller, model_for(spec))
    return jax.tree_util.tree_map(np.asarray, traj)


def replay(gains: Gains, spec: MCSpec, index: int, config: SimConfig | None = None,
           controller: Any = None, save_dt: float = 0.01) -> Trajectory:
    """Re-simulate sample ``index`` of the study ``spec`` alone, with :func:`heli_jax.simulate`.

    The trajectory is saved every ``save_dt`` seconds (as inside the study).

    The sample (disturbance knots, x(0), plant) is bit-identical to the one in
    the study; the trajectory agrees with the batched run to rounding.
    """
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) \
            or not 0 <= index < spec.n:
        raise ValueError(f"replay index must be an integer in [0, {spec.n}), got {index!r}")
    d, x0, params = sample_one(spec, int(index))
    config = _saved_config(SimConfig() if config is None else config, save_dt)
    return simulate(gains, reference_for(spec.case), x0,
                    x_hat0=scenarios.get(spec.case).observer_start(x0, config), disturbance=d,
                    params=params, config=config, controller=controller,
                    model_params=model_for(spec))


@functools.lru_cache(maxsize=8)
def _compiled_sensitivity(spec: MCSpec, config: SimConfig):
    def local(log_scale, gains, seed, nominal, law, reference, index, mask):
        model = model_for(spec, nominal)

        def total_ise(ls):
            s = sample(spec, index, seed, nominal=nominal)
            params = PlantParams(*(p * jnp.exp(l) for p, l in zip(s.params, ls)))
            traj = rollout(gains, reference, s.x0, _x_hat0(spec, s.x0, config),
                           s.disturbance, params, config, law, model)
            ise = traj.metrics.ise
            ok = mask & jnp.isfinite(ise)
            return jnp.sum(jnp.where(ok, ise, 0.0)), jnp.sum(ok)
        (tot, cnt), g = jax.value_and_grad(total_ise, has_aux=True)(log_scale)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, jnp.nan), g)
        return tot, cnt, g

    return jax.jit(local)


def sensitivity(gains: Gains, spec: MCSpec, config: SimConfig | None = None, *, n: int = 256,
                groups: int = 4, controller: Any = None, mesh: Mesh | None = None,
                offset: int = 0, log_scale: dict | None = None) -> dict:
    """Relative sensitivity ``d mean-ISE / d log p`` for every PlantParams field.

    Uses samples ``offset .. offset + n - 1`` of the study in ``groups`` equal
    contiguous groups of ``n // groups`` (the remainder of ``n`` is left out);
    ``jax.grad`` of each group's total ISE through the rollout (recompute
    adjoint, checkpointed), diverged samples left out of sums and counts. The
    plant parameters are first multiplied by ``exp(log_scale[field])`` (zero by
    default), for finite-difference checks with the same compiled function.

    Args:
      n: samples used; ``offset + n`` may not exceed ``spec.n``.
      groups: 1 <= groups <= n.
      mesh: the devices (:func:`heli_jax.studies.dispatch.make_mesh`); each group is
        split over them.

    Returns:
      ``{field: {"grad", "stderr", "elasticity", "per_group"}}`` plus
      ``"mean_ise"``, ``"n"`` (finite samples used) and ``"groups"``. ``grad``
      is the gradient of the mean ISE over all finite samples used (the sum of
      the groups' gradients over the sum of their counts), ``elasticity`` is
      ``grad / mean_ise``, and ``stderr`` the standard error of the mean of the
      per-group gradients, over the groups with a finite sample (NaN with
      fewer than two). ``per_group`` is NaN for a group whose every sample
      diverged.

    Raises:
      ValueError: if ``n``, ``groups`` or ``offset`` are out of range, or
        ``log_scale`` names an unknown field.
    """
    log_scale = _check_sensitivity_args(spec, n, groups, offset, log_scale)
    config = SimConfig() if config is None else config
    # reverse mode only: the recompute adjoint (same gradient, faster; see adjoint.py)
    config = _saved_config(config, 0.1).replace(remat=True, adjoint="recompute")
    devices = dispatch.device_order(dispatch.make_mesh() if mesh is None else mesh)
    n_dev = len(devices)
    size = n // groups
    per_dev = -(-size // n_dev)          # each group padded to a multiple of the devices
    fn = _compiled_sensitivity(spec, config)
    scales = PlantParams(*(jnp.asarray(log_scale.get(f, 0.0), jnp.result_type(float))
                           for f in PlantParams._fields))
    args = (scales, Gains(*(jnp.asarray(g) for g in gains)), jnp.asarray(spec.seed, jnp.uint32),
            _nominal_params(spec), _law(controller), reference_for(spec.case))
    rows = []
    for gi in range(groups):
        start = offset + gi * size
        local = dispatch.run_slices(fn, devices, start, per_dev, start + size, args)
        # (total ISE, count, one gradient per field) summed over devices and processes
        rows.append(dispatch.sum_over_processes(np.array(
            [[float(tot), float(cnt), *(float(v) for v in g)] for tot, cnt, g in local]
        ).sum(axis=0)))
    return _sensitivity_summary(np.stack(rows), groups)


def _check_sensitivity_args(spec: MCSpec, n: Any, groups: Any, offset: Any,
                            log_scale: dict | None) -> dict:
    """:func:`sensitivity`'s checks; returns ``log_scale`` as a dict (empty by default)."""
    for name, v, lo in (("n", n, 1), ("groups", groups, 1), ("offset", offset, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"sensitivity {name} must be an integer >= {lo}, got {v!r}")
    if offset + n > spec.n:
        raise ValueError(f"sensitivity uses samples {offset}..{offset + n - 1}, but the study "
                         f"has only N={spec.n}; pass n <= {spec.n - offset}")
    if groups > n:
        raise ValueError(f"sensitivity groups must be <= n={n}, got {groups}")
    log_scale = {} if log_scale is None else dict(log_scale)
    unknown = set(log_scale) - set(PlantParams._fields)
    if unknown:
        raise ValueError(f"log_scale has unknown PlantParams field(s): {sorted(unknown)}")
    return log_scale


def _sensitivity_summary(rows: np.ndarray, groups: int) -> dict:
    """:func:`sensitivity`'s result from the groups' ``(total ISE, count, gradient...)`` rows.

    ``rows`` is ``(groups, 2 + n_fields)``; the statistics are those its docstring states.
    """
    tot, cnt, g = rows[:, 0], rows[:, 1], rows[:, 2:]
    count = float(cnt.sum())
    filled = cnt > 0
    mean_ise = float(tot.sum() / count) if count else float("nan")
    per_group = np.where(filled[:, None], g / np.maximum(cnt, 1.0)[:, None], np.nan)
    k = int(filled.sum())
    res = {"mean_ise": mean_ise, "n": int(count), "groups": groups}
    for j, f in enumerate(PlantParams._fields):
        gm = float(g[:, j].sum() / count) if count else float("nan")
        se = float(np.std(per_group[filled, j], ddof=1) / np.sqrt(k)) if k > 1 \
            else float("nan")
        res[f] = {"grad": gm, "stderr": se,
                  "elasticity": gm / mean_ise if mean_ise else float("nan"),
                  "per_group": per_group[:, j].tolist()}
    return res
