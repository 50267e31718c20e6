"""Monte Carlo robustness studies of the TSC + NSO loop, chunked and spread over devices.

A study draws ``N`` samples. Sample ``i`` is a pure function of ``(seed, i)``:
its key is ``jax.random.fold_in(jax.random.key(seed), i)``, split at once into
three named subkeys for

* the disturbance: :func:`heli_jax.disturbances.bounded_random` (bound 2, hold
  0.05 s by default);
* the initial state: ``x(0) ~ U[ic_low, ic_high]`` per component; the default
  box is the paper's ``x(0) = (2, 2, 3, 3)`` +- 0.5 (rad, rad/s); the observer
  starts at ``x_hat(0) = 0`` (Section 4);
* the plant: every Table 1 field except ``g`` is multiplied by ``1 + X u``,
  ``u ~ U[-1, 1]`` independently, ``X = param_uncertainty / 100``. By default
  the controller and the observer keep the nominal Table 1 model
  (``MCSpec.model="nominal"``, passed as ``model_params``), so the perturbation
  is a true model error for the TSC and the NSO.

So the numbers do not depend on the chunk size or on the number of devices (to
the last bit or nearly, see Devices below), and any sample can be replayed
alone (:func:`replay`).

Per-sample quantities (all computed inside the chunk and reduced at once, so
memory is bounded by the chunk, not by ``N``; the settling time and
steady-state error use :mod:`heli_jax.metrics`):

* ``ise``: the online ISE of :class:`heli_jax.Metrics` over the whole horizon
  [rad^2 s];
* ``settling_time``: the first saved time after which both tracking errors
  ``|theta - theta_r|`` and ``|alpha - alpha_r|`` stay within ``band`` (default
  0.05 rad, absolute) up to the horizon, read from a trajectory decimated to
  0.01 s (``save_every = 10``); ``inf`` if it never settles;
* ``ss_error``: mean ``|e|`` over the final ``ss_fraction`` (default 20 %) of
  the horizon, the worse of the two channels [rad];
* ``v_peak``: peak commanded ``max(|V_p|, |V_y|)`` [V];
* ``v_rms``: :func:`heli_jax.metrics.rms_voltage`, the RMS voltage per channel [V];
* ``obs_err``: ``int |x - x_hat|^2 dt`` (the online metric) [mixed units];
* ``success``: finite and ``settling_time <= success_by`` (default half the
  horizon, i.e. within the band from 5 s on at the 10 s horizon).

Envelopes of theta(t) and alpha(t) (median, 5 % and 95 %) over *all* samples
come from per-time-point histograms accumulated chunk by chunk (fixed bins of
``env_bin`` rad on ``env_range``), again in bounded memory.

Devices. Each chunk is split into equal contiguous slices, one per device of
the mesh (:func:`make_mesh`: all of ``jax.devices()``). Every process runs one
plain jitted chunk function on each of its own devices, dispatched without
waiting so that the devices run at once, and the per-sample results and
histograms are gathered on the host (across processes with
``multihost_utils.process_allgather``). Not one SPMD program: on XLA:CPU the
closed loop partitioned over two forced host devices runs about 3x slower
than on one (``experiments.benchmark``'s sharded rows), while separate
per-device programs run in parallel. The same code serves one CPU, forced
host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``), one
or several GPUs, and several hosts after :func:`jax.distributed.initialize`.

Each device's slice is a multiple of :data:`LANES` samples, so every sample
runs through the same loop body: ISE, settling time, steady-state error and
peak voltage come out bit for bit the same whatever the chunk size or the
device count, and so does everything where the per-device slice has the same
size. ``v_rms`` and ``obs_err``, sums over state components inside the step,
moved in the last float32 bits (3.3e-7 relative at most) between slices of
2048 and 4096 samples.

Sensitivity. :func:`sensitivity` differentiates the batch-mean ISE with respect
to a log-scale on every :class:`~heli_jax.PlantParams` field (``g`` included),
``d mean-ISE / d log p``, by ``jax.grad`` through the rollout (checkpointed), on
a smaller sub-batch split into groups so that the spread between groups shows
how trustworthy the estimate is (pitfall 2 of the design note: heavy tails).
"""
from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import functools
import json
import math
import os
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from . import disturbances as dist_mod
from . import metrics as hm
from . import scenarios
from .controller import control
from .params import Gains, PlantParams, SimConfig, make_gains
from .rollout import Trajectory, rollout, simulate

__all__ = ["MCSpec", "Sample", "SampleStats", "Study", "sample",
           "sample_one", "evaluate", "replay", "trajectories", "sensitivity", "summarize",
           "worst_samples", "envelope_quantiles", "reference_for", "model_for", "make_mesh", "STAT_FIELDS", "PERTURBED_FIELDS"]

CASES = scenarios.CASES
MODELS = ("nominal", "true")
LANES = 32  # per-device batch granularity (>= the widest SIMD loop body XLA emits)
PERTURBED_FIELDS = tuple(f for f in PlantParams._fields if f != "g")
STAT_FIELDS = ("ise", "settling_time", "ss_error", "v_peak", "v_rms", "obs_err")
STAT_UNITS = {"ise": "rad^2 s", "settling_time": "s", "ss_error": "rad", "v_peak": "V",
              "v_rms": "V", "obs_err": "int |x-x_hat|^2 dt"}


def _finite_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class MCSpec:
    """What a study samples and how it judges a sample (hashable, validated).

    Attributes:
      n: number of samples N (>= 1).
      seed: base seed; sample ``i`` uses ``fold_in(key(seed), i)``.
      case: ``"tracking"`` (sin t, cos t; Case 2) or ``"regulation"`` (1, 2; Case 1).
      param_uncertainty: X in percent, 0 <= X < 100; each Table 1 field but g
        is scaled by ``1 + (X/100) u``, ``u ~ U[-1, 1]``.
      ic_low, ic_high: (4,) box of x(0) [rad, rad/s, rad, rad/s]; ``low <= high``.
      disturbance_bound: bound of the bounded-random disturbance [rad/s^2].
      disturbance_hold: its hold time [s].
      band: settling band on ``max(|e_theta|, |e_alpha|)`` [rad].
      success_by: a sample succeeds if settled by this time [s]; ``None`` means
        half the horizon.
      ss_fraction: the steady-state window is the final fraction of the horizon.
      env_range, env_bin: histogram range and bin width of the envelopes [rad].
      env_dt: time spacing of the envelopes [s] (rounded to saved points).
      model: the plant model of the controller and the observer: ``"nominal"``
        (Table 1, so the perturbed plant is genuinely uncertain to them;
        default) or ``"true"`` (the sample's own parameters: matched model,
        only the disturbance and x(0) are unknown). See :func:`model_for`.
    """

    n: int = 4096
    seed: int = 0
    case: str = "tracking"
    param_uncertainty: float = 10.0
    ic_low: tuple = scenarios.SCENARIOS["tracking"].ic_low
    ic_high: tuple = scenarios.SCENARIOS["tracking"].ic_high
    disturbance_bound: float = 2.0
    disturbance_hold: float = 0.05
    band: float = 0.05
    success_by: float | None = None
    ss_fraction: float = 0.2
    env_range: tuple = (-3.0, 6.0)
    env_bin: float = 0.005
    env_dt: float = 0.05
    model: str = "nominal"

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n <= 0:
            raise ValueError(f"MCSpec.n must be an integer >= 1, got {self.n!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or not 0 <= self.seed < 2 ** 32:
            raise ValueError(f"MCSpec.seed must be an integer in [0, 2^32), got {self.seed!r}")
        if self.model not in MODELS:
            raise ValueError(f"MCSpec.model must be one of {MODELS}, got {self.model!r}")
        if self.case not in CASES:
            raise ValueError(f"MCSpec.case must be one of {CASES}, got {self.case!r}")
        x = _finite_number("MCSpec.param_uncertainty", self.param_uncertainty)
        if not 0 <= x < 100:
            raise ValueError(f"MCSpec.param_uncertainty must lie in [0, 100) percent, got {x}")
        for name in ("ic_low", "ic_high"):
            v = getattr(self, name)
            if len(v) != 4:
                raise ValueError(f"MCSpec.{name} must have 4 entries, got {len(v)}")
            for j, vj in enumerate(v):
                _finite_number(f"MCSpec.{name}[{j}]", vj)
            object.__setattr__(self, name, tuple(float(vj) for vj in v))
        for j, (lo, hi) in enumerate(zip(self.ic_low, self.ic_high)):
            if lo > hi:
                raise ValueError(f"MCSpec initial-condition range {j} is empty: "
                                 f"low {lo} > high {hi}")
        if _finite_number("MCSpec.disturbance_bound", self.disturbance_bound) < 0:
            raise ValueError(f"MCSpec.disturbance_bound must be >= 0, got {self.disturbance_bound}")
        for name in ("disturbance_hold", "band", "env_bin", "env_dt"):
            if _finite_number(f"MCSpec.{name}", getattr(self, name)) <= 0:
                raise ValueError(f"MCSpec.{name} must be > 0, got {getattr(self, name)}")
        if self.success_by is not None and _finite_number("MCSpec.success_by",
                                                          self.success_by) < 0:
            raise ValueError(f"MCSpec.success_by must be >= 0, got {self.success_by}")
        if not 0 < _finite_number("MCSpec.ss_fraction", self.ss_fraction) <= 1:
            raise ValueError(f"MCSpec.ss_fraction must lie in (0, 1], got {self.ss_fraction}")
        lo, hi = (_finite_number(f"MCSpec.env_range[{j}]", v) for j, v in
                  enumerate(self.env_range))
        if not lo < hi:
            raise ValueError(f"MCSpec.env_range is empty: {self.env_range}")
        object.__setattr__(self, "env_range", (lo, hi))

    def success_time(self, config: SimConfig) -> float:
        """The success deadline [s]: ``success_by`` or half the horizon."""
        return 0.5 * config.t_final if self.success_by is None else float(self.success_by)

    def replace(self, **changes: Any) -> "MCSpec":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


reference_for = scenarios.reference


class Sample(NamedTuple):
    """A batch of Monte Carlo samples, batch axis last (the layout of :func:`rollout`)."""

    index: Any                 # (B,) int32 global sample indices
    disturbance: Any           # Disturbance-like with a (B,) key
    x0: Any                    # (4, B) initial plant state
    params: PlantParams        # fields (B,), g scalar


def sample(spec: MCSpec, index: Any, seed: Any = None, dtype: Any = None,
           nominal: PlantParams | None = None) -> Sample:
    """Draw the samples with global indices ``index`` (shape (B,)); jittable.

    Args:
      spec: the :class:`MCSpec`.
      index: (B,) integer sample indices.
      seed: base seed (may be traced); ``spec.seed`` by default.
      dtype: float dtype, the JAX default by default.
      nominal: the nominal :class:`PlantParams` (Table 1 by default); pass them
        as traced arguments under jit (see :func:`evaluate`).
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    index = jnp.asarray(index, jnp.uint32)
    seed = spec.seed if seed is None else seed
    k_dist, k_ic, k_par = scenarios.sample_keys(jax.random.key(seed), index)
    x0 = scenarios.initial_states(k_ic, spec.ic_low, spec.ic_high, dtype).T      # (4, B)
    u_par = scenarios.uniform(k_par, len(PERTURBED_FIELDS), dtype, -1.0, 1.0).T  # (10, B)
    x = spec.param_uncertainty / 100.0
    nominal = PlantParams() if nominal is None else nominal
    fields = {f: jnp.asarray(getattr(nominal, f), dtype) * (1.0 + x * u_par[j])
              for j, f in enumerate(PERTURBED_FIELDS)}
    params = PlantParams(**fields, g=jnp.asarray(nominal.g, dtype))
    base = dist_mod.bounded_random(k_dist, spec.disturbance_bound, spec.disturbance_hold)
    return Sample(index=index, disturbance=dist_mod.BatchedDisturbance(base), x0=x0,
                  params=params)


_sample_jit = jax.jit(sample, static_argnums=0)


def sample_one(spec: MCSpec, index: int):
    """Sample ``index`` alone, unbatched: ``(disturbance, x0 (4,), params)``.

    The values are bit-identical to those of the same index inside any batch.
    """
    s = _sample_jit(spec, jnp.asarray([index], jnp.uint32))
    d = dataclasses.replace(s.disturbance.base, key=s.disturbance.base.key[0])
    params = PlantParams(*(jnp.reshape(v, jnp.shape(v))[0] if jnp.ndim(v) else v
                           for v in s.params))
    return d, s.x0[:, 0], params


def model_for(spec: MCSpec, nominal: PlantParams | None = None) -> PlantParams | None:
    """The plant model inside the control law and the observer (``model_params``).

    The ``nominal`` model (Table 1 by default) when ``spec.model == "nominal"``,
    so each sample's perturbed plant is a true model error for the TSC and the
    NSO; ``None`` (the sample's own parameters) when ``spec.model == "true"``.
    """
    if spec.model == "true":
        return None
    return _nominal_params() if nominal is None else nominal


def _nominal_params(dtype: Any = None) -> PlantParams:
    dtype = jnp.result_type(float) if dtype is None else dtype
    return PlantParams(*(jnp.asarray(v, dtype) for v in PlantParams()))


def _settle_stats(traj: Trajectory, spec: MCSpec, config: SimConfig):
    """Settling time and steady-state error from the saved (decimated) points.

    Both come from :mod:`heli_jax.metrics` with an absolute band (``scale=1``),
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
    success: Any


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
        x_hat0 = jnp.zeros_like(s.x0)
        traj = rollout(gains, reference, s.x0, x_hat0, s.disturbance, s.params, config,
                       law, model_for(spec, nominal))
        m = traj.metrics
        settling, ss = _settle_stats(traj, spec, config)
        diverged = traj.diverged_at >= 0
        finite = ~diverged & jnp.isfinite(m.ise)
        stats = SampleStats(
            ise=m.ise, settling_time=settling, ss_error=ss, v_peak=m.v_peak,
            v_rms=hm.rms_voltage(m.effort, config.t_final), obs_err=m.obs_err,
            diverged=~finite, success=finite & (settling <= t_success + 1e-9))
        return stats, _env_hist(traj, spec, stride, mask)
    return body


def make_mesh(devices: Sequence[Any] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"batch"`` over ``devices`` (all of ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",))


@functools.lru_cache(maxsize=16)
def _compiled_chunk(spec: MCSpec, config: SimConfig, stride: int):
    return jax.jit(_chunk_fn(spec, config, stride))


def _device_order(mesh: Mesh) -> list:
    """The mesh's devices grouped by process, so each process owns one contiguous block."""
    devices = sorted(mesh.devices.flat, key=lambda d: (d.process_index, d.id))
    per_process = collections.Counter(d.process_index for d in devices)
    if set(per_process) != set(range(jax.process_count())) or len(set(per_process.values())) > 1:
        raise ValueError("every process needs the same number (>= 1) of devices in the mesh, "
                         f"got {dict(per_process)}")
    return devices


def _run_slices(fn: Callable, devices: list, start: int, per: int, n: int, args: tuple) -> list:
    """``fn(*args, index, mask)`` on each of this process's devices, for its slice.

    Device ``j`` of ``devices`` takes samples ``start + j per`` up to
    ``start + (j + 1) per``; ``mask`` is ``index < n``. The calls return
    without waiting for the results, so the devices run at once; the outputs
    stay on their devices. Returns this process's outputs, in device order.
    """
    mine = [(j, d) for j, d in enumerate(devices) if d.process_index == jax.process_index()]

    def call(jd):
        j, d = jd
        idx = np.arange(start + j * per, start + (j + 1) * per, dtype=np.uint32)
        return fn(*jax.device_put((*args, idx, idx < n), d))

    if len(mine) == 1:
        return [call(mine[0])]
    # one thread per device: the first call compiles the program for each device,
    # and the compiles then overlap in part
    with concurrent.futures.ThreadPoolExecutor(len(mine)) as pool:
        return list(pool.map(call, mine))


def _gather(local: np.ndarray) -> np.ndarray:
    """This process's block of a per-sample array, concatenated over processes in order."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(local, tiled=True))
    return local


def _sum_over_processes(local: np.ndarray) -> np.ndarray:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(local)).sum(axis=0)
    return local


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
    wall_s: float            # wall time of the chunk loop (compile included) [s]
    chunk_s: Any             # wall time of each chunk [s]; the first includes compilation
    n_devices: int
    chunk: int               # samples per chunk (a multiple of the device count)


def evaluate(gains: Gains, spec: MCSpec, config: SimConfig | None = None, *, chunk: int = 4096,
             controller: Any = None, mesh: Mesh | None = None, save_dt: float = 0.01,
             progress: Callable | None = None) -> Study:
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
      mesh: the devices to use, as a 1-D mesh (:func:`make_mesh`: all of them).
      save_dt: decimation of the saved trajectory inside a chunk [s].
      progress: optional ``callable(n_done)`` called after each chunk (e.g. a
        tqdm bar's ``update``).

    Returns:
      A :class:`Study`. Memory is bounded by one chunk plus N scalars per field.
    """
    import time

    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a Gains, got {type(gains).__name__}")
    gains.validate()
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk <= 0:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    config = _saved_config(SimConfig() if config is None else config, save_dt)
    devices = _device_order(make_mesh() if mesh is None else mesh)
    n_dev = len(devices)
    # Every device gets a multiple of LANES samples (padding is masked). XLA then
    # runs each sample through the same vectorised loop body whatever the chunk
    # size or device count (see "Devices" above).
    unit = LANES * n_dev
    chunk = -(-min(int(chunk), spec.n) // unit) * unit
    stride = max(1, int(round(spec.env_dt / (config.dt * config.save_every))))
    fn = _compiled_chunk(spec, config, stride)
    gains = Gains(*(jnp.asarray(g) for g in gains))
    seed = jnp.asarray(spec.seed, jnp.uint32)
    law = jax.tree_util.Partial(control) if controller is None else controller
    args = (gains, seed, _nominal_params(), law, reference_for(spec.case))

    out = {f: np.empty(spec.n, dtype=bool if f in ("diverged", "success") else np.float64)
           for f in SampleStats._fields}
    hist = None
    chunk_s = []
    t0 = time.perf_counter()
    for start in range(0, spec.n, chunk):
        tc = time.perf_counter()
        local = _run_slices(fn, devices, start, chunk // n_dev, spec.n, args)
        k = min(chunk, spec.n - start)
        for i, f in enumerate(SampleStats._fields):
            v = _gather(np.concatenate([np.asarray(st[i]) for st, _ in local]))
            out[f][start:start + k] = v[:k]
        h = _sum_over_processes(sum(np.asarray(hh, np.int64) for _, hh in local))
        hist = h if hist is None else hist + h
        chunk_s.append(time.perf_counter() - tc)
        if progress is not None:
            progress(k)
    wall = time.perf_counter() - t0
    n_saved = config.n_steps // config.save_every + 1
    env_t = (np.arange(n_saved) * config.dt * config.save_every)[::stride]
    return Study(stats=SampleStats(**out), env_t=env_t, env_counts=hist, wall_s=wall,
                 chunk_s=chunk_s, n_devices=n_dev, chunk=chunk)


def trajectories(gains: Gains, spec: MCSpec, indices: Sequence[int],
                 config: SimConfig | None = None, controller: Any = None,
                 save_dt: float = 0.01) -> Trajectory:
    """The saved trajectories of a few samples (batch last), for plots.

    Same samples as the study; one small unsharded batched rollout.
    """
    config = _saved_config(SimConfig() if config is None else config, save_dt)
    s = _sample_jit(spec, jnp.asarray(np.asarray(indices, np.uint32)))
    traj = rollout(Gains(*(jnp.asarray(g) for g in gains)), reference_for(spec.case), s.x0,
                   jnp.zeros_like(s.x0), s.disturbance, s.params, config,
                   controller, model_for(spec))
    return jax.tree_util.tree_map(np.asarray, traj)


def envelope_quantiles(study: Study, spec: MCSpec, qs: Sequence[float] = (0.05, 0.5, 0.95)):
    """Quantiles of theta(t), alpha(t) from the histograms: shape (len(qs), n_t, 2) [rad].

    Exact to one bin (``spec.env_bin``); values outside ``env_range`` (and
    diverged samples) are counted in the edge bins.
    """
    lo, _ = spec.env_range
    counts = study.env_counts
    cdf = np.cumsum(counts, axis=-1)
    total = cdf[..., -1:]
    centres = lo + (np.arange(counts.shape[-1]) + 0.5) * spec.env_bin
    res = []
    for q in qs:
        i = np.argmax(cdf >= q * total, axis=-1)
        res.append(centres[i])
    return np.stack(res)


def _stat_row(v: np.ndarray) -> dict:
    """mean over finite values; median, P95, worst (max) over all (non-finite as +inf)."""
    v = np.asarray(v, np.float64)
    fin = np.isfinite(v)
    w = np.where(fin, v, np.inf)
    q = lambda p: float(np.quantile(w, p, method="inverted_cdf"))
    return dict(mean=float(v[fin].mean()) if fin.any() else float("nan"),
                median=q(0.5), p95=q(0.95), worst=float(w.max()),
                worst_index=int(np.argmax(w)), n_nonfinite=int((~fin).sum()))


def summarize(stats: SampleStats) -> dict:
    """Statistics per field (:func:`_stat_row`), the success rate and divergence count."""
    out = {f: _stat_row(getattr(stats, f)) for f in STAT_FIELDS}
    out["success_rate"] = float(np.mean(stats.success))
    out["n_success"] = int(np.sum(stats.success))
    out["n_diverged"] = int(np.sum(stats.diverged))
    out["n"] = int(len(stats.ise))
    return out


def worst_samples(stats: SampleStats, spec: MCSpec, k: int = 5, by: str = "ise") -> list:
    """The ``k`` worst samples by ``by`` (diverged first), with what replays them."""
    v = np.where(np.isfinite(getattr(stats, by)), getattr(stats, by), np.inf)
    order = np.lexsort((-v, ~stats.diverged))[:k] if k > 0 else []
    rows = []
    for i in order:
        rows.append(dict(index=int(i), seed=spec.seed,
                         **{f: float(getattr(stats, f)[i]) for f in STAT_FIELDS},
                         diverged=bool(stats.diverged[i]), success=bool(stats.success[i])))
    return rows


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
    return simulate(gains, reference_for(spec.case), x0, disturbance=d, params=params,
                    config=config, controller=controller, model_params=model_for(spec))


@functools.lru_cache(maxsize=8)
def _compiled_sensitivity(spec: MCSpec, config: SimConfig):
    def local(log_scale, gains, seed, nominal, law, reference, index, mask):
        model = model_for(spec, nominal)

        def total_ise(ls):
            s = sample(spec, index, seed, nominal=nominal)
            params = PlantParams(*(p * jnp.exp(l) for p, l in zip(s.params, ls)))
            traj = rollout(gains, reference, s.x0, jnp.zeros_like(s.x0), s.disturbance,
                           params, config, law, model)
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

    Uses samples ``offset .. offset + n - 1`` of the study, in ``groups`` equal
    groups; ``jax.grad`` of each group's mean ISE (reverse mode through the
    rollout with the recompute adjoint, checkpointed every saved block).
    Diverged samples are left out.
    Each sample's plant parameters are multiplied by ``exp(log_scale[field])``
    (zero by default) before differentiating; a nonzero ``log_scale`` serves
    finite-difference checks with the same compiled function.

    Returns:
      ``{field: {"grad": mean over groups, "stderr": standard error over groups,
      "elasticity": grad / mean ISE}}`` plus ``"mean_ise"`` and ``"n"``.
    """
    config = SimConfig() if config is None else config
    # reverse mode only: the recompute adjoint (same gradient, faster; see adjoint.py)
    config = _saved_config(config, 0.1).replace(remat=True, adjoint="recompute")
    devices = _device_order(make_mesh() if mesh is None else mesh)
    n_dev = len(devices)
    per = -(-max(1, n // groups) // n_dev) * n_dev
    fn = _compiled_sensitivity(spec, config)
    law = jax.tree_util.Partial(control) if controller is None else controller
    gains = Gains(*(jnp.asarray(g) for g in gains))
    seed = jnp.asarray(spec.seed, jnp.uint32)
    log_scale = {} if log_scale is None else dict(log_scale)
    unknown = set(log_scale) - set(PlantParams._fields)
    if unknown:
        raise ValueError(f"log_scale has unknown PlantParams field(s): {sorted(unknown)}")
    zeros = PlantParams(*(jnp.asarray(log_scale.get(f, 0.0), jnp.result_type(float))
                          for f in PlantParams._fields))
    args = (zeros, gains, seed, _nominal_params(), law, reference_for(spec.case))
    grads, means, count = [], [], 0
    for gi in range(groups):
        local = _run_slices(fn, devices, offset + gi * per, per // n_dev, spec.n, args)
        # (total ISE, count, one gradient per field) summed over devices and processes
        sums = _sum_over_processes(np.array(
            [[float(tot), float(cnt), *(float(v) for v in g)] for tot, cnt, g in local]
        ).sum(axis=0))
        tot, cnt, g = sums[0], sums[1], sums[2:]
        count += int(cnt)
        means.append(float(tot) / max(cnt, 1.0))
        grads.append(g / max(cnt, 1.0))
    grads = np.stack(grads)
    mean_ise = float(np.mean(means))
    res = {"mean_ise": mean_ise, "n": count, "groups": groups}
    for j, f in enumerate(PlantParams._fields):
        gm = float(np.mean(grads[:, j]))
        se = float(np.std(grads[:, j], ddof=1) / np.sqrt(groups)) if groups > 1 else float("nan")
        res[f] = {"grad": gm, "stderr": se, "elasticity": gm / mean_ise if mean_ise else
                  float("nan"), "per_group": grads[:, j].tolist()}
    return res
