"""``heli_jax.cli.runtime``: what ``configure_cpu`` sets, on which platform, and when it leaves things alone.

The subprocess cases run in a fresh interpreter, since the settings only matter
before JAX starts its backends.
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys

import numpy as np
import pytest

from heli_jax.cli import runtime


@pytest.mark.parametrize("avx512", [True, False])
def test_cpu_env_sets_only_what_the_user_left_open(monkeypatch, avx512):
    monkeypatch.setattr(runtime, "_has_avx512", lambda: avx512)
    flag = {"XLA_FLAGS": runtime.VECTOR_FLAG} if avx512 else {}
    assert runtime.cpu_env({}) == {"NPROC": "1", **flag}
    # other flags are kept, the vector width is appended
    got = runtime.cpu_env({"NPROC": "2", "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"})
    assert got == ({"XLA_FLAGS": f"--xla_cpu_enable_fast_math=false {runtime.VECTOR_FLAG}"}
                   if avx512 else {})
    # the user's own vector width and thread count win
    assert runtime.cpu_env({"NPROC": "4",
                            "XLA_FLAGS": "--xla_cpu_prefer_vector_width=256"}) == {}


def test_has_avx512_reads_cpuinfo():
    try:
        with open("/proc/cpuinfo") as f:
            expected = " avx512f" in f.read()
    except OSError:
        expected = False
    assert runtime._has_avx512() == expected


@pytest.mark.parametrize("platforms, accelerator, expected", [
    ("cpu", True, True),          # asked for: the CPU, even with a GPU plugin installed
    ("cuda", False, False),
    ("cuda,cpu", False, False),   # the first listed is the default backend
    (" cpu , cuda", True, True),
    ("", False, True),            # nothing asked: the CPU unless an accelerator is installed
    ("", True, False),
])
def test_cpu_is_platform(monkeypatch, platforms, accelerator, expected):
    monkeypatch.setattr(runtime, "_accelerator_installed", lambda: accelerator)
    env = {"JAX_PLATFORMS": platforms} if platforms else {}
    assert runtime.cpu_is_platform(env) is expected


def test_accelerator_installed_finds_plugins(monkeypatch):
    """A running accelerator backend implies one found; a ``jax_plugins`` entry point is one."""
    import jax
    if any(d.platform != "cpu" for d in jax.devices()):
        assert runtime._accelerator_installed()
    monkeypatch.setattr(runtime.metadata, "entry_points",
                        lambda group: ["cuda-plugin"] if group == "jax_plugins" else [])
    assert runtime._accelerator_installed()


def test_no_private_jax_module():
    import inspect
    assert "jax._src" not in inspect.getsource(runtime)


SNIPPET = """
import os, jax
from heli_jax.cli.runtime import configure_cpu
{before}
changes = configure_cpu()
# the environment holds what configure_cpu says it set
same = all(os.environ[k] == v for k, v in changes.items())
print(sorted(changes), os.environ.get("NPROC"), same)
"""


@pytest.mark.parametrize("env_nproc, platforms, before", [
    (None, None, ""),                                    # unset, backends not started: set
    ("2", None, ""),                                     # the user's NPROC wins
    (None, None, "jax.numpy.ones(1).block_until_ready()"),  # too late: no-op
    (None, "cpu", ""),                                   # the CPU asked for: set
    (None, "cuda", ""),                                  # another platform: no-op
    (None, None, "jax.config.update('jax_platforms', 'tpu')"),  # the same, through jax.config
])
def test_configure_cpu(env_nproc, platforms, before):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NPROC", "XLA_FLAGS", "JAX_PLATFORMS")}
    if env_nproc is not None:
        env["NPROC"] = env_nproc
    if platforms is not None:
        env["JAX_PLATFORMS"] = platforms
    out = subprocess.run([sys.executable, "-c", SNIPPET.format(before=before)], env=env,
                         capture_output=True, text=True, check=True, timeout=120)
    keys, nproc, consistent = out.stdout.strip().splitlines()[-1].rsplit(" ", 2)
    assert consistent == "True"
    vec = ["XLA_FLAGS"] if runtime._has_avx512() else []
    if before or platforms == "cuda":             # started, or not the CPU: nothing changes
        assert keys == "[]" and nproc == "None"
    elif env_nproc is None:
        assert ast.literal_eval(keys) == sorted(["NPROC"] + vec) and nproc == "1"
    else:
        assert ast.literal_eval(keys) == vec and nproc == env_nproc


EMITTER_SNIPPET = """
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import heli_jax as hj
from heli_jax.laws.controller import control
from heli_jax.laws.observer import observer_rhs
from heli_jax.model.plant import plant_vf
g, p, c = hj.paper_gains(), hj.PlantParams(), hj.SimConfig()
@jax.jit
def loop(key):
    k = jax.random.split(key, 3)
    x = 3.0 * jax.random.normal(k[0], (4, 256))
    x_hat = x + 0.3 * jax.random.normal(k[1], (4, 256))
    d = 2.0 * jax.random.uniform(k[2], (2, 256), minval=-1.0)
    y = jnp.stack([x[0], x[2]])
    V, psi = control(y, x_hat, hj.scenarios.reference("tracking")(0.3), g, p, c)
    return V, psi, plant_vf(x, V, d, p), observer_rhs(x_hat, y, V, g, p, c)
print(repr(np.concatenate([np.ravel(v) for v in loop(jax.random.key(0))]).tolist()))
"""


def test_the_suites_fusion_emitter_computes_what_the_default_one_does():
    """The suite compiles with XLA:CPU's older fusion emitter (``tests/conftest.py``, for
    compile time). The closed loop's arithmetic (the TSC, eq. 1 and the NSO at 256
    random states, the transcendental functions included) agrees with a fresh
    process on the default emitters to float64 rounding (in float32, extreme states
    differ by up to 1.4e-5 relative, within the suite's float32 tolerance)."""
    def run(flags):
        env = dict(os.environ, XLA_FLAGS=flags)
        out = subprocess.run([sys.executable, "-c", EMITTER_SNIPPET], env=env,
                             capture_output=True, text=True, check=True, timeout=300)
        return np.array(ast.literal_eval(out.stdout.strip().splitlines()[-1]))

    from conftest import TEST_XLA_FLAG
    assert TEST_XLA_FLAG in os.environ["XLA_FLAGS"]
    default = os.environ["XLA_FLAGS"].replace(TEST_XLA_FLAG, "").strip()
    suite, reference = run(os.environ["XLA_FLAGS"]), run(default)
    assert suite.shape == reference.shape == (256 * 14,) and np.all(np.isfinite(suite))
    np.testing.assert_allclose(suite, reference, rtol=1e-11, atol=1e-11)   # rounding
