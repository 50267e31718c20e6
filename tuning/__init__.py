"""Gain tuning: the tuner's command-line tools and their problem setup."""
from . import startup as _startup

if _startup.started_by_python_m():   # python -m tuning.<tool>: see tuning/startup.py
    _startup.quiet_interrupts()
