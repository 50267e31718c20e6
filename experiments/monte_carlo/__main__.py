"""``python -m experiments.monte_carlo``: :func:`experiments.monte_carlo.study.main`."""
from heli_jax.cli.interrupt import run_main

from .study import main

run_main(main, "experiments.monte_carlo")
