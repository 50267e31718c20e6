"""``heli_jax.runtime.single_threaded_cpu``: when it sets NPROC, and when it leaves it alone.

Each case runs in a fresh interpreter, since the setting only matters before
JAX starts its backends.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

SNIPPET = """
import os, jax
from heli_jax.runtime import single_threaded_cpu
{before}
print(single_threaded_cpu(), os.environ.get("NPROC"))
"""


@pytest.mark.parametrize("env_nproc, before, expected", [
    (None, "", "True 1"),                          # unset, backends not started: set to 1
    ("2", "", "False 2"),                          # the user's choice wins
    (None, "jax.numpy.ones(1).block_until_ready()", "False None"),  # too late: no-op
])
def test_single_threaded_cpu(env_nproc, before, expected):
    env = {k: v for k, v in os.environ.items() if k != "NPROC"}
    if env_nproc is not None:
        env["NPROC"] = env_nproc
    out = subprocess.run([sys.executable, "-c", SNIPPET.format(before=before)], env=env,
                         capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == expected
