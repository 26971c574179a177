"""Dimension ladder: tuners against the number of tuned parameters, equal budgets, seeds.

Nested problems of the paper's controller (``Parametrisation.groups``), from the 12 robust
constants (``tuning/configs/robust.toml``'s ``[tunable] names``) up:

====  =========================================================================
n     tuned
====  =========================================================================
12    k, K2 (per axis), Gamma_w, Gamma_varpi, Gamma_omega, eta_w, eta_varpi,
      eta_omega, gamma, rbf_width
60    + their time schedules over 4 knots (group ``"schedule"``, 4 x 12)
251   + one RBF width per node (``"widths"``, 64, in place of the common one) and
      W_hat(0) (``"W_hat0"``, 2 x 64)
763   + the RBF centres' offsets (``"centres"``, 64 x 8)
====  =========================================================================

on two problems with robust.toml's scenario distribution and cost:

* ``saturated``: the 24 V loop of robust.toml. The gradient tuner is the blend estimator
  (``grad_mode = "blend"``, the best gradient-using tuner of the hardware study,
  ``docs/hardware_tuning.md``);
* ``smooth``: the same without the voltage limit, where the exact reverse-mode gradient
  is informative: the gradient tuner is exact reverse mode.

Every problem starts from the committed 12-gain robust gains
(``tuning/results/robust_gains.json``; the groups at their neutral values: no shift, the
common width, zero weights, a schedule of ones) and is the training objective on one fixed
sample of ``--n-train`` scenarios (robust.toml's seed) over ``--t-final`` s. Tuners:

* ``gradient``: the config's optimiser (Adam, cosine schedule over ``--grad-steps``, the
  config's clip) on the estimator above; a blend iterate is scored by one more forward
  batch (its step value is the pairs' mean), counted; the exact tuner is deterministic
  and is run once for every seed;
* ``lbfgs``: L-BFGS (``optax.lbfgs``) on the exact reverse-mode gradient with a
  backtracking line search on the objective's value (its forward batches counted), in
  both problems (deterministic: run once for every seed);
* ``smoothing``: the same loop as ``gradient`` on the antithetic Gaussian-smoothing
  estimator;
* ``cma``: evosax CMA-ES (full covariance) up to 100 parameters, Sep-CMA-ES above (full
  CMA-ES's covariance has n^2 entries: 582,000 at n = 763), a whole generation one
  ``jax.jit`` call, population ``4 + floor(3 ln n)``, step ``--sigma``;
* ``random``: random search around the start, step ``--sigma``.

Budgets. Each (problem, n, tuner) is compiled once, before its seeds run, and the
compilation time is reported apart (``compile_s``); a run's wall time is that of its
evaluations. Every run stops at the first of ``--budget-wall-s`` seconds and
``--budget-run-steps`` simulated run-steps (runs x samples; a gradient step counts its
estimator's forward runs, not its backward pass: the wall time shows it), the same for
every tuner. Seeds (``--seeds``, >= 5) are each tuner's own randomness (directions,
samples), the scenarios stay the fixed sample.

Analysis, per problem and n: the target ``T``, the upper median over seeds of CMA-ES's
best (as in ``compare_tuners.py``); each tuner's median over seeds of the wall time and
run-steps at which its best first is <= T (not reached: when at least half the seeds
never do); the ratio of each to CMA-ES's, and the best gradient-using tuner's (``gradient``
or ``lbfgs``, the lower wall-time ratio). The crossover dimension, where the
wall-time ratio falls through 1 (log-log interpolation between rungs), with a bootstrap
interval: seeds resampled with replacement per tuner and rung (``--bootstrap`` draws),
T and the ratios recomputed.

Written to ``--out`` as the runs go: ``curves.csv`` (appended per run), ``runs.json``
(the finished runs and the compile times, atomically; ``--resume`` skips them),
``ladder.json``, ``ladder.md``, ``ladder.png`` (run-steps and wall time to T against n,
log-log, one row per problem), the best gains of each problem's largest rung
(``best_gains_<problem>_n<n>.json``) and ``metadata.json``.

    python tuning/ladder.py --out out/ladder                       # the study (~60 min)
    python tuning/ladder.py --out out/ladder_long --problems smooth --rungs 251 763 \
        --tuners lbfgs cma --budget-wall-s 45                      # longer budget (~12 min)
    python tuning/ladder.py --out out/ladder_small --rungs 12 60 --problems smooth \\
        --seeds 0 1 2 3 4 --budget-wall-s 2 --t-final 0.5 --n-train 2
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import dataclasses
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

import heli_jax as hj
from heli_jax.gains_io import save_gains
from heli_jax.outputs import atomic_write_text, check_out_dir, to_jsonable, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.progress import note
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import Budget, Parametrisation, Problem, load_tune_config
from heli_jax.tuning import strategies as st
from heli_jax.tuning.records import (
    first_reaching,
    fmt_value,
    median_time,
    record_run,
    upper_median,
)
from heli_jax.tuning.strategies import PENALTY

ROOT = Path(__file__).resolve().parent
CONFIG = ROOT / "configs" / "robust.toml"
START = ROOT / "results" / "robust_gains.json"
RUNGS = {
    12: (),
    60: ("schedule",),
    251: ("schedule", "widths", "W_hat0"),
    763: ("schedule", "widths", "W_hat0", "centres"),
}
"""Parameter count -> the groups switched on (module docstring)."""
PROBLEMS = {"saturated": (24.0, "blend"), "smooth": (None, "reverse")}
"""Problem -> (voltage limit, the gradient tuner's estimator)."""
TUNERS = ("gradient", "lbfgs", "smoothing", "cma", "random")
GRADIENT_USING = ("gradient", "lbfgs")
"""The tuners that use the simulator's derivative (the others are zeroth-order)."""
FULL_CMA_MAX = 100
"""Largest n run with full-covariance CMA-ES; Sep-CMA-ES above."""


CSV_FIELDS = ("problem", "n", "tuner", "seed", "evaluation", "run_steps", "wall_s", "objective")
CSV_FIELDS += ("best",)


def label(problem: str, n: int, tuner: str) -> str:
    """A tuner's name in the outputs."""
    if tuner == "gradient":
        return "blend" if PROBLEMS[problem][1] == "blend" else "exact reverse"
    if tuner == "cma":
        return "evosax CMA-ES" if n <= FULL_CMA_MAX else "evosax Sep-CMA-ES"
    if tuner == "lbfgs":
        return "exact reverse + L-BFGS"
    return {"smoothing": "smoothing", "random": "random search"}[tuner]


def problem_config(base, problem: str, n: int, args):
    """robust.toml's config for ``problem`` at rung ``n`` (module docstring)."""
    u_max, mode = PROBLEMS[problem]
    sim = dataclasses.replace(base.sim, t_final=args.t_final, u_max=u_max)
    param = Parametrisation(
        names=base.parametrisation.names,
        positivity=base.parametrisation.positivity,
        groups=RUNGS[n],
    )
    if param.size != n:
        raise RuntimeError(f"rung {n} has {param.size} parameters")
    return dataclasses.replace(
        base,
        sim=sim,
        parametrisation=param,
        n_train=args.n_train,
        fresh=False,
        grad_mode=mode,
        initial=hj.load_gains(START),
        steps=args.grad_steps,
    )


# ---------------------------------------------------------------- tuners


def tuner_config(config, tuner: str):
    """The config a tuner runs: the smoothing tuner's estimator is ``"smoothing"``; the
    others run the problem's (its forward objective serves the evolution strategies)."""
    if tuner == "smoothing":
        return dataclasses.replace(config, grad_mode="smoothing", truncate=None)
    if tuner == "lbfgs":
        return dataclasses.replace(config, grad_mode="reverse", truncate=None)
    return config


def deterministic(tuner: str, config) -> bool:
    """Whether a tuner has no randomness of its own (run once, standing for every seed)."""
    return tuner == "lbfgs" or (tuner == "gradient" and config.grad_mode == "reverse")


def strategy(tuner: str, n: int, args):
    """The ``heli_jax.STRATEGIES`` strategy a tuner runs at n parameters: Adam on the
    config's estimator, each iterate scored (``gradient``, ``smoothing``); L-BFGS; CMA-ES
    (Sep-CMA-ES above ``FULL_CMA_MAX``); random search."""
    if tuner == "lbfgs":
        return st.lbfgs()
    if tuner in ("gradient", "smoothing"):
        return st.scored(st.adam())
    if tuner == "cma":
        return st.cmaes(sigma=args.sigma) if n <= FULL_CMA_MAX else st.sep_cmaes(sigma=args.sigma)
    return st.random_search(sigma=args.sigma)


def run_tuner(tuner, config, seed, budget, args):
    """One (tuner, seed) run through the library's loop: ``(records, stop)``."""
    problem = Problem(config)
    steps = config.steps if tuner in ("gradient", "smoothing") else None
    run = record_run(
        problem,
        strategy(tuner, problem.dim, args),
        Budget(steps, budget, args.budget_wall_s),
        seed,
    )
    return run.records, run.stop


def warm_up(tuner, config, args) -> float:
    """Compile what ``tuner`` runs (two steps: the first iterate's and the updated one's
    types); its wall time."""
    started = time.perf_counter()
    record_run(Problem(config), strategy(tuner, config.parametrisation.size, args), Budget(2), 0)
    return time.perf_counter() - started


# ---------------------------------------------------------------- analysis


def time_to(records, target, key):
    value = first_reaching(records, target, key)
    return math.inf if value is None else float(value)


def rung_analysis(runs: dict, seeds) -> dict:
    """``runs[tuner][seed] -> records`` of one rung: the target and times to it."""
    bests = [min(r["best"] for r in runs["cma"][s]) if runs["cma"][s] else PENALTY for s in seeds]
    target = upper_median(bests)
    out = {"target": target, "cma_best": bests, "tuners": {}}
    for tuner, by_seed in runs.items():
        wall = [time_to(by_seed[s], target, "wall_s") for s in seeds]
        steps = [time_to(by_seed[s], target, "run_steps") for s in seeds]
        best = [min((r["best"] for r in by_seed[s]), default=PENALTY) for s in seeds]
        out["tuners"][tuner] = {
            "wall_to_target": median_time(wall),
            "run_steps_to_target": median_time(steps),
            "per_seed_wall": wall,
            "per_seed_run_steps": steps,
            "best_median": float(np.median(best)),
            "best_min": float(np.min(best)),
        }
    cma = out["tuners"]["cma"]
    for t in out["tuners"].values():
        t["wall_ratio"] = _ratio(t["wall_to_target"], cma["wall_to_target"])
        t["run_step_ratio"] = _ratio(t["run_steps_to_target"], cma["run_steps_to_target"])
    using = [t for t in GRADIENT_USING if t in out["tuners"]]
    best = min(using, key=lambda t: out["tuners"][t]["wall_ratio"])
    out["best_gradient_tuner"] = best
    out["wall_ratio"] = out["tuners"][best]["wall_ratio"]
    out["run_step_ratio"] = min(out["tuners"][t]["run_step_ratio"] for t in using)
    return out


def _ratio(a, b) -> float:
    if math.isinf(a):
        return math.inf
    return a / b if b > 0 else math.inf


def crossover(ns, ratios):
    """The n where the ratio first falls through 1, log-log interpolated; ``("below", n0)``
    when it is below 1 from the first rung, ``("above", n_last)`` when it never is."""
    ns, r = list(ns), [float(x) for x in ratios]
    if r[0] < 1:
        return "below", ns[0]
    for i in range(1, len(ns)):
        if r[i] < 1:
            if math.isinf(r[i - 1]):
                return "at", ns[i]
            a, b = math.log(r[i - 1]), math.log(r[i])
            f = a / (a - b)
            return "at", math.exp(math.log(ns[i - 1]) + f * (math.log(ns[i]) - math.log(ns[i - 1])))
    return "above", ns[-1]


def bootstrap_crossover(runs_by_n: dict, seeds, draws: int, rng) -> dict:
    """Crossover of resampled seeds (module docstring): its percentiles and how often it
    lies below the first or above the last rung."""
    ns = sorted(runs_by_n)
    values, kinds = [], []
    for _ in range(draws):
        ratios = []
        for n in ns:
            pick = {t: list(rng.choice(seeds, len(seeds))) for t in runs_by_n[n]}
            resampled = {t: {i: runs_by_n[n][t][s] for i, s in enumerate(pick[t])} for t in pick}
            ratios.append(rung_analysis(resampled, list(range(len(seeds))))["wall_ratio"])
        kind, value = crossover(ns, ratios)
        kinds.append(kind)
        values.append(value)
    values = np.asarray(values, float)
    return {
        "draws": draws,
        "p2.5": float(np.percentile(values, 2.5)),
        "p50": float(np.percentile(values, 50)),
        "p97.5": float(np.percentile(values, 97.5)),
        "below_first_rung": kinds.count("below") / draws,
        "above_last_rung": kinds.count("above") / draws,
    }


# ---------------------------------------------------------------- outputs


def report(out: Path, results: dict, compile_s: dict, args) -> str:
    lines = [
        "# Dimension ladder",
        "",
        f"robust.toml's scenarios and cost, {args.n_train} fixed scenarios over "
        f"{args.t_final:g} s, from the committed 12-gain robust gains; every tuner "
        f"{args.budget_wall_s:g} s of wall time (compilation apart) or "
        f"{args.budget_run_steps:.3g} run-steps, seeds {' '.join(map(str, args.seeds))}. "
        "Target T: the upper median over seeds of CMA-ES's best. Times to T are medians "
        "over seeds (module docstring of tuning/ladder.py).",
        "",
    ]
    for problem, per_n in results["problems"].items():
        lines += [
            f"## {problem}",
            "",
            "| n | T | tuner | best (median) | wall s to T | run-steps to T | compile s |",
            "|---|---|---|---|---|---|---|",
        ]
        for n, res in per_n["rungs"].items():
            for tuner, t in res["tuners"].items():
                lines.append(
                    f"| {n} | {res['target']:.4g} | {label(problem, int(n), tuner)} | "
                    f"{t['best_median']:.4g} | {fmt_value(t['wall_to_target'], '.3g')} | "
                    f"{fmt_value(t['run_steps_to_target'], '.3g')} | "
                    f"{compile_s.get(f'{problem}/{n}/{tuner}', math.nan):.1f} |"
                )
        lines += [
            "",
            "| n | best gradient-using tuner | its wall time to T / CMA-ES's | run-steps to T "
            "/ CMA-ES's (best gradient-using) |",
            "|---|---|---|---|",
        ]
        for n, res in per_n["rungs"].items():
            who = label(problem, int(n), res["best_gradient_tuner"])
            lines.append(
                f"| {n} | {who} | {fmt_value(res['wall_ratio'], '.3g')} | "
                f"{fmt_value(res['run_step_ratio'], '.3g')} |"
            )
        kind, value = per_n["crossover"]
        boot = per_n["bootstrap"]
        where = {"below": "below the first rung", "above": "above the last rung"}.get(
            kind, f"at n = {value:.0f}"
        )
        lines += [
            "",
            f"Crossover (wall-time ratio through 1): {where}; bootstrap ({boot['draws']} "
            f"draws) 95% interval {boot['p2.5']:.0f} .. {boot['p97.5']:.0f}, below the first "
            f"rung in {boot['below_first_rung']:.0%}, above the last in "
            f"{boot['above_last_rung']:.0%}.",
            "",
        ]
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "ladder.md", text)
    return text


def plot(results: dict, path: Path) -> None:
    from heli_jax.plotting import pyplot

    plt = pyplot()
    problems = list(results["problems"])
    fig, axes = plt.subplots(
        len(problems), 2, figsize=(11, 4 * len(problems)), squeeze=False, constrained_layout=True
    )
    for row, problem in enumerate(problems):
        rungs = results["problems"][problem]["rungs"]
        ns = [int(n) for n in rungs]
        for col, (key, name) in enumerate(
            (("run_steps_to_target", "run-steps to T"), ("wall_to_target", "wall time to T (s)"))
        ):
            ax = axes[row, col]
            top = (
                max(
                    [
                        t[key]
                        for r in rungs.values()
                        for t in r["tuners"].values()
                        if math.isfinite(t[key])
                    ]
                    or [1.0]
                )
                * 3
            )
            for i, tuner in enumerate(TUNERS):
                if tuner not in rungs[str(ns[0])]["tuners"]:
                    continue
                ys = [rungs[str(n)]["tuners"][tuner][key] for n in ns]
                finite = [y if math.isfinite(y) else np.nan for y in ys]
                names = sorted({label(problem, n, tuner) for n in ns})
                ax.plot(ns, finite, "o-", color=f"C{i}", label=" / ".join(names))
                miss = [n for n, y in zip(ns, ys, strict=True) if not math.isfinite(y)]
                ax.plot(miss, [top * 1.15**i] * len(miss), "v", color=f"C{i}", mfc="none")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("number of tuned parameters n")
            ax.set_ylabel(name)
            ax.set_title(f"{problem}: {name} (open triangles: not reached)")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
    save_figure(fig, path)


# ---------------------------------------------------------------- script


def _check(args):
    for name in ("budget_wall_s", "t_final", "sigma"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')}={value} must be a positive number")
    for name in ("budget_run_steps", "n_train", "grad_steps", "bootstrap"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)} must be positive")
    if len(args.seeds) < 2 or len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        raise ValueError(f"--seeds {args.seeds}: at least two distinct non-negative seeds")
    bad = [n for n in args.rungs if n not in RUNGS]
    if bad or len(set(args.rungs)) != len(args.rungs):
        raise ValueError(f"--rungs {args.rungs}: distinct, from {list(RUNGS)}")
    bad = [p for p in args.problems if p not in PROBLEMS]
    if bad:
        raise ValueError(f"--problems {args.problems}: choose from {list(PROBLEMS)}")
    bad = [t for t in args.tuners if t not in TUNERS]
    if bad or "cma" not in args.tuners or not set(GRADIENT_USING) & set(args.tuners):
        raise ValueError(
            f"--tuners {args.tuners}: from {list(TUNERS)}, with cma and a gradient-using one"
        )


@script("ladder", resume_hint="resume with --resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--rungs", type=int, nargs="+", default=list(RUNGS))
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--tuners", nargs="+", default=list(TUNERS))
    parser.add_argument("--budget-wall-s", type=float, default=15.0)
    parser.add_argument("--budget-run-steps", type=int, default=10**9)
    parser.add_argument("--grad-steps", type=int, default=300)
    parser.add_argument("--t-final", type=float, default=2.0)
    parser.add_argument("--n-train", type=int, default=8)
    parser.add_argument("--sigma", type=float, default=0.3)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    _check(args)
    out = check_out_dir(args.out)
    base = load_tune_config(CONFIG)
    configs = {
        (p, n): problem_config(base, p, n, args) for p in args.problems for n in sorted(args.rungs)
    }
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "runs.json"
    spec = {
        k: (str(v) if isinstance(v, Path) else v)
        for k, v in vars(args).items()
        if k not in ("out", "resume", "quiet")
    }
    if args.resume and state_path.exists():
        state = json.loads(state_path.read_text())
        if state["spec"] != spec:
            raise ValueError(f"{state_path} was made with other options")
    else:
        state = {"spec": spec, "runs": {}, "compile_s": {}}
        (out / "curves.csv").write_text(",".join(CSV_FIELDS) + "\n")
    write_metadata(out, spec, extra={"rungs": {n: list(RUNGS[n]) for n in args.rungs}})
    enabled = not args.quiet
    for (problem, n), config in configs.items():
        for tuner in [t for t in TUNERS if t in args.tuners]:
            key = f"{problem}/{n}/{tuner}"
            config_t = tuner_config(config, tuner)
            seeds = args.seeds
            once = deterministic(tuner, config_t)
            todo = [s for s in (seeds[:1] if once else seeds) if f"{key}/{s}" not in state["runs"]]
            if not todo:
                continue
            compile_s = warm_up(tuner, config_t, args)
            state["compile_s"].setdefault(key, compile_s)
            for seed in todo:
                records, stop = run_tuner(tuner, config_t, seed, args.budget_run_steps, args)
                rows = [
                    {
                        "problem": problem,
                        "n": n,
                        "tuner": tuner,
                        "seed": seed,
                        **{k: r[k] for k in CSV_FIELDS[4:]},
                    }
                    for r in records
                ]
                with open(out / "curves.csv", "a", newline="") as f:
                    csv.DictWriter(f, fieldnames=CSV_FIELDS).writerows(rows)
                best = min(records, key=lambda r: r["objective"])
                state["runs"][f"{key}/{seed}"] = {
                    "records": [
                        {k: r[k] for k in ("run_steps", "wall_s", "objective", "best")}
                        for r in records
                    ],
                    "stop": stop,
                    "best_theta": best["theta"].tolist(),
                }
                atomic_write_text(state_path, json.dumps(to_jsonable(state)) + "\n")
                note(
                    f"[{problem} n={n} {label(problem, n, tuner)} seed {seed}] {stop}: "
                    f"best {best['objective']:.4g} after {len(records)} evaluations, "
                    f"{records[-1]['wall_s']:.1f} s",
                    enabled,
                )
    analyse(out, state, configs, args)
    return 0


def analyse(out: Path, state: dict, configs: dict, args) -> None:
    """``ladder.json``, ``ladder.md``, ``ladder.png`` and the best gains from ``runs.json``."""
    rng = np.random.default_rng(0)
    results = {"problems": {}}
    for problem in args.problems:
        runs_by_n = {}
        for n in sorted(args.rungs):
            runs_by_n[n] = {}
            for tuner in [t for t in TUNERS if t in args.tuners]:
                key = f"{problem}/{n}/{tuner}"
                once = deterministic(tuner, tuner_config(configs[problem, n], tuner))
                runs_by_n[n][tuner] = {
                    s: state["runs"][f"{key}/{args.seeds[0] if once else s}"]["records"]
                    for s in args.seeds
                }
        rungs = {str(n): rung_analysis(runs_by_n[n], args.seeds) for n in runs_by_n}
        ns = sorted(runs_by_n)
        results["problems"][problem] = {
            "rungs": rungs,
            "crossover": crossover(ns, [rungs[str(n)]["wall_ratio"] for n in ns]),
            "bootstrap": bootstrap_crossover(runs_by_n, args.seeds, args.bootstrap, rng),
        }
        n_top = ns[-1]
        config = configs[problem, n_top]
        best = min(
            (r for k, r in state["runs"].items() if k.startswith(f"{problem}/{n_top}/")),
            key=lambda r: min(x["objective"] for x in r["records"]),
        )
        param = config.parametrisation
        gains = param.gains(param.unflatten(np.asarray(best["best_theta"])), config.initial)
        save_gains(
            out / f"best_gains_{problem}_n{n_top}.json",
            jax.tree.map(np.asarray, gains),
            info={"ladder": f"{problem}, n = {n_top}, best run of every tuner"},
        )
    results["compile_s"] = state["compile_s"]
    atomic_write_text(out / "ladder.json", json.dumps(to_jsonable(results), indent=1) + "\n")
    print(report(out, results, state["compile_s"], args))
    plot(results, out / "ladder.png")


if __name__ == "__main__":
    raise SystemExit(main())
