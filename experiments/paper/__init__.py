"""The paper's figures and claims: ``python -m experiments.paper``."""
