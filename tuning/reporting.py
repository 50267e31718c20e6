"""How every report shows a number that may not exist: failed runs and undefined metrics.

One definition for the tuner's summary and table (:mod:`tuning.run`,
:mod:`tuning.rig_report`) and the studies' reports (:mod:`experiments.rig.report`):

* :func:`ratio` -- an improvement ratio between two sets of runs is defined
  only where no run of either set failed (diverged, left the pitch range):
  a mean over failed runs measures the failure, not the controller. Otherwise
  it is ``None`` (``null`` in JSON).
* :func:`fmt` -- ``None`` and NaN print as ``undefined`` (a metric whose window
  the horizon does not reach, a set where nothing settled or every run
  failed), never as 0; an infinity prints as ``∞``.
* :func:`failures` -- the failed runs of a set summary, whichever key it uses.
"""
from __future__ import annotations

import math
from typing import Any, Iterable

UNDEFINED = "undefined"


def _number(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(x) else x


def failures(summary: dict | None) -> int:
    """Failed runs of one set summary: ``failures`` (rig), ``failed`` (studies) or ``diverged``."""
    if not summary:
        return 0
    for key in ("failures", "failed", "diverged"):
        if summary.get(key) is not None:
            return int(summary[key])
    return 0


def ratio(num: Any, den: Any, *sets: dict | None) -> float | None:
    """``num / den``, or ``None`` if a run of one of ``sets`` failed or either is undefined.

    Args:
      num, den: the two values (floats; ``None`` or NaN: undefined).
      sets: the set summaries the values come from (:func:`failures` of each
        must be 0).
    """
    a, b = _number(num), _number(den)
    if a is None or b is None or any(failures(s) for s in sets):
        return None
    if b == 0.0:
        return math.inf if a > 0 else None
    return a / b


def ratios(num: Iterable, den: Iterable, *sets: dict | None) -> list:
    """:func:`ratio` per channel."""
    return [ratio(a, b, *sets) for a, b in zip(num, den)]


def fmt(v: Any, spec: str = "{:.3g}", scale: float = 1.0) -> str:
    """``v`` (times ``scale``) with ``spec``; ``undefined`` for None or NaN, ``∞`` for inf."""
    x = _number(v)
    if x is None:
        return UNDEFINED
    if math.isinf(x):
        return "∞" if x > 0 else "-∞"
    return spec.format(x * scale)


def fmt_all(values: Iterable | None, spec: str = "{:.3g}", scale: float = 1.0,
            sep: str = ", ") -> str:
    """:func:`fmt` of each value, joined; ``undefined`` if ``values`` is None."""
    if values is None:
        return UNDEFINED
    return sep.join(fmt(v, spec, scale) for v in values)


def failed_note(named_sets: Iterable[tuple[str, dict | None]], n: int | None = None) -> str:
    """``"paper gains 3/16, LQR+I 16/16 runs failed"`` for the sets with failures, else ``""``."""
    parts = []
    for name, s in named_sets:
        k = failures(s)
        if k:
            total = n if n is not None else (s or {}).get("n")
            parts.append(f"{name} {k}/{total}" if total else f"{name} {k}")
    return (", ".join(parts) + " runs failed") if parts else ""


def print_summary(s: dict, out: Any) -> None:
    """The tuner's closing lines on stdout: the held-out table, the ratios (undefined over
    failed runs), the constraints' notes and the gradient check."""
    from .constraints import summary_notes
    h, t = s["heldout"], s["test"]
    print(f"\n{s['case']}: {s['iterations_done']} iterations in {s['wall_time_s']:.0f} s "
          f"(best at {s['best_iteration']})")
    print(f"{'':18s}{'paper':>12s}{'tuned':>12s}")
    for k, label in (("ise", "held-out ISE"), ("rms_voltage", "RMS |V| [V]"),
                     ("peak_voltage", "peak |V| [V]"), ("settling_time", "settling [s]"),
                     ("ss_error", "ss error [rad]"), ("diverged", "diverged runs")):
        print(f"{label:18s}{fmt(h['paper'].get(k), '{:.4g}'):>12s}"
              f"{fmt(h['tuned'].get(k), '{:.4g}'):>12s}")
    print(f"ISE reduction: held-out {fmt(h['ise_reduction'], '{:.2f}')}x, test "
          f"{fmt(t['ise_reduction'], '{:.2f}')}x; RMS voltage ratio "
          f"{fmt(h['rms_voltage_ratio'], '{:.2f}')}")
    for name, c in (("held-out", h), ("test", t)):
        note = failed_note((("paper gains", c["paper"]), ("tuned gains", c["tuned"])))
        if note:
            print(f"{name}: {note}: the ratios over that set are undefined")
    for line in summary_notes(s):
        print(line)
    fd = s["gradient"]["fd_check"].get("start")
    if fd and "cos_method_vs_fd" in fd:
        print(f"gradient vs finite differences of the held-out cost (cosine): "
              f"{fd['cos_method_vs_fd']:.3f}")
    elif fd:
        print(f"gradient vs finite differences (cosine): robust {fd['cos_robust_vs_fd']:.3f}, "
              f"plain mean {fd['cos_mean_vs_fd']:.3f}")
    print(f"results written to {out}/")
