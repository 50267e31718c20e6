"""Shared fixtures for the heli_jax test suite.

Precision. JAX defaults to float32 here; float64 cases run inside
``jax.enable_x64(True)``, a thread-local context, so one test's choice never
leaks into the next. ``TOL`` holds per-dtype tolerances for "equal up to
rounding" comparisons (vmap vs loop, batch layouts...).

Speed. Every distinct ``SimConfig`` (and dtype, and jit/grad wrapper) costs a
1-10 s compile on CPU, so the expensive runs that several files need are
session-scoped fixtures here, computed once, and returned as NumPy arrays.
Within a file, tests share module-scope fixtures and module-level jitted
functions, so xdist hands out whole files (``--dist loadfile`` in pyproject);
:func:`pytest_collection_modifyitems` puts the most expensive files first, so
that the two workers finish together instead of one waiting on a late big file.
"""
from __future__ import annotations

import contextlib
import os

# XLA:CPU's older fusion emitter compiles the closed loop in about 0.5-0.7x the
# CPU time of the default MLIR emitters (measured: the README's 8-sample
# value_and_grad, 20-26 -> 13-18 CPU-s; the default suite on 2 cores, 420-465 s
# against 630-700 s), and compiles are most of this suite's time. It computes
# the same numbers to rounding: ``tests/test_runtime.py`` checks the closed
# loop's arithmetic against a fresh process on the default emitters. Set before
# JAX starts its backends (they read XLA_FLAGS once); subprocesses inherit it;
# a user's own ``--xla_cpu_use_fusion_emitters`` wins.
TEST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAG}".strip()

import jax  # noqa: E402  (after XLA_FLAGS)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import heli_jax as hj  # noqa: E402
from experiments.paper.setup import reference as paper_reference  # noqa: E402

# The most expensive files, costliest first (measured wall seconds per file,
# default suite, one worker: compiles, mostly). With --dist loadfile and
# --no-loadscope-reorder xdist deals files out in collection order, so these
# start first and the cheap files fill in behind them; any file not listed
# keeps its place after them. Reorder when a measurement says so
# (``python -m pytest --durations=0``).
EXPENSIVE_FIRST = (
    "test_tuning.py", "test_tuner_race.py", "test_sampled.py", "test_tuning_lm.py",
    "test_monte_carlo.py", "test_readme.py", "test_rig_experiment.py", "test_runtime.py",
    "test_batching.py", "test_rollout.py", "test_numpy_reference.py", "test_paper.py",
    "test_lqr_i.py", "test_gradients.py", "test_adjoint.py", "test_mc_rig.py", "test_trig.py",
    "test_closed_loop.py", "test_power.py", "test_controller.py", "test_fuzz_simulate.py",
    "test_integrators.py", "test_benchmark.py", "test_scenarios.py", "test_fuzz.py",
)


def pytest_configure(config):
    """The persistent compilation cache in pytest's own cache folder.

    ``.pytest_cache/d/heli-jax/<jax version>`` (``rm -rf`` it for a cold run),
    not the user's: the suite's XLA flag (above) is part of every cache key, so
    its programs would only fill the cache of the command lines with entries
    they never read. Set here, before any test compiles, and through
    ``JAX_COMPILATION_CACHE_DIR`` for the subprocesses the tests start (and the
    command lines they run in-process, which keep a folder already chosen).
    ``HELI_JAX_COMPILE_CACHE=0`` or a ``JAX_COMPILATION_CACHE_DIR`` of your own wins.
    """
    from heli_jax.cli import compile_cache
    from heli_jax.cli.runtime import default_platform
    if (getattr(config, "cache", None) is None or os.environ.get("JAX_COMPILATION_CACHE_DIR")
            or not compile_cache.wanted(os.environ)):
        compile_cache.configure()
        return
    path = str(config.cache.mkdir("heli-jax") / compile_cache.folder_name(default_platform()))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    jax.config.update("jax_compilation_cache_dir", path)
    compile_cache.configure()


def pytest_collection_modifyitems(config, items):
    """Run the files of :data:`EXPENSIVE_FIRST` first, in that order (a stable sort:
    the order within a file, and of the unlisted files, is unchanged)."""
    del config
    rank = {name: i for i, name in enumerate(EXPENSIVE_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


# Gains that every entry point must refuse, naming the field: the factory
# (test_params.py) and simulate, given them without the factory (test_loop_inputs.py).
BAD_GAINS = [
    ("T", [0.08, 0.08, 0.0, 0.08]), ("T", [0.08, -0.1, 0.08, 0.08]),
    ("kappa", [2.0, 0.0]), ("kappa", [-2.0, 2.0]),
    ("l", [40.0, -1.0]), ("l", [0.0, 40.0]),
    ("D", [-1.0, 2.0]),
]

# Rounding-level agreement between two computations of the same thing in one dtype.
TOL = {
    np.dtype("float32"): dict(rtol=2e-5, atol=2e-5),
    np.dtype("float64"): dict(rtol=1e-11, atol=1e-11),
}

# The paper's 10 s horizon, saving every 10th step: dense enough to see psi == 0
# and to measure bands, small enough to be cheap.
PAPER_CONFIG = hj.SimConfig(t_final=10.0, save_every=10)


@pytest.fixture(autouse=True)
def _x64_put_back():
    """A command's ``main()`` run in-process may switch float64 on for the whole process
    (``tuning.identify_aero`` does: it is a process of its own from the command line); put
    the setting back, so that no later test in this worker inherits it."""
    before = jax.config.jax_enable_x64
    yield
    if jax.config.jax_enable_x64 != before:
        jax.config.update("jax_enable_x64", before)


@pytest.fixture(params=[False, True], ids=["float32", "float64"])
def x64(request):
    """Run the test once in float32 and once in float64 (yields the float dtype)."""
    with jax.enable_x64(request.param):
        yield np.dtype(jnp.result_type(float))


@contextlib.contextmanager
def _count_compiles():
    """Record XLA backend compilations inside the block.

    ``with _count_compiles() as compiled: ...`` leaves in ``compiled`` the name of
    each function compiled (``len(compiled) == 0`` means everything hit a cache).
    Uses the public ``jax.monitoring`` duration event that JAX records around
    every backend compile, which does not depend on how heli_jax wraps its
    jitted functions.
    """
    compiled: list[str] = []

    def listener(event, duration, **kwargs):
        del duration
        if event == "/jax/core/compile/backend_compile_duration":
            compiled.append(str(kwargs.get("fun_name", "?")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield compiled
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def _as_numpy(traj: hj.Trajectory) -> hj.Trajectory:
    return jax.tree_util.tree_map(np.asarray, traj)


# The disturbance seeds of the closed-loop tests.
N_SEEDS = 4
D_BAR = hj.scenarios.get("tracking").dist_bound  # Section 4's bound [rad/s^2]
PAPER_CASES = ("regulation", "tracking")        # the paper's Case 1 and Case 2


@pytest.fixture(scope="session")
def paper_runs() -> dict[str, hj.Trajectory]:
    """The paper's two scenarios, float32, in one vmapped call (one compile).

    Keys ``regulation``/``tracking`` hold zero-disturbance runs (bound 0, so
    d == 0 exactly); ``regulation_dist``/``tracking_dist`` hold ``N_SEEDS``
    runs under bounded random disturbance |d| <= D_BAR, keys
    ``jax.random.split(key(0), N_SEEDS)``, batch axis first. Paper gains,
    x0 = (2, 2, 3, 3), x_hat0 = 0, PAPER_CONFIG. The regulation set-point is the
    paper experiment's zero-amplitude sinusoid, so both cases share one pytree
    type and hence one vmapped compile (test_paper checks it is the set-point).
    """
    refs = [paper_reference(c) for c in PAPER_CASES]
    seeds = jax.random.split(jax.random.key(0), N_SEEDS)
    seed_keys = jnp.concatenate([seeds[:1], seeds])  # row 0 has bound 0: its key is moot
    bounds = jnp.array([0.0] + [D_BAR] * N_SEEDS)
    ref_b = jax.tree_util.tree_map(lambda *a: jnp.repeat(jnp.stack(a), N_SEEDS + 1, axis=0),
                                   *refs)
    key_b = jnp.concatenate([seed_keys, seed_keys])
    bound_b = jnp.concatenate([bounds, bounds])

    def one(ref, key, bound):
        return hj.simulate(hj.paper_gains(), ref, jnp.array(hj.PAPER_X0),
                           disturbance=hj.disturbances.bounded_random(key, bound),
                           config=PAPER_CONFIG)

    traj = _as_numpy(jax.jit(jax.vmap(one))(ref_b, key_b, bound_b))
    n = N_SEEDS + 1
    rows = {c: i * n for i, c in enumerate(PAPER_CASES)}
    out = {}
    for name, i in rows.items():
        out[name] = jax.tree_util.tree_map(lambda a: a[i], traj)
        out[name + "_dist"] = jax.tree_util.tree_map(lambda a: a[i + 1:i + n], traj)
    return out


@pytest.fixture(scope="session")
def tracking_f32(paper_runs) -> hj.Trajectory:
    """The paper's Case 2 (sin t, cos t), zero disturbance, float32, 10 s, every 10th step."""
    return paper_runs["tracking"]


@pytest.fixture(scope="session")
def tracking_f64() -> hj.Trajectory:
    """Tracking as :func:`tracking_f32`, in float64, through plain :func:`heli_jax.simulate`."""
    with jax.enable_x64(True):
        traj = hj.simulate(hj.paper_gains(), hj.scenarios.reference("tracking"),
                           jnp.array(hj.PAPER_X0), config=PAPER_CONFIG)
        return _as_numpy(traj)


@pytest.fixture
def count_compiles():
    """The :func:`_count_compiles` context manager (a fixture, so no test imports conftest)."""
    return _count_compiles


@pytest.fixture
def tol():
    """``tol(dtype)`` -> rounding-level ``dict(rtol=..., atol=...)`` for that dtype."""
    return lambda dtype: TOL[np.dtype(dtype)]
