"""The boundary of a user's code: a controller, plant, tuning strategy or specification of
the user's that raises is named, in one line, instead of a traceback through the library.

``user_call(owner, part, fn, *args)`` calls ``fn`` (e.g. ``controller.law``); when
``owner`` holds a function of the user's (one not defined in ``heli_jax``) and ``fn``
raises, the error becomes a ``UserCodeError`` (a ``ValueError``):

    controller 'mine:STSMC': law raised RuntimeError: boom

which a command prints as its one-line error (exit status 2; ``heli_jax.scripting``). The
user's exception is its ``__cause__``: ``--traceback`` (or ``HELI_JAX_TRACEBACK=1``) prints
the user's own frames above the line. A built-in that raises is a defect of the library and
keeps its traceback. Calls happen when the loop is traced (an abstract trace before any
command writes: ``rollout.check_loop``), so a failing user function stops a command before
its output folder is claimed.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import jax.numpy as jnp

__all__ = ["UserCodeError", "describe_value", "is_array", "user_call"]


class UserCodeError(ValueError):
    """A user's controller, plant or strategy raised (its exception is ``__cause__``)."""


def _functions(owner) -> list:
    """The callables an owner holds (a dataclass's or NamedTuple's fields, or those its
    class names in ``FUNCTIONS``), or itself."""
    fields = (
        getattr(owner, "__dataclass_fields__", None)
        or getattr(owner, "_fields", ())
        or getattr(owner, "FUNCTIONS", ())
    )
    found = [getattr(owner, f) for f in fields]
    return [f for f in found if callable(f)] or [owner]


def _builtin(owner) -> bool:
    """Whether every function of ``owner`` is the library's own (``heli_jax.*``): then a
    failure is a defect of the library and keeps its traceback."""
    modules = {getattr(f, "__module__", None) or "" for f in _functions(owner)}
    return all(m == "heli_jax" or m.startswith("heli_jax.") for m in modules)


def describe(owner) -> str:
    """``controller 'module:attribute'`` (or ``plant``, ``strategy``, ``spec``): the kind
    and the name a file would load it by (its ``name`` when it is no module attribute)."""
    kind = type(owner).__name__.lower()
    for module in dict.fromkeys(getattr(f, "__module__", None) for f in _functions(owner)):
        found = sys.modules.get(module) if module else None
        for attribute, value in vars(found).items() if found is not None else ():
            if value is owner:
                return f"{kind} {module + ':' + attribute!r}"
    return f"{kind} {getattr(owner, 'name', owner)!r}"


def _one_line(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def user_call(owner, part: str, fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)``, its failure named by ``owner`` and ``part`` (module
    docstring). Built-in owners are called as they are."""
    if _builtin(owner):
        return fn(*args, **kwargs)
    try:
        return fn(*args, **kwargs)
    except UserCodeError:
        raise
    except Exception as err:  # noqa: BLE001 (anything a user's function raises)
        raise UserCodeError(
            f"{describe(owner)}: {part} raised {type(err).__name__}: {_one_line(err)}"
        ) from err


def describe_value(value) -> str:
    """What a user's function returned, for an error message: ``float64 (3,)``, ``a Python
    float``, ``a tuple``."""
    if isinstance(value, (int, float, complex)):
        return f"a Python {type(value).__name__}"
    if hasattr(value, "shape"):
        return f"{jnp.result_type(value)} {jnp.shape(value)}"
    return f"a {type(value).__name__}"


def is_array(value, shape: tuple, dtype=None) -> bool:
    """Whether a user's output ``value`` is an array of ``shape`` (and of ``dtype`` where
    given): the test of every contract check, nothing broadcast or cast."""
    return (
        hasattr(value, "shape")
        and jnp.shape(value) == shape
        and (dtype is None or jnp.result_type(value) == dtype)
    )
