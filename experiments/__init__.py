"""The studies behind the reports: paper, rig, Monte Carlo, identification, tuner races."""
from tuning import startup as _startup

if _startup.started_by_python_m():   # python -m experiments.<tool>: see tuning/startup.py
    _startup.quiet_interrupts()
