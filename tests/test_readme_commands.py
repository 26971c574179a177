"""The README's short commands run as written (in a fresh copy of the working directory's
view: their ``--out`` folders are redirected into a temporary folder) and exit 0.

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
    """The first ``heli-jax paper`` command and the example scripts run in the default suite;
    the others are slow, their default counterparts the commands' own tests
    (``test_hardware.py::test_cli_paper_hardware_writes_cases_1_2_beside_ideal``,
    ``test_cli_runs.py``'s montecarlo runs) and ``test_readme.py`` (every command parses)."""
    return command.startswith("python examples/") or command == next(
        c for c in SHORT if c.startswith("heli-jax paper")
    )


@pytest.mark.parametrize(
    "command",
    [c if _checked_by_default(c) else pytest.param(c, marks=pytest.mark.slow) for c in SHORT],
)
def test_readme_command_runs(command, tmp_path):
    """Run with the README's own words, ``--out`` pointed into ``tmp_path`` and, where the
    command names no horizon, ``--t-final CHECK_HORIZON``; ``heli-jax`` and ``python`` are
    this environment's."""
    words = shlex.split(command, comments=True)
    env = dict(os.environ)
    while "=" in words[0] and re.match(r"^[A-Za-z_]\w*=", words[0]):
        name, value = words.pop(0).split("=", 1)
        env[name] = value
    if "--out" in words:
        i = words.index("--out") + 1
        words[i] = str(tmp_path / Path(words[i]).name)
    if words[0] == "heli-jax" and "--t-final" not in words:
        words += ["--t-final", CHECK_HORIZON]
    program = {"heli-jax": str(BIN / "heli-jax"), "python": sys.executable}[words[0]]
    proc = subprocess.run(
        [program, *words[1:]], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    if "--out" in words:
        out = Path(words[words.index("--out") + 1])
        assert (out / "metadata.json").exists() or any(out.iterdir())
