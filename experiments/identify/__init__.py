"""Identify a rig from its logs, tune on it, validate on the true rig: ``python -m experiments.identify``."""
