"""heli-jax: a differentiable simulator and gain tuner for the 2-DOF helicopter.

Implements the Terminal Synergetic Controller with a Nonlinear State Observer of
H. D. Long, "Synthesis of Terminal Synergetic Controller Based on Nonlinear
State Observer for 2-DOF Helicopter System" (equation numbers refer to it).

    import jax, heli_jax as hj
    traj = hj.simulate(hj.paper_gains(), hj.references.sinusoid(), x0=[2., 2., 3., 3.])

The names below are imported on first use (PEP 562): ``import heli_jax.cli.io``
then needs neither JAX nor the simulator, so a tool's ``--help`` and its flag
checks run before JAX is imported (:mod:`heli_jax.cli.runtime` configures JAX
first), and ``hj.simulate`` is the same function as ever once it is touched.
"""
import importlib

# module (relative to this package) -> the public names it provides
_EXPORTS = {
    ".cli": ("io",),
    ".evaluation": ("cost", "metrics", "scenarios"),
    ".evaluation.scenarios": ("PAPER_X0",),
    ".laws": ("baselines", "lqr_i", "lag"),
    ".laws.controller": ("control", "linear_law", "sat", "settling_time_bound",
                         "synergetic_control", "terminal_law"),
    ".laws.observer": ("observer_rhs", "NSO"),
    ".model": ("trig",),
    ".model.params": ("Gains", "PlantParams", "make_gains", "paper_gains"),
    ".model.plant": ("plant_vf",),
    ".model.protocol": ("Plant", "Model"),
    ".model.rig": ("RIGS", "Rig", "get_rig", "load_rig", "save_rig"),
    ".sim": ("disturbances", "integrators", "references", "sensors"),
    ".sim.config": ("SimConfig",),
    ".sim.batch": ("rollout_batch", "simulate_batch"),
    ".sim.rollout": ("Metrics", "Trajectory", "rollout", "simulate"),
    ".studies": ("monte_carlo",),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = [
    "Gains", "PlantParams", "SimConfig", "make_gains", "paper_gains", "PAPER_X0",
    "plant_vf", "control", "synergetic_control", "terminal_law", "linear_law", "sat",
    "settling_time_bound", "observer_rhs", "NSO", "Plant", "Model",
    "simulate", "simulate_batch", "rollout", "rollout_batch", "Trajectory", "Metrics",
    "references", "disturbances", "integrators", "baselines", "lqr_i", "lag", "metrics", "cost",
    "monte_carlo", "scenarios", "sensors", "io", "trig",
    "Rig", "RIGS", "get_rig", "load_rig", "save_rig",
]
__version__ = "0.1.0"


def __getattr__(name: str):
    """A public name on first use, or a subpackage (``hj.model``, ``hj.sim``, ...)."""
    if name in _WHERE:
        module = importlib.import_module(_WHERE[name], __name__)
        value = getattr(module, name, None)
        if value is None:                    # a submodule of a subpackage (``.sim`` -> ``sensors``)
            value = importlib.import_module(f"{_WHERE[name]}.{name}", __name__)
    elif name in ("cli", "evaluation", "identify", "laws", "model", "sim", "studies"):
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list:
    return sorted(set(globals()) | set(__all__))
