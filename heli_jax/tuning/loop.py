"""The optimisation loop (the iteration of the ``heli_jax.tuning`` docstring): ``tune``,
which runs optax on the ``Objective`` with periodic held-out validation, keeps the best
iterate, writes the run's files (``history.csv``, the state to resume from, the gains)
and reports progress, and ``TuneResult``, what it returns.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import optax

from heli_jax.gains_io import save_gains
from heli_jax.outputs import (
    atomic_write_text,
    claim_folder,
    to_jsonable,
    write_metadata,
)
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.estimators import Objective
from heli_jax.tuning.parametrisation import Parametrisation
from heli_jax.tuning.state import _has_state, _load_state, _save_state


class TuneResult(NamedTuple):
    """What ``tune`` returns."""

    gains: object
    """The best gains by validation objective (the initial gains included)."""
    final_gains: object
    """The gains of the last iterate."""
    history: list
    """One dict per iteration (the rows of ``history.csv``)."""
    out_dir: Path | None


_HISTORY_FIELDS = (
    "step",
    "objective",
    "validation",
    "grad_norm",
    "n_clipped",
    "n_dropped",
    "alpha",
    "run_steps",
    "wall_s",
)


def _optimiser(config: TuneConfig):
    lr = config.learning_rate
    if config.schedule == "cosine":
        lr = optax.cosine_decay_schedule(lr, config.steps, alpha=0.1)
    opt = optax.adam(lr) if config.optimiser == "adam" else optax.sgd(lr, momentum=0.9)
    if config.clip_norm is not None:
        opt = optax.chain(optax.clip_by_global_norm(config.clip_norm), opt)
    return opt


def tune(
    config: TuneConfig,
    out_dir: str | os.PathLike | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
    reference=None,
) -> TuneResult:
    """Tune the gains of ``config.sim``'s controller; see the module docstring.

    With ``out_dir``: writes ``tune.json`` (the configuration), ``history.csv`` (one row
    per iteration: objective (in ``"smoothing"`` and ``"blend"`` modes, of the antithetic
    pairs' means), validation objective, gradient norm, clipped / dropped runs, the
    pathwise gradient's weight ``alpha`` (``"blend"``), cumulative simulated
    run-steps and wall time of the training iterations (validation excluded), gains),
    ``state.npz`` (theta, optimiser state, best-so-far: what ``resume`` continues from,
    with an integrity record, ``heli_jax.integrity``) after every iteration, the previous
    verified one kept as ``state.prev.npz`` (``resume`` falls back to it, naming the bad
    file), and at the end ``gains.json`` (best by validation, loadable with
    ``hj.load_gains``), ``final_gains.json`` and ``metadata.json``.

    Raises:
      ValueError: a bad configuration, or an ``out_dir`` holding another tuning run.
    """
    if not isinstance(config, TuneConfig):
        raise ValueError(f"config must be a TuneConfig, got {type(config).__name__}")
    out = None if out_dir is None else Path(out_dir)
    spec = to_jsonable(config)
    if out is not None:
        claim_folder(out, "tune.json", spec, resume, (out / "state.npz").exists(), "tuning run")
    objective = Objective(config, reference=reference)
    param = config.parametrisation
    opt = _optimiser(config)
    theta = param.init(config.initial)
    opt_state = opt.init(theta)
    best = {"validation": math.inf, "theta": theta, "step": -1}
    history: list[dict] = []
    start = 0
    state_file = None if out is None else out / "state.npz"
    if state_file is not None and resume and _has_state(state_file):
        theta, opt_state, best, history, start = _load_state(state_file, opt_state, param, spec)
    run_steps = history[-1]["run_steps"] if history else 0
    wall0 = history[-1]["wall_s"] if history else 0.0
    val_indices = np.arange(config.n_validation)
    clock = time.perf_counter() - wall0
    for step in range(start, config.steps + 1):
        row = {"step": step}
        if step % config.validate_every == 0 or step == config.steps:
            started = time.perf_counter()
            row["validation"] = float(
                objective.value(theta, config.validation_seed, val_indices)[0]
            )
            clock += time.perf_counter() - started  # wall_s counts training only
            if row["validation"] < best["validation"]:
                best = {"validation": row["validation"], "theta": theta, "step": step}
        if step < config.steps:
            first = step * config.n_train if config.fresh else 0
            value, grad, info = objective.value_and_grad(
                theta, config.seed, first + np.arange(config.n_train), step
            )
            run_steps += objective.gradient_run_steps(config.n_train)
            row |= {
                "objective": float(value),
                "grad_norm": float(np.linalg.norm(param.flatten(grad))),
                "n_clipped": int(info["n_clipped"]),
                "n_dropped": int(info["n_dropped"]),
            }
            if "alpha" in info:  # blend mode: the pathwise gradient's weight
                row["alpha"] = float(info["alpha"])
        # a row's gains are those its objective and validation were evaluated at
        row |= {"run_steps": run_steps, "wall_s": time.perf_counter() - clock}
        row |= dict(zip(param.labels(), _natural(theta, param, config.initial), strict=True))
        history.append(row)
        if step < config.steps:
            updates, opt_state = opt.update(grad, opt_state, theta)
            theta = optax.apply_updates(theta, updates)
        if out is not None:
            _save_state(state_file, theta, opt_state, best, history, step + 1, param, spec)
            _write_history(out / "history.csv", history, param)
        if progress:
            _print_progress(row, config.steps, start, history)
    best_gains = _as_numpy(param.gains(best["theta"], config.initial))
    final_gains = _as_numpy(param.gains(theta, config.initial))
    if out is not None:
        info = {"validation_objective": best["validation"], "step": best["step"], "tune": spec}
        controller = config.sim.controller
        save_gains(out / "gains.json", best_gains, info, controller=controller)
        save_gains(
            out / "final_gains.json",
            final_gains,
            {"step": config.steps, "tune": spec},
            controller=controller,
        )
        write_metadata(
            out, spec, seed=config.seed, extra={"validation_seed": config.validation_seed}
        )
    return TuneResult(best_gains, final_gains, history, out)


def _natural(theta: dict, param: Parametrisation, base) -> np.ndarray:
    """The tuned gains' values at theta, flat (one entry per label)."""
    gains = param.gains(theta, base)
    return np.concatenate([np.ravel(np.asarray(getattr(gains, n), float)) for n in param.names])


def _as_numpy(gains):
    return type(gains)(*(np.asarray(v, float) for v in gains))


def _write_history(path: Path, history: list[dict], param: Parametrisation) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=[*_HISTORY_FIELDS, *param.labels()], restval="")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(path, buffer.getvalue())


def _print_progress(row: dict, steps: int, start: int, history: list[dict]) -> None:
    """One progress update per iteration on stderr (``heli_jax.progress``): the objective,
    validation and clipped / dropped runs of ``row``; the first iteration of this call
    (``start``, which compiles) is left out of the rate."""
    from heli_jax.progress import shared

    # this call's first iteration ran before its bar is made: its training wall time
    first_s = row["wall_s"] - (history[start - 1]["wall_s"] if start else 0.0)
    new = row["step"] == start
    bar = shared(
        "[tune]", steps, "steps", new=new, initial=start, elapsed=first_s, stream=sys.stderr
    )
    parts = []
    if "objective" in row:
        parts.append(f"objective {row['objective']:.4g}")
    if "validation" in row:
        parts.append(f"validation {row['validation']:.4g}")
    if row.get("n_clipped"):
        parts.append(f"{row['n_clipped']} runs clipped")
    if row.get("n_dropped"):
        parts.append(f"{row['n_dropped']} non-finite dropped")
    if "alpha" in row:
        parts.append(f"alpha {row['alpha']:.2f}")
    final = row["step"] >= steps  # the last row: the final validation, no iteration
    bar.update(0 if final else 1, not final, ", ".join(parts))
    if final:
        bar.close()
