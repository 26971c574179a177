"""The boundary of a user's code: a controller, plant, tuning strategy or specification of
the user's that raises is named, in one line, instead of a traceback through the library.

``user_call(owner, part, fn, *args)`` calls ``fn`` (e.g. ``controller.law``); when ``owner``
is not one of the library's built-ins and ``fn`` raises, the error becomes a
``UserCodeError`` (a ``ValueError``):

    controller 'mine:STSMC': law raised RuntimeError: boom

which a command prints as its one-line error (exit status 2; ``heli_jax.scripting``). The
user's exception is its ``__cause__``: ``--traceback`` (or ``HELI_JAX_TRACEBACK=1``) prints
the user's own frames above the line. A built-in that raises is a defect of the library and
keeps its traceback. Calls happen when the loop is traced (an abstract trace before any
command writes: ``rollout.check_loop``), so a failing user function stops a command before
its output folder is claimed.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["UserCodeError", "user_call"]


class UserCodeError(ValueError):
    """A user's controller, plant or strategy raised (its exception is ``__cause__``)."""


def _builtin(owner) -> bool:
    from heli_jax.controllers import CONTROLLERS
    from heli_jax.plant import PLANTS
    from heli_jax.specs import SPECS
    from heli_jax.tuning.strategies import STRATEGIES

    builtins = (*CONTROLLERS.values(), *PLANTS.values(), *SPECS.values(), *STRATEGIES.values())
    return any(owner is b for b in builtins)


def describe(owner) -> str:
    """``controller 'module:attribute'`` (or ``plant``, ``strategy``), as a file names it."""
    from heli_jax.controllers import spec_of
    from heli_jax.protocols import Controller, Plant

    if isinstance(owner, Controller):
        return f"controller {spec_of(owner)!r}"
    if isinstance(owner, Plant):
        return f"plant {spec_of(owner)!r}"
    return f"{type(owner).__name__.lower()} {getattr(owner, 'name', owner)!r}"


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
        from heli_jax.scripting import one_line

        raise UserCodeError(
            f"{describe(owner)}: {part} raised {type(err).__name__}: {one_line(err)}"
        ) from err
