"""The published Quanser Aero logs: where they come from, and where a checkout finds them.

The logs of a real Quanser Aero (2-DOF dual-rotor rig) were published with a
master's thesis (NTNU, 2025) in the GitHub repository :data:`REPOSITORY` at
commit :data:`COMMIT`, under :data:`FOLDERS`. The repository states no
licence, so the project never ships them: a user copies them into a folder
laid out as :data:`RUNS` and names it with the environment variable
:data:`ENV`, or keeps them at ``../shared/data/quanser_aero`` beside the
checkout. :func:`find` returns that folder, :func:`where_to_get` the sentence
a skipped test or a script prints when it is absent.
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["REPOSITORY", "COMMIT", "FOLDERS", "RUNS", "ENV", "MAPPINGS", "find",
           "where_to_get"]

REPOSITORY = "finnferdinand/orbital-stabilization-quanser-aero"
COMMIT = "3fd8f4c1ae292e0bdf3c5c1a28f4c6d2545a8c7c"
FOLDERS = ("Chapter 4 - Control of Dual-Rotor Plant/Model Verification/data",
           "Chapter 4 - Control of Dual-Rotor Plant/Experimental Results/data/"
           "Experiment 1 - Nominal/{PD,PID} Controller")
ENV = "HELI_JAX_AERO_DATA"
# Each run's folder and its files (unchanged copies of the repository's).
RUNS = {
    "open_loop": ("test_input.mat", "measured_pitch.mat", "measured_yaw.mat",
                  "motor_speeds.mat", "full_model.mat"),
    "nominal_pd": ("measurements.mat", "real_control.mat", "reference.mat"),
    "nominal_pid": ("measurements.mat", "real_control.mat", "reference.mat"),
}
_ROOT = Path(__file__).resolve().parents[2]
# The mapping file (mappings/ of the checkout) of each run's layout.
MAPPINGS = {
    "open_loop": _ROOT / "mappings" / "quanser_aero_open_loop.toml",
    "nominal_pd": _ROOT / "mappings" / "quanser_aero_closed_loop.toml",
    "nominal_pid": _ROOT / "mappings" / "quanser_aero_closed_loop.toml",
}


def find() -> Path | None:
    """The folder of the logs, or ``None`` if absent.

    ``$HELI_JAX_AERO_DATA`` when set (and only it), else ``shared/data/quanser_aero``
    in the checkout, beside it (``../shared``), or beside its worktrees' folder.
    """
    env = os.environ.get(ENV)
    if env:
        candidates = [Path(env)]
    else:
        candidates = [base / "shared" / "data" / "quanser_aero"
                      for base in (_ROOT, _ROOT.parent, _ROOT.parent.parent)]
    for c in candidates:
        if c.is_dir() and any((c / run).is_dir() for run in RUNS):
            return c
    return None


def where_to_get() -> str:
    """One sentence: where the logs come from and where to put them."""
    return (f"the Quanser Aero logs are not here: they come from the GitHub repository "
            f"{REPOSITORY} (commit {COMMIT[:12]}), folders '{FOLDERS[0]}' -> open_loop/ and "
            f"'{FOLDERS[1]}' -> nominal_pd/, nominal_pid/; put them in "
            f"../shared/data/quanser_aero or name the folder in ${ENV}")
