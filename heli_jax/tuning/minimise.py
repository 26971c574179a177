"""The one tuning loop: ``minimise(problem, strategy, budget, key, callbacks)`` runs a
``Strategy`` on a ``Problem`` within a ``Budget`` (steps, run-steps, wall time), checks
the strategy's contract at every call, and hands each step to the callbacks (``tune``'s
validation, history, checkpoint and progress are callbacks).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import numpy as np

from heli_jax.tuning.budget import Budget
from heli_jax.tuning.problem import Problem
from heli_jax.tuning.strategies import Strategy, point_of
from heli_jax.user_code import user_call


class Report(NamedTuple):
    """One step as the callbacks see it."""

    step: int
    """The step's index (0-based)."""
    state: dict
    """The strategy's state after the step."""
    info: dict
    """The step's checked ``info`` (``"x"`` (k, n), ``"values"`` (k,), ``"point"`` (n,), ...)."""
    run_steps: int
    """Run-steps spent after the step (cumulative)."""
    wall_s: float
    """Seconds of strategy steps so far (cumulative, callbacks excluded)."""


class Minimised(NamedTuple):
    """What ``minimise`` returns."""

    state: dict
    """The strategy's final state (its ``"x"``: the final point)."""
    next_step: int
    """The index of the step that would come next (steps done, counting resumed ones)."""
    stop: str
    """What ended the run: ``"steps"``, ``"run-step budget"``, ``"wall-time budget"``,
    ``"own criterion"`` or ``"callback"``."""
    run_steps: int
    wall_s: float


def minimise(
    problem: Problem,
    strategy: Strategy,
    budget: Budget,
    key=None,
    callbacks=(),
    *,
    x0=None,
    state=None,
    start: int = 0,
    wall_s: float = 0.0,
    step_cost: int = 0,
) -> Minimised:
    """Run ``strategy`` on ``problem`` within ``budget``.

    Step s gets the key ``fold_in(k_steps, s)`` (``k_init, k_steps = split(key)``) and the
    problem's training scenarios of step s (``problem.at(s)``), so a run resumed at
    ``start`` from the state saved after step ``start - 1`` repeats the uninterrupted run
    bitwise.

    Args:
      problem: the ``Problem``.
      strategy: a ``Strategy``.
      budget: a ``Budget``.
      key: a ``jax.random`` key (None: ``jax.random.key(0)``).
      callbacks: functions of a ``Report``, called after each step in order; one that
        returns True stops the run.
      x0: the start (n,) (None: ``problem.x0``); ignored with ``state``.
      state: a state to continue from (resuming), with ``start``, ``wall_s`` (seconds
        already spent) and ``step_cost`` (the cost of the last step done, for the
        run-step rule); the problem's ``run_steps`` must hold what was spent.

    Returns:
      a ``Minimised``.

    Raises:
      ValueError: a bad argument, or a strategy that breaks its contract (named: its
        state or info, and what is wrong with it).
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"problem must be a Problem, got {type(problem).__name__}")
    if not isinstance(strategy, Strategy):
        raise ValueError(f"strategy must be a heli_jax.Strategy, got {type(strategy).__name__}")
    if not isinstance(budget, Budget):
        raise ValueError(f"budget must be a Budget, got {type(budget).__name__}")
    key = jax.random.key(0) if key is None else key
    k_init, k_steps = jax.random.split(key)
    if state is None:
        start_x = problem.x0 if x0 is None else np.asarray(x0, float)
        if start_x.shape != (problem.dim,) or not np.all(np.isfinite(start_x)):
            raise ValueError(f"x0 must be {problem.dim} finite numbers, got shape {start_x.shape}")
        state = check_state(
            strategy,
            user_call(strategy, "init", strategy.init, problem.at(0), start_x, k_init),
            problem.dim,
        )
    else:
        state = check_state(strategy, state, problem.dim)
    structure = jax.tree.structure(state)
    clock = time.perf_counter() - wall_s
    paused = 0.0
    stop = "steps"
    step = start
    while budget.steps is None or step < budget.steps:
        elapsed = time.perf_counter() - clock - paused
        if budget.run_steps is not None and problem.run_steps + step_cost > budget.run_steps:
            stop = "run-step budget"
            break
        if budget.wall_s is not None and elapsed >= budget.wall_s:
            stop = "wall-time budget"
            break
        before = problem.run_steps
        key = jax.random.fold_in(k_steps, step)
        out = user_call(strategy, "step", strategy.step, problem.at(step), state, key)
        state, info = _check_step(strategy, out, structure, problem.dim)
        step_cost = problem.run_steps - before
        report = Report(step, state, info, problem.run_steps, time.perf_counter() - clock - paused)
        step += 1
        started = time.perf_counter()
        halted = any([callback(report) is True for callback in callbacks])
        paused += time.perf_counter() - started
        if info.get("done"):
            stop = "own criterion"
            break
        if halted:
            stop = "callback"
            break
    wall = time.perf_counter() - clock - paused
    return Minimised(state, step, stop, problem.run_steps, wall)


def check_state(strategy: Strategy, state, n: int) -> dict:
    """``state`` if it is a strategy state: a dict whose ``"x"`` is n finite numbers."""
    if not isinstance(state, dict) or "x" not in state:
        raise ValueError(
            f"strategy {strategy.name!r}: its state must be a dict with an 'x' (the current "
            f"point), got {type(state).__name__}"
            + (f" with keys {sorted(state)}" if isinstance(state, dict) else "")
        )
    x = np.asarray(state["x"])
    if x.shape != (n,) or not np.issubdtype(x.dtype, np.floating):
        raise ValueError(
            f"strategy {strategy.name!r}: state['x'] must be ({n},) floats, got {x.dtype} {x.shape}"
        )
    return state


def _check_step(strategy: Strategy, out, structure, n: int):
    name = strategy.name
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"strategy {name!r}: step must return (state, info)")
    state, info = out
    check_state(strategy, state, n)
    if jax.tree.structure(state) != structure:
        raise ValueError(
            f"strategy {name!r}: step changed the state's structure (a resumable state keeps "
            f"it): {structure} -> {jax.tree.structure(state)}"
        )
    if not isinstance(info, dict) or "x" not in info or "values" not in info:
        raise ValueError(f"strategy {name!r}: info must be a dict with 'x' and 'values'")
    xs = np.asarray(info["x"], float)
    values = np.asarray(info["values"], float)
    if xs.ndim != 2 or xs.shape[1] != n or values.shape != (len(xs),) or not len(xs):
        raise ValueError(
            f"strategy {name!r}: info['x'] must be (k, {n}) and info['values'] (k,), k >= 1; "
            f"got {xs.shape} and {values.shape}"
        )
    point = point_of(info | {"x": xs, "values": values})
    if point.shape != (n,):
        raise ValueError(f"strategy {name!r}: info['point'] must be ({n},), got {point.shape}")
    return state, info | {"x": xs, "values": values, "point": point}
