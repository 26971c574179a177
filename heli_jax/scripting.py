"""One entry point for every command-line program: the ``heli-jax`` command and the scripts
under ``tuning/``, ``experiments/`` and ``benchmarks/``.

Each program's ``main(argv) -> int`` is wrapped by ``script`` (or called through ``run``),
which gives them all the same boundary:

* a bad argument, a bad file or a refused output folder (``ValueError``, argparse's
  ``ArgumentTypeError``, ``OverflowError``, ``OSError``, ``MemoryError``) prints one line,
  ``<program>: error: <message>``, on stderr and returns 2, no traceback;
* Ctrl-C prints ``<program>: interrupted`` (with the program's resume hint, e.g. ``; run
  again to resume``) and ends with 130: in a command process at once, whatever it is
  doing (``heli_jax.interrupts``); called in-process, as a ``KeyboardInterrupt`` that
  closes the progress bars and returns 130;
* anything else is a defect and keeps its traceback.

Before the body runs, JAX's persistent compilation cache is turned on
(``heli_jax.compilation_cache``: ``HELI_JAX_CACHE`` moves or disables it).

``ArgumentParser`` is argparse's parser with its errors raised as ``ValueError`` (argparse
itself prints a usage block and exits), so that they take the same one-line path.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["ArgumentParser", "ERRORS", "one_line", "path_arg", "run", "script"]

ERRORS = (ValueError, argparse.ArgumentTypeError, OverflowError, OSError, MemoryError)
"""The exceptions a program answers with one line and exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose parse errors raise ``ValueError(message)``."""

    def error(self, message):
        raise ValueError(message)


def path_arg(text: str) -> Path:
    """argparse ``type`` of a file or folder option (``--out``): a ``Path``, refusing an
    empty name (``Path("")`` is the working directory, which nobody means by it)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is empty; give a file or folder name")
    return Path(text)


def one_line(err: BaseException) -> str:
    """The message of ``err`` on one line; an ``OSError`` as its reason and path(s), a
    ``MemoryError`` with what to do about it."""
    if isinstance(err, OSError) and err.filename is not None:
        text = f"{err.strerror or err}: {os.fsdecode(err.filename)}"
        if err.filename2 is not None:
            text += f" -> {os.fsdecode(err.filename2)}"
    elif isinstance(err, MemoryError):
        text = f"out of memory{f' ({err})' if str(err) else ''}; use fewer runs or a smaller chunk"
    else:
        text = str(err) or type(err).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def run(
    name: str,
    body: Callable[[list[str]], int | None],
    argv: Sequence[str] | None = None,
    *,
    resume_hint: str | Callable[[list[str]], str | None] | None = None,
) -> int:
    """Call ``body(argv)`` inside the boundary of the module docstring.

    Args:
      name: the program's name at the start of its messages (``heli-jax``, ``ladder``).
      body: the program; returns its exit status (``None`` for 0).
      argv: the arguments (default ``sys.argv[1:]``).
      resume_hint: what to print after ``interrupted`` (e.g. ``"run again to resume"``), or
        a function of ``argv`` giving it (``None``: the program does not resume).

    Returns:
      ``body``'s status; 2 for an error of the input or the file system; 130 if interrupted.
    """
    from heli_jax import compilation_cache, devices, interrupts, progress

    argv = sys.argv[1:] if argv is None else list(argv)
    hint_of = resume_hint
    interrupts.running(name, hint_of(argv) if callable(hint_of) else hint_of)
    try:
        if devices.environment_error is not None:
            raise ValueError(devices.environment_error)
        compilation_cache.enable()
        status = body(argv)
    except KeyboardInterrupt:  # in-process; a command process: heli_jax.interrupts
        progress.close_all()
        hint = resume_hint(argv) if callable(resume_hint) else resume_hint
        print(f"{name}: interrupted{f'; {hint}' if hint else ''}", file=sys.stderr, flush=True)
        return 130
    except ERRORS as err:
        progress.close_all()
        print(f"{name}: error: {one_line(err)}", file=sys.stderr, flush=True)
        return 2
    finally:
        progress.close_all()
        interrupts.done()
    return 0 if status is None else int(status)


def script(name: str, *, resume_hint: str | Callable | None = None):
    """Decorator: ``main(argv) -> int`` called through ``run(name, main, argv, ...)``.

    ``@script("validate", resume_hint="run again to resume")`` above ``def main(argv)``;
    the script ends with ``raise SystemExit(main())``.
    """

    def wrap(main):
        @functools.wraps(main)
        def entry(argv: Sequence[str] | None = None) -> int:
            return run(name, main, argv, resume_hint=resume_hint)

        entry.program = name
        return entry

    return wrap
