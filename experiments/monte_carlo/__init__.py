"""Monte Carlo robustness studies: ``python -m experiments.monte_carlo``."""
