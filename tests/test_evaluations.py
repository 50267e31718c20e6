"""``tuning.evaluations.Evaluations``: each (gains, set, law) evaluated once, queued work
in one background thread, its errors raised where the result is asked for."""
import threading

import numpy as np
import pytest

import heli_jax as hj
from tuning.evaluations import Evaluations


class Recorder:
    """A stand-in for the compiled evaluation: records each call and its thread."""

    def __init__(self, fail=None):
        self.calls, self.fail = [], fail

    def __call__(self, gains, batch, controller=None):
        self.calls.append((float(np.asarray(gains.T)[0]), batch, threading.current_thread().name))
        if self.fail is not None:
            raise self.fail
        return {"T0": float(np.asarray(gains.T)[0]), "batch": batch}


def test_the_same_gains_set_and_law_are_evaluated_once():
    rec = Recorder()
    ev = Evaluations(rec)
    g, held, test = hj.paper_gains(), object(), object()
    a = ev(g, held)
    assert ev(hj.paper_gains(), held) is a                    # equal values: a hit
    assert ev(g, test) is not a and ev(g, held, "law") is not a   # another set, another law
    other = g._replace(T=np.nextafter(np.asarray(g.T), 1.0))  # one ulp: another evaluation
    assert ev(other, held)["T0"] == float(np.asarray(other.T)[0])
    assert len(rec.calls) == 4


def test_prefetched_work_runs_once_in_the_background_in_order():
    rec = Recorder()
    ev = Evaluations(rec)
    g, held, test = hj.paper_gains(), object(), object()
    ev.prefetch(g, held)
    ev.prefetch(g, test)
    ev.prefetch(g, held)                                      # already queued: not again
    assert ev(g, test)["batch"] is test and ev(g, held)["batch"] is held
    assert [c[1] for c in rec.calls] == [held, test]
    assert {c[2] for c in rec.calls} == {"heli-jax-evaluate"}
    assert ev(g, held)["batch"] is held and len(rec.calls) == 2


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_an_error_in_the_background_is_raised_by_the_call_that_asks(error):
    ev = Evaluations(Recorder(fail=error))
    ev.prefetch(hj.paper_gains(), "held")
    with pytest.raises(type(error)):
        ev(hj.paper_gains(), "held")


def test_only_the_last_results_are_kept():
    rec = Recorder()
    ev = Evaluations(rec, keep=2)
    g = hj.paper_gains()
    sets = [object() for _ in range(3)]
    for s in sets:
        ev(g, s)
    ev(g, sets[2])
    ev(g, sets[0])                                            # dropped: evaluated again
    assert [c[1] for c in rec.calls] == sets + [sets[0]]
