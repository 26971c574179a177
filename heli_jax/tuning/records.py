"""Evaluation records of a tuning run, for comparing strategies at equal budgets
(``tuning/compare_tuners.py``, ``tuning/ladder.py``): ``record_run`` runs ``minimise``
and keeps one record per point evaluated; ``first_reaching``, ``best_record``,
``upper_median`` read them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from heli_jax.tuning.budget import Budget
from heli_jax.tuning.minimise import minimise
from heli_jax.tuning.problem import Problem
from heli_jax.tuning.strategies import PENALTY, Strategy


class Run(NamedTuple):
    """What ``record_run`` returns."""

    records: list
    """One dict per point evaluated: ``evaluation`` (1, 2, ...), ``step``, ``run_steps``
    and ``wall_s`` (cumulative, at the end of its step: a step is the unit), ``objective``
    (``PENALTY`` where not finite), ``best`` so far, ``finite``, ``theta`` (n,)."""
    stop: str
    """What ended it (``Minimised.stop``)."""
    steps: int
    """Steps done."""


def record_run(
    problem: Problem, strategy: Strategy, budget: Budget, seed: int, on_record=None
) -> Run:
    """``minimise(problem, strategy, budget, jax.random.key(seed))`` from ``problem.x0``,
    with ``problem.run_steps`` counted from 0, recording every evaluation (``Run``);
    ``on_record(record)`` is called for each as it comes."""
    records: list[dict] = []
    best = [math.inf]

    def keep(report):
        for x, value in zip(report.info["x"], report.info["values"], strict=True):
            finite = math.isfinite(float(value))
            value = float(value) if finite else PENALTY
            best[0] = min(best[0], value)
            record = {
                "evaluation": len(records) + 1,
                "step": report.step,
                "run_steps": report.run_steps,
                "wall_s": report.wall_s,
                "objective": value,
                "best": best[0],
                "finite": finite,
                "theta": np.array(x, float),
            }
            records.append(record)
            if on_record is not None:
                on_record(record)

    problem.run_steps = 0
    done = minimise(problem, strategy, budget, jax.random.key(seed), (keep,))
    return Run(records, done.stop, done.next_step)


def first_reaching(records: list[dict], target: float, key: str = "run_steps"):
    """``key`` (run-steps or wall time) at which the best so far first is <= ``target``
    (None: never)."""
    for record in records:
        if record["best"] <= target:
            return record[key]
    return None


def best_record(records: list[dict]) -> dict:
    """The first record with the lowest objective."""
    return min(records, key=lambda r: r["objective"])


def upper_median(values) -> float:
    """The (floor(S/2) + 1)-th smallest of S values: the median for odd S, the upper of
    the two middle ones for even S (so that more than half the values are <= it)."""
    return float(sorted(values)[len(values) // 2])
