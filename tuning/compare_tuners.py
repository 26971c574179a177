"""Gradient tuning against CMA-ES and random search at equal budget, same objective.

All three tuners minimise one deterministic function: the training objective of
``--config`` (CVaR_0.9 of the per-run cost for ``tuning/configs/robust.toml``) on one
fixed sample of ``n_train`` scenarios (the config's ``seed``, indices ``0..n_train-1``),
starting from the config's initial gains (theta0 = ``Parametrisation.init``):

* **gradient**: the library's tuner (``heli_jax.tuning.tune`` with ``fresh = false``),
  ``--grad-steps`` optimiser steps; one step simulates ``n_train`` runs (forward and
  backward), or ``2 n_train`` forward runs in ``"smoothing"`` mode, whose iterates are
  then each scored by one more forward batch (counted: ``3 n_train`` runs per step);
* **CMA-ES** (the ``cma`` package, ``pip install 'heli-jax[tune]'``): default population,
  step size ``--sigma`` in theta (log-gains: 0.3 ~ 30% per gain), forward evaluations only;
* **random search**: candidates theta0 + sigma N(0, I), the best kept.

Cost is counted in simulated run-steps (runs x samples per run; a gradient step
counts the same as a forward evaluation of the batch, its backward pass is not
counted: the wall time shows it) and in wall time since each tuner's start, JIT
compilation included for all three. CMA-ES and random search get ``--budget-factor``
times the gradient tuner's run-steps and stop before an evaluation that would exceed
it. A non-finite objective counts as ``PENALTY``. Each tuner's best gains (by training
objective) are then scored on the config's held-out validation scenarios.

Written to ``--out``: ``curves.csv`` (one row per evaluation: tuner, evaluation,
run_steps, wall_s, objective, best, finite), ``comparison.md`` (table and headline),
``comparison.png``, ``best_gains_<tuner>.json`` and ``metadata.json``.

    python tuning/compare_tuners.py --out out/tuners                      # full run
    python tuning/compare_tuners.py --out out/tuners_small --grad-steps 6 --n-train 8 --t-final 2
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import sys
import time
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.controller import VECTOR_GAINS
from heli_jax.gains_io import save_gains
from heli_jax.objective import describe
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.plotting import plot_tuner_comparison, save_figure
from heli_jax.tuning import Objective, load_tune_config, tune

ROOT = Path(__file__).resolve().parent
PENALTY = 1e6
"""Objective value given to a candidate whose objective is not finite."""
TUNERS = ("gradient", "CMA-ES", "random search")
CSV_FIELDS = ("tuner", "evaluation", "run_steps", "wall_s", "objective", "best", "finite")


# ---------------------------------------------------------------- tuners


class _Recorder:
    """Evaluation records of one tuner: cumulative run-steps, wall time, best so far."""

    def __init__(self):
        self.records: list[dict] = []
        self.start = time.perf_counter()
        self.best = math.inf

    def add(self, run_steps: int, value: float, theta_flat) -> dict:
        finite = math.isfinite(value)
        value = value if finite else PENALTY
        self.best = min(self.best, value)
        record = {
            "evaluation": len(self.records) + 1,
            "run_steps": int(run_steps),
            "wall_s": time.perf_counter() - self.start,
            "objective": value,
            "best": self.best,
            "finite": finite,
            "theta": np.array(theta_flat, float),
        }
        self.records.append(record)
        return record


def _check_budget(budget_run_steps, sigma):
    if not (isinstance(budget_run_steps, (int, np.integer)) and budget_run_steps > 0):
        raise ValueError(f"budget_run_steps={budget_run_steps!r} must be a positive integer")
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma={sigma!r} must be a positive number")


def _evaluate(objective: Objective, theta_flat, param, seed, indices) -> float:
    value = objective.value(param.unflatten(theta_flat), seed, indices)[0]
    return float(value)


def cma_es(
    objective: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
) -> list[dict]:
    """CMA-ES (``cma.CMAEvolutionStrategy``, default population) on ``objective.value``.

    Minimises the aggregate on scenarios ``indices`` of ``seed`` over the flat theta
    (see ``heli_jax.tuning``), from ``theta0_flat`` with step size ``sigma``; the
    sampler is seeded with ``rng_seed + 1`` (``cma`` reads seed 0 as "random").
    Evaluations stop before one that would take the simulated run-steps past
    ``budget_run_steps`` (a last, partial generation is evaluated but not told), or
    when CMA-ES meets one of its own stopping criteria. Pass a fresh ``Objective`` for
    its compilation to be counted in the wall time.

    Returns:
      one record per evaluation: ``evaluation`` (1, 2, ...), ``run_steps``
      (cumulative), ``wall_s`` (since the start), ``objective`` (``PENALTY`` where not
      finite), ``best`` (best so far), ``finite``, ``theta`` (flat).

    Raises:
      ValueError: a non-positive budget or sigma, or the ``cma`` package missing.
    """
    _check_budget(budget_run_steps, sigma)
    try:
        import cma
    except ImportError:
        raise ValueError("CMA-ES needs the 'cma' package: pip install 'heli-jax[tune]'") from None
    indices = np.asarray(indices)
    cost = objective.run_steps(len(indices))
    rec = _Recorder()
    es = cma.CMAEvolutionStrategy(
        np.asarray(theta0_flat, float), sigma, {"seed": rng_seed + 1, "verbose": -9}
    )
    spent, generation = 0, 0
    while spent + cost <= budget_run_steps and not es.stop():
        candidates = es.ask()
        values = []
        for x in candidates:
            if spent + cost > budget_run_steps:
                break
            spent += cost
            values.append(rec.add(spent, _evaluate(objective, x, param, seed, indices), x))
        partial = len(values) < len(candidates)
        if not partial:
            es.tell(candidates, [r["objective"] for r in values])
        generation += 1
        if progress and values:
            print(
                f"[CMA-ES] generation {generation}{' (partial)' if partial else ''}: "
                f"best {rec.best:.4g}, "
                f"{spent}/{budget_run_steps} run-steps, {rec.records[-1]['wall_s']:.0f} s",
                file=sys.stderr,
                flush=True,
            )
        if partial:
            break
    if progress and es.stop() and spent + cost <= budget_run_steps:
        print(f"[CMA-ES] stopped early: {dict(es.stop())}", file=sys.stderr, flush=True)
    return rec.records


def random_search(
    objective: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
) -> list[dict]:
    """Random search: candidates ``theta0 + sigma N(0, I)`` (``np.random.default_rng(rng_seed)``).

    Same arguments, budget rule and records as ``cma_es``.
    """
    _check_budget(budget_run_steps, sigma)
    indices = np.asarray(indices)
    theta0 = np.asarray(theta0_flat, float)
    cost = objective.run_steps(len(indices))
    rng = np.random.default_rng(rng_seed)
    rec = _Recorder()
    spent = 0
    while spent + cost <= budget_run_steps:
        x = theta0 + sigma * rng.standard_normal(theta0.shape)
        spent += cost
        row = rec.add(spent, _evaluate(objective, x, param, seed, indices), x)
        if progress and (row["evaluation"] % 20 == 0 or spent + cost > budget_run_steps):
            print(
                f"[random] evaluation {row['evaluation']}: best {rec.best:.4g}, "
                f"{spent}/{budget_run_steps} run-steps, {row['wall_s']:.0f} s",
                file=sys.stderr,
                flush=True,
            )
    return rec.records


def gradient_records(history: list[dict], param, base) -> list[dict]:
    """Records (as ``cma_es``'s) of a ``tune`` history: one per optimiser step.

    A step's theta is recovered from the natural gains the history holds.
    """
    records, best = [], math.inf
    for row in history:
        if "objective" not in row:
            continue
        value = float(row["objective"])
        finite = math.isfinite(value)
        value = value if finite else PENALTY
        best = min(best, value)
        updates = {}
        for name in param.names:
            if name in VECTOR_GAINS:
                updates[name] = np.array([row[f"{name}_pitch"], row[f"{name}_yaw"]], float)
            else:
                updates[name] = np.asarray(row[name], float)
        theta = param.flatten(param.init(base._replace(**updates)))
        records.append(
            {
                "evaluation": len(records) + 1,
                "run_steps": int(row["run_steps"]),
                "wall_s": float(row["wall_s"]),
                "objective": value,
                "best": best,
                "finite": finite,
                "theta": theta,
            }
        )
    return records


def scored_records(records: list[dict], score, run_steps_per_score: int) -> list[dict]:
    """The records of a ``"smoothing"`` tune, each iterate's objective evaluated exactly.

    That tuner's own objective values are the means of its perturbed pairs, not the
    objective at theta; each iterate is scored by ``score(theta)`` (one more forward batch,
    counted: ``run_steps_per_score`` run-steps and its wall time added from then on).
    """
    out, best, extra_steps, extra_wall = [], math.inf, 0, 0.0
    for record in records:
        started = time.perf_counter()
        value = score(record["theta"])
        extra_wall += time.perf_counter() - started
        extra_steps += run_steps_per_score
        finite = math.isfinite(value)
        value = value if finite else PENALTY
        best = min(best, value)
        out.append(
            record
            | {
                "objective": value,
                "best": best,
                "finite": finite,
                "run_steps": record["run_steps"] + extra_steps,
                "wall_s": record["wall_s"] + extra_wall,
            }
        )
    return out


def first_reaching(records: list[dict], target: float) -> int | None:
    """Run-steps at which the best-so-far objective first is <= ``target`` (None: never)."""
    for record in records:
        if record["best"] <= target:
            return record["run_steps"]
    return None


def best_record(records: list[dict]) -> dict:
    """The first record with the lowest objective."""
    return min(records, key=lambda r: r["objective"])


# ---------------------------------------------------------------- script


def _config(args):
    for name in ("grad_steps", "n_train", "n_validation"):
        value = getattr(args, name)
        if value is not None and value <= 0:
            raise ValueError(f"--{name.replace('_', '-')}={value} must be positive")
    for name in ("budget_factor", "sigma", "t_final"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')}={value} must be a positive number")
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be non-negative")
    config = load_tune_config(args.config)
    sim = config.sim
    if args.t_final is not None:
        sim = dataclasses.replace(sim, t_final=args.t_final)
    overrides = {"sim": sim, "fresh": False}
    for name, key in (("grad_steps", "steps"), ("n_train", "n_train")):
        if getattr(args, name) is not None:
            overrides[key] = getattr(args, name)
    if args.n_validation is not None:
        overrides["n_validation"] = args.n_validation
    config = dataclasses.replace(config, **overrides)
    if args.budget_factor * config.steps < 1:
        raise ValueError(
            f"--budget-factor={args.budget_factor:g} x {config.steps} gradient steps gives "
            "the baselines less than one evaluation"
        )
    return config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "robust.toml")
    parser.add_argument("--grad-steps", type=int, default=None, help="default: the config's")
    parser.add_argument(
        "--budget-factor",
        type=float,
        default=3.0,
        help="CMA-ES / random-search run-steps as a multiple of the gradient tuner's",
    )
    parser.add_argument("--sigma", type=float, default=0.3, help="initial step in theta")
    parser.add_argument("--n-train", type=int, default=None, help="default: the config's")
    parser.add_argument("--n-validation", type=int, default=None, help="default: the config's")
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the CMA-ES / random samplers")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        _run(args)
    except ValueError as err:
        print(f"compare_tuners: error: {err}", file=sys.stderr)
        return 2
    return 0


def _run(args) -> None:
    config = _config(args)
    param = config.parametrisation
    progress = not args.quiet
    indices = np.arange(config.n_train)
    theta0 = param.flatten(param.init(config.initial))
    try:
        import cma  # noqa: F401  (checked before the gradient run is spent)
    except ImportError:
        raise ValueError("CMA-ES needs the 'cma' package: pip install 'heli-jax[tune]'") from None
    # tune's wall_s excludes its own validation; validate only at the first and last step
    result = tune(dataclasses.replace(config, validate_every=config.steps), progress=progress)
    records = {"gradient": gradient_records(result.history, param, config.initial)}
    scorer = Objective(config)

    def score(theta_flat, seed, idx):
        return float(scorer.value(param.unflatten(theta_flat), seed, idx)[0])

    if config.grad_mode == "smoothing":
        records["gradient"] = scored_records(
            records["gradient"],
            lambda theta: score(theta, config.seed, indices),
            scorer.run_steps(len(indices)),
        )
    budget = max(1, round(args.budget_factor * records["gradient"][-1]["run_steps"]))
    for name, tuner in (("CMA-ES", cma_es), ("random search", random_search)):
        records[name] = tuner(
            Objective(config),  # fresh: its compilation is timed
            theta0,
            param,
            config.seed,
            indices,
            budget,
            sigma=args.sigma,
            rng_seed=args.seed,
            progress=progress,
        )
    val_indices = np.arange(config.n_validation)
    rows = [
        {
            "tuner": "initial gains",
            "training": score(theta0, config.seed, indices),
            "validation": score(theta0, config.validation_seed, val_indices),
        }
    ]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    for name in TUNERS:
        mine = records[name]
        best = best_record(mine)
        rows.append(
            {
                "tuner": name,
                "evaluations": len(mine),
                "run_steps": mine[-1]["run_steps"],
                "wall_s": mine[-1]["wall_s"],
                "training": best["objective"],
                "validation": score(best["theta"], config.validation_seed, val_indices),
                "non_finite": sum(not r["finite"] for r in mine),
            }
        )
        gains = param.gains(param.unflatten(best["theta"]), config.initial)
        save_gains(
            out / f"best_gains_{_slug(name)}.json",
            hj.Gains(*(np.asarray(v, float) for v in gains)),
            {
                "tuner": name,
                "training_objective": best["objective"],
                "evaluation": best["evaluation"],
                "run_steps": best["run_steps"],
            },
        )
    atomic_write_text(out / "curves.csv", _curves_csv(records))
    atomic_write_text(out / "comparison.md", _table(rows, records, config, args, budget))
    curves = {
        name: tuple(
            np.array([r[k] for r in records[name]]) for k in ("run_steps", "wall_s", "best")
        )
        for name in TUNERS
    }
    title = (
        f"Tuners on one fixed training sample ({config.n_train} scenarios, "
        f"{config.sim.t_final:g} s, {describe(config.weights)})"
    )
    save_figure(plot_tuner_comparison(curves, title), out / "comparison.png")
    write_metadata(
        out,
        {
            "tune": config,
            "budget_factor": args.budget_factor,
            "budget_run_steps": budget,
            "sigma": args.sigma,
            "sampler_seed": args.seed,
            "penalty": PENALTY,
        },
        seed=config.seed,
        extra={"validation_seed": config.validation_seed, "results": rows},
    )
    if progress:
        print(_headline(records), file=sys.stderr, flush=True)


def _slug(name: str) -> str:
    return name.lower().replace("-", "").replace(" ", "_")


def _curves_csv(records: dict) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    for name in TUNERS:
        writer.writerows({"tuner": name, **r} for r in records[name])
    return buffer.getvalue()


def _headline(records: dict) -> str:
    return " ".join(_reach_sentence(records, name) for name in ("CMA-ES", "random search"))


def _reach_sentence(records: dict, baseline: str) -> str:
    symbol = {"CMA-ES": "R_c", "random search": "R_r"}[baseline]
    target = best_record(records[baseline])["objective"]
    r_base = first_reaching(records[baseline], target)
    r_grad = first_reaching(records["gradient"], target)
    if r_grad is None:
        grad_best = best_record(records["gradient"])["objective"]
        return (
            f"gradient did not reach {baseline}'s best ({target:.4g}) within its budget; "
            f"its best was {grad_best:.4g}."
        )
    return (
        f"gradient reached {baseline}'s best objective ({target:.4g}) after {r_grad} "
        f"run-steps; {baseline} first reached it after {r_base}: ratio R_g / {symbol} = "
        f"{r_grad / r_base:.3g}."
    )


def _table(rows: list[dict], records: dict, config, args, budget: int) -> str:
    lines = [
        f"Training objective: {describe(config.weights)} of the per-run cost on one fixed "
        f"sample of {config.n_train} scenarios (seed {config.seed}), {config.sim.t_final:g} s "
        f"horizon; validation: the best gains (by training objective) on "
        f"{config.n_validation} held-out scenarios (seed {config.validation_seed}). "
        f"CMA-ES and random search: budget {args.budget_factor:g} x the gradient tuner's "
        f"run-steps ({budget}), sigma {args.sigma:g}, sampler seed {args.seed}. Wall time "
        "since each tuner's start, JIT compilation included; "
        + (
            f"a gradient step (smoothing, sigma {config.smoothing_sigma:g}) counts its two "
            "perturbed batches and the batch that scores its iterate."
            if config.grad_mode == "smoothing"
            else "a gradient step counts the run-steps of its forward pass only."
        ),
        "",
        "| tuner | evaluations | simulated run-steps | wall time (s) | best training objective "
        "| validation objective | non-finite evaluations |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row["tuner"] == "initial gains":
            lines.append(
                f"| initial gains | 1 | - | - | {row['training']:.4g} | "
                f"{row['validation']:.4g} | - |"
            )
            continue
        lines.append(
            f"| {row['tuner']} | {row['evaluations']} | {row['run_steps']} | "
            f"{row['wall_s']:.1f} | {row['training']:.4g} | {row['validation']:.4g} | "
            f"{row['non_finite']} |"
        )
    lines += ["", _reach_sentence(records, "CMA-ES"), "", _reach_sentence(records, "random search")]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    hj.SimConfig()  # x64 on before any array is made
    raise SystemExit(main())
