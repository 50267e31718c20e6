"""``python -m experiments.rig``: :func:`experiments.rig.study.cli`."""
from heli_jax.cli.interrupt import run_main

from .study import cli

run_main(cli, "experiments.rig")
