"""Checks of scalar settings shared by every configuration object (``SimConfig``,
``Hardware``, ``Uncertainty``, ``CostWeights``, ``TuneConfig``, gains files): one notion of
"a finite real number", "an integer", "a bool", and one way of showing a bad value in a
message. No dependency on the rest of the package, so any module can use it.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["show_value", "is_finite_real", "check_real", "check_int", "check_bool"]


def show_value(value) -> str:
    """``repr(value)`` for a message: a huge integer as its digit count, a long text cut."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        value = int(value)
        if abs(value) >= 10**20:
            try:
                digits = len(str(abs(value)))
            except ValueError:  # beyond int's string-conversion limit
                digits = math.floor(value.bit_length() * math.log10(2)) + 1
            return f"{'-' if value < 0 else ''}<{digits}-digit integer>"
    try:
        text = repr(value)
    except ValueError:  # e.g. an integer inside a container beyond int's string limit
        return f"<{type(value).__name__}>"
    return text if len(text) <= 120 else f"{text[:100]}... ({len(text)} characters)"


def _is_real(value) -> bool:
    """A real number: a Python or NumPy int or float, not a bool (nor a str, None, ...)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_finite_real(value) -> bool:
    """Whether ``value`` is a real number (``_is_real``) that is finite as a float."""
    if not _is_real(value):
        return False
    try:
        return math.isfinite(float(value))
    except (OverflowError, ValueError, TypeError):
        return False


def check_real(
    field: str,
    value,
    requirement: str = "must be a finite number",
    ok: Callable[[float], bool] | None = None,
) -> float:
    """``value`` as a float if it is a finite real number satisfying ``ok``.

    A real number is a Python or NumPy int or float (a ``numbers.Real``); a bool, a string,
    None, a container or an integer too large for a float is not. This is the one check of
    every scalar setting (``SimConfig``, ``Uncertainty``, ``TuneConfig``, gains files, ...).

    Raises:
      ValueError: ``"{field}={value!r} {requirement}"``.
    """
    if is_finite_real(value) and (ok is None or ok(float(value))):
        return float(value)
    raise ValueError(f"{field}={show_value(value)} {requirement}")


def check_int(
    field: str,
    value,
    requirement: str = "must be an integer",
    low: int | None = None,
    high: int | None = None,
) -> int:
    """``value`` as an int if it is a Python or NumPy integer (not a bool, not a float) in
    ``[low, high]``.

    Raises:
      ValueError: ``"{field}={value!r} {requirement}"``.
    """
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        number = int(value)
        if (low is None or number >= low) and (high is None or number <= high):
            return number
    raise ValueError(f"{field}={show_value(value)} {requirement}")


def check_bool(field: str, value) -> bool:
    """``value`` if it is a bool (a Python or NumPy bool; not a string such as ``"no"``, not
    0 or 1).

    Raises:
      ValueError: ``"{field}={value!r} must be true or false"``.
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValueError(f"{field}={show_value(value)} must be true or false (a bool)")


def _is_traced(leaf) -> bool:
    return isinstance(leaf, jax.core.Tracer)


_NUMERIC_KINDS = "iuf"  # signed and unsigned integers, floats: not bool, complex, str, object


def numeric_leaf(label: str, leaf):
    """``leaf`` as an array (NumPy, or a JAX array or tracer as given) if it is numeric.

    Numeric: a real number (``check_real``'s kind, not a bool), an integer or floating
    NumPy/JAX array, or a (nested) list or tuple of real numbers (or of tracers, e.g.
    under ``jax.grad``) of one shape. Values are not checked (see ``check_pytree``).

    Raises:
      ValueError: ``"{label}={leaf!r} must be a number ..."`` for anything else.
    """
    if _is_traced(leaf):
        return leaf
    problem = f"{label}={show_value(leaf)} must be a number or an array of numbers"
    if isinstance(leaf, (tuple, list)):
        entries = _entries(leaf)
        if entries is None:
            raise ValueError(problem)
        if any(_is_traced(v) for v in entries):  # e.g. a tuple of tracers under jax.grad
            try:
                return jnp.asarray(leaf)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{problem} of one shape ({err})") from None
        for v in entries:
            if not _is_real(v) and not (
                isinstance(v, (np.ndarray, jax.Array))
                and np.ndim(v) == 0
                and np.dtype(v.dtype).kind in _NUMERIC_KINDS
            ):
                raise ValueError(problem)
        try:
            return np.asarray(leaf, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{problem} of one shape") from None
        except OverflowError:
            raise ValueError(f"{label}={show_value(leaf)} must be finite") from None
    if isinstance(leaf, (bool, np.bool_)):
        raise ValueError(problem)
    if _is_real(leaf):
        try:
            return np.asarray(float(leaf))
        except OverflowError:
            raise ValueError(f"{label}={show_value(leaf)} must be finite") from None
    try:
        array = np.asarray(leaf)
    except Exception:  # noqa: BLE001 - e.g. a PRNG key array, an object without __array__
        raise ValueError(problem) from None
    if array.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(problem)
    return leaf


def _entries(value, depth: int = 0):
    """The scalars of a nested list/tuple (None when nested too deeply: not numeric)."""
    if depth > 32:
        return None
    out = []
    for v in value:
        if isinstance(v, (tuple, list)):
            inner = _entries(v, depth + 1)
            if inner is None:
                return None
            out += inner
        else:
            out.append(v)
    return out
