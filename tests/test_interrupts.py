"""Ctrl-C in a command (``heli_jax.interrupts``): SIGINT at any moment of a ``heli-jax``
process, through JAX's import, tracing, compilation, the run and its writes, ends it with
exit status 130 and one line on stderr (no traceback, no death by a signal), and the
resumed command ends with the files of an uninterrupted one, bitwise.

The harness (slow) sends ``INTERRUPTS`` SIGINTs to each of ``simulate``, ``montecarlo``
and ``tune``, at times drawn from ``numpy.random.default_rng(seed)`` uniformly over the
measured duration of an uninterrupted process of the command with its programs in the
compilation cache, as every interrupted one but the first finds them (the import included,
the interpreter's own first ``STARTUP`` s not: a SIGINT that still lands in the
interpreter's start or before the package's first lines hold it, as on a loaded machine,
is Python's before any line of the program runs (``before_the_hold``); it is logged and the
attempt is made again, uncounted); after
each, the command is started again (``--resume`` where it resumes), and after the last it
runs to its end. The default tests check the policy's parts in-process and one SIGINT
during the import."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from heli_jax import interrupts

STARTUP = 0.1
"""s: the interpreter's own start (``site``, the editable install's path hook, ~20 ms here)
comes before any line of heli_jax runs; a SIGINT there is Python's (its fatal error)."""

IN_INTERPRETER_START = "Fatal Python error: init_import_site"
"""What a process that a SIGINT stopped in the interpreter's own start prints."""

PACKAGE_INIT = Path(interrupts.__file__).with_name("__init__.py")
HOLD_LINE = next(
    n
    for n, line in enumerate(PACKAGE_INIT.read_text().splitlines(), 1)
    if "_signal.signal(_signal.SIGINT" in line
)
"""The line of ``heli_jax/__init__.py`` from which the package holds SIGINT."""


def before_the_hold(returncode: int, stderr: str) -> bool:
    """Whether a process ended by a SIGINT that came before any line of heli_jax could
    hold it: Python's fatal error in its own start, or a ``KeyboardInterrupt`` raised in
    the import machinery (no heli_jax frame) or in the first lines of the package's
    ``__init__`` (up to ``HOLD_LINE``). Nothing of the program ran: not a failure of the
    policy, and nothing was written."""
    if returncode == 130:
        return False
    if IN_INTERPRETER_START in stderr:
        return True
    if not stderr.rstrip().endswith("KeyboardInterrupt"):
        return False
    package = str(PACKAGE_INIT.parent)
    frames = [line.strip() for line in stderr.splitlines() if line.strip().startswith("File ")]
    ours = [f for f in frames if package in f]
    init = f'File "{PACKAGE_INIT}", line '
    return all(f.startswith(init) and int(f[len(init) :].split(",")[0]) <= HOLD_LINE for f in ours)


INTERRUPTS = 17  # per command and seed: 3 commands x 2 seeds x 17 = 102
SEEDS = (0, 1)

TUNE_TOML = """
[simulation]
t_final = 1.0

[tunable]
names = ["k", "Gamma_w"]

[optimiser]
name = "adam"
steps = 6
learning_rate = 0.05

[gradient]
mode = "smoothing"

[scenarios]
n_train = 8
n_validation = 4
validate_every = 2
"""

COMMANDS = {
    "simulate": (["simulate", "--t-final", "2"], False),
    "montecarlo": (["montecarlo", "--runs", "96", "--chunk-size", "16", "--t-final", "2"], True),
    "tune": (["tune", "--config", "{config}"], True),
}


def _start(argv, out: Path, resume: bool, cwd: Path) -> subprocess.Popen:
    command = [sys.executable, "-m", "heli_jax.cli", *argv, "--out", str(out)]
    command += [] if argv[0] == "simulate" else ["--quiet"]
    return subprocess.Popen(
        command + (["--resume"] if resume else []),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env={**os.environ, "HELI_JAX_DEVICES": "1"},
    )


def _results(out: Path) -> dict:
    """The files of a finished command that an interruption must not change: all but the
    figures, the metadata (times, the command line), the tuning state (its history holds
    the wall times) and the wall-time column."""
    found = {}
    for path in sorted(out.rglob("*")):
        if not path.is_file() or path.suffix == ".png" or path.name == "metadata.json":
            continue
        if path.name.startswith("state"):  # its history holds wall times; its results:
            continue  # gains.json, final_gains.json, history.csv
        if path.name == "history.csv":
            with path.open() as f:
                found[path.name] = [
                    {k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)
                ]
        elif path.name in ("summary.csv", "results.npz", "gains.json", "final_gains.json"):
            found[path.name] = path.read_bytes()
        elif path.suffix in (".csv", ".json", ".npz") and "chunks" not in path.parts:
            found[path.name] = path.read_bytes()
    return found


def test_a_command_process_handles_sigint_and_a_test_process_does_not():
    assert not interrupts.entry_point()  # pytest: KeyboardInterrupt stays Python's
    assert signal.getsignal(signal.SIGINT) is not interrupts._ignore
    assert interrupts.install() is False


HOOK = """
import os, signal, sys
sys.argv = [{argv0!r}]
class SignalAtTheImportOfInterrupts:  # the SIGINT comes before the policy is installed
    def find_spec(self, name, path=None, target=None):
        if name == "heli_jax.interrupts":
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, SignalAtTheImportOfInterrupts())
import heli_jax
print("imported")
"""


@pytest.mark.parametrize("argv0", ["heli-jax", "mine.py"])
def test_sigint_held_from_the_package_first_line(argv0, tmp_path):
    """A SIGINT after the package's first lines but before ``interrupts.install``: a
    command ends as interrupted (130, one line); a user's program gets Python's own
    ``KeyboardInterrupt``, raised again once its handler is back. The child starts with
    SIGINT's default action (a pytest-xdist worker ignores SIGINT, and a child inherits
    that: Python then leaves it ignored, and so does heli_jax)."""
    proc = subprocess.run(
        [sys.executable, "-c", HOOK.format(argv0=argv0)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert "imported" not in proc.stdout
    if argv0 == "heli-jax":
        assert proc.returncode == 130 and proc.stderr == "heli-jax: interrupted\n", proc.stderr
    else:
        assert proc.returncode == -signal.SIGINT, proc.stderr
        assert proc.stderr.rstrip().endswith("KeyboardInterrupt")
        assert not before_the_hold(proc.returncode, proc.stderr)  # it came after the hold


def test_install_gives_a_user_program_its_handler_back_and_the_held_signal():
    calls = []
    mine = lambda signum, frame: calls.append(signum)  # noqa: E731
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert interrupts.install([signal.SIGINT], mine) is False
        assert signal.getsignal(signal.SIGINT) is mine and calls == [signal.SIGINT]
        assert interrupts.install([], signal.SIG_IGN) is False
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_before_the_hold_tells_the_interpreter_start_from_the_program():
    head = 'Traceback (most recent call last):\n  File "<frozen runpy>", line 189, in _run\n'
    ours = f'  File "{PACKAGE_INIT}", line {{}}, in <module>\n    x\nKeyboardInterrupt\n'
    assert before_the_hold(-2, head + "KeyboardInterrupt\n")
    assert before_the_hold(-2, head + ours.format(HOLD_LINE))
    assert not before_the_hold(-2, head + ours.format(HOLD_LINE + 1))
    loop = f'  File "{PACKAGE_INIT.with_name("rollout.py")}", line 3, in f\n'
    assert not before_the_hold(-2, head + loop + "KeyboardInterrupt\n")
    assert before_the_hold(-6, "Fatal Python error: init_import_site: Failed to import")
    assert not before_the_hold(130, "heli-jax: interrupted\n")


def _interrupted(start):
    """``(proc, stdout, stderr)`` of a process from ``start()`` sent SIGINT 0.3 s after its
    start; one whose SIGINT came before the package's first lines (``before_the_hold``: a
    loaded machine starts the interpreter slower) is started again, the delay doubled."""
    delay = 0.3
    for _ in range(5):
        proc = start()
        time.sleep(delay)  # importing JAX: before any output folder exists
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        if not before_the_hold(proc.returncode, stderr):
            break
        delay *= 2
    return proc, stdout, stderr


def test_sigint_while_jax_imports_is_one_line_and_130(tmp_path):
    proc, stdout, stderr = _interrupted(
        lambda: _start(["simulate", "--t-final", "0.1"], tmp_path / "out", False, tmp_path)
    )
    assert proc.returncode == 130, stderr
    assert stderr == "heli-jax: interrupted\n" and stdout == ""
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("script", ["tuning/validate.py", "benchmarks/bench_simulate.py"])
def test_sigint_while_a_script_imports_is_one_line_and_130(script, tmp_path):
    path = Path(__file__).resolve().parents[1] / script
    proc, stdout, stderr = _interrupted(
        lambda: subprocess.Popen(
            [sys.executable, str(path), "--help"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
    )
    assert proc.returncode == 130, stderr
    assert stderr == f"{path.stem}: interrupted\n" and stdout == ""


@pytest.mark.slow
@pytest.mark.parametrize("name", list(COMMANDS))
def test_sigint_at_random_times_then_resume_equals_an_uninterrupted_run(name, tmp_path):
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    template, resumable = COMMANDS[name]
    argv = [a.format(config=config) for a in template]
    ref = _start(argv, tmp_path / "reference", False, tmp_path)
    stdout, stderr = ref.communicate(timeout=600)
    assert ref.returncode == 0, stderr
    want = _results(tmp_path / "reference")
    assert want
    start = time.perf_counter()  # the interrupted runs find the programs compiled: as this
    warm = _start(argv, tmp_path / "warm", False, tmp_path)
    stdout, stderr = warm.communicate(timeout=600)
    total = time.perf_counter() - start
    assert warm.returncode == 0, stderr
    assert _results(tmp_path / "warm") == want
    log, interrupted = [], 0
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        episode, started, count = 0, False, 0
        while True:
            out = tmp_path / f"seed_{seed}_{episode}"
            proc = _start(argv, out, resumable and started, tmp_path)
            was_started, started = started, True
            delay = rng.uniform(STARTUP, total) if count < INTERRUPTS else None
            if delay is not None:
                time.sleep(delay)
                proc.send_signal(signal.SIGINT)
            stdout, stderr = proc.communicate(timeout=600)
            assert delay is not None or proc.returncode == 0, (seed, episode, stderr, log)
            if proc.returncode == 0:  # the end, or it ended before the signal
                assert _results(out) == want, (seed, episode, log)
                log.append((seed, episode, "ended"))
                if delay is None:
                    break
                episode, started = episode + 1, False
                continue
            if before_the_hold(proc.returncode, stderr):
                log.append((seed, episode, f"{delay:.2f} s, before the package's first lines"))
                started = was_started  # it wrote nothing: the same attempt again
                continue
            log.append((seed, episode, f"{delay:.2f} s"))
            if proc.returncode != 130:
                print(f"after {delay:.2f} s, exit status {proc.returncode}:\n{stderr}")
            assert proc.returncode == 130, (delay, stderr)
            assert stderr.count("\n") == 1 and stderr.startswith("heli-jax: interrupted"), stderr
            assert "Traceback" not in stderr and stdout == ""
            count += 1
        interrupted += count
    assert interrupted == INTERRUPTS * len(SEEDS)
    print(name, f"uninterrupted {total:.1f} s;", log)
