"""The tuning run's resumable state: ``state.npz`` (the strategy's state pytree, the best
so far and the history) written as a checked file (``heli_jax.integrity``) after every
step, the previous verified one kept as ``state.prev.npz``, and read back on resume,
falling back to the previous file when the newest does not verify.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np


class Saved(NamedTuple):
    """What ``state.npz`` holds."""

    state: dict
    """The strategy's state after step ``next_step - 1``."""
    best: dict
    """``{"validation", "x", "step", "start"}``: the best validated point so far (step -1:
    the initial gains) and the validation objective of the initial gains (NaN before
    step 0)."""
    history: list
    """The rows of ``history.csv`` so far (one per step, ``next_step`` of them)."""
    next_step: int
    step_cost: int
    """The run-steps of the last step done (``minimise``'s run-step rule)."""
    finished: bool
    """Whether the run ended (its final row written)."""
    stopped: bool = False
    """Whether the strategy stopped on its own criterion at the last step (``done``): a
    resume then writes the final row instead of stepping on."""


def save_state(path: Path, saved: Saved, spec: dict) -> None:
    """``state.npz`` of the tuning run ``spec``, a checked file (``heli_jax.integrity``,
    index ``next_step``). The state it replaces, if it verifies, is first copied to
    ``state.prev.npz``: after a crash at any point both files are whole, and one of them
    is good."""
    from heli_jax.integrity import copy_checked, save_checked, study_id

    study = study_id(spec)
    copy_checked(path, path.with_name("state.prev.npz"), study=study, kind="tuning state")
    leaves = jax.tree.leaves(saved.state)
    arrays = {
        "best_theta": np.asarray(saved.best["x"], float),
        "best_validation": saved.best["validation"],
        "best_step": saved.best["step"],
        "start_validation": saved.best["start"],
        "next_step": saved.next_step,
        "step_cost": saved.step_cost,
        "finished": saved.finished,
        "stopped": saved.stopped,
        "history": json.dumps(saved.history),
        **{f"state_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)},
    }
    save_checked(path, arrays, study=study, index=saved.next_step, kind="tuning state")


def has_state(path: Path) -> bool:
    return path.exists() or path.with_name("state.prev.npz").exists()


def _read_state(path: Path, study: str, template: list):
    """The verified arrays of a state file, and its history (``IntegrityError`` if bad).
    ``template``: the leaves of a fresh state of the strategy (their number and dtypes)."""
    from heli_jax.integrity import IntegrityError, read_checked

    checked = read_checked(path, study=study, kind="tuning state", owner="tuning run")
    data = checked.arrays
    try:
        history = json.loads(str(data["history"]))
        consistent = (
            int(data["next_step"]) == checked.index == len(history)
            and [row["step"] for row in history] == list(range(len(history)))
            and all(
                f"state_{i}" in data and data[f"state_{i}"].dtype == np.asarray(leaf).dtype
                for i, leaf in enumerate(template)
            )
            and f"state_{len(template)}" not in data
        )
    except (KeyError, TypeError, ValueError):
        consistent = False
    if not consistent:
        raise IntegrityError(path, f"inconsistent contents (step {checked.index})")
    return data, history


def load_state(path: Path, template: dict, spec: dict) -> Saved:
    """The state to resume the tuning run ``spec`` from: ``path`` (``state.npz``) if it
    verifies, else ``state.prev.npz`` (one step older) if that does, naming on stderr
    what happened. ``template``: a fresh state of the run's strategy (its structure).

    Raises:
      ValueError: neither verifies (named, with the reasons).
    """
    from heli_jax.integrity import read_or_previous, study_id
    from heli_jax.progress import note

    study = study_id(spec)
    leaves, treedef = jax.tree.flatten(template)
    (data, history), err = read_or_previous(path, lambda p: _read_state(p, study, leaves))
    if err is not None:
        prev = path.with_name("state.prev.npz").name
        note(f"[tune] {path}: {err.reason}; resuming from {prev} (before step {len(history)})")
    restored = [
        jax.device_put(data[f"state_{i}"]) if isinstance(leaf, jax.Array) else data[f"state_{i}"]
        for i, leaf in enumerate(leaves)
    ]
    best = {
        "validation": float(data["best_validation"]),
        "x": np.asarray(data["best_theta"], float),
        "step": int(data["best_step"]),
        # NaN in a file written before the start was recorded: tune() validates it then
        "start": float(data["start_validation"]) if "start_validation" in data else np.nan,
    }
    return Saved(
        jax.tree.unflatten(treedef, restored),
        best,
        history,
        int(data["next_step"]),
        int(data["step_cost"]),
        bool(data["finished"]),
        bool(data["stopped"]),
    )
