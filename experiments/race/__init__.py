"""The tuners against each other: ``python -m experiments.race`` and ``python -m experiments.race.dimension``."""
