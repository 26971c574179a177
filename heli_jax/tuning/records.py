"""Evaluation records of a tuning run, for comparing strategies at equal budgets
(``tuning/compare_tuners.py``, ``tuning/ladder.py``): ``record_run`` runs ``minimise``
and keeps one record per point evaluated; ``first_reaching``, ``best_record``,
``upper_median``, ``median_time``, ``median_curve`` and ``reaching`` read them;
``fmt_value`` and ``spread`` write their numbers in a report's tables; ``save_run`` and
``load_run`` keep a finished run's records in a JSON file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from heli_jax.outputs import atomic_write_text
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


def save_run(path: Path, run: dict) -> None:
    """Write ``run`` (a dict whose ``"records"`` are ``Run.records``) to the JSON file
    ``path`` atomically, its folder made."""
    path.parent.mkdir(exist_ok=True)
    records = [r | {"theta": r["theta"].tolist()} for r in run["records"]]
    atomic_write_text(path, json.dumps(run | {"records": records}))


def load_run(path: Path) -> dict:
    """The run ``save_run`` wrote to ``path``, its records' thetas (n,) arrays.

    Raises:
      ValueError: naming the file, when it cannot be read as a finished run.
    """
    try:
        run = json.loads(path.read_text())
        for r in run["records"]:
            r["theta"] = np.asarray(r["theta"], float)
        return run
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: not a finished run ({err}); delete it to rerun") from None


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


def median_time(values) -> float:
    """Median over seeds of a time to a target; infinite when at least half (rounded up)
    of the seeds are infinite (never reached it)."""
    values = np.sort(np.asarray(values, float))
    if np.sum(np.isinf(values)) >= math.ceil(len(values) / 2):
        return math.inf
    return float(np.median(values))


def median_curve(runs_of_tuner: list[list[dict]], key: str):
    """Grid, median, min and max over seeds of the best so far against ``key``; a seed
    counts as +inf before its first evaluation and holds its best after its last. The
    infinite values are returned as NaN (not drawn)."""
    xs = [np.array([r[key] for r in records], float) for records in runs_of_tuner]
    bests = [np.array([r["best"] for r in records], float) for records in runs_of_tuner]
    grid = np.unique(np.concatenate(xs))
    values = []
    for x, best in zip(xs, bests, strict=True):
        i = np.searchsorted(x, grid, side="right") - 1
        values.append(np.where(i >= 0, best[np.maximum(i, 0)], np.inf))
    values = np.stack(values)
    stats = (np.median(values, axis=0), values.min(axis=0), values.max(axis=0))
    return (grid, *(np.where(np.isfinite(v), v, np.nan) for v in stats))


def reaching(runs: dict, names, seeds, references, label: str = "reference"):
    """Per-seed rows, the target and each tuner's reach, over ``runs[tuner, seed]``
    (``{"records": [...], "stop": str}``).

    The target is ``T = upper_median`` over seeds of the best of the ``references``
    (the better of them per seed). A tuner reaches T at its first record whose best so
    far is <= T.

    Returns:
      ``(per, T, reach)``: ``per[tuner]`` one row per seed (evaluations, run_steps,
      wall_s, stop, best, non_finite); ``T`` (None without a reference among ``names``);
      ``reach[name]`` for ``label`` (the references together, the better per seed) and
      each tuner: ``run_steps`` and ``wall_s`` to T (``median_time``), the per-seed values
      (``*_seeds``, inf where not reached) and ``reached`` (seeds reaching T).
    """
    per = {}
    for t in names:
        per[t] = [
            {
                "seed": s,
                "evaluations": len(runs[t, s]["records"]),
                "run_steps": runs[t, s]["records"][-1]["run_steps"],
                "wall_s": runs[t, s]["records"][-1]["wall_s"],
                "stop": runs[t, s]["stop"],
                "best": min(r["objective"] for r in runs[t, s]["records"]),
                "non_finite": sum(not r["finite"] for r in runs[t, s]["records"]),
            }
            for s in seeds
        ]
    references = [t for t in references if t in names]
    if not references:
        return per, None, {}
    target = upper_median(
        [min(min(r["objective"] for r in runs[u, s]["records"]) for u in references) for s in seeds]
    )
    reach = {}
    for t in [label, *names]:
        tuners = references if t == label else [t]
        cell = {}
        for key in ("run_steps", "wall_s"):
            per_seed = []
            for s in seeds:
                hits = [first_reaching(runs[u, s]["records"], target, key) for u in tuners]
                hits = [h for h in hits if h is not None]
                per_seed.append(float(min(hits)) if hits else math.inf)
            cell[key] = median_time(per_seed)
            cell[f"{key}_seeds"] = per_seed
        cell["reached"] = sum(math.isfinite(v) for v in cell["run_steps_seeds"])
        reach[t] = cell
    return per, target, reach


def fmt_value(value, spec: str = ".4g") -> str:
    """A number of a report: ``"-"`` for None or NaN, ``"not reached"`` for infinity (a
    time to a target never reached), else ``format(value, spec)``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "not reached"
    return format(value, spec)


def spread(values, spec: str = ".4g") -> str:
    """``"median [min, max]"`` of the values that are not None (``fmt_value`` each; the
    median alone when they are all equal, ``"-"`` when there is none)."""
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    mid = fmt_value(float(np.median(values)), spec)
    if len(values) == 1 or min(values) == max(values):
        return mid
    return f"{mid} [{fmt_value(min(values), spec)}, {fmt_value(max(values), spec)}]"
