"""The command line: ``python -m experiments.benchmark`` (driver) and its ``--worker`` mode."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from heli_jax.cli import io as hio

from .driver import SECTIONS, check_sections, run_benchmark
from .report import markdown, write_results


def _parser() -> argparse.ArgumentParser:
    # Without the persistent compilation cache: the benchmark times compiles.
    parser = hio.ArgumentParser(
        compile_flags=False, prog="python -m experiments.benchmark",
        description="Benchmark the heli_jax closed loop against NumPy and SciPy; "
                    "gradient cost, reverse-mode memory, compile times, an op profile. "
                    "Writes JSON and prints markdown tables.")
    parser.add_argument("--quick", action="store_true",
                        help="reduced sizes (short horizons, small batches, float32 only) "
                             "for a smoke test; its time is mostly compiles (minutes on "
                             "a loaded 2-core CPU)")
    parser.add_argument("--out", default="results/benchmark.json",
                        help="the JSON file to write (its folder is created; "
                             "default: %(default)s)")
    parser.add_argument("--host-devices", type=int, default=2,
                        help="host devices for the sharded CPU run (1 disables it; "
                             "default: %(default)s)")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help="comma-separated measurements to run, at least one of "
                             f"{', '.join(SECTIONS)} (default: all)")
    parser.add_argument("--worker", default=None, metavar="TASK_JSON",
                        help="internal: run one JAX task (a JSON object with a 'kind') in "
                             "this process and write its result to --out; used by the "
                             "driver's subprocesses")
    return parser


def _check_out_file(path: str) -> None:
    """``path`` is a file path whose folder exists (or is created) and is writable."""
    if not str(path).strip():
        raise hio.OutputError("--out must be a file path, got an empty string")
    p = Path(path)
    if p.is_dir():
        raise hio.OutputError(f"--out {str(p)!r} is a directory, not a file path")
    hio.prepare_output_dir(p.parent if str(p.parent) else ".", flag="--out folder")


def _error(message: str) -> int:
    print(f"error: {hio.one_line(message)}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (or one worker task); returns the exit code (2 on bad input)."""
    args = _parser().parse_args(argv)
    if args.host_devices < 1:
        return _error("--host-devices must be >= 1")
    try:
        _check_out_file(args.out)
    except hio.OutputError as e:
        return _error(str(e))
    if args.worker is not None:
        from .workers import run_worker, task_error
        try:
            task = json.loads(args.worker)
        except json.JSONDecodeError as e:
            return _error(f"--worker is not valid JSON: {e}")
        problem = task_error(task)
        if problem:
            return _error(problem)
        from heli_jax.cli import compile_cache
        compile_cache.configure(enabled=False)   # a compile it times is a compile
        hio.write_json(args.out, run_worker(task))
        return 0
    sections = tuple(v.strip() for v in args.sections.split(",") if v.strip())
    try:
        check_sections(sections)
    except ValueError as e:
        return _error(str(e))
    res = run_benchmark(quick=args.quick, host_devices=args.host_devices, sections=sections)
    write_results(res, args.out)
    print(markdown(res))
    print(f"\nwrote {args.out} ({res['wall_s']:.0f} s)")
    return 0
