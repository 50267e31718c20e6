"""Evaluation: metrics of trajectories, the tuning cost and the scenarios every tool runs."""
