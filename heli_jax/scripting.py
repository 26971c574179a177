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

``--traceback`` anywhere in the arguments (or ``HELI_JAX_TRACEBACK=1``) prints, above the
one line, the frames of the user's own code that failed (``user_frames``: a controller,
plant or strategy module of theirs; ``heli_jax.user_code``).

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

__all__ = [
    "ArgumentParser",
    "ERRORS",
    "TRACEBACK_ENV",
    "one_line",
    "path_arg",
    "run",
    "script",
    "user_frames",
]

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


TRACEBACK_ENV = "HELI_JAX_TRACEBACK"
"""Environment variable: set (not ``0``), an error prints the frames of the user's code
above its one line, as ``--traceback`` does."""

_PACKAGE = str(Path(__file__).resolve().parent)


def _in_library(filename: str) -> bool:
    return filename.startswith((_PACKAGE, "<frozen ")) or "site-packages" in filename


def user_frames(err: BaseException) -> str:
    """The traceback of ``err`` (and of its causes) without the frames of heli_jax, JAX and
    the other installed packages: the frames of the user's own files, where their code
    failed; empty when none is left."""
    import traceback

    parts = []
    while err is not None:
        frames = [f for f in traceback.extract_tb(err.__traceback__) if not _in_library(f.filename)]
        if frames:
            lines = traceback.format_list(frames)
            parts.append("".join(lines) + f"{type(err).__name__}: {err}\n")
        err = err.__cause__
    if not parts:
        return ""
    return "Traceback (the user's frames, most recent call last):\n" + "".join(reversed(parts))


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
    show_frames = "--traceback" in argv or os.environ.get(TRACEBACK_ENV, "") not in ("", "0")
    argv = [a for a in argv if a != "--traceback"]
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
        if show_frames:
            print(user_frames(err), end="", file=sys.stderr)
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
