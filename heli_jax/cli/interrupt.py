"""How every command-line tool runs: outputs all or nothing, Ctrl-C at any moment.

    if __name__ == "__main__":
        from heli_jax.cli.interrupt import run_main
        run_main(main, "tuning.optimize")

:func:`run_main` runs a tool's ``main`` inside :func:`heli_jax.cli.io.output_session`
(the outputs are staged and locked, and moved into place only if ``main``
returns 0) and ends the process itself:

* **Ctrl-C** (``KeyboardInterrupt`` anywhere: importing, compiling, fitting,
  plotting, writing) is one line on stderr and exit status 130. A second
  Ctrl-C while a tool saves its resume state ends the process at once. A
  Ctrl-C that lands in a garbage-collector callback (JAX has one), where
  Python would drop the exception, is delivered again once it has returned.
* **An output error** (:class:`heli_jax.cli.io.OutputError`, an input the outputs
  would overwrite, say) raised however deep is one line and exit status 2.
* After Ctrl-C the process ends with ``os._exit`` after flushing stdout and stderr. An
  interrupt can land while XLA's compiler threads still hold work of the
  cancelled call; the interpreter's teardown then races them and dies of a
  segmentation fault. ``os._exit`` skips that teardown: what the process had to
  write is written (each file atomically) by then.

Before ``main`` starts (the tool's first imports, JAX's among them),
:mod:`tuning.startup` makes Ctrl-C one line and exit 130.
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from typing import Any, Callable, NoReturn

from . import io as hio

__all__ = ["run_main", "EXIT_INTERRUPTED"]

EXIT_INTERRUPTED = 130   # 128 + SIGINT, as a shell reports a process ended by Ctrl-C


def _exit(code: int) -> NoReturn:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe: nothing more can be said
            pass
    os._exit(code)


def _interrupted_line(prog: str) -> None:
    try:
        sys.stderr.write(f"{prog}: interrupted (exit {EXIT_INTERRUPTED}); the output folder "
                         f"keeps its previous results\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _in_dropping_frame(frame: Any) -> bool:
    """Whether ``frame`` runs under a garbage-collector callback or a ``__del__``.

    Python prints and drops an exception raised there ("Exception ignored in
    ..."), so a ``KeyboardInterrupt`` raised there would be lost (JAX registers
    a gc callback that runs at any allocation).
    """
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    for _ in range(64):
        if frame is None:
            return False
        if frame.f_code in codes or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


class _Interrupts:
    """The SIGINT handler of a running tool: the first Ctrl-C raises ``KeyboardInterrupt``
    in the main code, a second one while it is handled ends the process."""

    def __init__(self, prog: str):
        self.prog = prog
        self.raised = False
        self.main_thread = threading.main_thread().ident

    def __call__(self, signum: int, frame: Any) -> None:
        if self.raised:
            _interrupted_line(self.prog)
            _exit(EXIT_INTERRUPTED)
        if _in_dropping_frame(frame):   # deliver it again once that code has returned
            threading.Timer(0.01, signal.pthread_kill, (self.main_thread, signal.SIGINT)).start()
            return
        self.raised = True
        raise KeyboardInterrupt


def run_main(main: Callable[[], int], prog: str, complete: tuple[int, ...] = (0,)) -> NoReturn:
    """Run a tool's ``main()`` and end the process with its exit status.

    A status in ``complete`` (0, and those a tool documents as a complete set of
    outputs with a verdict, such as tuning.identify's 3) moves the staged
    outputs into place; any other status, an exception or
    Ctrl-C leaves the output folder as it was (the tool's resume state aside).
    Ctrl-C raised to here: one line on stderr, exit 130 (a ``main`` that
    handles Ctrl-C itself returns 130 and writes its own one line on stderr,
    saying what it kept);
    :class:`heli_jax.cli.io.OutputError`:
    one line, exit 2; any other exception propagates as Python reports it (a bug).
    """
    interrupts = _Interrupts(prog)
    signal.signal(signal.SIGINT, interrupts)
    try:
        with hio.output_session(prog) as session:
            code = main()
            code = 0 if code is None else int(code)
            if interrupts.raised and code in complete:   # a Ctrl-C the tool swallowed
                code = EXIT_INTERRUPTED
            if session is not None:
                session.commit = code in complete
    except KeyboardInterrupt:
        _interrupted_line(prog)
        code = EXIT_INTERRUPTED
    except hio.OutputError as e:
        sys.stderr.write(f"{prog}: error: {hio.one_line(e)}\n")
        code = 2
    except SystemExit as e:   # argparse: --help (0) and a bad flag (2, its line said)
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if not isinstance(e.code, (int, type(None))):
            sys.stderr.write(f"{e.code}\n")
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the exit itself is not interrupted
    if code == EXIT_INTERRUPTED:
        _exit(code)
    sys.stdout.flush()
    sys.exit(code)
