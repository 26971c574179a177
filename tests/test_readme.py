"""The README and docs/ stay true to the code.

- every ``heli-jax SUB ...`` command in a ```bash block of README.md or docs/*.md parses with
  the CLI's own parser, and the files it names (``--gains``, ``--config``, scripts) exist;
- the README's command-line synopsis lists every option of every subcommand, and no other;
- the README is at most 300 lines;
- every relative link in README.md and docs/*.md points at an existing file (and heading);
- the Quickstart block has the two command lines that CI runs;
- the API example of docs/api.md runs and prints what it says it prints.

``readme_commands()`` returns the README's command lines, for tests that run them.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MAX_README_LINES = 300

_FENCE = re.compile(
    r"^(?P<indent>[ \t]*)```(?P<lang>[\w+-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```", re.M | re.S
)
_OPERATORS = {"&&", "||", ";", "|"}
_ASSIGNMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")


def _code_blocks(text: str, lang: str) -> list[str]:
    """The bodies of the fenced code blocks of language ``lang``, dedented."""
    blocks = []
    for match in _FENCE.finditer(text):
        if match.group("lang") == lang:
            indent = len(match.group("indent"))
            blocks.append("\n".join(line[indent:] for line in match.group("body").splitlines()))
    return blocks


def readme_commands(path: str | Path = README) -> list[str]:
    """The command lines of the ```bash blocks of ``path`` (default README.md), in order.

    A line continued with a trailing backslash is joined with the next; blank lines and lines
    that are only a comment are dropped; a trailing ``# comment`` is kept (bash ignores it).
    """
    commands = []
    for block in _code_blocks(Path(path).read_text(), "bash"):
        pending = ""
        for line in block.splitlines():
            if line.rstrip().endswith("\\"):
                pending += line.rstrip()[:-1].rstrip() + " "
                continue
            line = (pending + line).strip()
            pending = ""
            if line and not line.startswith("#"):
                commands.append(line)
        if pending.strip():
            commands.append(pending.strip())
    return commands


def _segments(command: str) -> list[list[str]]:
    """The simple commands of a command line (split at ``&&``, ``||``, ``;``, ``|``), each
    without its leading ``NAME=value`` environment assignments."""
    segments, current = [], []
    for token in shlex.split(command, comments=True) + [";"]:
        if token in _OPERATORS:
            while current and _ASSIGNMENT.match(current[0]):
                current.pop(0)
            if current:
                segments.append(current)
            current = []
        else:
            current.append(token)
    return segments


def cli_invocations(path: str | Path = README) -> list[list[str]]:
    """The argument lists (``heli-jax`` first) of every ``heli-jax`` call in ``path``."""
    return [
        seg
        for command in readme_commands(path)
        for seg in _segments(command)
        if Path(seg[0]).name == "heli-jax"
    ]


def _documents() -> list[Path]:
    return [README, *DOCS]


def _cases():
    cases = []
    for doc in _documents():
        for args in cli_invocations(doc):
            cases.append(pytest.param(args, id=f"{doc.relative_to(ROOT)}: {' '.join(args)[:70]}"))
    return cases


def _parser():
    from heli_jax.cli import _parser

    return _parser()


@pytest.fixture
def in_root(monkeypatch):
    """Run from the repository root with it importable, as the README's commands are
    (``--controller examples.pid_controller:PID``)."""
    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(ROOT))


def _with_tmp_out(args: list[str], out: Path) -> list[str]:
    args = list(args)
    for i, arg in enumerate(args):
        if arg == "--out" and i + 1 < len(args):
            args[i + 1] = str(out)
        elif arg.startswith("--out="):
            args[i] = f"--out={out}"
    return args


def test_readme_has_heli_jax_commands():
    subcommands = {args[1] for args in cli_invocations(README) if len(args) > 1}
    assert {"paper", "simulate", "montecarlo", "tune"} <= subcommands


@pytest.mark.parametrize("args", _cases())
def test_cli_command_parses(args, tmp_path, in_root):
    parsed = _parser().parse_args(_with_tmp_out(args, tmp_path / "out")[1:])
    for name in ("gains", "config"):
        value = getattr(parsed, name, None)
        if value is not None:
            assert (ROOT / value).is_file(), f"--{name} {value} does not exist"


def test_python_scripts_in_commands_exist():
    for doc in _documents():
        for command in readme_commands(doc):
            for seg in _segments(command):
                if Path(seg[0]).name.startswith("python") and len(seg) > 1:
                    if seg[1].endswith(".py"):
                        assert (ROOT / seg[1]).is_file(), f"{doc.name}: {seg[1]} does not exist"


def _synopsis() -> dict[str, set[str]]:
    """Subcommand -> the options the README's "Command line" synopsis lists for it."""
    block = _code_blocks(_section("Command line"), "text")[0]
    options: dict[str, set[str]] = {}
    current = None
    for line in block.splitlines():
        match = re.match(r"^heli-jax (\w+)", line)
        if match:
            current = match.group(1)
            options[current] = set()
        options[current] |= set(re.findall(r"--[a-z0-9][a-z0-9-]*", line))
    return options


def test_cli_synopsis_lists_every_option():
    subparsers = next(
        a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction)
    ).choices
    synopsis = _synopsis()
    assert set(synopsis) == set(subparsers)
    for name, sub in subparsers.items():
        actual = {
            opt
            for action in sub._actions
            for opt in action.option_strings
            if opt.startswith("--") and opt != "--help"
        }
        assert synopsis[name] == actual, (
            f"heli-jax {name}: missing {sorted(actual - synopsis[name])}, "
            f"unknown {sorted(synopsis[name] - actual)}"
        )


def test_readme_length():
    n_lines = len(README.read_text().splitlines())
    assert n_lines <= MAX_README_LINES, f"README.md has {n_lines} lines"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = _FENCE.sub("", path.read_text())
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


def _links(path: Path) -> list[str]:
    text = _FENCE.sub("", path.read_text())
    text = re.sub(r"`[^`\n]*`", "", text)
    return re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)


def test_relative_links_point_at_existing_files():
    broken = []
    for doc in _documents():
        for link in _links(doc):
            if re.match(r"^[a-z][a-z0-9+.-]*:", link):  # http:, https:, mailto:
                continue
            target, _, anchor = link.partition("#")
            path = (doc.parent / target).resolve() if target else doc
            if not path.is_file():
                broken.append(f"{doc.relative_to(ROOT)}: {link}")
            elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
                broken.append(f"{doc.relative_to(ROOT)}: {link} (no such heading)")
    assert not broken, "broken links:\n" + "\n".join(broken)


def _section(name: str, path: Path = README) -> str:
    text = path.read_text()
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
    block = _code_blocks(_section("One run", ROOT / "docs" / "api.md"), "python")[0]
    expected = re.search(r"^# (\(.*)$", block, re.M).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "docs/api.md", "exec"), {})
    assert out.getvalue().strip() == expected.strip()


@pytest.mark.parametrize(
    ("section", "names"),
    [
        ("Controllers", ("Controller", "drift", "input_matrix")),
        ("Plants", ("Plant",)),
        ("Actuators", ("Actuator", "BACKLASH")),
        ("References", ("Reference", "SINE", "SETPOINT")),
    ],
)
def test_api_documents_every_extension_point_and_the_model_terms(section, names):
    """docs/api.md's section on each part of the loop names its ``hj.`` objects (the model
    terms ``hj.drift`` / ``hj.input_matrix`` a model-based controller is written on), each
    of them public in ``heli_jax``."""
    import heli_jax as hj

    text = _section(section, ROOT / "docs" / "api.md")
    for name in names:
        assert f"hj.{name}" in text, (section, name)
        assert name in hj.__all__, name


if __name__ == "__main__":  # print the README's commands, one a line
    sys.stdout.write("\n".join(readme_commands()) + "\n")
