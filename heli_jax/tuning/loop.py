"""The tuning run: ``tune``, the library's loop (``minimise``) with its callbacks:
periodic held-out validation keeping the best point, the run's files (``history.csv``,
the state to resume from, the gains) and progress; and ``TuneResult``, what it returns.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from heli_jax.gains_io import save_gains
from heli_jax.outputs import (
    atomic_write_text,
    claim_folder,
    to_jsonable,
    write_metadata,
)
from heli_jax.progress import note
from heli_jax.pytrees import get, map_named
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.minimise import Minimised, minimise
from heli_jax.tuning.parametrisation import Parametrisation
from heli_jax.tuning.problem import Problem
from heli_jax.tuning.state import Saved, has_state, load_state, save_state
from heli_jax.user_code import user_call


class TuneResult(NamedTuple):
    """What ``tune`` returns."""

    gains: object
    """The best gains by validation objective (the initial gains included)."""
    final_gains: object
    """The gains of the last iterate."""
    history: list
    """One dict per iteration (the rows of ``history.csv``)."""
    out_dir: Path | None
    start_validation: float = math.nan
    """The validation objective of the initial gains (``config.initial``)."""


_HISTORY_FIELDS = (
    "step",
    "objective",
    "validation",
    "grad_norm",
    "n_clipped",
    "n_dropped",
    "alpha",
    "phase",
    "evaluations",
    "run_steps",
    "wall_s",
)
_SPENT = ("run_steps", "wall_s")
_INFO_FIELDS = ("grad_norm", "n_clipped", "n_dropped", "alpha", "phase")


def tune(
    config: TuneConfig,
    out_dir: str | os.PathLike | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
    reference=None,
) -> TuneResult:
    """Tune the gains of ``config.sim``'s controller: ``minimise`` of ``config.strategy()``
    on ``Problem(config)`` within ``config.budget()``, with the key of ``direction_seed``
    (``seed`` when None), and these callbacks: validation, the history, the state
    checkpoint and the progress bar.

    Every ``validate_every`` steps and after the last, the step's point (a gradient
    strategy's iterate, a population strategy's best so far) is evaluated on the held-out
    scenarios, and so are the initial gains (step -1 in ``gains.json`` when they win: a
    population's step 0 is not at them); the best of these is the result. With
    ``out_dir``: writes ``tune.json``
    (the configuration), ``history.csv`` (one row per step: objective (a gradient step's
    estimator value, in ``"smoothing"`` and ``"blend"`` modes that of the antithetic pairs'
    means; a population's best), validation objective, gradient norm, clipped / dropped
    runs, the pathwise gradient's weight ``alpha`` (``"blend"``), the phase (``switch``),
    the points evaluated, cumulative simulated run-steps and wall time of the strategy's
    steps (validation excluded), the step's point's gains), ``state.npz`` (the strategy's
    state, best-so-far and history: what ``resume`` continues from, with an integrity
    record, ``heli_jax.integrity``) after every step, the previous verified one kept as
    ``state.prev.npz`` (``resume`` falls back to it, naming the bad file), and at the end
    ``gains.json`` (best by validation, loadable with ``hj.load_gains``),
    ``final_gains.json`` (the strategy's final point) and ``metadata.json``. A resumed run
    ends with the files of an uninterrupted one, bitwise (wall times aside), for every
    strategy.

    Raises:
      ValueError: a bad configuration, or an ``out_dir`` holding another tuning run.
    """
    if not isinstance(config, TuneConfig):
        raise ValueError(f"config must be a TuneConfig, got {type(config).__name__}")
    strategy = config.strategy()
    out = None if out_dir is None else Path(out_dir)
    problem = Problem(config, reference=reference)
    spec = to_jsonable(config)
    if out is not None:
        spec["program"] = problem.objective.fingerprint()
        claim_folder(out, "tune.json", spec, resume, (out / "state.npz").exists(), "tuning run")
    param = config.parametrisation
    own = config.seed if config.direction_seed is None else config.direction_seed
    key = jax.random.key(own)
    state_file = None if out is None else out / "state.npz"
    saved = None
    if state_file is not None and resume and has_state(state_file):
        k_init, _ = jax.random.split(key)  # minimise's
        template = user_call(strategy, "init", strategy.init, problem.at(0), problem.x0, k_init)
        saved = load_state(state_file, template, spec)
    if saved is None:
        nothing = {"validation": math.inf, "x": problem.x0, "step": -1, "start": math.nan}
        saved = Saved(None, nothing, [], 0, 0, False)
    history = list(saved.history)
    first_row = len(history)
    best = dict(saved.best)
    problem.run_steps = history[-1]["run_steps"] if history else 0

    def labelled(x):
        return dict(
            zip(param.labels(), natural(param.unflatten(x), param, config.initial), strict=True)
        )

    def validate(row, x):
        if row["step"] % config.validate_every == 0 or row.get("final"):
            row["validation"] = problem.validation(x)
            if row["step"] == 0:  # the start (a population's best of step 0 is not it)
                at_start = np.array_equal(x, problem.x0)
                best["start"] = row["validation"] if at_start else problem.validation(problem.x0)
                if not at_start and best["start"] < best["validation"]:
                    best.update(validation=best["start"], x=problem.x0, step=-1)
            if row["validation"] < best["validation"]:
                best.update(validation=row["validation"], x=np.asarray(x, float), step=row["step"])
        row.pop("final", None)

    def record(row, state, step_cost, finished, stopped=False):
        history.append(row)
        if out is not None:
            current = Saved(state, dict(best), history, len(history), step_cost, finished, stopped)
            save_state(state_file, current, spec)
            _write_history(out / "history.csv", history, param)
        if progress:
            _print_progress(row, config.steps, first_row, history)

    def on_step(report):
        values = report.info["values"]
        finite = values[np.isfinite(values)]
        row = {"step": report.step}
        validate(row, report.info["point"])
        row["objective"] = float(finite.min()) if finite.size else float(values[0])
        row |= {k: report.info[k] for k in _INFO_FIELDS if k in report.info}
        row |= {"evaluations": len(values), "run_steps": report.run_steps, "wall_s": report.wall_s}
        row |= labelled(report.info["point"])
        cost = report.run_steps - (history[-1]["run_steps"] if history else 0)
        record(row, report.state, cost, False, bool(report.info.get("done")))

    state = saved.state
    if not saved.finished:
        if saved.stopped:  # killed after the strategy's last step, before its final row
            done = Minimised(
                state, saved.next_step, "own criterion", *(history[-1][k] for k in _SPENT)
            )
        else:
            done = minimise(
                problem,
                strategy,
                config.budget(),
                key,
                (on_step,),
                state=state,
                start=saved.next_step,
                wall_s=history[-1]["wall_s"] if history else 0.0,
                step_cost=saved.step_cost,
            )
        state = done.state
        # the final row: the final point validated, no step
        row = {"step": done.next_step, "final": True}
        validate(row, state["x"])
        row |= {"run_steps": done.run_steps, "wall_s": done.wall_s} | labelled(state["x"])
        record(row, state, 0, True)
        if done.stop != "steps" and progress:
            note(f"[tune] stopped at step {done.next_step}: {done.stop}")
    if math.isnan(best["start"]):  # a state file that did not record it
        best["start"] = problem.validation(problem.x0)
    best_gains = _as_numpy(param.gains(param.unflatten(best["x"]), config.initial))
    final_gains = _as_numpy(param.gains(param.unflatten(state["x"]), config.initial))
    if out is not None:
        info = {"validation_objective": best["validation"], "step": best["step"], "tune": spec}
        controller = config.sim.controller
        save_gains(out / "gains.json", best_gains, info, controller=controller)
        save_gains(
            out / "final_gains.json",
            final_gains,
            {"step": history[-1]["step"], "tune": spec},
            controller=controller,
        )
        write_metadata(
            out, spec, seed=config.seed, extra={"validation_seed": config.validation_seed}
        )
    return TuneResult(best_gains, final_gains, history, out, best["start"])


def natural(theta: dict, param: Parametrisation, base) -> np.ndarray:
    """The tuned gains' values at theta, flat (one entry per label)."""
    gains = param.gains(theta, base)
    return np.concatenate([np.ravel(np.asarray(get(gains, n), float)) for n in param.names])


def _as_numpy(gains):
    return map_named(lambda _, v: np.asarray(v, float), gains)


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
