"""The tuning run's evaluations: each (gains, sample set, law) simulated once.

A run evaluates the same gains on the same samples several times: the start
gains on the held-out set give its normalisation, its default chattering
budget and the "paper" column of the report, and the same three on the test
set; the report's tuned gains were last evaluated by the loop.
:class:`Evaluations` wraps the compiled evaluation
(:func:`tuning.problem.make_evaluate`) and keeps its last few results, keyed by
the gains' exact values (their bytes), the sample set and the law: a hit is the
same program on the same inputs, so the same numbers, bit for bit.

:meth:`Evaluations.prefetch` queues evaluations for one background thread.
The run queues the start gains' held-out and test evaluations (and the lab
controller's) before it compiles its training step: XLA compiles the step and
the evaluation on two cores at once, the evaluations then run beside the
optimiser's steps, and each result waits for the first call that asks for it.
An exception in the thread (Ctrl-C included) is raised by that call, in the
caller's thread.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import jax
import numpy as np

__all__ = ["Evaluations"]


class Evaluations:
    """``evaluations(gains, batch, controller=None)``: ``evaluate``'s result, computed once.

    Args:
      evaluate: the jitted ``evaluate(gains, batch, controller=None)``.
      keep: how many results to keep (the oldest is dropped first).
    """

    def __init__(self, evaluate: Any, keep: int = 6):
        self._evaluate, self._keep = evaluate, keep
        self._done: OrderedDict = OrderedDict()
        self._pending: dict = {}             # key -> job, queued or running
        self._queue: list = []
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None

    @staticmethod
    def _key(gains: Any, batch: Any, controller: Any) -> tuple:
        # The batch and law by identity (the entry holds them, so an id is never reused
        # while it is cached), the gains by value: their dtype, shape and bytes.
        leaves = [np.asarray(g) for g in jax.tree_util.tree_leaves(gains)]
        return (id(batch), id(controller),
                tuple((g.dtype.str, g.shape, g.tobytes()) for g in leaves))

    def prefetch(self, gains: Any, batch: Any, controller: Any = None) -> None:
        """Queue ``evaluate(gains, batch, controller)`` for the background thread.

        One thread runs the queue in order, so a program is compiled once, by the first
        job that needs it, and the jobs after it reuse it."""
        key = self._key(gains, batch, controller)
        if key in self._done or key in self._pending:
            return
        job = {"args": (gains, batch, controller), "done": threading.Event()}
        self._pending[key] = job
        with self._lock:
            self._queue.append(job)
            if self._worker is None or not self._worker.is_alive():
                self._worker = threading.Thread(target=self._work, name="heli-jax-evaluate",
                                                daemon=True)
                self._worker.start()

    def _work(self) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    self._worker = None
                    return
                job = self._queue.pop(0)
            try:
                job["value"] = self._evaluate(*job["args"])
            except BaseException as e:          # re-raised where the result is asked for
                job["error"] = e
            job["done"].set()

    def __call__(self, gains: Any, batch: Any, controller: Any = None) -> Any:
        key = self._key(gains, batch, controller)
        if key in self._pending:
            job = self._pending.pop(key)
            job["done"].wait()
            if "error" in job:
                raise job["error"]
            value = job["value"]
        elif key in self._done:
            self._done.move_to_end(key)
            return self._done[key][0]
        else:
            value = self._evaluate(gains, batch, controller)
        self._done[key] = (value, batch, controller)
        while len(self._done) > self._keep:
            self._done.popitem(last=False)
        return value
