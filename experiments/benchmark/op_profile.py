"""Where the step's time goes: op counts of the compiled loop, op rates, a one-core ceiling.

Counts come from two sources. XLA's ``compiled.cost_analysis()`` gives the
whole program's ``flops`` and ``transcendentals``: each loop body counted
once, plus the code around the loops (:func:`cost_counts`). The benchmark's
numbers are per trajectory-step of a loop, by op kind (``divide`` apart: XLA
calls it a flop, but on XLA:CPU it costs several), with the re-evaluation of
producers shared by the pieces of a fusion, split by loop, with fusion counts;
the cost analysis gives none of these, so they come from parsing the compiled
HLO text (:func:`step_op_counts`, :func:`loop_arith`). Checked on the forward
loop (tests/test_benchmark.py): the totals agree to 5 % at B = 64, the cost
analysis also counting the scalar work (the reference's sin and cos of t, the
code around the loop), which per trajectory shrinks as 1/B. The cost analysis
totals are recorded beside the parsed counts.
"""
from __future__ import annotations

import math
import re
from typing import Any

from .timing import best_time, compile_fn
from .workload import workload

R_TERMINAL = 15.0 / 17.0  # the paper's q/p, the exponent of the microbenchmarked power

TRANSCENDENTAL = ("exponential", "log", "sine", "cosine", "divide", "sqrt", "rsqrt",
                  "power", "tanh", "exponential-minus-one", "log-plus-one", "atan2")
ARITH = ("add", "subtract", "multiply", "maximum", "minimum", "abs", "negate", "sign",
         "select", "compare", "clamp", "and", "or", "not", "is-finite", "convert")


def cost_counts(compiled: Any, batch: int) -> dict:
    """XLA's cost analysis of ``compiled``, per trajectory: ``flops`` and ``transcendentals``.

    Each loop body is counted once, so for a program whose loops each run one
    step per iteration this is the arithmetic of one step of each loop (plus
    the small code around the loops).
    """
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):  # one entry per program; there is one here
        ca = ca[0]
    return {k: float(ca.get(k, 0.0)) / batch for k in ("flops", "transcendentals")}


def _hlo_computations(text: str) -> dict[str, list[str]]:
    comps, name = {}, None
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
        if m and not line.startswith(" "):
            name = m.group(1)
            comps[name] = []
        elif name is not None and line.startswith(" "):
            comps[name].append(line)
    return comps


_LINE = re.compile(r"\s*(ROOT )?%?([\w.\-]+) = (\w+)\[([\d,]*)\]\S* ([\w\-]+)\((.*)")


def _parse(lines: list[str]) -> tuple[dict, str | None]:
    """``{name: (op, dims, operands, callees)}`` of one computation, and its root."""
    nodes, root = {}, None
    for line in lines:
        m = _LINE.match(line)
        if not m:
            continue
        is_root, name, _, dims, op, rest = m.groups()
        args = rest.split(")", 1)[0]
        operands = re.findall(r"%([\w.\-]+)", args)
        callees = re.findall(r"(?:calls|to_apply|body|condition)=%?([\w.\-]+)", rest)
        nodes[name] = (op, [int(v) for v in dims.split(",") if v], operands, callees)
        if is_root:
            root = name
    return nodes, root


def _inner_loops(hlo_text: str) -> tuple[dict, list[str]]:
    """Parsed computations, and the innermost loop bodies (bodies without a while)."""
    comps = _hlo_computations(hlo_text)
    parsed = {name: _parse(lines) for name, lines in comps.items()}
    bodies = set(re.findall(r"\bwhile\(.*?body=%?([\w.\-]+)", hlo_text))
    inner = sorted(b for b in bodies if b in parsed
                   and not any(op == "while" for op, *_ in parsed[b][0].values()))
    return parsed, inner


def loop_arith(hlo_text: str, batch: int) -> list[dict]:
    """Fusions and elementwise arithmetic per trajectory-step of each innermost loop.

    Largest fusion count first. Each fusion is one pass over the batch that
    writes its outputs to memory; the forward step is a few dozen, and the
    reverse pass's count is what makes gradients expensive on XLA:CPU. Splits
    a gradient's arithmetic into its loops: the forward sweep, the recomputed forward of a
    remat block, and the reverse loop (which, with ``adjoint="recompute"``,
    holds the step's recomputation and its transposed products).
    """
    parsed, inner = _inner_loops(hlo_text)
    rows = []
    for b in inner:
        ops = _body_op_counts(parsed, b, batch, per_piece=False)
        rows.append(dict(fusions=sum(op == "fusion" for op, *_ in parsed[b][0].values()),
                         arith_ops=sum(n for op, n in ops.items() if op in ARITH),
                         transcendental_ops=sum(n for op, n in ops.items()
                                                if op in TRANSCENDENTAL)))
    return sorted(rows, key=lambda r: -r["fusions"])


def step_op_counts(hlo_text: str, batch: int, per_piece: bool = True) -> dict:
    """Executed elementwise ops per trajectory-step in the innermost loop of compiled HLO.

    XLA emits a loop fusion elementally: for each output element it evaluates
    every op the element depends on. A fusion whose root concatenates k pieces
    (a ``jnp.stack`` of components) therefore evaluates the producers shared by
    the pieces once per piece. This counts exactly that: for each output piece
    of each fusion, the ops of batch shape it reaches, times the piece's
    elements per trajectory. Ops on scalars are per-step overhead (hoisted out
    of the element loop) and are not counted. With ``per_piece=False`` every op of
    a fusion counts once (its static count: what one evaluation per element of
    each op costs, if the code generator shares producers between pieces).
    """
    parsed, inner = _inner_loops(hlo_text)
    counts: dict[str, float] = {}
    for body in inner:
        for op, n in _body_op_counts(parsed, body, batch, per_piece).items():
            counts[op] = counts.get(op, 0) + n
    return counts


def _body_op_counts(parsed: dict, body: str, batch: int, per_piece: bool) -> dict:
    """:func:`step_op_counts` of one loop body."""
    counts: dict[str, float] = {}

    def add(op: str, n: float) -> None:
        if op in TRANSCENDENTAL + ARITH:
            counts[op] = counts.get(op, 0) + n

    def reach(nodes: dict, start: str) -> set:
        seen, stack = set(), [start]
        while stack:
            v = stack.pop()
            if v in seen or v not in nodes:
                continue
            seen.add(v)
            stack.extend(nodes[v][2])
        return seen

    def fusion(comp: str) -> None:
        nodes, root = parsed[comp]
        if not per_piece:
            for op, dims, _, _ in nodes.values():
                if batch in dims:
                    add(op, math.prod(dims) / batch)
            return
        pieces, r = [root], root
        while r in nodes and nodes[r][0] in ("bitcast", "copy", "reshape"):
            r = nodes[r][2][0]
        if r in nodes and nodes[r][0] in ("concatenate", "tuple"):
            pieces = nodes[r][2] if nodes[r][0] == "concatenate" else [r]
        for piece in pieces:
            dims = nodes[piece][1]
            per_traj = math.prod(dims) / batch if batch in dims else 0
            for v in reach(nodes, piece):
                op, vd = nodes[v][0], nodes[v][1]
                if batch in vd:
                    add(op, per_traj)

    for op, dims, _, callees in parsed[body][0].values():
        if op == "fusion" and callees and callees[0] in parsed:
            fusion(callees[0])
        elif batch in dims:
            add(op, math.prod(dims) / batch)
    return counts


def elementwise_rates(dtype: str, n: int = 4096, loops: int = 256, repeats: int = 5) -> dict:
    """Elementwise throughput of this device [evaluations/s] per op, one device.

    Each loop iteration evaluates ``sum_j op(v * a_j + b_j)`` for 16 constants
    ``j``: 16 independent evaluations per element (throughput-bound, like the
    many independent ops of the closed-loop step, not latency-bound), over ``n``
    cache-resident elements, repeated ``loops`` times by a ``fori_loop`` so
    that call overhead vanishes. The three flops around each evaluation are
    timed separately (``"flop"``: the same with the identity) and subtracted.
    """
    import jax
    import jax.numpy as jnp

    from heli_jax.model import power, trig

    x = jnp.linspace(0.1, 1.0, n, dtype=jnp.dtype(dtype))
    ops = {"flop": lambda v: v, "exponential": jnp.exp, "log": jnp.log, "sine": jnp.sin,
           "cosine": jnp.cos, "divide": lambda v: 1.0 / v,
           # pairs (sin x, cos x) per evaluation: XLA's two calls against heli_jax.model.trig
           "jnp_sin_cos_pair": lambda v: jnp.sin(v) + jnp.cos(v),
           "trig_sincos_pair": lambda v: sum(trig.sincos(v)),
           # the terminal law's |psi/T|^r: XLA's log and exp against heli_jax.model.power
           "jnp_pow": lambda v: jnp.exp(R_TERMINAL * jnp.log(v)),
           "power_rpow": lambda v: power.rpow(v, R_TERMINAL)}
    per_eval = {}
    for name, op in ops.items():
        def terms(v, op=op):
            def body(_, v):
                acc = sum(op(v * (1.0 + 0.01 * j) + 0.5 + 0.1 * j) for j in range(16))
                return acc * (1.0 / 64.0) + 0.25  # stays in (0.25, 2): no overflow
            return jax.lax.fori_loop(0, loops, body, v)
        compiled, _ = compile_fn(terms, x)
        per_eval[name] = best_time(compiled, x, repeats=repeats) / (16 * n * loops)
    t_flop = per_eval["flop"] / 3.0
    rates = {"flop": 1.0 / t_flop}
    for name, t in per_eval.items():
        if name != "flop":
            rates[name] = 1.0 / max(t - 3.0 * t_flop, 0.25 * t)
    return rates


def profile_step(dtype: str, batch: int, t_final: float = 1.0) -> dict:
    """Op counts of one trajectory-step of the batch-last forward loop, and the resulting ceiling.

    Counts per op kind from the HLO text (:func:`step_op_counts`), each priced at
    the rate :func:`elementwise_rates` measures; ``cost_analysis`` holds XLA's
    own totals of the same program for comparison.
    """
    import jax
    import jax.numpy as jnp

    import heli_jax as hj

    w = workload(batch, dtype, t_final, 0)
    cfg = w["config"].replace(save_every=w["config"].n_steps)
    fn = lambda g, x0, p: hj.rollout(g, w["reference"], x0, jnp.zeros_like(x0),  # noqa: E731
                                     w["disturbance"], p, cfg).metrics
    compiled, _ = compile_fn(fn, w["gains"], w["x0"], w["params"])
    hlo = compiled.as_text()
    counts = step_op_counts(hlo, batch)
    static = step_op_counts(hlo, batch, per_piece=False)
    rates = elementwise_rates(dtype)

    def seconds(c: dict) -> float:
        # seconds per trajectory-step if every op ran at its microbenchmarked rate
        # and nothing else (loads, stores, loop control) cost anything; other ops
        # (sign, clamp, select...) at the flop rate
        return sum(n / rates.get(op, rates["flop"]) for op, n in c.items())

    # What the equations themselves need per step (4 RK4 stages), counted from
    # the code: per stage one log and one exp per power law (4 laws; W' reuses
    # W's power), the rest as compiled. On CPU, sin and cos (heli_jax.model.trig, one
    # pair per stage for theta, one for theta_hat) and the float64 power
    # (heli_jax.model.power) are polynomials, part of the arithmetic.
    polynomial_power = dtype == "float64" and jax.devices()[0].platform == "cpu"
    needed = dict(static) if polynomial_power else dict(static, log=16, exponential=16)
    transc = ("exponential", "log", "sine", "cosine")
    return dict(dtype=dtype, batch=batch, ops_per_traj_step=counts,
                cost_analysis=cost_counts(compiled, batch),
                ops_per_traj_step_static=static, ops_per_traj_step_needed=needed,
                transcendentals_per_traj_step=sum(counts.get(o, 0) for o in transc),
                transcendentals_per_traj_step_static=sum(static.get(o, 0) for o in transc),
                transcendentals_per_traj_step_needed=sum(needed.get(o, 0) for o in transc),
                divides_per_traj_step=counts.get("divide", 0),
                arith_per_traj_step=sum(c for op, c in counts.items() if op in ARITH),
                elementwise_rates_per_s=rates,
                time_share_needed={op: n / rates.get(op, rates["flop"]) / seconds(needed)
                                   for op, n in needed.items()},
                ceiling_steps_per_s_one_core=1.0 / seconds(counts),
                ceiling_static_steps_per_s_one_core=1.0 / seconds(static),
                ceiling_needed_steps_per_s_one_core=1.0 / seconds(needed))


