"""The real-rig studies: ``python -m experiments.rig``, ``python -m experiments.rig.energy``,
``python -m experiments.rig.pareto`` (the chattering front) and ``python -m
experiments.rig.offmodel`` (plants with a rotor lag and Coulomb friction)."""
