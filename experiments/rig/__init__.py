"""The real-rig studies: ``python -m experiments.rig`` and ``python -m experiments.rig.energy``."""
