"""Checks of scalar settings shared by every configuration object (``SimConfig``,
``Hardware``, ``Uncertainty``, ``CostWeights``, ``TuneConfig``, gains files): one notion of
"a finite real number", "an integer", "a bool", and one way of showing a bad value in a
message. No dependency on the rest of the package, so any module can use it.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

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
