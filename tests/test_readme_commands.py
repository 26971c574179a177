"""The README's short commands run as written (in a fresh copy of the working directory's
view: their ``--out`` folders are redirected into a temporary folder) and exit 0: each in
its own process (the ``heli-jax`` ones in the slow suite), and the first ``heli-jax paper``
also through ``heli_jax.cli.main`` in the test's process.

"Short" means a command that finishes in seconds on a 2-core machine: every ``heli-jax
paper``, ``simulate`` and ``montecarlo`` of at most 1024 runs without ``--sweep`` or
``--compare``, and the example scripts. The others (tuning, 4096-run studies, validation)
are checked by ``test_readme.py`` (they parse, and the files they name exist) and run by
their own tests at a smaller size.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from test_readme import readme_commands

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _short(command: str) -> bool:
    words = shlex.split(command, comments=True)
    words = [w for w in words if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", w)]
    if not words:
        return False
    if words[0] == "python" and words[1].startswith("examples/"):
        return True
    if words[0] != "heli-jax" or len(words) < 2:
        return False
    if words[1] in ("paper", "simulate"):
        return "--t-final" not in words or float(words[words.index("--t-final") + 1]) <= 20
    if words[1] == "montecarlo":
        runs = int(words[words.index("--runs") + 1]) if "--runs" in words else 1024
        return runs <= 1024 and "--sweep" not in words and "--compare" not in words
    return False


SHORT = [c for c in readme_commands() if _short(c)]


def test_the_readme_has_short_commands_to_run():
    assert len(SHORT) >= 4 and any(c.startswith("python examples/") for c in SHORT)


CHECK_HORIZON = "0.4"
"""The horizon (s) the ``heli-jax`` commands are checked at when they give none: these tests
check what a command prints and writes, not its physics (which ``test_closed_loop.py``,
``test_paper_claims.py`` and ``test_cli.py`` check; ``test_cli.py`` runs ``paper`` at this
horizon too, so the two share their compiled programs)."""


def _checked_by_default(command: str) -> bool:
    """The example scripts run in the default suite, each in its own process as written; the
    ``heli-jax`` commands are slow there. Their default counterparts: the first ``heli-jax
    paper`` command run in this process (``test_readme_paper_command_runs_in_process``) with
    the installed ``heli-jax`` entry point checked by
    ``test_cli.py::test_console_script_error_has_no_traceback``, the commands' own tests
    (``test_hardware.py::test_cli_paper_hardware_writes_cases_1_2_beside_ideal``,
    ``test_cli_runs.py``'s montecarlo runs) and ``test_readme.py`` (every command parses)."""
    return command.startswith("python examples/")


def _as_run(command: str, tmp_path: Path) -> tuple[list[str], dict[str, str]]:
    """The words of ``command`` as these tests run it, and its leading ``NAME=value``
    assignments: ``--out`` pointed into ``tmp_path`` and, where a ``heli-jax`` command
    names no horizon, ``--t-final CHECK_HORIZON`` added."""
    words = shlex.split(command, comments=True)
    env = {}
    while "=" in words[0] and re.match(r"^[A-Za-z_]\w*=", words[0]):
        name, value = words.pop(0).split("=", 1)
        env[name] = value
    if "--out" in words:
        i = words.index("--out") + 1
        words[i] = str(tmp_path / Path(words[i]).name)
    if words[0] == "heli-jax" and "--t-final" not in words:
        words += ["--t-final", CHECK_HORIZON]
    return words, env


def _check_out(words: list[str]) -> None:
    """The command's ``--out`` folder, if it names one, holds its metadata.json or files."""
    if "--out" in words:
        out = Path(words[words.index("--out") + 1])
        assert (out / "metadata.json").exists() or any(out.iterdir())


@pytest.mark.parametrize(
    "command",
    [c if _checked_by_default(c) else pytest.param(c, marks=pytest.mark.slow) for c in SHORT],
)
def test_readme_command_runs(command, tmp_path):
    """Run with the README's own words, ``--out`` pointed into ``tmp_path`` and, where the
    command names no horizon, ``--t-final CHECK_HORIZON``; ``heli-jax`` and ``python`` are
    this environment's. Slow for the ``heli-jax`` commands; default counterpart:
    ``test_readme_paper_command_runs_in_process`` (and those ``_checked_by_default``
    names)."""
    words, assigned = _as_run(command, tmp_path)
    env = dict(os.environ) | assigned
    program = {"heli-jax": str(BIN / "heli-jax"), "python": sys.executable}[words[0]]
    proc = subprocess.run(
        [program, *words[1:]], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    _check_out(words)


def test_readme_paper_command_runs_in_process(tmp_path, monkeypatch):
    """The README's first ``heli-jax paper`` command, its words as
    ``test_readme_command_runs`` runs them, given to ``heli_jax.cli.main`` (the function
    the ``heli-jax`` entry point calls) in this process: it exits 0 and writes its folder.
    Its figures are not drawn (``test_cli.py``'s paper test draws them, at this horizon)."""
    from test_cli import undrawn_figures

    from heli_jax.cli import main

    undrawn_figures(monkeypatch)
    command = next(c for c in SHORT if c.startswith("heli-jax paper"))
    words, assigned = _as_run(command, tmp_path)
    for name, value in assigned.items():
        monkeypatch.setenv(name, value)
    monkeypatch.chdir(ROOT)
    assert words[0] == "heli-jax"
    assert main(words[1:]) == 0
    _check_out(words)
