"""Ctrl-C in a ``heli-jax`` command or script: one line, exit status 130, whatever the
process is doing at that moment (importing JAX, tracing, compiling, simulating, writing).

Python turns SIGINT into a ``KeyboardInterrupt`` at the next bytecode the main thread runs.
Inside JAX that can be in the middle of a C++ call back into Python (tracing, a pytree
walk), which leaves XLA's state torn: the process may then die of signal 11, print a
traceback from deep inside JAX, or keep compiling until XLA returns. So a command
process handles SIGINT another way, set up by ``install`` when ``heli_jax`` is imported
(before JAX is; the package's first lines hold a SIGINT that comes before ``install``):

* SIGINT's Python handler does nothing; Python's C-level handler still writes the signal
  number to the wake-up pipe (``signal.set_wakeup_fd``) at once, whatever the main thread
  is doing;
* a watcher thread reads that pipe, ends a terminal progress bar's line, prints
  ``<program>: interrupted`` (with the resume hint of the running program, e.g. ``;
  resume with --resume``) on stderr and ends the process with ``os._exit(130)``: no
  interpreter teardown, so nothing of JAX's runs after the interrupt;
* once the program's body has returned (``done``), SIGINT is ignored: the work is done,
  and the exit status stays the program's.

Nothing is lost by ending there: every output is written atomically (a temporary file,
then a rename), so an interrupted job leaves its last complete chunk or checkpoint, as
after SIGKILL, and ``--resume`` continues from it (``tests/test_interrupts.py`` sends
SIGINT at random times through import, compilation, the run and its writes, and checks
exit 130, one line, and a resume equal to an uninterrupted run).

A program run in-process (``main(argv)`` from Python, a test) has no watcher: a
``KeyboardInterrupt`` there takes ``heli_jax.scripting.run``'s path (one line, 130).
A user's own program that imports ``heli_jax`` keeps Python's default behaviour.

This module imports nothing of JAX.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path

__all__ = ["done", "entry_point", "install", "running"]

_SCRIPT_FOLDERS = ("tuning", "experiments", "benchmarks", "examples")
_program: dict = {"name": None, "hint": None}
_installed = False


def entry_point() -> bool:
    """Whether this process is ``heli-jax`` (``python -m heli_jax.cli``) or one of the
    project's scripts (``tuning/``, ``experiments/``, ``benchmarks/``, ``examples/``
    beside the package)."""
    program = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path()
    # "-m": while ``python -m heli_jax.cli`` imports the package, argv[0] is still "-m"
    if sys.argv[:1] == ["-m"] or program.name == "heli-jax":
        return True
    root = Path(__file__).resolve().parent.parent
    try:
        folder = program.resolve().parent
    except OSError:
        return False
    return folder.parent == root and folder.name in _SCRIPT_FOLDERS


def _default_name() -> str:
    program = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path("heli-jax")
    if sys.argv[:1] == ["-m"] or program.name in ("heli-jax", "cli.py", "__main__.py"):
        return "heli-jax"
    return program.stem


def running(name: str, hint: str | None) -> None:
    """Name the program now running and its resume hint (``scripting.run`` calls it), for
    the watcher's message."""
    _program.update(name=name, hint=hint)


def done() -> None:
    """The program's body has returned: from now on SIGINT is ignored, so that the
    interpreter's teardown (when Python sets its signals back to their default actions)
    cannot turn a finished command into a death by SIGINT. A no-op without ``install``."""
    if _installed:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _ignore(signum, frame) -> None:  # the watcher thread acts on SIGINT
    pass


def _interrupted() -> None:
    name = _program["name"] or _default_name()
    hint = _program["hint"]
    line = f"{name}: interrupted{f'; {hint}' if hint else ''}\n"
    progress = sys.modules.get("heli_jax.progress")  # no import from this thread
    if progress is not None and progress._OPEN:
        line = "\n" + line  # end a terminal bar's line; it stays as it was last drawn
    try:
        sys.stdout.flush()
    except Exception:  # noqa: BLE001 (a closed or broken stdout: nothing more to save)
        pass
    os.write(2, line.encode())
    os._exit(130)


def _watch(read_fd: int) -> None:
    while True:
        try:
            data = os.read(read_fd, 64)
        except InterruptedError:
            continue
        if not data:
            return
        if signal.SIGINT in data:
            _interrupted()


def install(held: list | None = None, before=None) -> bool:
    """Set up the interrupt policy of the module docstring in this process, once, if it
    is a command or script of the project (``entry_point``) and this is its main thread.

    ``heli_jax/__init__.py`` holds SIGINT from its first line on, before this module is
    even loaded: ``held`` lists the signals that came meanwhile and ``before`` is the
    handler it replaced (``None``: nothing was held). A command interrupted meanwhile
    ends here, as the watcher would have ended it; any other process gets ``before``
    back, and a held SIGINT is raised again for it (a ``KeyboardInterrupt`` by Python's
    default), so that a user's program sees no difference.

    Returns:
      Whether the policy is (now) in place.
    """
    global _installed
    if _installed:
        return True
    if not entry_point() or threading.current_thread() is not threading.main_thread():
        if before is not None:
            signal.signal(signal.SIGINT, before)
            if held:
                signal.raise_signal(signal.SIGINT)
        return False
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    signal.signal(signal.SIGINT, _ignore)
    threading.Thread(target=_watch, args=(read_fd,), name="heli_jax-interrupt", daemon=True).start()
    _installed = True
    if held:
        _interrupted()
    return True
