"""``python -m experiments.race``: :func:`experiments.race.study.main`."""
from heli_jax.cli.interrupt import run_main

from .study import main

run_main(main, "experiments.race")
