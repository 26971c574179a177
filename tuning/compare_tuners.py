"""Tuners of one problem compared at equal run-step and wall-time budgets, several seeds.

Every tuner minimises one deterministic function: the training objective of ``--config``
(default ``tuning/configs/hardware.toml``; any tune TOML works) on one fixed sample of
``n_train`` scenarios (the config's ``seed``, indices ``0..n_train-1``), starting from the
config's initial gains (theta0 = ``Parametrisation.init``). The sample is the same for
every tuner and every seed; a seed (``--seeds``) is a tuner's own randomness:

* gradient tuners, the library's ``heli_jax.tuning.tune`` with ``fresh = false`` and one
  estimator each (a ``GradientTuner``: a label and ``TuneConfig`` overrides):
  ``blend`` (``grad_mode = "blend"``: per scenario, the reverse-mode gradient at
  ``theta + sigma eps_j`` blended with the antithetic estimate of the same pair),
  ``smoothing`` (``grad_mode = "smoothing"``) and, on request, ``reverse`` (reverse mode
  truncated to ``--guide-truncate``, Guided ES's surrogate followed alone). The
  randomness of blend and smoothing, their perturbation directions, comes from
  ``TuneConfig.direction_seed``, set to the comparison's seed (the scenarios stay the
  fixed sample); the deterministic ``reverse`` is run once and its records stand for
  every seed;
* ``switch`` ("smoothing, then L-BFGS", ``switching_descent``): the smoothing tuner's
  steps until the exact reverse-mode per-run gradients, probed every ``PROBE_EVERY``-th
  iterate, are all ``informative`` (the loop has left its chaotic regime on every
  training scenario), then L-BFGS on the exact gradient (``lbfgs_descent``, a
  backtracking line search on the objective) for the rest of the budgets;
* ``Guided ES`` (``evosax.algorithms.GuidedES``, Maheswaranathan et al. 2018): antithetic
  samples from ``N(0, sigma^2 (alpha/n I + (1-alpha)/k U U^T))`` with ``U`` the span of the
  last surrogate gradient (k = 1, alpha = 0.5, evosax's defaults), the surrogate being
  ``Objective.value_and_grad`` of the config in reverse mode truncated to
  ``--guide-truncate`` s; the mean is moved by the config's optimiser (Adam or SGD with
  momentum, its learning rate and schedule over the generations that fit the run-step
  budget, its global-norm clip) along the estimate;
* ``evosax CMA-ES`` and ``evosax Sep-CMA-ES`` (``evosax.algorithms.CMA_ES`` and
  ``Sep_CMA_ES``): JAX-native, a whole generation (ask, the population's objective as a
  ``jax.vmap`` of ``Objective.fixed`` over theta, tell) is one ``jax.jit`` call; the
  generations are looped in Python to record each one's wall time and best;
* ``pycma CMA-ES`` (the ``cma`` package), one forward evaluation at a time;
* ``random search``: candidates ``theta0 + sigma N(0, I)``, the best kept.

The evolution strategies start at theta0 with step size ``--sigma`` (theta units: 0.3 ~
30% per gain for log-gains) and the default population of each for the dimension n of
theta: ``4 + floor(3 ln n)`` for both CMA-ES and Sep-CMA-ES (Hansen's default, as pycma
uses; evosax has none), the same rounded up to even for Guided ES (antithetic pairs).
Seed k seeds pycma with ``k + 1`` (``cma`` reads 0 as "random"), random search with
``np.random.default_rng(k)`` and evosax with ``jax.random.key(k)``.

Budgets. Cost is counted in simulated run-steps (runs x samples per run): a forward
evaluation of the batch counts ``n_train`` runs; a gradient step counts the forward runs
of its estimator (``Objective.gradient_run_steps``: ``n_train`` in reverse mode, the
``2 n_train`` of the antithetic pairs in smoothing and blend mode), its backward pass is
not counted (the wall time shows it). A gradient tuner whose objective values are not the
objective at its iterate (smoothing and blend: the pairs' means) has each iterate scored
by one more forward batch, counted (``n_train`` runs per step, and the scoring time);
Guided ES counts its surrogate gradient (``n_train`` runs, the value at the mean being an
evaluation) and its population. Wall time runs from each tuner's start, JIT compilation
included for all (every tuner and every seed gets a fresh ``Objective``; a gradient
tuner's is ``tune``'s training time, validation excluded). With
``--compilation-cache DIR`` every compiled program is kept in JAX's persistent cache: a
second run with the same shapes loads them, and its wall times leave compilation out
(what a user who tunes the same problem again sees). The run-step budget
(``--budget-run-steps``, default: what ``--grad-steps`` steps of the costliest selected
gradient tuner use; each gradient tuner then runs as many steps as fit) and the wall-time
budget (``--budget-wall-s``, default: the slowest gradient tuner's wall time; none
without a gradient tuner) hold for every tuner, which stops at whichever comes first:
before an evaluation (a generation, for the evosax strategies and Guided ES) that would
take its run-steps past the budget, or once its wall time has reached the budget (the
evaluation under way then finishes; a gradient tuner's records are cut at the same
point). pycma evaluates a last, partial generation but does not tell it, or stops on
its own criteria. A non-finite objective counts as ``PENALTY``.

Results (``comparison.md``, per tuner, median over seeds): the best objective at the
run-step budget (its last best-so-far) and at the wall-time budget (the best of the
evaluations finished within it); the validation objective (the config's held-out
scenarios, ``n_validation`` of ``validation_seed``) of the best gains by training
objective; and the run-steps and wall time to reach CMA-ES's best. That target is
``T = upper median over seeds of min(best of pycma CMA-ES, best of evosax CMA-ES)``:
per seed the better of the two full-covariance CMA-ES (the one selected, if only one
is), within both budgets; the upper median, the (floor(S/2) + 1)-th smallest of S
values, is the median for an odd number of seeds, and more than half the seeds reach it
whatever S. A tuner reaches T at its first evaluation within the budgets whose best so
far is <= T (never: infinite); CMA-ES reaches it, per seed, at the earlier of the two
(separately in run-steps and in wall time). The table gives the median over seeds of
each (infinite, "not reached", when at least half the seeds, rounded up, never reach
T) and the ratio of a tuner's median to CMA-ES's.

Written to ``--out``: ``curves.csv`` (one row per evaluation: tuner, seed, evaluation,
run_steps, wall_s, objective, best, finite; rewritten as evaluations come, so that an
interrupted run keeps what it did), ``comparison.md``, ``comparison.png`` (best so far
against run-steps and against wall time, log-x, median and min-max band over seeds),
``best_gains_<tuner>_seed<k>.json`` and ``metadata.json``.

    python tuning/compare_tuners.py --out out/tuners                          # full run
    python tuning/compare_tuners.py --out out/tuners_small --config tuning/configs/robust.toml \\
        --grad-steps 6 --n-train 8 --t-final 2 --seeds 0 1
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import math
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import heli_jax as hj
from heli_jax import compilation_cache
from heli_jax.gains_io import save_gains
from heli_jax.lyapunov import GROWTH_LIMIT
from heli_jax.objective import describe
from heli_jax.outputs import atomic_write_text, check_out_dir, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.progress import Progress, note
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import Objective, load_tune_config, tune

ROOT = Path(__file__).resolve().parent
DEFAULT_CONFIG = ROOT / "configs" / "hardware.toml"
PENALTY = 1e6
"""Objective value given to a candidate whose objective is not finite."""
EXACT_VALUE_MODES = ("reverse", "forward")
"""Gradient modes whose ``value_and_grad`` aggregate is the objective at theta (the others'
iterates are scored by one more forward batch)."""
CSV_FIELDS = ("tuner", "seed", "evaluation", "run_steps", "wall_s", "objective", "best", "finite")
BASELINES = {
    "guided_es": "Guided ES",
    "evosax_cmaes": "evosax CMA-ES",
    "evosax_sepcmaes": "evosax Sep-CMA-ES",
    "pycma_cmaes": "pycma CMA-ES",
    "random_search": "random search",
}
GRADIENT = ("blend", "smoothing", "reverse")
SWITCH = "switch"
SWITCH_LABEL = "smoothing, then L-BFGS"
"""The switching tuner (``switching_descent``): its name and label."""
TUNERS = (*GRADIENT, SWITCH, *BASELINES)
"""Every tuner's name (``--tuners``), in the order of the outputs."""
DEFAULT_TUNERS = tuple(t for t in TUNERS if t != "reverse")
CMA_REFERENCE = ("pycma_cmaes", "evosax_cmaes")
"""The tuners whose best defines the target of the reaching analysis."""
LBFGS_BACKTRACKING = 15
"""Most backtracking steps of the L-BFGS tuner's line search."""
_EVOSAX_STRATEGY = {"evosax_cmaes": "CMA_ES", "evosax_sepcmaes": "Sep_CMA_ES"}


# ---------------------------------------------------------------- records


class _Recorder:
    """Evaluation records of one tuner run: cumulative run-steps, wall time since the start,
    best so far; ``fits`` applies both budgets and names the one that stopped the run."""

    def __init__(self, budget_run_steps: int, budget_wall_s: float = math.inf, on_record=None):
        self.records: list[dict] = []
        self.start = time.perf_counter()
        self.best = math.inf
        self.spent = 0
        self.budget_run_steps, self.budget_wall_s = budget_run_steps, budget_wall_s
        self.on_record = on_record
        self.stop: str | None = None

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def fits(self, cost: int) -> bool:
        """Whether an evaluation (or generation) of ``cost`` run-steps may start."""
        if self.spent + cost > self.budget_run_steps:
            self.stop = "run-step budget"
        elif self.elapsed() >= self.budget_wall_s:
            self.stop = "wall-time budget"
        else:
            return True
        return False

    def add(self, cost: int, value: float, theta_flat, wall_s: float | None = None) -> dict:
        """One evaluation of ``cost`` run-steps with objective ``value`` at ``theta_flat``,
        finished at ``wall_s`` (default: now)."""
        value = float(value)
        finite = math.isfinite(value)
        value = value if finite else PENALTY
        self.best = min(self.best, value)
        self.spent += int(cost)
        record = {
            "evaluation": len(self.records) + 1,
            "run_steps": self.spent,
            "wall_s": self.elapsed() if wall_s is None else wall_s,
            "objective": value,
            "best": self.best,
            "finite": finite,
            "theta": np.array(theta_flat, float),
        }
        self.records.append(record)
        if self.on_record is not None:
            self.on_record(record)
        return record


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


def within_wall(records: list[dict], budget_wall_s: float) -> list[dict]:
    """The records of a run stopped once its wall time reached ``budget_wall_s``: those
    that started (the previous one finished) before it."""
    kept = []
    for record in records:
        if kept and kept[-1]["wall_s"] >= budget_wall_s:
            break
        kept.append(record)
    return kept


# ---------------------------------------------------------------- tuners


def _check_budget(budget_run_steps, budget_wall_s, sigma):
    if not (isinstance(budget_run_steps, (int, np.integer)) and budget_run_steps > 0):
        raise ValueError(f"budget_run_steps={budget_run_steps!r} must be a positive integer")
    if not (isinstance(budget_wall_s, (int, float)) and budget_wall_s > 0):
        raise ValueError(f"budget_wall_s={budget_wall_s!r} must be a positive number (or inf)")
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma={sigma!r} must be a positive number")


def default_population(n_dims: int) -> int:
    """CMA-ES's default population for dimension n: ``4 + floor(3 ln n)``."""
    return 4 + int(3 * math.log(n_dims))


def _import_cma():
    try:
        import cma
    except ImportError:
        raise ValueError(
            "pycma CMA-ES needs the 'cma' package: pip install 'heli-jax[tune]'"
        ) from None
    return cma


def _import_evosax():
    try:
        from evosax import algorithms
    except ImportError:
        raise ValueError(
            "the evosax tuners need the 'evosax' package: pip install 'heli-jax[tune]'"
        ) from None
    return algorithms


def _evaluate(objective: Objective, theta_flat, param, seed, indices) -> float:
    return float(objective.value(param.unflatten(theta_flat), seed, indices)[0])


def _theta(param, vector) -> dict:
    """``param.unflatten`` for a traced vector (jnp slices)."""
    theta, i = {}, 0
    for name in param.names:
        shape = param.shape(name)
        size = math.prod(shape)
        theta[name] = vector[i : i + size].reshape(shape)
        i += size
    return theta


def _strong(tree):
    """``tree`` with no weak-typed leaf: a jitted generation then sees the same types at
    every call (evosax's initial state holds weak Python scalars, its updated state not),
    and compiles once."""

    def cast(a):
        a = jnp.asarray(a)
        return a if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key) else jnp.array(a, a.dtype)

    return jax.tree.map(cast, tree)


def population_objective(objective: Objective, param, seed: int, indices):
    """``(pop, n) flat thetas -> (pop,)`` objectives on the fixed scenarios: a ``jax.vmap``
    of ``Objective.fixed``, traceable (jitted by its caller)."""
    aggregate = objective.fixed(seed, indices)
    return jax.vmap(lambda x: aggregate(_theta(param, x)))


def _generation(compiled: dict | None, objective, key: tuple, build):
    """``build()``, an evosax strategy and its jitted generation, or the one kept in
    ``compiled`` for the same ``objective`` and ``key`` (the settings it closes over)."""
    if compiled is None:
        return build()
    key = (id(objective), *key)
    if key not in compiled:
        compiled[key] = (objective, build())  # the objective kept alive: its id stays its own
    return compiled[key][1]


def _jit_generation(es, evaluate, guided: bool = False):
    """One generation as one jitted call: ``(state, params, key[, grad]) -> (state,
    population, raw objectives)``: ask (Guided ES: with the surrogate gradient ``grad``),
    the population's objectives, tell with a non-finite one as ``PENALTY``."""

    def generation(state, params, key, grad=None):
        key_ask, key_tell = jax.random.split(key)
        if guided:
            state = state.replace(grad=grad)
        population, state = es.ask(key_ask, state, params)
        raw = evaluate(population)
        fitness = jnp.where(jnp.isfinite(raw), raw, PENALTY)
        state, _ = es.tell(key_tell, population, fitness, state, params)
        return _strong(state), population, raw

    return jax.jit(generation)


class _Bar:
    """A run's progress on stderr (``heli_jax.progress``) in run-steps, best so far noted."""

    def __init__(self, label: str, budget_run_steps: int, enabled: bool):
        self.bar = Progress(label, budget_run_steps, "run-steps", enabled=enabled)
        self.done = 0

    def update(self, rec: _Recorder) -> None:
        if rec.spent == self.done:
            return
        self.bar.update(rec.spent - self.done, note=f"best {rec.best:.4g}")
        self.done = rec.spent

    def close(self, rec: _Recorder, label: str, enabled: bool) -> None:
        self.bar.close()
        note(f"{label} stopped ({rec.stop}): best {rec.best:.4g}", enabled)


def cma_es(
    objective: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    budget_wall_s: float = math.inf,
    *,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
    on_record=None,
):
    """pycma CMA-ES (``cma.CMAEvolutionStrategy``, default population) on ``objective.value``.

    Minimises the aggregate on scenarios ``indices`` of ``seed`` over the flat theta
    (``param``), from ``theta0_flat`` with step size ``sigma``; the sampler is seeded with
    ``rng_seed + 1`` (``cma`` reads 0 as "random"). Evaluations stop before one that would
    take the run-steps past ``budget_run_steps`` or once the wall time has reached
    ``budget_wall_s`` (a last, partial generation is evaluated but not told), or when
    CMA-ES meets one of its own stopping criteria. Pass a fresh ``Objective`` for its
    compilation to be counted in the wall time.

    Returns:
      ``(records, stop)``: one record per evaluation (``evaluation`` 1, 2, ...,
      ``run_steps`` cumulative, ``wall_s`` since the start, ``objective``, ``PENALTY``
      where not finite, ``best`` so far, ``finite``, ``theta`` flat) and what stopped the
      run (``"run-step budget"``, ``"wall-time budget"`` or ``"own criterion"``).

    Raises:
      ValueError: a non-positive budget or sigma, or the ``cma`` package missing.
    """
    _check_budget(budget_run_steps, budget_wall_s, sigma)
    cma = _import_cma()
    indices = np.asarray(indices)
    cost = objective.run_steps(len(indices))
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    label = f"[pycma CMA-ES seed {rng_seed}]"
    bar = _Bar(label, budget_run_steps, progress)
    es = cma.CMAEvolutionStrategy(
        np.asarray(theta0_flat, float), sigma, {"seed": rng_seed + 1, "verbose": -9}
    )
    while not es.stop():
        if not rec.fits(cost):
            break
        candidates = es.ask()
        values = []
        for x in candidates:
            if not rec.fits(cost):
                break
            values.append(rec.add(cost, _evaluate(objective, x, param, seed, indices), x))
        bar.update(rec)
        if len(values) < len(candidates):
            break  # partial: not told
        es.tell(candidates, [r["objective"] for r in values])
    else:
        rec.stop = "own criterion"
    bar.close(rec, label, progress)
    return rec.records, rec.stop


def random_search(
    objective: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    budget_wall_s: float = math.inf,
    *,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
    on_record=None,
):
    """Random search: candidates ``theta0 + sigma N(0, I)`` (``np.random.default_rng(rng_seed)``).

    Same arguments, budget rule and return as ``cma_es``.
    """
    _check_budget(budget_run_steps, budget_wall_s, sigma)
    indices = np.asarray(indices)
    theta0 = np.asarray(theta0_flat, float)
    cost = objective.run_steps(len(indices))
    rng = np.random.default_rng(rng_seed)
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    label = f"[random search seed {rng_seed}]"
    bar = _Bar(label, budget_run_steps, progress)
    report_every = default_population(theta0.size)
    while rec.fits(cost):
        x = theta0 + sigma * rng.standard_normal(theta0.shape)
        row = rec.add(cost, _evaluate(objective, x, param, seed, indices), x)
        if row["evaluation"] % report_every == 0:
            bar.update(rec)
    bar.update(rec)
    bar.close(rec, label, progress)
    return rec.records, rec.stop


def evosax_es(
    objective: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    budget_wall_s: float = math.inf,
    *,
    strategy: str = "CMA_ES",
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
    on_record=None,
    compiled: dict | None = None,
):
    """An evosax strategy (``evosax.algorithms.<strategy>``: ``"CMA_ES"``, ``"Sep_CMA_ES"``)
    with ``default_population``, ``std_init = sigma``, mean theta0.

    One generation, ask, the population's objectives (``population_objective``: a
    ``jax.vmap`` over ``Objective.fixed``; a non-finite one told as ``PENALTY``) and tell,
    is one ``jax.jit`` call with key ``fold_in(key(rng_seed), generation)``; a whole
    generation is the unit of the budget (none starts that would not fit the run-steps, or
    once the wall time has reached its budget), and its evaluations are recorded in
    population order, all finished at the generation's end. ``compiled``: a dict that
    keeps the jitted generation between calls on the same ``objective`` (None: compiled
    afresh, its compilation counted in the wall time, as the script runs it). Same
    return as ``cma_es``.
    """
    _check_budget(budget_run_steps, budget_wall_s, sigma)
    algorithms = _import_evosax()
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    indices = np.asarray(indices)
    theta0 = jnp.asarray(theta0_flat, float)
    pop = default_population(theta0.size)
    cost = objective.run_steps(len(indices))

    def build():
        es = getattr(algorithms, strategy)(population_size=pop, solution=theta0)
        return es, _jit_generation(es, population_objective(objective, param, seed, indices))

    key = ("evosax", strategy, pop, param, seed, tuple(indices.tolist()))
    es, generation = _generation(compiled, objective, key, build)
    params = es.default_params.replace(std_init=jnp.asarray(sigma, float))
    key_init, key_run = jax.random.split(jax.random.key(rng_seed))
    state = _strong(es.init(key_init, theta0, params))

    label = f"[{BASELINES[_slug_of_strategy(strategy)]} seed {rng_seed}]"
    bar = _Bar(label, budget_run_steps, progress)
    g = 0
    while rec.fits(pop * cost):
        state, population, raw = generation(state, params, jax.random.fold_in(key_run, g))
        population, raw = np.asarray(population), np.asarray(raw)
        wall = rec.elapsed()
        for x, value in zip(population, raw, strict=True):
            rec.add(cost, value, x, wall_s=wall)
        bar.update(rec)
        g += 1
    bar.close(rec, label, progress)
    return rec.records, rec.stop


def _slug_of_strategy(strategy: str) -> str:
    return {v: k for k, v in _EVOSAX_STRATEGY.items()}[strategy]


def mean_optimiser(config, generations: int):
    """The gradient tuner's update for Guided ES's mean: ``config``'s optimiser (Adam, or
    SGD with momentum 0.9), learning rate, schedule (cosine over ``generations``) and
    global-norm clip."""
    lr = config.learning_rate
    if config.schedule == "cosine":
        lr = optax.cosine_decay_schedule(lr, max(1, generations), alpha=0.1)
    opt = optax.adam(lr) if config.optimiser == "adam" else optax.sgd(lr, momentum=0.9)
    if config.clip_norm is not None:
        opt = optax.chain(optax.clip_by_global_norm(config.clip_norm), opt)
    return opt


def guided_es(
    objective: Objective,
    guide: Objective,
    theta0_flat,
    param,
    seed: int,
    indices,
    budget_run_steps: int,
    budget_wall_s: float = math.inf,
    *,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress: bool = False,
    on_record=None,
    compiled: dict | None = None,
):
    """Guided ES (``evosax.algorithms.GuidedES``, subspace of the last surrogate gradient,
    evosax's ``alpha = 0.5``, ``beta = 1``), ``default_population`` rounded up to even,
    ``std = sigma``, mean theta0 moved by ``mean_optimiser(guide.config, generations)``.

    A generation: the surrogate gradient at the mean, ``guide.value_and_grad`` (counted:
    ``guide.gradient_run_steps``; its aggregate, the objective at the mean, is recorded as
    an evaluation; a non-finite entry of the gradient is zeroed), then ask, the
    population's objectives and tell in one ``jax.jit`` call, as ``evosax_es``. The
    generation is the unit of the budget. ``compiled`` and the return as ``evosax_es``.
    """
    _check_budget(budget_run_steps, budget_wall_s, sigma)
    algorithms = _import_evosax()
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    indices = np.asarray(indices)
    theta0 = jnp.asarray(theta0_flat, float)
    pop = default_population(theta0.size)
    pop += pop % 2
    cost = objective.run_steps(len(indices))
    grad_cost = guide.gradient_run_steps(len(indices))
    generations = budget_run_steps // (grad_cost + pop * cost)
    optimiser = mean_optimiser(guide.config, generations)

    def build():
        es = algorithms.GuidedES(
            population_size=pop,
            solution=theta0,
            subspace_dims=1,
            optimizer=optimiser,
            std_schedule=optax.constant_schedule(sigma),
        )
        evaluate = population_objective(objective, param, seed, indices)
        return es, _jit_generation(es, evaluate, guided=True)

    c = guide.config
    schedule = (c.optimiser, c.learning_rate, c.schedule, c.clip_norm)
    schedule += (generations,) if c.schedule == "cosine" else ()
    key = ("guided", pop, param, seed, tuple(indices.tolist()), sigma, schedule)
    es, generation = _generation(compiled, objective, key, build)
    params = es.default_params
    key_init, key_run = jax.random.split(jax.random.key(rng_seed))
    state = _strong(es.init(key_init, theta0, params))

    label = f"[Guided ES seed {rng_seed}]"
    bar = _Bar(label, budget_run_steps, progress)
    g = 0
    while rec.fits(grad_cost + pop * cost):
        mean = np.asarray(state.mean)
        value, grad, _ = guide.value_and_grad(param.unflatten(mean), seed, indices)
        grad = param.flatten(grad)
        rec.add(grad_cost, value, mean)
        grad = jnp.asarray(np.where(np.isfinite(grad), grad, 0.0))
        state, population, raw = generation(state, params, jax.random.fold_in(key_run, g), grad)
        population, raw = np.asarray(population), np.asarray(raw)
        wall = rec.elapsed()
        for x, v in zip(population, raw, strict=True):
            rec.add(cost, v, x, wall_s=wall)
        bar.update(rec)
        g += 1
    bar.close(rec, label, progress)
    return rec.records, rec.stop


# ---------------------------------------------------------------- gradient tuners


def _apply_update(opt, grad, state, theta):
    """One step of the optax transformation ``opt``: ``(state, theta)`` updated."""
    updates, state = opt.update(grad, state, theta)
    return state, optax.apply_updates(theta, updates)


def gradient_descent(
    objective,
    config,
    theta0,
    indices,
    budget_run_steps,
    budget_wall_s,
    *,
    direction_seed=None,
    on_record=None,
    compiled=None,
):
    """The config's optimiser on ``objective.value_and_grad`` from ``theta0`` (flat), at most
    ``config.steps`` steps within both budgets; one record per iterate, the objective at
    it (scored by one more forward batch when the estimator's value is not). A step whose
    gradient is not finite is skipped. The optimiser's update is one jitted call, kept in
    ``compiled`` between runs. Returns ``(records, stop)``."""
    param, seed = config.parametrisation, config.seed
    exact = config.grad_mode in ("reverse", "forward")
    n = len(indices)
    cost = objective.gradient_run_steps(n) + (0 if exact else objective.run_steps(n))
    opt = mean_optimiser(config, config.steps)
    if compiled is None or "update" not in compiled:
        compiled = {} if compiled is None else compiled
        compiled["update"] = jax.jit(functools.partial(_apply_update, opt))
    update = compiled["update"]
    theta = param.unflatten(theta0)
    state = opt.init(theta)
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    for step in range(config.steps):
        if not rec.fits(cost):
            break
        value, grad, _ = objective.value_and_grad(theta, seed, indices, step, direction_seed)
        if not exact:
            value = objective.value(theta, seed, indices)[0]
        rec.add(cost, float(value), param.flatten(theta))
        if np.all(np.isfinite(param.flatten(grad))):
            state, theta = update(grad, state, theta)
    else:
        rec.stop = "steps"
    return rec.records, rec.stop


def lbfgs_descent(
    objective,
    config,
    theta0,
    indices,
    budget_run_steps,
    budget_wall_s,
    *,
    compiled=None,
    recorder=None,
    first=None,
):
    """L-BFGS (``optax.lbfgs``, memory 10) on the exact reverse-mode gradient, with a
    backtracking (Armijo) line search on the objective's value (``Objective.fixed``, at most
    ``LBFGS_BACKTRACKING`` forward batches a step, counted). One record per iterate, the
    objective at it; the update and its line search are one jitted call, kept in
    ``compiled``. ``recorder`` (a ``_Recorder``) continues another run's records, budgets
    and clock; ``first``, ``(value, gradient)`` at theta0 already computed and recorded
    there (the switching tuner's probe). Returns ``(records, stop)``."""
    param, seed = config.parametrisation, config.seed
    n = len(indices)
    if compiled is None or "lbfgs" not in compiled:
        fixed = objective.fixed(seed, indices)
        search = optax.scale_by_backtracking_linesearch(LBFGS_BACKTRACKING, store_grad=False)
        opt = optax.lbfgs(linesearch=search)

        @jax.jit
        def update(grad, state, theta, value):
            updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=fixed)
            return state, optax.apply_updates(theta, updates), state[-1].info.num_linesearch_steps

        compiled = {} if compiled is None else compiled
        compiled["lbfgs"] = (opt, update)
    opt, update = compiled["lbfgs"]
    theta = param.unflatten(theta0)
    state = opt.init(theta)
    rec = _Recorder(budget_run_steps, budget_wall_s) if recorder is None else recorder
    gradient_cost = objective.gradient_run_steps(n)
    searched = 0  # the previous step's line-search evaluations, counted with this one
    for step in range(config.steps):
        if step == 0 and first is not None:
            value, grad = first
        else:
            cost = gradient_cost + searched * objective.run_steps(n)
            if not rec.fits(cost):
                break
            value, grad, _ = objective.value_and_grad(theta, seed, indices)
            rec.add(cost, float(value), param.flatten(theta))
        if not np.all(np.isfinite(param.flatten(grad))):
            rec.stop = "non-finite gradient"
            break
        state, theta, searched = update(grad, state, theta, value)
        searched = int(searched)
    else:
        rec.stop = "steps"
    return rec.records, rec.stop


PROBE_EVERY = 4
"""Smoothing steps between two probes of the switching tuner."""


def informative(grad_norms, per_run_clip) -> bool:
    """Whether a batch's exact per-run gradients are all informative: finite, and none
    above ``per_run_clip`` (``heli_jax.lyapunov.GROWTH_LIMIT`` when None) times their
    median norm, so that none is clipped or dropped and their sum is the objective's exact
    gradient. A chaotic run's gradient (1e19-1e145 in the saturated hardware loop) fails
    it."""
    norms = np.asarray(grad_norms, float)
    if norms.size == 0 or not np.all(np.isfinite(norms)):
        return False
    ratio = GROWTH_LIMIT if per_run_clip is None else per_run_clip
    return bool(np.max(norms) <= ratio * np.median(norms))


def switching_descent(
    config,
    theta0,
    indices,
    budget_run_steps,
    budget_wall_s,
    *,
    direction_seed,
    probe_every: int = PROBE_EVERY,
    on_record=None,
):
    """Smoothing until the exact gradient is informative, then L-BFGS on it.

    Phase 1 is the smoothing tuner (the config's optimiser and schedule over
    ``config.steps`` steps, ``grad_mode = "smoothing"``, directions from
    ``direction_seed``), which needs no derivative and leaves a chaotic loop. Every
    ``probe_every``-th iterate is scored by the exact reverse-mode gradient of the whole
    horizon instead of a forward batch (its value is the objective at the iterate; the
    same ``n_train`` runs are counted, its backward pass in the wall time only); once its
    per-run gradients are ``informative``, phase 2 starts from that iterate, with that
    value and gradient: ``lbfgs_descent`` for the rest of the budgets. Each phase has a
    fresh ``Objective`` (its compilation in the wall time). One record per iterate.

    Returns:
      ``(records, stop)``; ``stop`` names what ended the run and, once switched, the
      evaluation at which phase 2 started (``"... (switched at evaluation k)"``).
    """
    smooth_config = dataclasses.replace(config, grad_mode="smoothing", truncate=None)
    exact_config = dataclasses.replace(config, grad_mode="reverse", truncate=None)
    smooth, exact = Objective(smooth_config), None
    param, seed, n = config.parametrisation, config.seed, len(indices)
    step_cost = smooth.gradient_run_steps(n) + smooth.run_steps(n)  # pairs + score or probe
    opt = mean_optimiser(config, config.steps)
    update = jax.jit(functools.partial(_apply_update, opt))
    theta = param.unflatten(theta0)
    state = opt.init(theta)
    rec = _Recorder(budget_run_steps, budget_wall_s, on_record)
    for step in range(config.steps):
        if not rec.fits(step_cost):
            break
        probe = step % probe_every == probe_every - 1
        if probe:
            exact = Objective(exact_config) if exact is None else exact
            value, grad, info = exact.value_and_grad(theta, seed, indices)
            if informative(info["grad_norms"], config.per_run_clip) and np.isfinite(value):
                rec.add(exact.run_steps(n), float(value), param.flatten(theta))
                switched = len(rec.records)
                records, stop = lbfgs_descent(
                    exact,
                    dataclasses.replace(exact_config, steps=10**9),
                    param.flatten(theta),
                    indices,
                    budget_run_steps,
                    budget_wall_s,
                    recorder=rec,
                    first=(value, grad),
                )
                return records, f"{stop} (switched at evaluation {switched})"
        _, smooth_grad, _ = smooth.value_and_grad(theta, seed, indices, step, direction_seed)
        if not probe:
            value = smooth.value(theta, seed, indices)[0]
        rec.add(step_cost, float(value), param.flatten(theta))
        if np.all(np.isfinite(param.flatten(smooth_grad))):
            state, theta = update(smooth_grad, state, theta)
    else:
        rec.stop = "steps"
    return rec.records, rec.stop


class GradientTuner(NamedTuple):
    """A gradient tuner of the comparison: ``tune`` on ``config`` with ``overrides``.

    Attributes:
      label: its name in the outputs.
      overrides: ``TuneConfig`` fields replaced (``grad_mode``, ...).
      seed_field: the ``TuneConfig`` field that takes the comparison's seed (one that
        seeds the estimator only, never the training sample); None: the tuner is
        deterministic on the fixed sample, run once for every seed.
      exact_value: whether its step's aggregate is the objective at the iterate (None:
        its ``grad_mode`` is one of ``EXACT_VALUE_MODES``); if not, each iterate is
        scored by one more forward batch.
    """

    label: str
    overrides: dict
    seed_field: str | None = None
    exact_value: bool | None = None

    def config(self, base, steps: int, seed: int = 0):
        """``base`` with the fixed sample, ``steps`` steps, one validation scenario at the
        first and last step (``tune``'s own validation is not used) and the overrides.

        Raises:
          ValueError: the overrides are refused (naming the tuner): an unknown
            ``grad_mode`` names the modes this ``heli_jax.tuning`` has.
        """
        changes = {"fresh": False, "steps": steps, "n_validation": 1, "validate_every": steps}
        changes |= self.overrides
        if self.seed_field is not None:
            changes[self.seed_field] = seed
        try:
            return dataclasses.replace(base, **changes)
        except (ValueError, TypeError) as err:
            hint = "; leave it out with --tuners" if "grad_mode" in str(err) else ""
            raise ValueError(f"tuner {self.label!r}: {err}{hint}") from None

    def scored(self, config) -> bool:
        exact = self.exact_value
        return not (config.grad_mode in EXACT_VALUE_MODES if exact is None else exact)

    def step_run_steps(self, config) -> int:
        """Run-steps of one step on ``config`` (its estimator's and the scoring batch)."""
        objective = Objective(config)
        extra = objective.run_steps(config.n_train) if self.scored(config) else 0
        return objective.gradient_run_steps(config.n_train) + extra


def gradient_tuners(guide_truncate: float | None = 0.02) -> dict[str, GradientTuner]:
    """The gradient tuners by name: ``blend``, ``smoothing`` and ``reverse`` (truncated to
    ``guide_truncate`` s, as Guided ES's surrogate)."""
    return {
        "blend": GradientTuner("blend", {"grad_mode": "blend"}, seed_field="direction_seed"),
        "smoothing": GradientTuner(
            "smoothing", {"grad_mode": "smoothing", "truncate": None}, seed_field="direction_seed"
        ),
        "reverse": GradientTuner("reverse", {"grad_mode": "reverse", "truncate": guide_truncate}),
    }


def _theta_from_row(row: dict, param, base) -> np.ndarray:
    """The flat theta of a ``tune`` history row, from the natural gains it holds (a
    ``relative`` field's theta is ``log(gain / base)``); checked by mapping it back."""
    natural = np.array([float(row[label]) for label in param.labels()])
    values, i = {}, 0
    for name in param.names:
        shape = param.shape(name)
        size = math.prod(shape)
        values[name] = natural[i : i + size].reshape(shape)
        i += size
    relative = tuple(getattr(param, "relative", ()))
    theta = param.init(base._replace(**{n: v for n, v in values.items() if n not in relative}))
    for name in relative:
        start = np.broadcast_to(np.asarray(getattr(base, name), float), param.shape(name))
        ratio = np.where(start != 0, values[name] / np.where(start != 0, start, 1.0), 1.0)
        theta[name] = jnp.asarray(np.log(ratio))
    gains = param.gains(theta, base)
    back = np.concatenate([np.ravel(np.asarray(getattr(gains, n), float)) for n in param.names])
    if not np.allclose(back, natural, rtol=1e-9, atol=1e-12):
        raise ValueError(f"cannot recover theta from the gains of step {row.get('step')}")
    return param.flatten(theta)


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
        records.append(
            {
                "evaluation": len(records) + 1,
                "run_steps": int(row["run_steps"]),
                "wall_s": float(row["wall_s"]),
                "objective": value,
                "best": best,
                "finite": finite,
                "theta": _theta_from_row(row, param, base),
            }
        )
    return records


def scored_records(records: list[dict], score, run_steps_per_score: int) -> list[dict]:
    """The records of a tune whose step values are not the objective at theta (smoothing,
    blend: the pairs' means), each iterate's objective evaluated exactly by ``score(theta)``
    (one more forward batch, counted: ``run_steps_per_score`` run-steps and its wall time
    added from then on)."""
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


def run_gradient_tuner(tuner: GradientTuner, config, progress: bool = False) -> list[dict]:
    """``tune(config)`` (a ``GradientTuner.config``) as records, scored if it needs it
    (by a fresh ``Objective``: its compilation counts in the wall time)."""
    result = tune(config, progress=progress)
    param = config.parametrisation
    records = gradient_records(result.history, param, config.initial)
    if tuner.scored(config):
        scorer = Objective(config)
        indices = np.arange(config.n_train)
        records = scored_records(
            records,
            lambda theta: _evaluate(scorer, theta, param, config.seed, indices),
            scorer.run_steps(config.n_train),
        )
    return records


# ---------------------------------------------------------------- script


class _Curves:
    """``curves.csv``, rewritten (atomically) as records come, at most once a second but
    whenever a tuner run ends (``flush``)."""

    def __init__(self, path: Path):
        self.path, self.rows, self.last = path, [], -math.inf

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


def _positive(args, names, kind):
    for name in names:
        value = getattr(args, name)
        if value is None:
            continue
        ok = value > 0 if kind is int else (math.isfinite(value) and value > 0)
        if not ok:
            raise ValueError(f"--{name.replace('_', '-')}={value} must be a positive number")


def _setup(args):
    """The checked options: ``(config, tuners, gradient tuner configs, budget, guide)``."""
    _positive(args, ("grad_steps", "n_train", "n_validation", "budget_run_steps"), int)
    _positive(args, ("sigma", "t_final", "budget_wall_s", "guide_truncate"), float)
    if any(s < 0 for s in args.seeds) or len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"--seeds {' '.join(map(str, args.seeds))}: distinct, non-negative")
    names = args.tuners or list(DEFAULT_TUNERS)
    unknown = [t for t in names if t not in TUNERS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"--tuners {' '.join(names)}: name each once, from {list(TUNERS)}")
    names = [t for t in TUNERS if t in names]
    config = load_tune_config(args.config)
    sim = config.sim
    if args.t_final is not None:
        sim = dataclasses.replace(sim, t_final=args.t_final)
    overrides = {"sim": sim, "fresh": False}
    if args.n_train is not None:
        overrides["n_train"] = args.n_train
    if args.n_validation is not None:
        overrides["n_validation"] = args.n_validation
    config = dataclasses.replace(config, **overrides)
    grad_steps = config.steps if args.grad_steps is None else args.grad_steps
    if "pycma_cmaes" in names:
        _import_cma()
    if any(t in names for t in ("guided_es", *_EVOSAX_STRATEGY)):
        _import_evosax()
    guide = None
    if "guided_es" in names or "reverse" in names:
        try:
            guide = dataclasses.replace(config, grad_mode="reverse", truncate=args.guide_truncate)
        except ValueError as err:
            raise ValueError(f"--guide-truncate={args.guide_truncate}: {err}") from None
    available = gradient_tuners(args.guide_truncate)
    chosen = {t: available[t] for t in names if t in available}
    costs = {t: g.step_run_steps(g.config(config, 1)) for t, g in chosen.items()}
    if args.budget_run_steps is not None:
        budget = args.budget_run_steps
    elif costs:
        budget = grad_steps * max(costs.values())
    else:  # the config's own estimator, as a gradient tuner would run it
        own = GradientTuner("config", {})
        budget = grad_steps * own.step_run_steps(own.config(config, 1))
    if SWITCH in names:
        smoothing = available["smoothing"]
        cost = smoothing.step_run_steps(smoothing.config(config, 1))
        if budget < cost:
            raise ValueError(
                f"--budget-run-steps={budget} is less than one step of {SWITCH} ({cost})"
            )
        switch_steps = budget // cost
    else:
        switch_steps = None
    grad_configs = {}
    for t, cost in costs.items():
        if budget < cost:
            raise ValueError(f"--budget-run-steps={budget} is less than one step of {t} ({cost})")
        grad_configs[t] = {
            seed: chosen[t].config(config, budget // cost, seed) for seed in args.seeds
        }
    n_dims = len(config.parametrisation.labels())
    evaluation = Objective(config).run_steps(config.n_train)
    pop = default_population(n_dims)
    least = {
        "evosax_cmaes": pop * evaluation,
        "evosax_sepcmaes": pop * evaluation,
        "pycma_cmaes": evaluation,
        "random_search": evaluation,
    }
    if guide is not None:
        grad_cost = Objective(guide).gradient_run_steps(config.n_train)
        least["guided_es"] = grad_cost + (pop + pop % 2) * evaluation
    for t in names:
        if t in least and budget < least[t]:
            raise ValueError(
                f"--budget-run-steps={budget} is less than one "
                f"{'evaluation' if least[t] == evaluation else 'generation'} of {t} ({least[t]})"
            )
    return config, names, chosen, grad_configs, budget, guide, switch_steps


def use_compilation_cache(folder: Path) -> None:
    """Keep every compiled program in JAX's persistent cache under ``folder`` (created),
    whatever its compile time, so that a later run with the same shapes loads it instead
    of compiling."""
    check_out_dir(folder)
    folder.mkdir(parents=True, exist_ok=True)
    compilation_cache.use(folder)


def _seconds_or_none(text: str):
    """``--guide-truncate``'s value: a float, or ``none`` for no truncation."""
    return None if text.strip().lower() == "none" else float(text)


@script("compare_tuners")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument(
        "--tuners", nargs="+", default=None, help=f"default: {' '.join(DEFAULT_TUNERS)}"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--grad-steps", type=int, default=None, help="sets the default run-step budget"
    )
    parser.add_argument("--budget-run-steps", type=int, default=None)
    parser.add_argument(
        "--budget-wall-s", type=float, default=None, help="default: the slowest gradient tuner's"
    )
    parser.add_argument("--sigma", type=float, default=0.3, help="initial step in theta")
    parser.add_argument(
        "--guide-truncate",
        type=_seconds_or_none,
        default=0.02,
        help="Guided ES's (and reverse's) truncation window (s), or none: the whole horizon",
    )
    parser.add_argument("--n-train", type=int, default=None, help="default: the config's")
    parser.add_argument("--n-validation", type=int, default=None, help="default: the config's")
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    parser.add_argument(
        "--compilation-cache",
        type=Path,
        default=None,
        help="JAX's persistent compilation cache folder: a second run loads what the first "
        "compiled (the wall times then leave compilation out)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    check_out_dir(args.out)
    if args.compilation_cache is not None:
        use_compilation_cache(args.compilation_cache)
    _run(args)
    return 0


def _run(args) -> None:
    config, names, chosen, grad_configs, budget, guide, switch_steps = _setup(args)
    param = config.parametrisation
    progress = not args.quiet
    indices = np.arange(config.n_train)
    theta0 = param.flatten(param.init(config.initial))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    curves = _Curves(out / "curves.csv")
    runs: dict[tuple[str, int], dict] = {}
    label = {**{t: g.label for t, g in chosen.items()}, SWITCH: SWITCH_LABEL, **BASELINES}

    for t, tuner in chosen.items():
        done = None
        for seed in args.seeds:
            cfg = grad_configs[t][seed]
            if done is None or tuner.seed_field is not None:
                note(f"[{t}] {cfg.steps} steps of grad_mode {cfg.grad_mode!r}", progress)
                done = run_gradient_tuner(tuner, cfg, progress)
            run = {"records": done, "stop": "steps done", "steps": cfg.steps}
            if args.budget_wall_s is not None:
                kept = within_wall(done, args.budget_wall_s)
                if len(kept) < len(done):
                    run |= {"records": kept, "stop": "wall-time budget"}
            runs[t, seed] = run
            for record in run["records"]:
                curves.add(label[t], seed, record)
            curves.flush()
    walls = [r["records"][-1]["wall_s"] for r in runs.values()]
    budget_wall = args.budget_wall_s or (max(walls) if walls else math.inf)

    for seed in args.seeds:
        for t in names:
            if t == SWITCH:
                note(f"[{t}] seed {seed}: at most {switch_steps} smoothing steps", progress)
                records, stop = switching_descent(
                    dataclasses.replace(config, steps=switch_steps),
                    theta0,
                    indices,
                    budget,
                    budget_wall,
                    direction_seed=seed,
                    on_record=lambda r, seed=seed: curves.add(label[SWITCH], seed, r),
                )
                curves.flush()
                runs[t, seed] = {"records": records, "stop": stop, "steps": switch_steps}
            if t not in BASELINES:
                continue
            common = {
                "sigma": args.sigma,
                "rng_seed": seed,
                "progress": progress,
                "on_record": lambda r, t=t, seed=seed: curves.add(label[t], seed, r),
            }
            head = (theta0, param, config.seed, indices, budget, budget_wall)
            if t == "guided_es":
                records, stop = guided_es(Objective(config), Objective(guide), *head, **common)
            elif t in _EVOSAX_STRATEGY:
                records, stop = evosax_es(
                    Objective(config), *head, strategy=_EVOSAX_STRATEGY[t], **common
                )
            elif t == "pycma_cmaes":
                records, stop = cma_es(Objective(config), *head, **common)
            else:
                records, stop = random_search(Objective(config), *head, **common)
            curves.flush()
            runs[t, seed] = {"records": records, "stop": stop}

    _report(args, config, names, label, runs, budget, budget_wall, theta0, chosen)


def upper_median(values) -> float:
    """The (floor(S/2) + 1)-th smallest of S values: the median for odd S, the upper of
    the two middle ones for even S (so that more than half the values are <= it)."""
    return float(sorted(values)[len(values) // 2])


def _analyse(names, runs, seeds, budget_wall, validation):
    """Per tuner: medians over seeds of the bests, validation and reaching point."""
    per = {}
    for t in names:
        rows = []
        for seed in seeds:
            records = runs[t, seed]["records"]
            within = [r for r in records if r["wall_s"] <= budget_wall]
            rows.append(
                {
                    "seed": seed,
                    "evaluations": len(records),
                    "run_steps": records[-1]["run_steps"],
                    "wall_s": records[-1]["wall_s"],
                    "stop": runs[t, seed]["stop"],
                    "best_at_run_steps": records[-1]["best"],
                    "best_at_wall": min((r["objective"] for r in within), default=None),
                    "validation": validation[t, seed],
                    "non_finite": sum(not r["finite"] for r in records),
                }
            )
        per[t] = rows
    references = [t for t in CMA_REFERENCE if t in names]
    target, reach = None, {}
    if references:
        target = upper_median(
            [
                min(_best_within(runs[r, s]["records"], budget_wall) for r in references)
                for s in seeds
            ]
        )
        for t in [*names, "CMA-ES"]:
            tuners = references if t == "CMA-ES" else [t]
            cell = {}
            for key in ("run_steps", "wall_s"):
                per_seed = []
                for s in seeds:
                    hits = [
                        first_reaching(_within(runs[u, s]["records"], budget_wall), target, key)
                        for u in tuners
                    ]
                    hits = [h for h in hits if h is not None]
                    per_seed.append(min(hits) if hits else math.inf)
                cell[key] = float(np.median(per_seed))
                cell[f"{key}_seeds"] = per_seed
            reach[t] = cell
    return per, target, reach


def _within(records, budget_wall):
    return [r for r in records if r["wall_s"] <= budget_wall]


def _best_within(records, budget_wall):
    return min((r["objective"] for r in _within(records, budget_wall)), default=math.inf)


def _report(args, config, names, label, runs, budget, budget_wall, theta0, chosen):
    param = config.parametrisation
    out = args.out
    validator = Objective(config)
    val_indices = np.arange(config.n_validation)
    indices = np.arange(config.n_train)

    def validate(theta):
        return _evaluate(validator, theta, param, config.validation_seed, val_indices)

    initial = {
        "training": _evaluate(validator, theta0, param, config.seed, indices),
        "validation": validate(theta0),
    }
    validation, cache = {}, {}
    for (t, seed), run in runs.items():
        best = best_record(run["records"])
        digest = best["theta"].tobytes()
        if digest not in cache:
            cache[digest] = validate(best["theta"])
        validation[t, seed] = cache[digest]
        gains = param.gains(param.unflatten(best["theta"]), config.initial)
        save_gains(
            out / f"best_gains_{t}_seed{seed}.json",
            type(gains)(*(np.asarray(v, float) for v in gains)),
            {
                "tuner": label[t],
                "seed": seed,
                "training_objective": best["objective"],
                "validation_objective": validation[t, seed],
                "evaluation": best["evaluation"],
                "run_steps": best["run_steps"],
                "wall_s": best["wall_s"],
            },
            controller=config.sim.controller,
        )
    per, target, reach = _analyse(names, runs, args.seeds, budget_wall, validation)
    pop = default_population(len(param.labels()))
    setup = {
        "budget_run_steps": budget,
        "budget_wall_s": None if math.isinf(budget_wall) else budget_wall,
        "sigma": args.sigma,
        "seeds": args.seeds,
        "guide_truncate": args.guide_truncate,
        "population": {
            label[t]: pop + pop % 2 if t == "guided_es" else pop
            for t in names
            if t in ("guided_es", *_EVOSAX_STRATEGY, "pycma_cmaes")
        },
        "gradient_steps": {
            t: runs[t, args.seeds[0]]["steps"] for t in names if t in chosen or t == SWITCH
        },
    }
    text = _table(config, names, label, per, target, reach, setup, initial, chosen)
    atomic_write_text(out / "comparison.md", text)
    _plot(config, names, label, runs, args.seeds, out / "comparison.png")
    write_metadata(
        out,
        {
            "tune": config,
            "tuners": {t: label[t] for t in names},
            "gradient_tuners": chosen,
            "penalty": PENALTY,
            **setup,
        },
        seed=config.seed,
        extra={
            "validation_seed": config.validation_seed,
            "initial": initial,
            "results": {label[t]: rows for t, rows in per.items()},
            "cma_target": target,
            "reach": {("CMA-ES" if t == "CMA-ES" else label[t]): c for t, c in reach.items()},
        },
    )
    if not args.quiet:
        note(_headline(names, label, target, reach))


def _fmt(value, spec=".4g") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "not reached"
    return format(value, spec)


def _spread(values, spec=".4g") -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    mid = _fmt(float(np.median(values)), spec)
    if len(values) == 1 or min(values) == max(values):
        return mid
    return f"{mid} [{_fmt(min(values), spec)}, {_fmt(max(values), spec)}]"


def _table(config, names, label, per, target, reach, setup, initial, chosen) -> str:
    budget, wall = setup["budget_run_steps"], setup["budget_wall_s"]
    grad_notes = []
    for t, tuner in chosen.items():
        cfg = tuner.config(config, 1)
        grad_notes.append(
            f"{tuner.label}: grad_mode {cfg.grad_mode!r}, {setup['gradient_steps'][t]} steps"
            + (", each iterate scored by one more batch" if tuner.scored(cfg) else "")
            + ("" if tuner.seed_field else ", deterministic on the fixed sample: run once")
        )
    if SWITCH in names:
        grad_notes.append(
            f"{SWITCH_LABEL}: at most {setup['gradient_steps'][SWITCH]} steps of grad_mode "
            f"'smoothing', every {PROBE_EVERY}th iterate scored by the exact gradient, then "
            "L-BFGS on it once it is informative (`switching_descent`)"
        )
    populations = ", ".join(f"{k} {v}" for k, v in setup["population"].items())
    lines = [
        f"Training objective: {describe(config.weights)} of the per-run cost on one fixed "
        f"sample of {config.n_train} scenarios (seed {config.seed}), {config.sim.t_final:g} s "
        f"horizon, {len(config.parametrisation.labels())} parameters; validation: each run's "
        f"best gains (by training objective) on {config.n_validation} held-out scenarios "
        f"(seed {config.validation_seed}). Seeds {' '.join(map(str, setup['seeds']))}; "
        f"budgets: {budget} simulated run-steps and "
        + (f"{wall:.1f} s of wall time" if wall is not None else "no wall-time limit")
        + f" per run, whichever comes first; sigma {setup['sigma']:g} (theta units); "
        f"populations {populations}; Guided ES's surrogate: reverse mode truncated to "
        f"{setup['guide_truncate']:g} s. Wall time since each run's start, JIT compilation "
        "included. " + "; ".join(grad_notes) + ".",
        "",
        f"Initial gains: training {initial['training']:.4g}, validation "
        f"{initial['validation']:.4g}.",
        "",
        "Median over seeds [min, max]:",
        "",
        "| tuner | evaluations | run-steps | wall time (s) | best at the run-step budget "
        "| best at the wall-time budget | validation objective | non-finite | stopped by |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for t in names:
        rows = per[t]
        stops = sorted({r["stop"] for r in rows})
        lines.append(
            f"| {label[t]} | {_spread([r['evaluations'] for r in rows], 'g')} | "
            f"{_spread([r['run_steps'] for r in rows], 'g')} | "
            f"{_spread([r['wall_s'] for r in rows], '.1f')} | "
            f"{_spread([r['best_at_run_steps'] for r in rows])} | "
            f"{_spread([r['best_at_wall'] for r in rows])} | "
            f"{_spread([r['validation'] for r in rows])} | "
            f"{_spread([r['non_finite'] for r in rows], 'g')} | {', '.join(stops)} |"
        )
    if target is not None:
        cma = reach["CMA-ES"]
        lines += [
            "",
            f"CMA-ES's best: T = {target:.6g}, the upper median over seeds of the better of "
            + " and ".join(label[t] for t in CMA_REFERENCE if t in names)
            + " (within the budgets). Run-steps and wall time at which a tuner's best so "
            "far first is <= T (median over seeds; CMA-ES: the earlier of the two, per "
            "seed), and their ratio to CMA-ES's:",
            "",
            "| tuner | run-steps to T | ratio | wall time to T (s) | ratio | seeds reaching T |",
            "|---|---|---|---|---|---|",
        ]
        for t in ["CMA-ES", *names]:
            cell = reach[t]
            reached = sum(math.isfinite(v) for v in cell["run_steps_seeds"])
            ratio_steps = cell["run_steps"] / cma["run_steps"]
            ratio_wall = cell["wall_s"] / cma["wall_s"]
            lines.append(
                f"| {'CMA-ES (reference)' if t == 'CMA-ES' else label[t]} | "
                f"{_fmt(cell['run_steps'], 'g')} | {_fmt(ratio_steps, '.3g')} | "
                f"{_fmt(cell['wall_s'], '.1f')} | {_fmt(ratio_wall, '.3g')} | "
                f"{reached}/{len(cell['run_steps_seeds'])} |"
            )
        lines += ["", _headline(names, label, target, reach)]
    return "\n".join(lines) + "\n"


def _headline(names, label, target, reach) -> str:
    if target is None:
        return "No CMA-ES selected: no reaching analysis."
    cma = reach["CMA-ES"]
    parts = []
    for t in names:
        if t in BASELINES and t != "guided_es":
            continue
        cell = reach[t]
        if math.isinf(cell["run_steps"]):
            seeds = cell["run_steps_seeds"]
            parts.append(
                f"{label[t]} did not reach CMA-ES's best ({target:.4g}) in at least half the "
                f"seeds ({sum(math.isfinite(v) for v in seeds)}/{len(seeds)} reached it)."
            )
        else:
            parts.append(
                f"{label[t]} reached CMA-ES's best ({target:.4g}) after {cell['run_steps']:g} "
                f"run-steps and {cell['wall_s']:.1f} s: {cell['run_steps'] / cma['run_steps']:.3g}"
                f" x CMA-ES's run-steps, {cell['wall_s'] / cma['wall_s']:.3g} x its wall time."
            )
    return " ".join(parts) if parts else f"CMA-ES's best: {target:.4g}."


def _median_curve(runs_of_tuner: list[list[dict]], key: str):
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


def _plot(config, names, label, runs, seeds, path) -> None:
    """``comparison.png``: best so far against run-steps and wall time, log-x, the median
    over seeds and its min-max band, one line per tuner."""
    import matplotlib.pyplot as plt  # the Agg backend: heli_jax.plotting set it

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6), layout="constrained")
    drawn = []
    for i, t in enumerate(names):
        per_seed = [runs[t, s]["records"] for s in seeds]
        for ax, key in zip(axes, ("run_steps", "wall_s"), strict=True):
            grid, median, low, high = _median_curve(per_seed, key)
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


if __name__ == "__main__":
    hj.SimConfig()  # x64 on before any array is made
    raise SystemExit(main())
