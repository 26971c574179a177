"""Gains files: ``save_gains`` / ``load_gains`` (JSON).

Format (``tuning/results/robust_gains.json`` is one)::

    {
      "type": "Gains",
      "gains": {"k": [50.0, 50.0], "K2": [60.0, 60.0], "gamma": 1.0, ...},
      "info": {...}                      # optional: how the gains were made
    }

Fields missing from ``"gains"`` take the ``Gains()`` defaults (the paper's); an
unknown field, a non-numeric value or a value outside the ``Gains`` rules is an
error that names it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from heli_jax.config import check_pytree
from heli_jax.controller import VECTOR_GAINS, Gains
from heli_jax.outputs import atomic_write_text, to_jsonable
from heli_jax.rollout import _GAIN_RULES

__all__ = ["save_gains", "load_gains", "gains_from_dict"]


def save_gains(path: str | os.PathLike, gains: Gains, info: dict | None = None) -> None:
    """Write ``gains`` (and optional JSON-able ``info``) to ``path`` atomically."""
    if not isinstance(gains, Gains):
        raise ValueError(f"gains must be a Gains, got {type(gains).__name__}")
    values = {
        f: to_jsonable(np.asarray(v, float)) for f, v in zip(Gains._fields, gains, strict=True)
    }
    doc = {"type": "Gains", "gains": values}
    if info is not None:
        doc["info"] = to_jsonable(info)
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def gains_from_dict(values: dict, source: str = "gains") -> Gains:
    """``Gains`` from a mapping of field -> number or [pitch, yaw]; validated.

    Raises:
      ValueError: naming ``source`` and the offending field.
    """
    if not isinstance(values, dict):
        raise ValueError(f"{source} must be a mapping of gain names to values")
    unknown = sorted(set(values) - set(Gains._fields))
    if unknown:
        raise ValueError(
            f"{source}: unknown gain {unknown[0]!r}; choose from {', '.join(Gains._fields)}"
        )
    updates = {}
    for name, value in values.items():
        flat = value if isinstance(value, list) else [value]
        if not flat or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in flat
        ):
            raise ValueError(f"{source}: {name}={value!r} must be a finite number or a list")
        if isinstance(value, list) and (name not in VECTOR_GAINS or len(value) != 2):
            raise ValueError(
                f"{source}: {name}={value!r} must be a number"
                + (" or [pitch, yaw]" if name in VECTOR_GAINS else "")
            )
        updates[name] = np.asarray(value, float)
    gains = Gains()._replace(**updates)
    check_pytree(source, gains, {f: ((), (2,)) for f in VECTOR_GAINS}, _GAIN_RULES)
    return gains


def load_gains(path: str | os.PathLike) -> Gains:
    """Read a gains file written by ``save_gains`` (or by hand, see the module docstring).

    Raises:
      ValueError: a missing or unreadable file, malformed JSON, a wrong ``type``, or an
        invalid gain (named).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"gains file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"gains file {str(path)!r} cannot be read: {err}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"gains file {str(path)!r} is not valid JSON: {err}") from None
    if not isinstance(doc, dict) or doc.get("type") != "Gains" or "gains" not in doc:
        raise ValueError(
            f'gains file {str(path)!r} must be a JSON object with "type": "Gains" and '
            'a "gains" mapping'
        )
    return gains_from_dict(doc["gains"], source=f"gains file {str(path)!r}")
