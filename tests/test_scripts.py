"""Every script under ``tuning/``, ``experiments/``, ``benchmarks/`` and ``examples/`` has the
boundary of ``heli_jax.scripting``: a bad option is one line ``<script>: error: ...`` and exit
status 2, Ctrl-C one line ``<script>: interrupted...`` and 130, and its run goes through
``heli_jax.scripting`` (``main`` made by ``script``, or the ``heli-jax`` command's
``main``).

The scripts are found by a glob (every ``*.py`` of those folders that defines ``main`` or
forwards to ``heli_jax.cli.main``), so a new one is covered without being listed here. Each
is loaded in this process; nothing is simulated.
"""

from __future__ import annotations

import ast
import importlib.util
import re
import runpy
import sys
from pathlib import Path

import pytest

import heli_jax.cli
import heli_jax.scripting

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("tuning", "experiments", "benchmarks", "examples")
_OWN_MAIN = re.compile(r"^def main\(", re.M)
_FORWARDER = re.compile(r"^from heli_jax\.cli import main\b", re.M)

SCRIPTS = sorted(
    path
    for folder in FOLDERS
    for path in (ROOT / folder).glob("*.py")
    if _OWN_MAIN.search(path.read_text()) or _FORWARDER.search(path.read_text())
)
IDS = [str(path.relative_to(ROOT)) for path in SCRIPTS]


def _forwards(path: Path) -> bool:
    """Whether ``path`` runs the ``heli-jax`` command (its ``main`` is ``heli_jax.cli.main``,
    called with the script's own leading arguments in its ``__main__`` block)."""
    return not _OWN_MAIN.search(path.read_text())


def _program(path: Path) -> str:
    """The name that starts the script's messages."""
    return "heli-jax" if _forwards(path) else path.stem


@pytest.fixture
def isolated(tmp_path, monkeypatch):
    """The working directory an empty ``tmp_path``; the repository root and the script's
    folder importable for the test only; the script modules imported by the test
    (siblings included) forgotten after it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(ROOT))  # sys.path, as the scripts change it, restored after
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    before = set(sys.modules)
    yield tmp_path
    folders = tuple(str(ROOT / folder) for folder in FOLDERS)
    for name in set(sys.modules) - before:
        if (getattr(sys.modules[name], "__file__", None) or "").startswith(folders):
            del sys.modules[name]


def _load(path: Path, monkeypatch):
    monkeypatch.syspath_prepend(str(path.parent))
    name = f"_script_under_test_{path.parent.name}_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


def _run_as_main(path: Path, argv: list[str], monkeypatch) -> int:
    """``python path *argv``, in this process: the exit status of its ``__main__`` block."""
    monkeypatch.syspath_prepend(str(path.parent))
    monkeypatch.setattr(sys, "argv", [str(path), *argv])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(path), run_name="__main__")
    code = done.value.code
    return 0 if code is None else code if isinstance(code, int) else 1


def _call(path: Path, argv: list[str], monkeypatch) -> int:
    """``main(argv)`` of the script; a forwarder's through its ``__main__`` block, which adds
    its own arguments (the subcommand) to ``heli_jax.cli.main``'s."""
    if _forwards(path):
        return _run_as_main(path, argv, monkeypatch)
    return _load(path, monkeypatch).main(argv)


def _one_line(text: str) -> str:
    assert text.endswith("\n") and text.count("\n") == 1, repr(text)
    return text[:-1]


def _only_line(capsys, folder: Path) -> str:
    """The one stderr line of a refused run, which printed nothing on stdout and wrote
    nothing in ``folder``."""
    out, err = capsys.readouterr()
    assert out == "" and list(folder.iterdir()) == []
    return _one_line(err)


def test_the_scripts_are_found():
    names = {f"{p.parent.name}/{p.stem}" for p in SCRIPTS}
    assert {
        "tuning/validate",
        "tuning/ladder",
        "experiments/cost_floor",
        "experiments/reproduce_paper",
        "experiments/robustness",
        "benchmarks/bench_simulate",
        "examples/run_user_models",
    } <= names
    assert not {"examples/coulomb_plant", "examples/__init__"} & names


@pytest.mark.parametrize("path", SCRIPTS, ids=IDS)
def test_an_unknown_option_is_one_line_and_exit_2(path, isolated, capsys, monkeypatch):
    assert _call(path, ["--no-such-option"], monkeypatch) == 2
    assert _only_line(capsys, isolated).startswith(f"{_program(path)}: error: ")


@pytest.mark.parametrize("path", SCRIPTS, ids=IDS)
def test_an_interrupt_is_one_line_and_exit_130(path, isolated, capsys, monkeypatch):
    def interrupted(self, args=None, namespace=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(heli_jax.scripting.ArgumentParser, "parse_args", interrupted)
    assert _call(path, [], monkeypatch) == 130
    assert _only_line(capsys, isolated).startswith(f"{_program(path)}: interrupted")


@pytest.mark.parametrize("path", SCRIPTS, ids=IDS)
def test_the_script_runs_through_heli_jax_scripting(path, isolated, monkeypatch):
    module = _load(path, monkeypatch)
    if _forwards(path):
        assert module.main is heli_jax.cli.main
    else:
        assert getattr(module.main, "program", None) == path.stem, "main is not made by script()"
    # the file ends with `if __name__ == "__main__": ... SystemExit(main(...))`
    last = ast.parse(path.read_text()).body[-1]
    assert isinstance(last, ast.If) and ast.unparse(last.test) == "__name__ == '__main__'"
    end = ast.unparse(last.body[-1])
    assert re.fullmatch(r"(raise SystemExit|sys\.exit)\(main\(.*\)\)", end), end


@pytest.mark.parametrize("path", SCRIPTS, ids=IDS)
def test_run_as_a_program_an_unknown_option_exits_2(path, isolated, capsys, monkeypatch):
    assert _run_as_main(path, ["--no-such-option"], monkeypatch) == 2
    assert _only_line(capsys, isolated).startswith(f"{_program(path)}: error: ")


_OUT_OPTION = re.compile(r'add_argument\(\s*"--out"')
WITH_OUT = [p for p in SCRIPTS if _OUT_OPTION.search(p.read_text()) or _forwards(p)]


@pytest.mark.parametrize("path", WITH_OUT, ids=[str(p.relative_to(ROOT)) for p in WITH_OUT])
def test_an_empty_out_is_refused_in_one_line(path, isolated, capsys, monkeypatch):
    """``--out ""`` named the working directory (``Path("")``) and wrote into it."""
    assert _call(path, ["--out", ""], monkeypatch) == 2
    line = _only_line(capsys, isolated)
    assert "--out" in line and "empty" in line


def test_the_cli_refuses_an_empty_out(isolated, capsys):
    for command in (["simulate"], ["paper"], ["montecarlo"], ["tune", "--config", "x.toml"]):
        assert heli_jax.cli.main([*command, "--out", ""]) == 2
        err = capsys.readouterr().err
        assert err.startswith("heli-jax: error: argument --out: '' is empty"), err
    assert list(isolated.iterdir()) == []


@pytest.mark.parametrize("path", SCRIPTS, ids=IDS)
def test_the_script_imports_heli_jax_first(path):
    """Its first import is ``heli_jax``, whose import sets up the Ctrl-C policy
    (``heli_jax.interrupts``) before JAX and the rest are imported."""
    import ast

    first = next(
        node
        for node in ast.parse(path.read_text()).body
        if isinstance(node, (ast.Import, ast.ImportFrom))
        and not (isinstance(node, ast.ImportFrom) and node.module == "__future__")
    )
    assert isinstance(first, ast.Import) and first.names[0].name == "heli_jax", path
