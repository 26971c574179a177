"""Tuning strategies as values: ``Strategy(name, init, step)`` and the built-ins of
``STRATEGIES`` (the shape of optax's ``GradientTransformation`` and evosax's
``init/ask/tell``: the algorithm is a frozen value with a state pytree, the loop is
``heli_jax.tuning.minimise``'s).

The contract (checked by ``minimise`` at every call):

* ``init(problem, x0, key) -> state``: ``problem`` a ``Problem``, ``x0`` (n,) the start,
  ``key`` a ``jax.random`` key. ``state`` is a dict, a pytree of arrays (what ``state.npz``
  holds, so that a run resumes bitwise), whose ``"x"`` (n,) is the strategy's current
  point (its answer if stopped now). No key in the state: each step gets its own.
* ``step(problem, state, key) -> (state, info)``: one iteration (a gradient step, a
  generation) on ``problem``'s training scenarios of the step (``Problem.at``); the new
  state has the structure of the old. ``info`` is a dict with ``"x"`` (k, n) the points
  evaluated and ``"values"`` (k,) their objective values (the estimator's value for a
  gradient step; non-finite allowed), and optionally ``"point"`` (n,), the point the step
  reports (validated by ``tune``; default: the best of ``"x"``), ``"done"`` (the strategy
  stopped on its own criterion), and scalars ``grad_norm``, ``n_clipped``, ``n_dropped``,
  ``alpha``, ``phase`` (written to ``history.csv``). The run-steps a step costs are what
  its calls to ``problem`` count.

Built-ins (``STRATEGIES``; each a function of its options returning a ``Strategy``):
``adam``, ``sgd`` (the config's ``learning_rate``, ``schedule``, ``clip_norm`` on the
configured estimator; ``from_optax`` for any other optax transformation), ``lbfgs``
(``optax.lbfgs`` with its backtracking line search on the exact reverse-mode gradient),
``switch`` (a first strategy until the exact gradient at its point is informative, then a
second), ``cmaes`` and ``sep_cmaes`` (evosax, a whole generation in one ``jax.jit``),
``pycma`` (the ``cma`` package, one batch per generation), ``guided_es`` (evosax's Guided
ES on a truncated reverse-mode surrogate) and ``random`` (random search around x0).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import pickle
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from heli_jax.tuning.modes import ESTIMATORS, reverse
from heli_jax.tuning.recent import Recent

PENALTY = 1e6
"""The objective told to a population strategy for a non-finite value."""


@dataclasses.dataclass(frozen=True)
class Strategy:
    """A tuning strategy (see the module docstring for ``init`` and ``step``).

    Attributes:
      name: its name in messages and outputs.
      init: ``(problem, x0, key) -> state``.
      step: ``(problem, state, key) -> (state, info)``.
      options: the options it was made with (recorded in outputs).
    """

    name: str
    init: Callable
    step: Callable
    options: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Strategy name must be a non-empty string, got {self.name!r}")
        for field in ("init", "step"):
            if not callable(getattr(self, field)):
                raise ValueError(f"Strategy {self.name!r}: {field} must be callable")

    def as_record(self) -> dict:
        """What an output folder records of it (``outputs.to_jsonable``): its name, options
        and the ``module:qualname`` of ``init`` and ``step``."""
        code = [f"{f.__module__}:{f.__qualname__}" for f in (self.init, self.step)]
        return {"strategy": self.name, "options": dict(self.options), "code": code}


def default_population(n: int) -> int:
    """CMA-ES's default population for dimension n: ``4 + floor(3 ln n)`` (Hansen)."""
    return 4 + int(3 * math.log(max(n, 1)))


def _finite_or_penalty(values):
    values = np.asarray(values, float)
    return np.where(np.isfinite(values), values, PENALTY)


def _incumbent(state: dict, xs, values) -> tuple:
    """``(x, value)``: the best of the state's incumbent and the evaluated points."""
    values = _finite_or_penalty(values)
    i = int(np.argmin(values))
    if values[i] < float(state["best"]):
        return np.asarray(xs[i], float), np.asarray(values[i], float)
    return np.asarray(state["x"], float), np.asarray(state["best"], float)


def _gradient_info(x, value, grad, info) -> dict:
    out = {
        "x": np.asarray(x, float)[None],
        "values": np.array([value]),
        "point": np.asarray(x, float),
        "grad_norm": float(np.linalg.norm(grad)),
        "n_clipped": int(info["n_clipped"]),
        "n_dropped": int(info["n_dropped"]),
    }
    if "alpha" in info:
        out["alpha"] = float(info["alpha"])
    return out


# ---------------------------------------------------------------- optax


def config_optimiser(config, name: str = "adam") -> optax.GradientTransformation:
    """Adam or SGD (momentum 0.9) with ``config``'s ``learning_rate``, ``schedule`` (cosine:
    decay to 10% over ``steps``) and ``clip_norm`` (global norm)."""
    lr = config.learning_rate
    if config.schedule == "cosine":
        lr = optax.cosine_decay_schedule(lr, config.steps, alpha=0.1)
    opt = optax.adam(lr) if name == "adam" else optax.sgd(lr, momentum=0.9)
    if config.clip_norm is not None:
        opt = optax.chain(optax.clip_by_global_norm(config.clip_norm), opt)
    return opt


def from_optax(name: str, transformation) -> Strategy:
    """A gradient strategy from an optax transformation on the problem's estimator.

    Args:
      name: the strategy's name.
      transformation: an ``optax.GradientTransformation``, or a function of the
        ``TuneConfig`` returning one (to read its learning rate or steps).

    A step: the configured estimator's value and gradient at the state's x, then the
    transformation's update (applied whatever the gradient: a non-finite run's gradient is
    already dropped by the estimator).
    """

    def make(config):
        opt = transformation(config) if callable(transformation) else transformation
        if not isinstance(opt, optax.GradientTransformation):
            raise ValueError(
                f"strategy {name!r}: the transformation must be an optax "
                f"GradientTransformation, got {type(opt).__name__}"
            )
        return opt

    def init(problem, x0, key):
        return {
            "x": np.asarray(x0, float),
            "opt": make(problem.config).init(problem.param.unflatten(x0)),
        }

    def step(problem, state, key):
        value, grad, info = problem.value_and_grad(state["x"])
        theta = problem.param.unflatten(state["x"])
        updates, opt_state = make(problem.config).update(
            problem.param.unflatten(grad), state["opt"], theta
        )
        theta = optax.apply_updates(theta, updates)
        new = {"x": problem.param.flatten(theta), "opt": opt_state}
        return new, _gradient_info(state["x"], value, grad, info)

    return Strategy(name, init, step)


def adam() -> Strategy:
    """Adam with the config's ``learning_rate``, ``schedule`` and ``clip_norm`` on the
    configured estimator (``[gradient] mode``): the library's first tuner."""
    return from_optax("adam", lambda config: config_optimiser(config, "adam"))


def sgd() -> Strategy:
    """SGD with momentum 0.9, otherwise as ``adam``."""
    return from_optax("sgd", lambda config: config_optimiser(config, "sgd"))


def scored(strategy: Strategy) -> Strategy:
    """``strategy`` with each step's point scored by the objective itself: one more forward
    batch on the step's scenarios (``n_train`` runs, counted and timed in the step), its
    value the step's only evaluation. For comparing a gradient strategy whose values are
    its estimator's (the antithetic pairs' means of smoothing and blend) with others by
    the objective at their points. Where the estimator's value already is the objective
    (reverse, forward), the step is returned as it is, at no cost."""

    def step(problem, state, key):
        state, info = strategy.step(problem, state, key)
        if problem.exact_value:
            return state, info
        point = point_of(info)
        return state, info | {"x": point[None], "values": np.array([problem.value(point)])}

    return Strategy(strategy.name, strategy.init, step, strategy.options)


# ---------------------------------------------------------------- L-BFGS

_COMPILED = Recent(32)
"""Jitted steps of the strategies, per (problem spec, strategy settings)."""


def lbfgs(memory: int = 10, linesearch_steps: int = 15) -> Strategy:
    """L-BFGS (``optax.lbfgs``, ``memory`` pairs) on the exact reverse-mode gradient of the
    whole horizon, with optax's backtracking (Armijo) line search on the objective (at most
    ``linesearch_steps`` forward batches a step, counted). The update and its line search
    are one jitted call, compiled once per problem spec. It is monotone: a step whose
    objective exceeds the best one before it (a line search that ran out on a cliff of the
    objective, seen on the hardware problem: 8.0 -> 2024) is undone, the state's x back at
    the best point, and the run stopped (``done``), as it is by a non-finite gradient: the
    loop is chaotic there (``switch`` then returns to its first strategy)."""
    _check_int("lbfgs", "memory", memory)
    _check_int("lbfgs", "linesearch_steps", linesearch_steps)

    def program(exact):
        def build():
            evaluate = exact.objective.value_function()
            search = optax.scale_by_backtracking_linesearch(linesearch_steps, store_grad=False)
            opt = optax.lbfgs(memory_size=memory, linesearch=search)

            @jax.jit
            def update(grad, state, theta, value, scenarios):
                updates, state = opt.update(
                    grad,
                    state,
                    theta,
                    value=value,
                    grad=grad,
                    value_fn=lambda th: evaluate(th, scenarios),
                )
                searched = state[-1].info.num_linesearch_steps
                return state, optax.apply_updates(theta, updates), searched

            return opt, update

        return _COMPILED.get(("lbfgs", exact.objective.spec, memory, linesearch_steps), build)

    def init(problem, x0, key):
        opt, _ = program(problem.with_estimator(reverse()))
        x0 = np.asarray(x0, float)
        opt_state = _strong(opt.init(problem.param.unflatten(x0)))  # as update returns it
        return {"x": x0, "opt": opt_state, "best_x": x0, "best_value": np.asarray(np.inf)}

    def step(problem, state, key):
        exact = problem.with_estimator(reverse())
        _, update = program(exact)
        value, grad, info = exact.value_and_grad(state["x"])
        out = _gradient_info(state["x"], value, grad, info)
        finite = np.all(np.isfinite(grad)) and math.isfinite(value)
        if not finite or value > float(state["best_value"]):
            return state | {"x": np.asarray(state["best_x"], float)}, out | {"done": True}
        state = state | {"best_x": np.asarray(state["x"], float), "best_value": np.asarray(value)}
        param = problem.param
        opt_state, theta, searched = update(
            param.unflatten(grad),
            state["opt"],
            param.unflatten(state["x"]),
            value,
            exact.scenarios(),
        )
        exact.charge(int(searched) * exact.n_train)
        return state | {"x": param.flatten(theta), "opt": opt_state}, out

    return Strategy(
        "lbfgs", init, step, (("memory", memory), ("linesearch_steps", linesearch_steps))
    )


# ---------------------------------------------------------------- switch


def informative(grad_norms, per_run_clip) -> bool:
    """Whether a batch's exact per-run gradients are all informative: finite, and none
    above ``per_run_clip`` (``heli_jax.lyapunov.GROWTH_LIMIT`` when None) times their
    median norm, so that none is clipped or dropped and their sum is the objective's exact
    gradient. A chaotic run's gradient (1e19-1e145 in the saturated hardware loop) fails
    it."""
    from heli_jax.lyapunov import GROWTH_LIMIT

    norms = np.asarray(grad_norms, float)
    if norms.size == 0 or not np.all(np.isfinite(norms)):
        return False
    ratio = GROWTH_LIMIT if per_run_clip is None else per_run_clip
    return bool(np.max(norms) <= ratio * np.median(norms))


HANDBACKS = ("resume", "restart")
"""What ``switch`` does with its first strategy when the second stops."""


def switch(
    first="cmaes",
    second="lbfgs",
    probe_every: int = 2,
    first_estimator: str | None = None,
    handback: str = "resume",
    first_options: dict | None = None,
    second_options: dict | None = None,
    restart_options: dict | None = None,
) -> Strategy:
    """``first`` until the exact gradient is informative, then ``second``.

    Every ``probe_every``-th step of phase 1, the exact reverse-mode gradient of the whole
    horizon at ``first``'s point (its ``info["point"]``) is computed (``n_train`` runs,
    counted, its value recorded as an evaluation); once its per-run gradients are
    ``informative``, phase 2 starts there: ``second.init`` at that point, ``second``'s
    steps from then on. If phase 2 stops (``done``: L-BFGS undoing an uphill step), phase 1
    takes over again (``handback``) and switches again only at a point lower than the best
    that phase 2 reached. The hardware study's finding: the objective has a plateau where
    the loop chatters between the limits and a basin out of it; a global or derivative-free
    phase crosses the cliff, the exact gradient then descends the basin.

    Args:
      first, second: strategies or names in ``STRATEGIES`` (made with their defaults).
      probe_every: phase-1 steps between probes (>= 1; 2: a probe costs ``n_train`` runs,
        a twelfth of a CMA-ES generation of 12, and its backward pass).
      first_estimator: the estimator of phase 1's gradient steps (a name in
        ``ESTIMATORS``; None: the config's), e.g. ``"smoothing"`` for "smoothing, then
        L-BFGS".
      handback: when phase 2 stops, ``"resume"``: phase 1 goes on from its state at the
        switch (for CMA-ES, a mean still near where it left the plateau); ``"restart"``:
        ``first.init`` at phase 2's final point (``second``'s state x: for L-BFGS its best
        point), CMA-ES then searching around that local minimum with its initial step.
      first_options, second_options: the options of ``first`` / ``second`` when given by
        name (``make_strategy``'s; e.g. ``first_options={"sigma": 1.0}`` in Python,
        ``first_options = { sigma = 1.0 }`` in a TOML ``[optimiser]`` table). Recorded
        with the strategy either way, so a run's ``tune.json`` says how both phases were
        made.
      restart_options: with ``handback="restart"``, the options ``first`` is made anew
        with for its restarts, over its own (``first`` a ``STRATEGIES`` name, or a
        ``Strategy`` it made): e.g. ``{"sigma": 0.3}`` after a first phase at sigma 1.0, a
        wide step to leave the plateau, a narrow one around L-BFGS's point. The restarted
        strategy's state must have the structure of ``first``'s (the state file's), which
        options such as CMA-ES's ``sigma`` keep and its ``population`` does not.
    """
    first = _as_strategy("first", first, first_options)
    second = _as_strategy("second", second, second_options)
    _check_int("switch", "probe_every", probe_every)
    if handback not in HANDBACKS:
        raise ValueError(f"switch: handback={handback!r} must be one of {list(HANDBACKS)}")
    again = _restarted(first, handback, restart_options)
    if first_estimator is not None and first_estimator not in ESTIMATORS:
        raise ValueError(
            f"switch: first_estimator={first_estimator!r} is unknown; choose one of "
            f"{list(ESTIMATORS)}"
        )

    def phase1(problem):
        return (
            problem
            if first_estimator is None
            else problem.with_estimator(ESTIMATORS[first_estimator]())
        )

    def init(problem, x0, key):
        k1, k2 = jax.random.split(key)
        state = {
            "x": np.asarray(x0, float),
            "phase": np.asarray(1),
            "count": np.asarray(0),
            "first": first.init(phase1(problem), x0, k1),
            "second": second.init(problem, x0, k2),
            "floor": np.asarray(np.inf),
        }
        return state if again is first else state | {"restarted": np.asarray(0)}

    def phase1_strategy(state):
        return again if int(state.get("restarted", 0)) else first

    def step(problem, state, key):
        if int(state["phase"]) == 2:
            inner, info = second.step(problem, state["second"], key)
            new = state | {"x": np.asarray(inner["x"], float), "second": inner}
            values = np.asarray(info["values"], float)
            best = np.min(np.where(np.isfinite(values), values, np.inf))
            new["floor"] = np.asarray(min(float(state["floor"]), best))
            if info.get("done"):  # phase 2 stalled: back to phase 1
                new |= {"phase": np.asarray(1)}
                if handback == "restart":
                    k_restart = jax.random.fold_in(key, 1)
                    new["first"] = again.init(phase1(problem), new["x"], k_restart)
                    if again is not first:
                        _check_same_structure(state["first"], new["first"], restart_options)
                        new["restarted"] = np.asarray(1)
            return new, (info | {"phase": 2, "done": False})
        k_step, k_init = jax.random.split(key)
        inner, info = phase1_strategy(state).step(phase1(problem), state["first"], k_step)
        point = point_of(info)
        count = int(state["count"]) + 1
        new = state | {
            "x": np.asarray(inner["x"], float),
            "first": inner,
            "count": np.asarray(count),
        }
        info = info | {"phase": 1, "point": point}
        if count % probe_every:
            return new, info
        exact = problem.with_estimator(reverse())
        value, _, probe = exact.value_and_grad(point)
        info = info | {
            "x": np.concatenate([np.asarray(info["x"], float), point[None]]),
            "values": np.concatenate([np.asarray(info["values"], float), [value]]),
        }
        below = value < float(state["floor"])  # after a stalled phase 2: only lower again
        if below and informative(probe["grad_norms"], problem.config.per_run_clip):
            second_state = second.init(problem, point, k_init)
            new = new | {"x": point, "phase": np.asarray(2), "second": second_state}
        return new, info

    options = (("first", first.name), ("second", second.name), ("probe_every", probe_every))
    options += (("first_estimator", first_estimator), ("handback", handback))
    options += (("first_options", dict(first.options)), ("second_options", dict(second.options)))
    if again is not first:
        options += (("restart_options", dict(again.options)),)
    return Strategy("switch", init, step, options)


def _restarted(first: Strategy, handback: str, options) -> Strategy:
    """The strategy ``switch``'s restarts make: ``first`` itself, or remade with
    ``restart_options`` over its own."""
    if options is None:
        return first
    if not isinstance(options, dict):
        raise ValueError(f"switch: restart_options={options!r} must be a dict of options")
    if handback != "restart":
        raise ValueError(
            f"switch: restart_options={options!r} needs handback='restart', got {handback!r}"
        )
    if first.name not in STRATEGIES:
        raise ValueError(
            f"switch: restart_options={options!r}: the first strategy {first.name!r} is not "
            f"a STRATEGIES name to remake"
        )
    try:
        again = make_strategy(first.name, dict(first.options) | options)
    except ValueError as err:
        raise ValueError(f"switch: restart_options: {err}") from None
    if again.as_record()["code"] != first.as_record()["code"]:  # a user's of that name
        raise ValueError(
            f"switch: restart_options={options!r}: the first strategy {first.name!r} is not "
            f"STRATEGIES[{first.name!r}]'s to remake; make its restart yourself"
        )
    return again


def _check_same_structure(old, new, options) -> None:
    """A restarted first strategy's state fits the state file's structure."""
    trees = [jax.tree.structure(t) for t in (old, new)]
    shapes = [[np.shape(x) for x in jax.tree.leaves(t)] for t in (old, new)]
    if trees[0] != trees[1] or shapes[0] != shapes[1]:
        raise ValueError(
            f"switch: restart_options={options!r} change the first strategy's state "
            "structure; choose options that keep it (e.g. sigma, not population)"
        )


def point_of(info) -> np.ndarray:
    """(n,) the point a step's ``info`` reports: its ``"point"``, else the best of its
    ``"x"`` (a non-finite value counting as ``PENALTY``)."""
    if info.get("point") is not None:
        return np.asarray(info["point"], float)
    values = _finite_or_penalty(info["values"])
    return np.asarray(info["x"], float)[int(np.argmin(values))]


# ---------------------------------------------------------------- evosax


def _strong(tree):
    """``tree`` with no weak-typed leaf: a jitted generation then sees the same types at
    every call (evosax's initial state holds weak Python scalars, its updated state not)."""

    def cast(a):
        a = jnp.asarray(a)
        return a if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key) else jnp.array(a, a.dtype)

    return jax.tree.map(cast, tree)


def _import_evosax():
    try:
        from evosax import algorithms
    except ImportError:
        raise ValueError(
            "the evosax strategies need the 'evosax' package: pip install 'heli-jax[tune]'"
        ) from None
    return algorithms


def _evosax_strategy(name: str, algorithm: str, sigma: float, population: int | None, guided):
    """An evosax algorithm as a ``Strategy``: a generation (ask, the population's objectives
    on the step's scenarios, tell with a non-finite one as ``PENALTY``) is one jitted call,
    compiled once per problem spec; the state's x is the best point evaluated so far.
    ``guided``: None, or the truncation window (s, None: the horizon) of Guided ES's
    reverse-mode surrogate gradient, computed at the mean before each generation
    (``n_train`` runs, counted; its value recorded as an evaluation at the mean)."""
    _check_positive(name, "sigma", sigma)
    if population is not None:
        _check_int(name, "population", population, 2)
    algorithms = _import_evosax()

    def size(problem):
        pop = population or default_population(problem.dim)
        return pop + pop % 2 if guided is not False else pop

    def program(problem):
        """``(es, params, generation)``: the generation is compiled once per problem spec,
        population and (Guided ES) schedule, for any ``sigma`` (CMA-ES's initial step is
        in ``params``, an argument, read by ``init`` only); the params are made once per
        sigma, not at every step."""
        pop = size(problem)

        def build():
            x0 = jnp.zeros(problem.dim)
            if guided is False:
                es = getattr(algorithms, algorithm)(population_size=pop, solution=x0)
            else:
                es = algorithms.GuidedES(
                    population_size=pop,
                    solution=x0,
                    subspace_dims=1,
                    optimizer=config_optimiser(problem.config),
                    std_schedule=optax.constant_schedule(sigma),
                )
            evaluate = problem.population_function()

            @jax.jit
            def generation(state, params, key, scenarios, grad):
                key_ask, key_tell = jax.random.split(key)
                if guided is not False:
                    state = state.replace(grad=grad)
                xs, state = es.ask(key_ask, state, params)
                raw = evaluate(xs, scenarios)
                fitness = jnp.where(jnp.isfinite(raw), raw, PENALTY)
                state, _ = es.tell(key_tell, xs, fitness, state, params)
                return _strong(state), xs, raw

            return es, generation

        settings = (algorithm, pop, guided)
        if guided is not False:
            c = problem.config
            settings += (sigma, c.learning_rate, c.schedule, c.clip_norm, c.steps)
        key = ("evosax", problem.objective.spec, *settings)
        es, generation = _COMPILED.get(key, build)

        def made():
            params = es.default_params
            if guided is False:
                params = params.replace(std_init=jnp.asarray(sigma, float))
            return _strong(params)

        return es, _COMPILED.get((*key, "params", sigma), made), generation

    def init(problem, x0, key):
        es, params, _ = program(problem)
        es_state = _strong(es.init(key, jnp.asarray(x0, float), params))
        return {"x": np.asarray(x0, float), "best": np.asarray(np.inf), "es": es_state}

    def step(problem, state, key):
        _, params, generation = program(problem)
        xs_extra, values_extra = [], []
        grad = None
        if guided is not False:
            mean = np.asarray(state["es"].mean, float)
            value, g, _ = problem.with_estimator(reverse(guided)).value_and_grad(mean)
            grad = jnp.asarray(np.where(np.isfinite(g), g, 0.0))
            xs_extra, values_extra = [mean], [value]
        es_state, xs, raw = generation(state["es"], params, key, problem.scenarios(), grad)
        problem.charge(len(xs) * problem.n_train)
        xs = np.concatenate([np.reshape(xs_extra, (-1, problem.dim)), np.asarray(xs, float)])
        values = np.concatenate([values_extra, np.asarray(raw, float)])
        x, best = _incumbent(state, xs, values)
        return {"x": x, "best": best, "es": es_state}, {"x": xs, "values": values, "point": x}

    options = (("sigma", sigma), ("population", population))
    if guided is not False:
        options += (("truncate", guided),)
    return Strategy(name, init, step, options)


def cmaes(sigma: float = 0.3, population: int | None = None) -> Strategy:
    """CMA-ES (``evosax.algorithms.CMA_ES``): mean x0, step ``sigma`` in theta units (0.3 ~
    30% per log-gain), population ``4 + floor(3 ln n)`` by default; a generation is one
    jitted call."""
    return _evosax_strategy("cmaes", "CMA_ES", sigma, population, False)


def sep_cmaes(sigma: float = 0.3, population: int | None = None) -> Strategy:
    """Separable CMA-ES (``evosax.algorithms.Sep_CMA_ES``, a diagonal covariance), else as
    ``cmaes``."""
    return _evosax_strategy("sep_cmaes", "Sep_CMA_ES", sigma, population, False)


def guided_es(
    sigma: float = 0.3, population: int | None = None, truncate: float | None = 0.02
) -> Strategy:
    """Guided ES (``evosax.algorithms.GuidedES``, Maheswaranathan et al. 2018): antithetic
    samples from ``N(0, sigma^2 (alpha/n I + (1-alpha)/k U U^T))``, U the span of the last
    surrogate gradient (reverse mode truncated to ``truncate`` s), the mean moved by the
    config's Adam or SGD (learning rate, schedule over ``steps``, clip)."""
    return _evosax_strategy("guided_es", "GuidedES", sigma, population, truncate)


# ---------------------------------------------------------------- pycma, random


def _import_cma():
    try:
        import cma
    except ImportError:
        raise ValueError(
            "the pycma strategy needs the 'cma' package: pip install 'heli-jax[tune]'"
        ) from None
    return cma


def _pickled(obj) -> np.ndarray:
    return np.frombuffer(pickle.dumps(obj, protocol=5), np.uint8).copy()


def _unpickled(array):
    return pickle.loads(np.asarray(array, np.uint8).tobytes())


def pycma(sigma: float = 0.3, population: int | None = None) -> Strategy:
    """pycma's CMA-ES (``cma.CMAEvolutionStrategy``), a generation evaluated as one batch.
    It samples from its own ``numpy.random.RandomState`` (seeded from the key; NumPy's
    global state is not touched), pickled with it into the state pytree, so that it
    resumes bitwise. Its own stopping criteria end the run (``done``)."""
    _check_positive("pycma", "sigma", sigma)
    if population is not None:
        _check_int("pycma", "population", population, 2)
    cma = _import_cma()

    def init(problem, x0, key):
        seed = int(jax.random.randint(key, (), 1, 2**31 - 1))
        opts = {"randn": np.random.RandomState(seed).randn, "seed": np.nan, "verbose": -9}
        if population is not None:
            opts["popsize"] = population
        es = cma.CMAEvolutionStrategy(np.asarray(x0, float), sigma, opts)
        return {"x": np.asarray(x0, float), "best": np.asarray(np.inf), "es": _pickled(es)}

    def step(problem, state, key):
        es = _unpickled(state["es"])
        xs = np.asarray(es.ask(), float)
        values = problem.population(xs)
        es.tell(list(xs), list(_finite_or_penalty(values)))
        x, best = _incumbent(state, xs, values)
        new = {"x": x, "best": best, "es": _pickled(es)}
        return new, {"x": xs, "values": values, "point": x, "done": bool(es.stop())}

    return Strategy("pycma", init, step, (("sigma", sigma), ("population", population)))


def random_search(sigma: float = 0.3, population: int | None = None) -> Strategy:
    """Random search: each step ``population`` (default ``default_population(n)``)
    candidates ``x0 + sigma N(0, I)`` from the step's key, the best kept."""
    _check_positive("random", "sigma", sigma)
    if population is not None:
        _check_int("random", "population", population)

    def init(problem, x0, key):
        x0 = np.asarray(x0, float)
        return {"x": x0, "best": np.asarray(np.inf), "centre": x0}

    def step(problem, state, key):
        k = population or default_population(problem.dim)
        noise = np.asarray(jax.random.normal(key, (k, problem.dim), jnp.float64))
        xs = np.asarray(state["centre"], float) + sigma * noise
        values = problem.population(xs)
        x, best = _incumbent(state, xs, values)
        return state | {"x": x, "best": best}, {"x": xs, "values": values, "point": x}

    return Strategy("random", init, step, (("sigma", sigma), ("population", population)))


STRATEGIES: dict[str, Callable[..., Strategy]] = {
    "adam": adam,
    "sgd": sgd,
    "lbfgs": lbfgs,
    "switch": switch,
    "cmaes": cmaes,
    "sep_cmaes": sep_cmaes,
    "pycma": pycma,
    "guided_es": guided_es,
    "random": random_search,
}
"""The built-in strategies by name, each a function of its options returning a
``Strategy`` (``make_strategy`` builds one from a name and options)."""


def make_strategy(name, options: dict | None = None) -> Strategy:
    """The ``Strategy`` of ``name`` with ``options``: a ``Strategy`` as it is, a name in
    ``STRATEGIES``, or ``"package.module:attribute"`` (a ``Strategy``, or a function of
    the options returning one).

    Raises:
      ValueError: an unknown name, an unimportable attribute, an option the strategy does
        not take (naming those it does) or a value it refuses.
    """
    from heli_jax.protocols import import_attribute

    options = dict(options or {})
    if isinstance(name, Strategy):
        target = name
    elif isinstance(name, str) and name in STRATEGIES:
        target = STRATEGIES[name]
    elif isinstance(name, str):
        target = import_attribute(name, "strategy", list(STRATEGIES))
    else:
        raise ValueError(f"strategy={name!r} must be a Strategy or a name")
    label = getattr(target, "name", name)
    if isinstance(target, Strategy):
        if options:
            raise ValueError(f"strategy {label!r} takes no options, got {sorted(options)}")
        return target
    if not callable(target):
        raise ValueError(f"strategy {name!r} is a {type(target).__name__}, not a Strategy")
    try:
        accepted = inspect.signature(target).parameters
    except (TypeError, ValueError):
        accepted = {}
    unknown = [k for k in options if k not in accepted]
    if unknown:
        raise ValueError(
            f"strategy {name!r} has no option {unknown[0]!r}; its options: {list(accepted)}"
        )
    try:
        strategy = target(**options)
    except TypeError as err:
        raise ValueError(f"strategy {name!r}: {err}") from None
    if not isinstance(strategy, Strategy):
        raise ValueError(f"strategy {name!r} returned a {type(strategy).__name__}, not a Strategy")
    return strategy


def _as_strategy(field: str, value, options=None) -> Strategy:
    if options is not None and not isinstance(options, dict):
        raise ValueError(f"switch: {field}_options={options!r} must be a dict of options")
    if isinstance(value, Strategy):
        if options:
            raise ValueError(
                f"switch: {field}_options={options!r} with a Strategy object: make it with them"
            )
        return value
    if isinstance(value, str) and value in STRATEGIES and value != "switch":
        try:
            return make_strategy(value, options)
        except ValueError as err:
            raise ValueError(f"switch: {field}_options: {err}") from None
    raise ValueError(
        f"switch: {field}={value!r} must be a Strategy or one of "
        f"{[n for n in STRATEGIES if n != 'switch']}"
    )


def _check_int(strategy: str, field: str, value, least: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{strategy}: {field}={value!r} must be an integer >= {least}")


def _check_positive(strategy: str, field: str, value) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{strategy}: {field}={value!r} must be a positive number")
