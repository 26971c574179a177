"""The tuning run's resumable state: ``state.npz`` (theta, optimiser state, best so far
and history) written as a checked file (``heli_jax.integrity``) after every iteration,
the previous verified one kept as ``state.prev.npz``, and read back on resume, falling
back to the previous file when the newest does not verify.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from heli_jax.tuning.parametrisation import Parametrisation


def _save_state(
    path: Path, theta, opt_state, best, history, next_step: int, param, spec: dict
) -> None:
    """``state.npz`` of the tuning run ``spec`` before step ``next_step``, a checked file
    (``heli_jax.integrity``, index ``next_step``). The state it replaces, if it verifies,
    is first copied to ``state.prev.npz``: after a crash at any point both files are
    whole, and one of them is good."""
    from heli_jax.integrity import copy_checked, save_checked, study_id

    study = study_id(spec)
    copy_checked(path, path.with_name("state.prev.npz"), study=study, kind="tuning state")
    leaves = jax.tree.leaves(opt_state)
    arrays = {
        "theta": param.flatten(theta),
        "best_theta": param.flatten(best["theta"]),
        "best_validation": best["validation"],
        "best_step": best["step"],
        "next_step": next_step,
        "history": json.dumps(history),
        **{f"opt_{i}": leaf for i, leaf in enumerate(leaves)},
    }
    save_checked(path, arrays, study=study, index=next_step, kind="tuning state")


def _has_state(path: Path) -> bool:
    return path.exists() or path.with_name("state.prev.npz").exists()


def _read_state(path: Path, study: str, n_leaves: int):
    """The verified arrays of a state file, and its history (``IntegrityError`` if bad)."""
    from heli_jax.integrity import IntegrityError, read_checked

    checked = read_checked(path, study=study, kind="tuning state", owner="tuning run")
    data = checked.arrays
    try:
        history = json.loads(str(data["history"]))
        consistent = (
            int(data["next_step"]) == checked.index == len(history)
            and [row["step"] for row in history] == list(range(len(history)))
            and all(f"opt_{i}" in data for i in range(n_leaves))
        )
    except (KeyError, TypeError, ValueError):
        consistent = False
    if not consistent:
        raise IntegrityError(path, f"inconsistent contents (step {checked.index})")
    return data, history


def _load_state(path: Path, opt_state_template, param: Parametrisation, spec: dict):
    """The state to resume the tuning run ``spec`` from: ``path`` (``state.npz``) if it
    verifies, else ``state.prev.npz`` (one step older) if that does, naming on stderr
    what happened.

    Raises:
      ValueError: neither verifies (named, with the reasons).
    """
    from heli_jax.integrity import IntegrityError, study_id
    from heli_jax.progress import note

    study = study_id(spec)
    treedef = jax.tree.structure(opt_state_template)
    prev = path.with_name("state.prev.npz")
    try:
        data, history = _read_state(path, study, treedef.num_leaves)
    except IntegrityError as err:
        try:
            data, history = _read_state(prev, study, treedef.num_leaves)
        except IntegrityError as err_prev:
            raise ValueError(
                f"cannot resume from {str(path.parent)!r}: {err} and {err_prev}; delete "
                f"{path.name} and {prev.name} and start again without --resume "
                "(resume=False), or use a new folder"
            ) from None
        note(f"[tune] {path}: {err.reason}; resuming from {prev.name} (before step {len(history)})")
    leaves = [jnp.asarray(data[f"opt_{i}"]) for i in range(treedef.num_leaves)]
    best = {
        "validation": float(data["best_validation"]),
        "theta": param.unflatten(data["best_theta"]),
        "step": int(data["best_step"]),
    }
    theta = param.unflatten(data["theta"])
    next_step = int(data["next_step"])
    return theta, jax.tree.unflatten(treedef, leaves), best, history, next_step
