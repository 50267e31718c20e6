"""Ctrl-C while a tool's first modules import: one line and exit status 130.

``python -m tuning.<tool>`` and ``python -m experiments.<tool>`` import their
package first; its ``__init__`` calls :func:`quiet_interrupts` then (and only
then: ``sys.argv[0]`` is ``"-m"`` while ``python -m`` locates the module), so
that a Ctrl-C during the seconds JAX takes to import ends the process with
the one line of :mod:`heli_jax.cli.interrupt`, which takes over in the tool's
``__main__`` block. This module imports only the standard library: it runs
before JAX is imported, and importing it changes nothing.
"""
from __future__ import annotations

import os
import signal
import sys

EXIT_INTERRUPTED = 130


def quiet_interrupts() -> None:
    """Until :func:`heli_jax.cli.interrupt.run_main` takes over, Ctrl-C ends the process at once.

    Nothing is written before a tool's ``main`` starts, so there is nothing to
    save or clean up.
    """
    prog = (sys.orig_argv[2] if len(sys.orig_argv) > 2 and
            sys.orig_argv[1] == "-m" else "tool")

    def handler(signum, frame):
        try:
            sys.stderr.write(f"{prog}: interrupted (exit {EXIT_INTERRUPTED}) before it "
                             f"started; nothing was written\n")
            sys.stderr.flush()
        finally:
            os._exit(EXIT_INTERRUPTED)
    signal.signal(signal.SIGINT, handler)


def started_by_python_m() -> bool:
    """Whether ``python -m`` is importing the package of the module it will run."""
    return sys.argv[:1] == ["-m"]
