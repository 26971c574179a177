"""The README's API example runs as written and prints what the README says it prints."""

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _section(name: str) -> str:
    text = README.read_text()
    start = text.index(f"## {name}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end != -1 else None]


def test_quickstart_has_exactly_two_command_lines():
    block = re.search(r"```bash\n(.*?)```", _section("Quickstart"), re.S).group(1)
    lines = [line for line in block.splitlines() if line.strip()]
    assert len(lines) == 2
    assert "heli-jax paper --out" in lines[0]
    assert "pytest" in lines[1] and "[dev]" in lines[1]


def test_api_example_runs_and_prints_its_comment():
    block = re.search(r"```python\n(.*?)```", _section("API"), re.S).group(1)
    expected = re.search(r"^# (\(.*)$", block, re.M).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README-API", "exec"), {})
    assert out.getvalue().strip() == expected.strip()
