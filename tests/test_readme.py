"""The README's "Use it in your own JAX code" example runs as written, and prints what it says.

Each ``print(...)`` line of the example ends in a comment that starts with the
line it prints (up to a colon); the test checks every one, so the shapes the
README shows are the shapes a user gets.
"""
from __future__ import annotations

import contextlib
import io
import pathlib
import re

import jax

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
HEADING = "## Use it in your own JAX code"


def extract_example(text: str, heading: str = HEADING) -> str:
    """The first ```python block after ``heading`` (and before the next ``## `` heading).

    Raises:
      AssertionError: if the heading or the block is missing.
    """
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.strip() == heading]
    assert starts, f"README.md has no {heading!r} heading"
    body = []
    for line in lines[starts[0] + 1:]:
        if re.match(r"##\s", line):      # the next section: the block must be in this one
            break
        body.append(line)
    match = re.search(r"^```python[ \t]*\n(.*?)^```[ \t]*$", "\n".join(body) + "\n",
                      re.MULTILINE | re.DOTALL)
    assert match, f"no ```python block under {heading!r} in README.md"
    code = match.group(1)
    assert code.strip(), "the README example is empty"
    return code


def expected_prints(code: str) -> list[str]:
    """The output each ``print(...)  # ...`` line of ``code`` promises, in order."""
    out = []
    for line in code.splitlines():
        m = re.match(r"\s*print\(.*\)\s*#\s*(.*)$", line)
        if m:
            out.append(m.group(1).split(":")[0].strip())
    return out


def test_expected_prints_parser():
    code = "x = 1\nprint(a, b)   # (4,) (2,): what they are\nprint(c)  # False\nprint(d)\n"
    assert expected_prints(code) == ["(4,) (2,)", "False"]


def test_readme_example_runs(tmp_path, monkeypatch):
    code = extract_example(README.read_text(encoding="utf-8"))
    promised = expected_prints(code)
    assert len(promised) >= 3, "the README example should show what it prints"
    # The example runs in its own namespace, from a scratch directory (so any file
    # it writes stays out of the repo), and may not leave global JAX state behind.
    monkeypatch.chdir(tmp_path)
    x64 = jax.config.jax_enable_x64
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            exec(compile(code, f"{README}:{HEADING}", "exec"), {"__name__": "__readme__"})
    finally:
        jax.config.update("jax_enable_x64", x64)
    printed = buf.getvalue().splitlines()
    assert printed == promised
