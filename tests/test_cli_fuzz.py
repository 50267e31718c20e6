"""Fuzz of every CLI's flags and config fields: each input works or is refused in one line.

The tools are ``tuning.optimize``, ``tuning.search``, ``experiments.monte_carlo``,
``experiments.paper`` and ``experiments.benchmark``. Each ``main(argv)`` runs
in-process with its expensive part (the function that would start JAX work)
replaced by a stub that records what it was given, so only parsing and
validation run and nothing compiles. For every generated argv or config file,
either

* the stub is reached, with exit status 0, and the value asked for arrives
  unchanged (``--iterations 3.0`` or a config ``iterations = true`` never
  arrives as 3 or 1; a nan or inf never arrives at all), or
* the tool exits with status 2 and writes exactly one non-empty line to stderr
  (``note:`` lines aside) that names the flag or key.

No exception may escape. Flags are read from each tool's own parser, so a new
flag is fuzzed without touching this file. The seed policy
(:func:`heli_jax.evaluation.scenarios.check_seed`) is checked across the tools, and the
(1+1)-ES's rollout report is checked against its budget.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from experiments.monte_carlo import study as mc_cli
from experiments.paper import study as paper
from experiments.benchmark import cli as bench_cli
from experiments.benchmark.workers import TASK_KEYS
from tuning import optimize, search
from tuning.options import TuneOptions, field_type

FUZZ = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
RECORD: dict = {}
OUTCOMES: dict = {}     # "ok" / "refused" -> count, per fuzz run
SEED_MESSAGE = "must be an integer in [0, 2^32)"


def _record(name):
    def stub(*args, **kwargs):
        RECORD[name] = (args, kwargs)
        return {"tuning": {"interrupted": False}, "search": _FAKE_SEARCH,
                "bench": {"wall_s": 0.0}, "worker": {}}.get(name, 0)
    return stub


_FAKE_SEARCH = {"rollouts": 12, "budget_rollouts": 12, "test": {"ise_reduction": 1.0}}


@dataclasses.dataclass
class Tool:
    """One command line: its ``main``, its parser, its base argv and how to read the stub."""

    name: str
    main: object
    parser: object
    base: list
    got: object            # (RECORD, dest) -> the value that arrived, or MISSING
    paths: tuple = ()      # dests whose values are paths (fuzzed from a fixed table only)


MISSING = object()


def _tuning_value(rec, dest):
    opts = rec["tuning"][0][0]
    return getattr(opts, dest, MISSING)


def _search_value(rec, dest):
    kw = rec["search"][1]
    return {"sigma": kw["sigma"], "seed": kw["seed"],
            "no_progress": not kw["progress"]}.get(dest, MISSING)


def _mc_value(rec, dest):
    given = (rec.get("study") or rec["replay"])[0]
    args = next(a for a in given if isinstance(a, argparse.Namespace))
    spec = next(a for a in given if type(a).__name__ == "MCSpec")
    assert spec.seed == args.seed and spec.n == args.n
    return getattr(args, dest, MISSING)


def _paper_value(rec, dest):
    kw = dict(rec["paper"][1])
    kw["no_progress"] = not kw.pop("progress")
    return kw.get(dest, MISSING)


def _bench_value(rec, dest):
    if "worker" in rec:
        return rec["worker"][0][0] if dest == "worker" else MISSING
    kw = rec["bench"][1]
    if dest == "sections":
        return ",".join(kw["sections"])
    return kw.get(dest, MISSING)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A scratch working folder, the stubs, a finished tuning run and an unwritable path."""
    root = tmp_path_factory.mktemp("cli_fuzz")
    run_dir = root / "run"
    run_dir.mkdir()
    (run_dir / "summary.json").write_text(json.dumps({
        "rollouts": 12, "test": {"ise_reduction": 2.0},
        "settings": {**TuneOptions().to_dict(), "out": str(run_dir)}}))
    (root / "blocker").write_text("a regular file: nothing can be created under it")
    import heli_jax.studies.dispatch
    import heli_jax.cli.runtime
    import tuning.run
    import experiments.benchmark.workers as workers
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        mp.setattr(heli_jax.cli.runtime, "configure", lambda: None)
        mp.setattr(paper, "configure", lambda: None)
        # --no-compile-cache and --profile-compiles set these in-process: put them back
        mp.setenv("HELI_JAX_COMPILE_CACHE", "1")
        mp.setenv("HELI_JAX_PROFILE_COMPILES", "0")
        mp.setattr(tuning.run, "run", _record("tuning"))
        mp.setattr(search, "search", _record("search"))
        mp.setattr(mc_cli, "_study", _record("study"))
        mp.setattr(mc_cli, "_replay", _record("replay"))
        mp.setattr(heli_jax.studies.dispatch, "initialize", _record("initialize"))
        mp.setattr(paper, "main", _record("paper"))
        mp.setattr(bench_cli, "run_benchmark", _record("bench"))
        mp.setattr(bench_cli, "write_results", lambda res, out: None)
        mp.setattr(bench_cli, "markdown", lambda res: "")
        mp.setattr(workers, "run_worker", _record("worker"))
        yield root


def _tools(root: Path) -> dict:
    out = str(root / "out")
    return {t.name: t for t in [
        Tool("tuning.optimize", optimize.main, optimize.build_parser(),
             ["--out", out, "--no-progress"], _tuning_value, ("out", "config")),
        Tool("tuning.search", search.main, search.build_parser(),
             ["--run", str(root / "run"), "--no-progress"], _search_value, ("run",)),
        Tool("experiments.monte_carlo", mc_cli.main, mc_cli.build_parser(),
             ["--out", out, "--gains", "paper", "--no-progress"], _mc_value, ("out", "gains")),
        Tool("experiments.paper", paper.cli, paper._parser(), ["--out", out, "--no-progress"],
             _paper_value, ("out",)),
        Tool("experiments.benchmark", bench_cli.main, bench_cli._parser(),
             ["--out", str(root / "out" / "bench.json")], _bench_value, ("out",)),
    ]}


def call(tool: Tool, argv: list[str]):
    """``(exit code, stderr, RECORD)`` of ``tool.main(argv)``; exceptions propagate."""
    RECORD.clear()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = tool.main(argv)
        except SystemExit as e:
            code = e.code
    return code, err.getvalue(), dict(RECORD)


def _names(flag: str) -> set[str]:
    stem = flag.lstrip("-").split("=")[0]
    names = {flag.split("=")[0], stem, stem.replace("-", "_"), stem.replace("-", " ")}
    if stem == "ic":
        names |= {"ic_low", "ic_high", "initial-condition"}
    return names


def assert_refused(code, err, *names):
    """Exit 2 and one line naming one of ``names``."""
    assert code == 2, (code, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("note:")]
    assert len(lines) == 1, err
    assert any(n in lines[0] for n in names), (names, err)
    return lines[0]


def _converted(action, text):
    """What argparse makes of ``text`` for ``action`` (the value that must arrive)."""
    if action.type is None:
        return text
    return action.type(text)


def check_flag(tool: Tool, action, argv_tail: list[str], text=None):
    """One flag on top of the tool's base argv: it arrives unchanged, or one line names it."""
    flag = action.option_strings[0]
    code, err, rec = call(tool, tool.base + argv_tail)
    OUTCOMES["ok" if code != 2 else "refused"] = OUTCOMES.get("ok" if code != 2 else "refused",
                                                              0) + 1
    if code != 2:
        assert code == 0, (code, err)
        assert rec, f"{tool.name} {argv_tail} exited 0 without reaching the stub"
        got = tool.got(rec, action.dest)
        if got is MISSING or text is None or action.nargs not in (None,):
            return
        want = json.loads(text) if action.dest == "worker" else _converted(action, text)
        if isinstance(action, argparse._AppendAction):   # --gains X: the last of the list
            got = got[-1]
        if isinstance(want, float):
            assert math.isfinite(want), f"{tool.name}: {flag}={text!r} reached the run as {got!r}"
        assert got == want and type(got) is type(want), (tool.name, flag, text, got)
        return
    assert not rec.get("tuning") and not rec.get("study") and not rec.get("paper")
    stray = ("unrecognized arguments",) if action.nargs == 4 else ()   # a fifth --ic range
    assert_refused(code, err, *_names(flag), *[n for o in action.option_strings
                                               for n in _names(o)], *stray)


# --------------------------------------------------------------------------- values

_ARGV_TEXT = st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00")
INT_TEXT = st.one_of(
    st.integers(-2 ** 70, 2 ** 70).map(str),
    st.sampled_from(["", " ", "3.0", "1e3", "nan", "inf", "-inf", "true", "false", "0x10",
                     "-0", "0", "1", "-1", "4294967296", "1_000", "10" * 20]),
    st.text(_ARGV_TEXT, max_size=6))
FLOAT_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1e3, 1e3).map(repr),
    st.sampled_from(["", "nan", "NaN", "inf", "-inf", "1e999", "-1e999", "0", "-0.0", "1,5",
                     "true", "1e-300", "5e-324", "0.05", "10", "3"]),
    st.text(_ARGV_TEXT, max_size=6))
_JSON = st.recursive(st.none() | st.booleans() | st.integers(-3, 5) | st.floats()
                     | st.sampled_from(["float32", "float64", "vmap", "sharded", "x"]),
                     lambda inner: st.lists(inner, max_size=3), max_leaves=4)
WORKER_TEXT = st.one_of(
    st.sampled_from(sorted(TASK_KEYS)).flatmap(lambda kind: st.fixed_dictionaries(
        {"kind": st.just(kind), **{k: _JSON for k in TASK_KEYS[kind]}})).map(json.dumps),
    st.fixed_dictionaries({"kind": _JSON}).map(json.dumps),
    st.sampled_from(["", "{", "[]", "null", "3", '{"kind": "forward"}']),
    st.text(_ARGV_TEXT, max_size=6))
RANGE_TEXT = st.one_of(
    st.tuples(FLOAT_TEXT, FLOAT_TEXT).map(":".join),
    st.sampled_from(["", "1", "1:2:3", ":", "nan:1", "2:1", "-0.5:0.5", "-inf:inf"]))


def _path_values(root: Path) -> list[str]:
    return ["", " ", str(root / "blocker"), str(root / "blocker" / "under"),
            str(root / "fresh" / "dir"), "rel_dir", str(root / "run"), ".",
            str(root / "missing.json"), "paper", "tuned"]


def _flag_cases(tool: Tool, root: Path):
    """``(action, argv tail, text)`` strategies for every flag of ``tool``."""
    parser = tool.parser
    cases = []
    for a in parser._actions:
        if not a.option_strings or a.dest == "help":
            continue
        flag = a.option_strings[0]
        if a.dest in tool.paths:
            cases.append(st.sampled_from(_path_values(root)).map(
                lambda t, a=a, f=flag: (a, [f"{f}={t}"], t)))
        elif a.nargs == 0:
            cases.append(st.sampled_from([[o] for o in a.option_strings]
                                         + [[f"{flag}=1"], [f"{flag}="]]).map(
                lambda tail, a=a: (a, tail, None)))
        elif a.nargs == 4:
            cases.append(st.lists(RANGE_TEXT, min_size=0, max_size=5).map(
                lambda ts, a=a, f=flag: (a, [f, *ts], None)))
        else:
            if a.choices:
                values = st.one_of(st.sampled_from(list(a.choices)),
                                   st.sampled_from(["", "TRACKING", "nominal ", "x"]),
                                   st.text(_ARGV_TEXT, max_size=6))
            elif a.type is int:
                values = INT_TEXT
            elif a.type is float:
                values = FLOAT_TEXT
            elif a.dest == "worker":
                values = WORKER_TEXT
            else:
                values = st.text(_ARGV_TEXT, max_size=8)
            cases.append(values.map(lambda t, a=a, f=flag: (a, [f"{f}={t}"], t)))
    return cases


TOOL_NAMES = ["tuning.optimize", "tuning.search", "experiments.monte_carlo", "experiments.paper",
              "experiments.benchmark"]


@pytest.mark.parametrize("name", TOOL_NAMES)
def test_every_flag_arrives_unchanged_or_is_refused_in_one_line(env, name):
    tool = _tools(env)[name]
    cases = _flag_cases(tool, env)
    assert len(cases) >= 3

    @FUZZ
    @given(st.one_of(*cases))
    def fuzz(case):
        action, tail, text = case
        check_flag(tool, action, tail, text)

    OUTCOMES.clear()
    fuzz()
    assert OUTCOMES.get("ok", 0) > 0 and OUTCOMES.get("refused", 0) > 0, OUTCOMES


@pytest.mark.parametrize("name", TOOL_NAMES)
def test_the_base_command_reaches_the_stub(env, name):
    tool = _tools(env)[name]
    code, err, rec = call(tool, tool.base)
    assert code == 0 and rec, err


@pytest.mark.parametrize("name", TOOL_NAMES)
@pytest.mark.parametrize("tail", [["--no-such-flag"], ["--seed"], ["stray"], ["--out"],
                                  ["--", "x"], ["-x", "1"]])
def test_unknown_flags_and_missing_values_are_one_line(env, name, tail):
    tool = _tools(env)[name]
    if tail == ["--seed"] and name == "experiments.benchmark":
        tail = ["--host-devices"]
    code, err, _ = call(tool, tool.base + tail)
    assert_refused(code, err, *tail, "unrecognized", "expected one argument")


@pytest.mark.parametrize("name, prefix", [("tuning.optimize", "--iter"),
                                          ("experiments.monte_carlo", "--param-unc"),
                                          ("experiments.paper", "--n-dist"),
                                          ("experiments.benchmark", "--sect"),
                                          ("tuning.search", "--sig")])
def test_a_flag_prefix_is_not_guessed(env, name, prefix):
    tool = _tools(env)[name]
    code, err, _ = call(tool, tool.base + [prefix, "3"])
    assert_refused(code, err, prefix)


# --------------------------------------------------------------------------- one seed policy

SEED_TOOLS = ["tuning.optimize", "tuning.search", "experiments.monte_carlo",
              "experiments.paper"]


@pytest.mark.parametrize("name", SEED_TOOLS)
@pytest.mark.parametrize("text, ok", [("0", True), ("4294967295", True), ("7", True),
                                      ("-1", False), ("4294967296", False), ("2" * 40, False),
                                      ("1.0", False), ("true", False), ("", False),
                                      ("nan", False)])
def test_one_seed_policy_across_the_tools(env, name, text, ok):
    tool = _tools(env)[name]
    code, err, rec = call(tool, tool.base + ["--seed", text] if text else
                          tool.base + [f"--seed={text}"])
    if ok:
        assert code == 0 and tool.got(rec, "seed") == int(text), err
        return
    line = assert_refused(code, err, "--seed")
    if text.lstrip("-").isdigit():      # parsed as an integer: the policy's own words
        assert SEED_MESSAGE in line, line


@pytest.mark.parametrize("value", [True, -1, 2 ** 32, 1.0, "1", None])
def test_one_seed_policy_in_config_files(env, value):
    path = env / "seed.json"
    path.write_text(json.dumps({"seed": value}))
    tool = _tools(env)["tuning.optimize"]
    code, err, _ = call(tool, tool.base + ["--config", str(path)])
    line = assert_refused(code, err, "seed")
    if isinstance(value, int) and not isinstance(value, bool):
        assert SEED_MESSAGE in line


def test_monte_carlo_sample_count_fits_the_uint32_sample_index(env):
    tool = _tools(env)["experiments.monte_carlo"]
    code, err, rec = call(tool, tool.base + ["--n", str(2 ** 32)])
    assert code == 0 and _mc_value(rec, "n") == 2 ** 32, err
    code, err, _ = call(tool, tool.base + ["--n", str(2 ** 32 + 1)])
    assert "<= 2^32" in assert_refused(code, err, "MCSpec.n")


def test_monte_carlo_spec_takes_the_same_seed_policy():
    from heli_jax.studies import monte_carlo as mc
    assert mc.MCSpec(n=2, seed=2 ** 32 - 1).seed == 2 ** 32 - 1
    for bad in (-1, 2 ** 32, True, 1.5):
        with pytest.raises(ValueError, match=r"MCSpec.seed must be an integer in \[0, 2\^32\)"):
            mc.MCSpec(n=2, seed=bad)


# --------------------------------------------------------------------------- config files

_FIELDS = {f.name: f for f in dataclasses.fields(TuneOptions)}
CONFIG_VALUE = st.one_of(st.booleans(), st.integers(-2 ** 70, 2 ** 70),
                         st.floats(allow_nan=True, allow_infinity=True),
                         st.sampled_from([0, 1, 3, 0.5, 1e-3, 4.0, 10.0, "tracking", "float64",
                                          "cosine", "clip", "none", "", 3.0]),
                         st.text(max_size=5), st.none(), st.lists(st.integers(), max_size=2))
CONFIG = st.dictionaries(
    st.one_of(st.sampled_from(sorted(_FIELDS)).flatmap(
        lambda k: st.sampled_from([k, k.replace("_", "-")])), st.text(max_size=5)),
    CONFIG_VALUE, min_size=1, max_size=3)


def _toml(values: dict) -> str | None:
    def scalar(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else
                                                     ("inf" if v > 0 else "-inf"))
        if isinstance(v, (int, str)):
            return json.dumps(v) if isinstance(v, str) else str(v)
        return None
    lines = []
    for k, v in values.items():
        if scalar(v) is None or not k.replace("-", "").replace("_", "").isalnum():
            return None
        lines.append(f"{k} = {scalar(v)}")
    return "\n".join(lines) + "\n"


@FUZZ
@given(values=CONFIG, toml=st.booleans())
def test_config_fields_arrive_unchanged_or_are_refused_in_one_line(env, values, toml):
    text = _toml(values) if toml else json.dumps(values)
    if text is None:
        text, toml = json.dumps(values), False
    path = env / ("fuzz.toml" if toml else "fuzz.json")
    path.write_text(text)
    tool = _tools(env)["tuning.optimize"]
    code, err, rec = call(tool, tool.base + ["--config", str(path)])
    if code == 0:
        opts = rec["tuning"][0][0]
        for k, v in values.items():
            f = _FIELDS[k.replace("-", "_")]
            got, (typ, _) = getattr(opts, f.name), field_type(f)
            if f.name in ("out", "progress"):
                continue                      # the base command line's flags override them
            assert not isinstance(v, bool) or typ is bool, (k, v, got)
            assert got == v and (type(got) is typ or v is None), (k, v, got)
        return
    keys = set(values) | {k.replace("-", "_") for k in values}
    assert_refused(code, err, *keys, *(f"--{k.replace('_', '-')}" for k in keys),
                   "config file")


@pytest.mark.parametrize("name, text, message", [
    ("missing.toml", None, "not found"),
    ("empty.json", "", "cannot parse"),
    ("list.json", "[1, 2]", "must hold a table"),
    ("number.json", "3", "must hold a table"),
    ("bad.toml", "iterations = ", "cannot parse"),
    ("bad.json", '{"iterations": 3', "cannot parse"),
    ("dup.json", '{"iterations": 3, "iterations": 4}', "'iterations'"),
    ("dash.json", '{"eval-horizon": 2.0, "eval_horizon": 3.0}', "'eval_horizon' twice"),
    ("dash.toml", "eval-horizon = 2.0\neval_horizon = 3.0\n", "'eval_horizon' twice"),
    ("nested.toml", "[table]\nx = 1\n", "table"),
    ("float.toml", "iterations = 3.0\n", "iterations must be an integer"),
    ("bool.toml", "iterations = true\n", "iterations must be an integer"),
    ("nan.json", '{"lr": NaN}', "--lr must be > 0"),
    ("dir", "DIR", "not found"),
])
def test_bad_config_files_are_one_line(env, name, text, message):
    path = env / "configs" / name
    path.parent.mkdir(exist_ok=True)
    if text == "DIR":
        path.mkdir(exist_ok=True)
    elif text is not None:
        path.write_text(text)
    tool = _tools(env)["tuning.optimize"]
    code, err, _ = call(tool, tool.base + ["--config", str(path)])
    line = assert_refused(code, err, message)
    assert "Traceback" not in line


def test_an_empty_toml_config_is_the_defaults(env):
    path = env / "configs" / "empty_ok.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text("")
    tool = _tools(env)["tuning.optimize"]
    code, err, rec = call(tool, tool.base + ["--config", str(path)])
    assert code == 0, err
    assert rec["tuning"][0][0] == TuneOptions(out=str(env / "out"), progress=False)


# --------------------------------------------------------------------------- output paths

@pytest.mark.parametrize("name", TOOL_NAMES)
@pytest.mark.parametrize("where", ["", "file", "under_file"])
def test_unwritable_output_is_one_line_before_any_run(env, name, where):
    tool = _tools(env)[name]
    path = {"": "", "file": str(env / "blocker"),
            "under_file": str(env / "blocker" / "sub" / "x")}[where]
    flag = "--run" if name == "tuning.search" else "--out"
    if name == "experiments.benchmark" and where == "file":
        path = str(env / "blocker" / "x.json")
    code, err, rec = call(tool, tool.base + [f"{flag}={path}"])
    assert_refused(code, err, flag, "summary.json")
    assert not rec


# --------------------------------------------------------------------------- the ES budget

@pytest.mark.parametrize("rollouts, batch, n_iter, used", [
    (18, 3, 3, 18), (1920, 16, 60, 1920), (15, 3, 2, 12), (5, 3, 1, 6), (1, 16, 1, 32)])
def test_es_budget_is_whole_paired_iterations(rollouts, batch, n_iter, used):
    assert search.es_budget(rollouts, batch) == (n_iter, used)
    phrase = search.budget_phrase(used, rollouts)
    assert ("same" in phrase) == (used == rollouts), phrase
    assert str(used) in phrase and (used == rollouts or str(rollouts) in phrase)
    assert ("fewer" in phrase) == (used < rollouts) and ("more" in phrase) == (used > rollouts)


@pytest.mark.parametrize("used, budget", [(12, 12), (12, 15)])
def test_search_reports_the_rollouts_it_used(env, monkeypatch, used, budget):
    result = {"rollouts": used, "budget_rollouts": budget, "test": {"ise_reduction": 1.5}}
    monkeypatch.setattr(search, "search", lambda *a, **k: result)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert search.main(["--run", str(env / "run"), "--no-progress"]) == 0
    line = out.getvalue().strip()
    assert f"with {'the same ' if used == budget else ''}{used} rollouts" in line, line
    assert ("same" in line) == (used == budget), line
    saved = json.loads((env / "run" / "random_search.json").read_text())
    assert saved["rollouts"] == used and saved["budget_rollouts"] == budget
