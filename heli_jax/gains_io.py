"""Gains files: ``save_gains`` / ``load_gains`` (JSON), for any controller.

Format (``tuning/results/robust_gains.json`` is one)::

    {
      "controller": "proposed",          # a built-in name or "package.module:attribute"
      "type": "Gains",                   # the gains NamedTuple's type name
      "gains": {"k": [50.0, 50.0], "K2": [60.0, 60.0], "gamma": 1.0, ...},
      "info": {...}                      # optional: how the gains were made
    }

Fields missing from ``"gains"`` take the controller's defaults; an unknown field, a
non-numeric value, a value of the wrong shape or one outside the controller's rules is
an error that names it. A file without ``"controller"`` (written before controllers were
objects) holds the paper's ``Gains``. Gains that nest (any pytree, ``heli_jax.pytrees``)
are written by leaf path (``"outer.Kp"``). A controller without ``default_gains`` reads
its gains as a dict, leaf path -> array, every leaf given (``"type": "dict"``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from heli_jax.config import check_pytree, check_real, show_value
from heli_jax.controllers import resolve_controller, spec_of
from heli_jax.outputs import atomic_write_text, to_jsonable
from heli_jax.pytrees import get, named_leaves, paths, replace

__all__ = ["save_gains", "load_gains", "gains_from_dict", "gains_to_dict", "file_controller"]


def gains_to_dict(gains) -> dict:
    """``{leaf path: number or nested list}`` of a gains pytree (plain JSON)."""
    return {f: to_jsonable(np.asarray(v, float)) for f, v in named_leaves(gains)}


def save_gains(
    path: str | os.PathLike, gains, info: dict | None = None, *, controller="proposed"
) -> None:
    """Write ``gains`` of ``controller`` (and optional JSON-able ``info``) atomically.

    Args:
      path: the file.
      gains: the controller's gains NamedTuple.
      info: optional description of how the gains were made.
      controller: a built-in name, ``"package.module:attribute"`` or a ``Controller``
        (stored by name: its built-in name, or its ``module:attribute`` if it is a
        module-level object of an importable module).

    Raises:
      ValueError: ``gains`` is not of the controller's gains type, or would not load
        (``load_gains``'s checks, run before writing: a non-finite value, a wrong shape, a
        value outside the controller's rules); ``info`` is not JSON-able; the file cannot
        be written (naming it).
    """
    if info is not None and not isinstance(info, dict):
        raise ValueError(f"info must be a dict or None, got {type(info).__name__}")
    obj = resolve_controller(controller)
    obj.check_gains(gains)
    values = gains_to_dict(gains)
    gains_from_dict(values, source=f"gains to save to {str(path)!r}", controller=obj)
    doc = {
        "controller": controller if isinstance(controller, str) else spec_of(obj),
        "type": type(gains).__name__,
        "gains": values,
    }
    try:
        if info is not None:
            doc["info"] = to_jsonable(info)
        text = json.dumps(doc, indent=2) + "\n"
    except (TypeError, ValueError) as err:
        raise ValueError(f"info is not JSON-able ({type(err).__name__}: {err})") from None
    try:
        atomic_write_text(path, text)
    except OSError as err:
        raise ValueError(f"cannot write gains file {str(path)!r}: {err}") from None


def _is_number(v) -> bool:
    """A finite real number (``config.check_real``: not a bool, not a string, and not an
    integer too large for a float, such as a 401-digit one in a hand-written file)."""
    try:
        check_real("value", v)
    except ValueError:
        return False
    return True


def _numbers(value) -> bool:
    """A finite number or a (nested) non-empty list of them."""
    if isinstance(value, list):
        return bool(value) and all(_numbers(v) for v in value)
    return _is_number(value)


def gains_from_dict(values: dict, source: str = "gains", controller="proposed"):
    """The gains of ``controller`` from a mapping of field -> number or (nested) list.

    Fields (leaf paths) not given keep the controller's defaults. Each value must have the
    shape of the default (or, for a per-axis field, be one number for both axes). A
    controller without defaults gets a dict of the values given (``Controller.shapes``
    and ``rules`` checked).

    Raises:
      ValueError: naming ``source`` and the offending field.
    """
    obj = resolve_controller(controller)
    if not isinstance(values, dict):
        raise ValueError(f"{source} must be a mapping of gain names to values")
    if obj.default_gains is None:
        defaults = None
        fields = tuple(values) if obj.shapes is None else tuple(obj.shapes)
    else:
        defaults = obj.defaults(f"{source}")
        fields = paths(defaults)
    unknown = sorted((k for k in values if k not in fields), key=repr)
    if unknown:
        raise ValueError(
            f"{source}: unknown gain {unknown[0]!r} for controller {obj.name!r}"
            f"{_nearest(unknown[0], fields)}; choose from {', '.join(fields)}"
        )
    shapes = obj.shapes
    updates = {}
    for name, value in values.items():
        if not _numbers(value):
            raise ValueError(
                f"{source}: {name}={show_value(value)} must be a finite number or a list of them"
            )
        try:
            array = np.asarray(value, float)
        except ValueError:  # nested lists of different lengths
            raise ValueError(
                f"{source}: {name}={show_value(value)} must be a number or a list of one shape"
            ) from None
        if shapes is not None:
            allowed = set(shapes.get(name, ((),)))
        else:
            allowed = {array.shape if defaults is None else np.shape(get(defaults, name)), ()}
        if array.shape not in allowed:
            raise ValueError(
                f"{source}: {name}={value!r} has shape {array.shape}; expected one of "
                f"{sorted(allowed)}"
            )
        updates[name] = array
    if defaults is None:
        missing = [f for f in fields if f not in updates]
        if missing:
            raise ValueError(
                f"{source}: gain {missing[0]!r} of controller {obj.name!r} is missing (a "
                "controller without default_gains takes every gain from the file)"
            )
        gains = updates
    else:
        gains = replace(defaults, updates)
    check_pytree(source, gains, shapes, obj.rules)
    return gains


_KEYS = ("controller", "type", "gains", "info")
"""The top-level keys of a gains file."""


def _nearest(name, choices) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``choices``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(str(name), list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _read(path: Path) -> dict:
    where = f"gains file {str(path)!r}"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{where} cannot be read: {err}") from None
    except (ValueError, RecursionError) as err:  # JSONDecodeError, too many digits, nesting
        raise ValueError(f"{where} is not valid JSON: {err}") from None
    if not isinstance(doc, dict):
        raise ValueError(f'{where} must be a JSON object with a "gains" mapping')
    unknown = [k for k in doc if k not in _KEYS]
    if unknown:
        raise ValueError(
            f"{where}: unknown key {unknown[0]!r}{_nearest(unknown[0], _KEYS)}; a gains file "
            f"holds {', '.join(map(repr, _KEYS))}"
        )
    if not isinstance(doc.get("gains"), dict):
        raise ValueError(f'{where} must be a JSON object with a "gains" mapping')
    named = doc.get("controller", "proposed")
    if not isinstance(named, str):
        raise ValueError(f'{where}: "controller"={named!r} must be a string')
    return doc


def file_controller(path: str | os.PathLike) -> str:
    """The controller a gains file names (``"proposed"`` for a file that names none)."""
    return _read(Path(path)).get("controller", "proposed")


def load_gains(path: str | os.PathLike, controller=None):
    """Read a gains file written by ``save_gains`` (or by hand, see the module docstring).

    Args:
      path: the file.
      controller: the controller the gains are for; default the one the file names.
        When given, it must be the one the file names (when it names one).

    Returns:
      The controller's gains (of its ``default_gains`` type, else a dict).

    Raises:
      ValueError: a missing or unreadable file, malformed JSON, an unknown or other
        controller, a wrong ``type``, or an invalid gain (named).
    """
    path = Path(path)
    where = f"gains file {str(path)!r}"
    doc = _read(path)
    named = doc.get("controller", "proposed")
    obj = resolve_controller(named, field=f"{where}: controller")
    wanted = None if controller is None else resolve_controller(controller)
    if wanted is not None and wanted is not obj:
        raise ValueError(f"{where} holds gains of controller {named!r}, not of {wanted.name!r}")
    kind = "dict" if obj.default_gains is None else obj.defaults(where).__class__.__name__
    if doc.get("type", kind) != kind:
        raise ValueError(
            f'{where}: "type" is {doc.get("type")!r}; controller {named!r} takes {kind}'
        )
    return gains_from_dict(doc["gains"], source=where, controller=obj)
