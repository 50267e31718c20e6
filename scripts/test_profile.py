"""Where the test suite's time goes: a pytest plugin that records each test's CPU and JAX compile seconds.

    PYTHONPATH=scripts TEST_PROFILE_OUT=/tmp/prof python -m pytest -p test_profile
    python scripts/test_profile.py /tmp/prof          # the summary, by test and by file

Each process (each xdist worker) writes ``<TEST_PROFILE_OUT>.<worker>.json``:
per test id, ``wall`` (seconds), ``cpu`` (user + system seconds of the test
process, all its threads), ``child`` (of the subprocesses it waited for),
``trace``, ``lower`` and ``compile`` (seconds tracing to jaxprs, lowering them
to MLIR and inside XLA backend compiles, from JAX's
``/jax/core/compile/*_duration`` events), ``compiles`` (their number) and,
with a persistent compilation cache
(``JAX_COMPILATION_CACHE_DIR``), ``cache_hits`` and ``compile_saved`` (JAX's
``/jax/compilation_cache/compile_time_saved_sec``), and ``programs``: the
name and seconds of each backend compile of 1 s or more. CPU seconds, unlike wall
seconds, hardly depend on what else runs on the machine, so two profiles of
the suite compare even on a loaded machine. Setup and teardown count towards
the test that ran them (a module fixture: its first test).
"""
from __future__ import annotations

import collections
import json
import os
import resource
import sys
import time

_current = {"id": None}
_acc: dict = collections.defaultdict(lambda: collections.defaultdict(float))
_programs: dict = collections.defaultdict(list)   # test id -> [(function name, seconds)]
BIG = 1.0                                          # seconds: a compile worth naming


def _cpu() -> tuple[float, float]:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


def _listener(event: str, duration: float, **kwargs) -> None:
    row = _acc[_current["id"]] if _current["id"] is not None else None
    if row is None:
        return
    if event == "/jax/core/compile/jaxpr_trace_duration":
        row["trace"] += duration
    elif event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
        row["lower"] += duration
    elif event == "/jax/core/compile/backend_compile_duration":
        row["compile"] += duration
        row["compiles"] += 1
        if duration >= BIG:
            _programs[_current["id"]].append((str(kwargs.get("fun_name", "?")), duration))
    elif event == "/jax/compilation_cache/compile_time_saved_sec":
        row["compile_saved"] += duration
        row["cache_hits"] += 1


def pytest_configure(config) -> None:
    del config
    import jax.monitoring
    jax.monitoring.register_event_duration_secs_listener(_listener)


def pytest_runtest_protocol(item, nextitem):
    del nextitem
    _current["id"] = item.nodeid
    _current["t0"], _current["w0"] = _cpu(), time.perf_counter()


def pytest_runtest_logfinish(nodeid, location) -> None:
    del location
    if _current["id"] != nodeid:   # xdist's controller: the workers relay their tests' hooks
        return
    (own0, kids0), (own, kids) = _current["t0"], _cpu()
    _acc[nodeid]["cpu"] += own - own0
    _acc[nodeid]["child"] += kids - kids0
    _acc[nodeid]["wall"] += time.perf_counter() - _current["w0"]


def pytest_sessionfinish(session) -> None:
    del session
    out = os.environ.get("TEST_PROFILE_OUT", "test_profile")
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(f"{out}.{worker}.json", "w", encoding="utf-8") as f:
        json.dump({k: dict(v, programs=_programs.get(k, [])) for k, v in _acc.items()}, f,
                  indent=1)


def summary(prefix: str, top: int = 25) -> str:
    """The profile's totals, its costliest tests and files, as text."""
    import glob
    rows: dict = {}
    for path in sorted(glob.glob(f"{glob.escape(prefix)}.*.json")):
        with open(path, encoding="utf-8") as f:
            rows.update(json.load(f))
    if not rows:
        raise SystemExit(f"no profile files {prefix}.*.json")
    total = lambda r: r.get("cpu", 0.0) + r.get("child", 0.0)   # noqa: E731
    keys = ("wall", "cpu", "child", "trace", "lower", "compile", "compiles", "cache_hits",
            "compile_saved")
    sums = {k: sum(r.get(k, 0.0) for r in rows.values()) for k in keys}
    lines = [f"{len(rows)} tests: " + ", ".join(f"{k} {sums[k]:.0f}" for k in keys)]
    files: dict = collections.defaultdict(lambda: collections.defaultdict(float))
    for test, r in rows.items():
        for k in keys:
            files[test.split("::")[0]][k] += r.get(k, 0.0)
    for title, table in (("tests", rows), ("files", files)):
        lines.append(f"\ncostliest {title} [CPU-s: own + subprocesses; compile s; compiles]")
        for name, r in sorted(table.items(), key=lambda kv: -total(kv[1]))[:top]:
            lines.append(f"{total(r):7.1f} {r.get('compile', 0.0):7.1f} "
                         f"{int(r.get('compiles', 0)):5d}  {name}")
    by_name: dict = collections.defaultdict(list)
    for r in rows.values():
        for name, seconds in r.get("programs", []):
            by_name[name].append(seconds)
    n_big = sum(len(v) for v in by_name.values())
    lines.append(f"\n{n_big} compiles of {BIG:g} s or more, "
                 f"{sum(map(sum, by_name.values())):.0f} s, by function [s; compiles]")
    for name, v in sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:top]:
        lines.append(f"{sum(v):7.1f} {len(v):5d}  {name}")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python scripts/test_profile.py PREFIX")
    print(summary(sys.argv[1]))
