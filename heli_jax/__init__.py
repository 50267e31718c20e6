"""heli-jax: a differentiable simulator and gain tuner for the 2-DOF helicopter.

Implements the Terminal Synergetic Controller with a Nonlinear State Observer of
H. D. Long, "Synthesis of Terminal Synergetic Controller Based on Nonlinear
State Observer for 2-DOF Helicopter System" (equation numbers refer to it).

    import jax, heli_jax as hj
    traj = hj.simulate(hj.paper_gains(), hj.references.sinusoid(), x0=[2., 2., 3., 3.])
"""
from .cli import io
from .evaluation import cost, metrics, scenarios
from .evaluation.scenarios import PAPER_X0
from .laws import baselines, lqr_i
from .laws.controller import (control, linear_law, sat, settling_time_bound,
                              synergetic_control, terminal_law)
from .laws.observer import observer_rhs
from .model import trig
from .model.params import Gains, PlantParams, make_gains, paper_gains
from .sim.config import SimConfig
from .model.plant import plant_vf
from .model.rig import RIGS, Rig, get_rig, load_rig, save_rig
from .sim import disturbances, integrators, references, sensors
from .sim.rollout import Metrics, Trajectory, rollout, simulate, simulate_batch
from .studies import monte_carlo

__all__ = [
    "Gains", "PlantParams", "SimConfig", "make_gains", "paper_gains", "PAPER_X0",
    "plant_vf", "control", "synergetic_control", "terminal_law", "linear_law", "sat",
    "settling_time_bound", "observer_rhs",
    "simulate", "simulate_batch", "rollout", "Trajectory", "Metrics",
    "references", "disturbances", "integrators", "baselines", "lqr_i", "metrics", "cost",
    "monte_carlo", "scenarios", "sensors", "io", "trig",
    "Rig", "RIGS", "get_rig", "load_rig", "save_rig",
]
__version__ = "0.1.0"
