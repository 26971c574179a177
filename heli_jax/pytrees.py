"""Parameter pytrees: plant parameters, gains and states of any pytree, leaves named by path.

A plant's params, a controller's gains and an actuator's parameters may be any JAX pytree:
a NamedTuple (the AERO's ``PlantParams``), nested NamedTuples (``FricParams(base:
PlantParams, c)``), dicts, dataclasses registered as pytrees. Each leaf is named by its
path, the attribute names, dict keys and sequence indices on the way to it joined by
``"."``: ``"Jp"`` in a ``PlantParams``, ``"base.Jp"`` and ``"c"`` in a ``FricParams``,
``"d"`` in ``{"d": 0.3}``. ``Plant.uncertain``, ``Controller.shapes`` / ``rules`` and
``Uncertainty`` name leaves by these paths.

A tuple or list of numbers (a NamedTuple default such as ``q = (0.09, 0.03)``) is one leaf,
one array, not a node; so are ``None`` and an empty container below the top (``Jp={}``),
which the checks then refuse as not numeric instead of losing the parameter.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import numpy as np

__all__ = ["is_leaf", "path_name", "named_leaves", "paths", "map_named", "replace", "get"]


def _scalars(value, depth: int = 0) -> bool:
    """Whether a non-empty (nested) list/tuple holds only scalars (numbers, 0-d arrays)."""
    if depth > 32 or not value or hasattr(value, "_fields"):
        return False
    for v in value:
        if isinstance(v, (tuple, list)):
            if not _scalars(v, depth + 1):
                return False
        elif not (isinstance(v, (int, float, np.number, np.bool_)) or np.shape(v) == ()):
            return False
    return True


def is_leaf(value) -> bool:
    """Whether ``value`` is one leaf of a parameter pytree: ``None``, an empty dict, list
    or tuple, or a plain tuple or list of numbers (an array written as a sequence);
    ``jax``'s own leaves otherwise."""
    if value is None or (isinstance(value, (dict, tuple, list)) and len(value) == 0):
        return True
    if isinstance(value, (tuple, list)) and not hasattr(value, "_fields"):
        try:
            return _scalars(value)
        except TypeError:
            return False
    return False


def _key_name(key) -> str:
    for attr in ("name", "key", "idx"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return str(key)


def path_name(path) -> str:
    """The ``"."``-joined name of a ``jax.tree_util`` key path (``"base.Jp"``)."""
    return ".".join(_key_name(k) for k in path)


def named_leaves(tree) -> list[tuple[str, object]]:
    """``[(path, leaf), ...]`` in the tree's flattening order (none for an empty tree)."""
    if isinstance(tree, (dict, tuple, list)) and len(tree) == 0:
        return []
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree, is_leaf=is_leaf)
    return [(path_name(p), v) for p, v in leaves]


def paths(tree) -> tuple[str, ...]:
    """The paths of the leaves of ``tree``, in its flattening order."""
    return tuple(name for name, _ in named_leaves(tree))


def map_named(fn: Callable, tree):
    """``tree`` with each leaf replaced by ``fn(path, leaf)``."""
    if isinstance(tree, (dict, tuple, list)) and len(tree) == 0:
        return tree
    return jax.tree_util.tree_map_with_path(lambda p, v: fn(path_name(p), v), tree, is_leaf=is_leaf)


def replace(tree, updates: Mapping[str, object]):
    """``tree`` with the leaves that ``updates`` names (by path) replaced.

    Raises:
      ValueError: ``updates`` names a path that ``tree`` does not have.
    """
    known = paths(tree)
    for name in updates:
        if name not in known:
            raise ValueError(f"unknown parameter {name!r}; choose from {list(known)}")
    return map_named(lambda n, v: updates[n] if n in updates else v, tree)


def get(tree, name: str, default=None):
    """The leaf of ``tree`` at path ``name``, or ``default``."""
    return dict(named_leaves(tree)).get(name, default)
