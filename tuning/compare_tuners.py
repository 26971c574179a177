"""Tuning strategies compared at equal run-step and wall-time budgets, over seeds.

Every tuner is a ``heli_jax.STRATEGIES`` strategy run by the library's loop
(``heli_jax.tuning.records.record_run``, i.e. ``minimise``) on one deterministic
function: the training objective of ``--config`` (default ``tuning/configs/hardware.toml``;
any tune TOML works) on one fixed sample of ``n_train`` scenarios (the config's ``seed``,
indices ``0..n_train-1``), from the config's initial gains. The sample is the same for
every tuner and seed; a seed (``--seeds``) is a tuner's own randomness (the key of
``minimise``: its population samples, its perturbation directions). The tuners
(``TUNERS``; this script holds no tuner code):

* ``switch``: ``switch(first=cmaes, second=lbfgs)``, CMA-ES until the exact gradient at its
  best point is informative (probed every 2nd generation), then L-BFGS on it;
  ``switch_restart`` the same with ``handback="restart"`` (CMA-ES begun anew at L-BFGS's
  point when L-BFGS stops); ``switch_wide`` restarts it with step ``--sigma`` whatever its
  first step (``--sigma-of switch_wide=1.0``: wide to leave the plateau, then narrow);
* ``smoothing_lbfgs``: ``switch(first=adam, probe_every=4, first_estimator="smoothing")``,
  "smoothing, then L-BFGS", the hardware study's first winner;
* ``blend``, ``smoothing``: Adam on that estimator (the config's learning rate and schedule,
  the schedule over the steps that fit the run-step budget), each iterate scored by one more
  forward batch (``strategies.scored``: the estimator's value is the pairs' mean);
* ``lbfgs``: L-BFGS on the exact reverse-mode gradient from the start;
* ``cmaes``, ``sep_cmaes`` (evosax, a generation one ``jax.jit`` call), ``pycma``,
  ``guided_es`` (surrogate: reverse mode truncated to ``--guide-truncate`` s) and ``random``,
  with step size ``--sigma`` (``--sigma-of TUNER=VALUE``: another for that tuner, e.g. the
  CMA-ES phase of ``switch``) and their default populations (``--population-of
  TUNER=N``: another for that tuner).

Budgets: ``--budget-run-steps`` simulated run-steps (default: ``--grad-steps`` steps of the
blend tuner, 3 ``n_train`` runs a step) and ``--budget-wall-s`` seconds (default: none),
whichever comes first, the same for every tuner (``heli_jax.tuning.Budget``: a step, a
generation, starts only while the budget holds). Wall time counts each run's compilation:
before every (tuner, seed) run the in-process program caches are cleared, so that each run
starts as a fresh process would (``--warm`` keeps them: the wall time of programs already
compiled, as a second ``tune()`` in one process has it); JAX's persistent compilation cache
(on by default, ``HELI_JAX_CACHE``; ``--compilation-cache DIR`` to choose the folder,
``HELI_JAX_CACHE=off`` for a cold comparison) then decides whether compiling means loading.
A non-finite objective counts as ``PENALTY``.

Results (``comparison.md``, per tuner, median [min, max] over seeds): the best objective
within the budgets, the validation objective (``n_validation`` held-out scenarios of
``validation_seed``) of the best point, and the run-steps and wall time to reach CMA-ES's
best, ``T = upper median over seeds of min(best of pycma, best of evosax CMA-ES)`` (the
(floor(S/2) + 1)-th smallest of S values: more than half the seeds reach it whatever S); a
tuner reaches T at its first evaluation whose best so far is <= T. The table states, per
tuner, how many seeds reached T; the median is "not reached" when at least half did not.

Written to ``--out`` as they come: ``curves.csv`` (one row per evaluation),
``runs/<tuner>_seed<k>.json`` (each finished run's records: ``--resume`` skips the runs
already there), then ``comparison.md``, ``comparison.png`` (best so far against run-steps
and wall time, median and min-max band over seeds), ``best_gains_<tuner>_seed<k>.json``
and ``metadata.json``.

    python tuning/compare_tuners.py --out out/tuners --seeds 10 11 12 13 14 15 16 17 18 19 \\
        --tuners switch smoothing_lbfgs pycma cmaes --budget-wall-s 600
    python tuning/compare_tuners.py --out out/tuners_small --config tuning/configs/robust.toml \\
        --grad-steps 6 --n-train 8 --t-final 2 --seeds 0 1
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import argparse
import csv
import dataclasses
import io
import math
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

import heli_jax as hj
from heli_jax import compilation_cache
from heli_jax.gains_io import save_gains
from heli_jax.objective import describe
from heli_jax.outputs import (
    atomic_write_text,
    check_out_dir,
    claim_folder,
    to_jsonable,
    write_metadata,
)
from heli_jax.plotting import save_figure
from heli_jax.progress import note
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import Budget, Problem, estimators, load_tune_config
from heli_jax.tuning import strategies as st
from heli_jax.tuning.records import (
    best_record,
    fmt_value,
    load_run,
    median_curve,
    reaching,
    record_run,
    save_run,
    spread,
)

ROOT = Path(__file__).resolve().parent
DEFAULT_CONFIG = ROOT / "configs" / "hardware.toml"
PENALTY = st.PENALTY
CSV_FIELDS = ("tuner", "seed", "evaluation", "run_steps", "wall_s", "objective", "best", "finite")
CMA_REFERENCE = ("pycma", "cmaes")
"""The full-covariance CMA-ES whose better best, per seed, makes the target."""


class Tuner(NamedTuple):
    """A tuner of the comparison: a label and how to make its strategy and problem."""

    label: str
    make: object
    """``(args) -> Strategy``."""
    estimator: str | None = None
    """The configured estimator it runs (None: the config's)."""
    scheduled: bool = False
    """Whether its schedule spans the steps that fit the run-step budget (``steps``)."""


def _switch(args, **options):
    return st.switch(first=st.cmaes(sigma=args.sigma, population=args.population), **options)


TUNERS = {
    "switch": Tuner("CMA-ES, then L-BFGS", lambda a: _switch(a)),
    "switch_restart": Tuner(
        "CMA-ES, then L-BFGS, CMA-ES restarted there", lambda a: _switch(a, handback="restart")
    ),
    "switch_wide": Tuner(
        "CMA-ES, then L-BFGS, CMA-ES restarted there at --sigma",
        lambda a: _switch(a, handback="restart", restart_options={"sigma": a.restart_sigma}),
    ),
    "smoothing_lbfgs": Tuner(
        "smoothing, then L-BFGS",
        lambda a: st.switch(first=st.scored(st.adam()), probe_every=4, first_estimator="smoothing"),
        scheduled=True,
    ),
    "blend": Tuner("blend (Adam)", lambda a: st.scored(st.adam()), "blend", True),
    "smoothing": Tuner("smoothing (Adam)", lambda a: st.scored(st.adam()), "smoothing", True),
    "lbfgs": Tuner("L-BFGS", lambda a: st.lbfgs()),
    "cmaes": Tuner("evosax CMA-ES", lambda a: st.cmaes(a.sigma, a.population)),
    "sep_cmaes": Tuner("evosax Sep-CMA-ES", lambda a: st.sep_cmaes(a.sigma, a.population)),
    "pycma": Tuner("pycma CMA-ES", lambda a: st.pycma(a.sigma, a.population)),
    "guided_es": Tuner(
        "Guided ES",
        lambda a: st.guided_es(a.sigma, a.population, truncate=a.guide_truncate),
        scheduled=True,
    ),
    "random": Tuner("random search", lambda a: st.random_search(a.sigma, a.population)),
}
POPULATION_TUNERS = ("switch", "switch_restart", "switch_wide", "cmaes", "sep_cmaes", "pycma")
POPULATION_TUNERS += ("guided_es", "random")
"""The tuners with a population (``--population-of``; CMA-ES's for ``switch*``)."""
DEFAULT_TUNERS = ("switch", "smoothing_lbfgs", "blend", "lbfgs", "cmaes", "pycma", "random")


# ---------------------------------------------------------------- runs


def _cold() -> None:
    """No compiled program left in this process: the next run compiles (or loads from the
    persistent cache) what it needs, as a fresh process."""
    estimators._PROGRAMS.clear()
    st._COMPILED.clear()
    jax.clear_caches()


def _step_run_steps(problem: Problem, tuner: str) -> int:
    """Run-steps of one step of a scheduled tuner (its estimator, plus the scoring batch)."""
    objective, n = problem.objective, problem.n_train
    if tuner == "guided_es":
        pop = st.default_population(problem.dim)
        return objective.gradient_run_steps(n) + (pop + pop % 2) * objective.run_steps(n)
    return objective.gradient_run_steps(n) + objective.run_steps(n)


def _tuner_config(config, tuner: str, budget: int):
    """The config a tuner runs: its estimator, and ``steps`` = the steps that fit the
    run-step budget for a scheduled one (its schedule spans them)."""
    t = TUNERS[tuner]
    changes = {} if t.estimator is None else {"grad_mode": t.estimator, "truncate": None}
    cfg = dataclasses.replace(config, **changes)
    if tuner == "smoothing_lbfgs":
        cfg = dataclasses.replace(cfg, grad_mode="smoothing", truncate=None)
    if t.scheduled:
        steps = budget // _step_run_steps(Problem(cfg), tuner)
        if steps < 1:
            raise ValueError(f"--budget-run-steps={budget} is less than one step of {tuner}")
        cfg = dataclasses.replace(cfg, steps=steps)
    return cfg


class _Curves:
    """``curves.csv``, rewritten (atomically) as records come, at most once a second but
    whenever a run ends (``flush``)."""

    def __init__(self, path: Path, rows=()):
        self.path, self.rows, self.last = path, list(rows), -math.inf

    def add(self, tuner: str, seed: int, record: dict) -> None:
        self.rows.append({"tuner": tuner, "seed": seed, **record})
        if time.perf_counter() - self.last > 1.0:
            self.flush()

    def flush(self) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, buffer.getvalue())
        self.last = time.perf_counter()


def _run_file(out: Path, tuner: str, seed: int) -> Path:
    return out / "runs" / f"{tuner}_seed{seed}.json"


def run_all(args, config, names, budget, progress: bool) -> dict:
    """``runs[tuner, seed] = {"records", "stop", "steps"}``, each run written as it ends."""
    curves = _Curves(args.out / "curves.csv")
    runs = {}
    for seed in args.seeds:
        for t in names:
            path = _run_file(args.out, t, seed)
            if args.resume and path.exists():
                runs[t, seed] = load_run(path)
                for record in runs[t, seed]["records"]:
                    curves.add(TUNERS[t].label, seed, record)
                continue
            cfg = _tuner_config(config, t, budget)
            if not args.warm:
                _cold()
            note(f"[{t}] seed {seed}", progress)
            strategy = TUNERS[t].make(_tuner_args(args, t))
            run = record_run(
                Problem(cfg),
                strategy,
                Budget(cfg.steps if TUNERS[t].scheduled else None, budget, args.budget_wall_s),
                seed,
                lambda r, t=t, seed=seed: curves.add(TUNERS[t].label, seed, r),
            )
            curves.flush()
            runs[t, seed] = {"records": run.records, "stop": run.stop, "steps": run.steps}
            save_run(path, runs[t, seed])
            best = min(r["best"] for r in run.records) if run.records else math.nan
            note(
                f"[{t}] seed {seed}: {run.stop} after {run.steps} steps, best {best:.4g}", progress
            )
    curves.flush()
    return runs


# ---------------------------------------------------------------- analysis


def report(args, config, names, runs, budget) -> None:
    out, param = args.out, config.parametrisation
    problem = Problem(config)
    initial = {"training": problem.value(problem.x0), "validation": problem.validation(problem.x0)}
    validation, cache = {}, {}
    for (t, seed), run in runs.items():
        best = best_record(run["records"])
        digest = best["theta"].tobytes()
        if digest not in cache:
            cache[digest] = problem.validation(best["theta"])
        validation[t, seed] = cache[digest]
        gains = param.gains(param.unflatten(best["theta"]), config.initial)
        save_gains(
            out / f"best_gains_{t}_seed{seed}.json",
            type(gains)(*(np.asarray(v, float) for v in gains)),
            {
                "tuner": TUNERS[t].label,
                "seed": seed,
                "training_objective": best["objective"],
                "validation_objective": validation[t, seed],
                "run_steps": best["run_steps"],
                "wall_s": best["wall_s"],
            },
            controller=config.sim.controller,
        )
    per, target, reach = reaching(runs, names, args.seeds, CMA_REFERENCE, "CMA-ES")
    for t in names:
        for row in per[t]:
            row["validation"] = validation[t, row["seed"]]
    text = _table(args, config, names, per, target, reach, budget, initial)
    atomic_write_text(out / "comparison.md", text)
    label = {t: TUNERS[t].label for t in names}
    _plot(config, names, label, runs, args.seeds, out / "comparison.png")
    write_metadata(
        out,
        _spec(args, config, names, budget),
        seed=config.seed,
        extra={
            "initial": initial,
            "results": {TUNERS[t].label: rows for t, rows in per.items()},
            "cma_target": target,
            "reach": {
                ("CMA-ES" if t == "CMA-ES" else TUNERS[t].label): c for t, c in reach.items()
            },
            "compilation_cache": str(compilation_cache.cache_folder() or "off"),
        },
    )
    note(_headline(names, target, reach), not args.quiet)


def _table(args, config, names, per, target, reach, budget, initial) -> str:
    wall = args.budget_wall_s
    cache = compilation_cache.cache_folder()
    lines = [
        f"Training objective: {describe(config.weights)} of the per-run cost on one fixed "
        f"sample of {config.n_train} scenarios (seed {config.seed}), {config.sim.t_final:g} s "
        f"horizon, {len(config.parametrisation.labels())} parameters; validation: each run's "
        f"best point on {config.n_validation} held-out scenarios (seed "
        f"{config.validation_seed}). {len(args.seeds)} seeds "
        f"({' '.join(map(str, args.seeds))}); budgets: {budget} simulated run-steps and "
        + (f"{wall:g} s of wall time" if wall is not None else "no wall-time limit")
        + f" per run, whichever comes first; sigma {_sigmas(args)}. Wall time since each "
        + (
            "run's start, with the programs of earlier runs kept in memory (--warm; "
            if args.warm
            else "run's start, its compilation included (every run starts with no program in "
            "memory; "
        )
        + (f"persistent compilation cache {cache}" if cache else "no persistent cache")
        + ").",
        "",
        f"Initial gains: training {initial['training']:.4g}, validation "
        f"{initial['validation']:.4g}.",
        "",
        "Median over seeds [min, max]:",
        "",
        "| tuner | evaluations | run-steps | wall time (s) | best | validation objective "
        "| non-finite | stopped by |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in names:
        rows = per[t]
        stops = sorted({r["stop"] for r in rows})
        lines.append(
            f"| {TUNERS[t].label} | {spread([r['evaluations'] for r in rows], 'g')} | "
            f"{spread([r['run_steps'] for r in rows], 'g')} | "
            f"{spread([r['wall_s'] for r in rows], '.1f')} | "
            f"{spread([r['best'] for r in rows])} | "
            f"{spread([r['validation'] for r in rows])} | "
            f"{spread([r['non_finite'] for r in rows], 'g')} | {', '.join(stops)} |"
        )
    if target is not None:
        cma = reach["CMA-ES"]
        lines += [
            "",
            f"CMA-ES's best: T = {target:.6g}, the upper median over seeds of the better of "
            + " and ".join(TUNERS[t].label for t in CMA_REFERENCE if t in names)
            + ". Run-steps and wall time at which a tuner's best so far first is <= T "
            "(median over seeds, 'not reached' when at least half the seeds did not; "
            "CMA-ES: the earlier of the two per seed), their ratio to CMA-ES's, and the "
            "seeds that reached T:",
            "",
            "| tuner | run-steps to T | ratio | wall time to T (s) | ratio | seeds reaching T |",
            "|---|---|---|---|---|---|",
        ]
        for t in ["CMA-ES", *names]:
            cell = reach[t]
            lines.append(
                f"| {'CMA-ES (reference)' if t == 'CMA-ES' else TUNERS[t].label} | "
                f"{fmt_value(cell['run_steps'], 'g')} | "
                f"{fmt_value(cell['run_steps'] / cma['run_steps'], '.3g')} | "
                f"{fmt_value(cell['wall_s'], '.1f')} | "
                f"{fmt_value(cell['wall_s'] / cma['wall_s'], '.3g')} | "
                f"{cell['reached']}/{len(args.seeds)} |"
            )
        lines += ["", _headline(names, target, reach)]
    return "\n".join(lines) + "\n"


def _headline(names, target, reach) -> str:
    if target is None:
        return "No CMA-ES selected: no reaching analysis."
    cma, parts = reach["CMA-ES"], []
    for t in names:
        if t in CMA_REFERENCE:
            continue
        cell, label = reach[t], TUNERS[t].label
        seeds = f"{cell['reached']}/{len(cell['run_steps_seeds'])} seeds"
        if math.isinf(cell["run_steps"]):
            parts.append(f"{label} reached CMA-ES's best ({target:.4g}) in {seeds}.")
        else:
            parts.append(
                f"{label} reached CMA-ES's best ({target:.4g}) in {seeds}, median "
                f"{cell['run_steps'] / cma['run_steps']:.3g} x CMA-ES's run-steps and "
                f"{cell['wall_s'] / cma['wall_s']:.3g} x its wall time."
            )
    return " ".join(parts) if parts else f"CMA-ES's best: {target:.4g}."


def _plot(config, names, label, runs, seeds, path) -> None:
    """``comparison.png``: best so far against run-steps and wall time, log-x, the median
    over seeds and its min-max band, one line per tuner."""
    from heli_jax.plotting import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6), layout="constrained")
    drawn = []
    for i, t in enumerate(names):
        per_seed = [runs[t, s]["records"] for s in seeds]
        for ax, key in zip(axes, ("run_steps", "wall_s"), strict=True):
            grid, median, low, high = median_curve(per_seed, key)
            drawn.append(low[np.isfinite(low)])
            color = f"C{i % 10}"
            marker = "." if len(grid) < 3 else None
            ax.plot(grid, median, drawstyle="steps-post", color=color, marker=marker)
            ax.fill_between(grid, low, high, step="post", color=color, alpha=0.2, lw=0)
    values = np.concatenate(drawn)
    log_y = values.size and values.min() > 0 and values.max() > 3 * values.min()
    axes[0].set_xlabel("simulated run-steps")
    axes[1].set_xlabel("wall time since the run's start (s)")
    for ax in axes:
        ax.set_xscale("log")
        if log_y:
            ax.set_yscale("log")
        ax.set_ylabel("best objective so far")
        ax.grid(alpha=0.3, which="both")
    fig.legend(axes[0].get_lines(), [label[t] for t in names], loc="outside right center")
    fig.suptitle(
        f"Tuners on one fixed training sample ({config.n_train} scenarios, "
        f"{config.sim.t_final:g} s, {describe(config.weights)}): median and min-max over "
        f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''}"
    )
    save_figure(fig, path)


# ---------------------------------------------------------------- script


def _spec(args, config, names, budget) -> dict:
    return {
        "tune": to_jsonable(config),
        "tuners": list(names),
        "seeds": list(args.seeds),
        "budget_run_steps": budget,
        "budget_wall_s": args.budget_wall_s,
        "sigma": args.sigma,
        **({"sigma_of": dict(args.sigma_of)} if args.sigma_of else {}),
        **({"population_of": dict(args.population_of)} if args.population_of else {}),
        "guide_truncate": args.guide_truncate,
        "penalty": PENALTY,
        "warm": args.warm,
    }


def _setup(args):
    """The checked options: ``(config, tuners, run-step budget)``."""
    names = ("grad_steps", "n_train", "n_validation", "budget_run_steps", "sigma", "t_final")
    for name in (*names, "budget_wall_s", "guide_truncate"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')}={value} must be a positive number")
    if any(s < 0 for s in args.seeds) or len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"--seeds {' '.join(map(str, args.seeds))}: distinct, non-negative")
    names = args.tuners or list(DEFAULT_TUNERS)
    unknown = [t for t in names if t not in TUNERS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"--tuners {' '.join(names)}: name each once, from {list(TUNERS)}")
    names = [t for t in TUNERS if t in names]
    config = load_tune_config(args.config)
    overrides = {"fresh": False}
    if args.t_final is not None:
        overrides["sim"] = dataclasses.replace(config.sim, t_final=args.t_final)
    for name in ("n_train", "n_validation"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    config = dataclasses.replace(config, **overrides)
    budget = args.budget_run_steps
    if budget is None:
        budget = args.grad_steps * 3 * Problem(config).objective.run_steps(config.n_train)
    for t, sigma in args.sigma_of:
        if t not in names or not (math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"--sigma-of {t}={sigma}: a positive step for one of --tuners")
    for t, n in args.population_of:
        if t not in names or t not in POPULATION_TUNERS or n < 2:
            raise ValueError(f"--population-of {t}={n}: >= 2, for one of --tuners with one")
    for t in names:
        TUNERS[t].make(_tuner_args(args, t))  # a missing package or a bad option, first
        _tuner_config(config, t, budget)
    return config, names, budget


def _of(cast):
    """The parser of ``--sigma-of`` / ``--population-of``'s ``TUNER=VALUE``."""

    def parse(text: str):
        tuner, _, value = text.partition("=")
        return tuner.strip(), cast(value)

    parse.__name__ = f"TUNER={cast.__name__}"
    return parse


def _tuner_args(args, tuner: str):
    """``args`` as ``tuner`` sees them: its own ``--sigma-of`` step and
    ``--population-of`` population (None: the default), if it has them (``restart_sigma``:
    ``--sigma``)."""
    sigma = dict(args.sigma_of).get(tuner, args.sigma)
    population = dict(args.population_of).get(tuner)
    own = {"sigma": sigma, "population": population, "restart_sigma": args.sigma}
    return argparse.Namespace(**(vars(args) | own))


def _sigmas(args) -> str:
    own = "".join(f", {t} {sigma:g}" for t, sigma in args.sigma_of)
    populations = "".join(f", {t} {n}" for t, n in args.population_of)
    return f"{args.sigma:g}{own}" + (f"; population{populations[1:]}" if populations else "")


def _seconds_or_none(text: str):
    """``--guide-truncate``'s value: a float, or ``none`` for no truncation."""
    return None if text.strip().lower() == "none" else float(text)


@script("compare_tuners", resume_hint="resume with --resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument(
        "--tuners", nargs="+", default=None, help=f"default: {' '.join(DEFAULT_TUNERS)}"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--grad-steps", type=int, default=60, help="sets the default budget")
    parser.add_argument("--budget-run-steps", type=int, default=None)
    parser.add_argument("--budget-wall-s", type=float, default=None)
    parser.add_argument("--sigma", type=float, default=0.3, help="initial step in theta")
    for flag, cast, what in (("sigma", float, "initial step"), ("population", int, "population")):
        parser.add_argument(
            f"--{flag}-of",
            type=_of(cast),
            action="append",
            default=[],
            metavar=f"TUNER={cast.__name__}",
            help=f"another {what} for one tuner (repeatable)",
        )
    parser.add_argument(
        "--guide-truncate",
        type=_seconds_or_none,
        default=0.02,
        help="Guided ES's truncation window (s), or none: the whole horizon",
    )
    parser.add_argument("--n-train", type=int, default=None, help="default: the config's")
    parser.add_argument("--n-validation", type=int, default=None, help="default: the config's")
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    parser.add_argument(
        "--compilation-cache",
        type=path_arg,
        default=None,
        help="JAX's persistent compilation cache folder (default: HELI_JAX_CACHE's)",
    )
    parser.add_argument("--resume", action="store_true", help="keep the runs already done")
    parser.add_argument(
        "--warm",
        action="store_true",
        help="keep compiled programs from run to run (default: each run compiles, or loads"
        " from the persistent cache, what it needs, as a fresh process would)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    check_out_dir(args.out)
    if args.compilation_cache is not None:
        check_out_dir(args.compilation_cache)
        args.compilation_cache.mkdir(parents=True, exist_ok=True)
        compilation_cache.use(args.compilation_cache)
    config, names, budget = _setup(args)
    started = (args.out / "runs").exists()
    claim_folder(
        args.out,
        "compare.json",
        _spec(args, config, names, budget),
        args.resume,
        started,
        "tuner comparison",
    )
    runs = run_all(args, config, names, budget, not args.quiet)
    report(args, config, names, runs, budget)
    return 0


if __name__ == "__main__":
    hj.SimConfig()  # x64 on before any array is made
    raise SystemExit(main())
