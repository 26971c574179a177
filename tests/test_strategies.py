"""Every built-in strategy through one contract (``heli_jax.tuning.strategies``): a few
steps of ``tune`` with records monotone in run-steps, a run cut after a checkpoint and
resumed ending with the files of the uninterrupted run bitwise, a second run of the same
configuration compiling nothing, and a run-step budget honoured; and a user's strategy
that breaks the contract named at the boundary."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.compilation_cache import Compilations
from heli_jax.objective import CostWeights
from heli_jax.tuning import Budget, Parametrisation, Problem, Strategy, TuneConfig, minimise
from heli_jax.tuning import problem as problem_module
from heli_jax.tuning import strategies as st

BASE = TuneConfig(
    sim=hj.SimConfig(t_final=0.3, u_max=24.0),
    parametrisation=Parametrisation(("k", "K2", "Gamma_w")),
    weights=CostWeights(aggregate="mean"),
    n_train=3,
    n_validation=3,
    steps=3,
    validate_every=2,
    fresh=False,
)
OPTIONS = {
    "switch": {"probe_every": 1, "first": "random"},
    "lbfgs": {"memory": 3},
    # the whole-horizon surrogate: the reverse-mode program of switch's probes and of the
    # L-BFGS tests in the 24 V loop (its default 0.02 s windows: the slow twin below)
    "guided_es": {"truncate": None},
    "examples.nelder_mead:nelder_mead": {"step": 0.3},
}


SMOOTH = {"lbfgs": hj.SimConfig(t_final=0.3)}
"""L-BFGS stops at its first uphill step (monotone), which the rough 24 V objective of BASE
gives it at once: its contract run is in the smooth loop."""


def _config(name, options=None, **changes):
    changes = {"sim": SMOOTH[name]} | changes if name in SMOOTH else changes
    options = OPTIONS.get(name, {}) if options is None else options
    return dataclasses.replace(BASE, optimiser=name, strategy_options=options, **changes)


def _numbers(folder):
    lines = (folder / "history.csv").read_text().splitlines()
    wall = lines[0].split(",").index("wall_s")
    return [[v for i, v in enumerate(line.split(",")) if i != wall] for line in lines]


SLOW_CONTRACT = ("sep_cmaes",)


@pytest.mark.parametrize(
    "name",
    [
        *(
            pytest.param(n, marks=pytest.mark.slow) if n in SLOW_CONTRACT else n
            for n in hj.STRATEGIES
        ),
        "examples.nelder_mead:nelder_mead",
    ],
)
def test_every_strategy_runs_resumes_compiles_once_and_keeps_its_budget(
    name, tmp_path, monkeypatch
):
    """The contract of the module docstring, each strategy with its ``OPTIONS``.

    The ``[sep_cmaes]`` case is slow; default counterpart: ``[cmaes]`` of this test, the same
    evosax wrapper (``strategies._evosax_strategy``: the jitted generation, its state, the
    incumbent, the resume) with another evosax algorithm."""
    _check_contract(_config(name), tmp_path, monkeypatch)


@pytest.mark.slow
def test_guided_es_with_its_truncated_surrogate_keeps_the_contract(tmp_path, monkeypatch):
    """Guided ES with its default surrogate, reverse mode truncated to 0.02 s windows (a
    reverse-mode program of its own), through the same contract.

    Slow; default counterpart:
    ``test_every_strategy_runs_resumes_compiles_once_and_keeps_its_budget[guided_es]`` (the
    same strategy and contract with the whole-horizon surrogate)."""
    _check_contract(_config("guided_es", options={}), tmp_path, monkeypatch)


def _check_contract(config, tmp_path, monkeypatch):
    name = config.optimiser
    full = hj.tune(config, tmp_path / "full", progress=False)
    steps = [row for row in full.history if "objective" in row]
    assert [row["step"] for row in full.history] == list(range(config.steps + 1))
    assert len(steps) == config.steps
    spent = [row["run_steps"] for row in steps]
    assert all(b > a for a, b in zip([0, *spent], spent, strict=False)), spent
    assert all(np.isfinite(row["validation"]) for row in full.history if "validation" in row)
    if name in ("examples.nelder_mead:nelder_mead", "pycma", "cmaes", "random"):
        # it descends (L-BFGS's line search on this rough 24 V objective does not always:
        # test_lbfgs_descends_the_smooth_loop)
        best = np.minimum.accumulate([row["objective"] for row in steps])
        assert best[-1] < steps[0]["objective"], (name, best)

    # cut: the process dies before step 2 starts (after step 1's checkpoint)
    real_at = problem_module.Problem.at

    def dying_at(self, step):
        if step == 2:
            raise KeyboardInterrupt
        return real_at(self, step)

    monkeypatch.setattr(problem_module.Problem, "at", dying_at)
    with pytest.raises(KeyboardInterrupt):
        hj.tune(config, tmp_path / "cut", progress=False)
    monkeypatch.setattr(problem_module.Problem, "at", real_at)
    with Compilations() as again:
        hj.tune(config, tmp_path / "cut", resume=True, progress=False)
    assert again.lowered == 0, f"{name}: the resumed run compiled {again.lowered} programs"
    for file in ("gains.json", "final_gains.json"):
        assert (tmp_path / "cut" / file).read_bytes() == (tmp_path / "full" / file).read_bytes()
    assert _numbers(tmp_path / "cut") == _numbers(tmp_path / "full")

    # a run-step budget: no step starts once the previous step's cost would pass it
    budget = spent[1] + 1
    cut = hj.tune(dataclasses.replace(config, budget_run_steps=budget), progress=False).history
    done = [row["run_steps"] for row in cut if "objective" in row]
    assert done == spent[: len(done)] and len(done) < config.steps
    costs = np.diff([0, *done])
    # step i started because the spent run-steps plus step i-1's cost fitted; the next not
    assert all(done[i - 1] + costs[i - 1] <= budget for i in range(1, len(done)))
    assert done[-1] + costs[-1] > budget


def test_lbfgs_descends_the_smooth_loop_and_undoes_an_uphill_step():
    """In the loop without a voltage limit the objective is smooth: every L-BFGS step (its
    line search satisfied) lowers it. On the rough 24 V objective its first step goes uphill
    (measured: 1.4488 -> 1.4767): the run stops there, its final point the best one."""
    config = _config("lbfgs", steps=4)
    values = [row["objective"] for row in hj.tune(config, progress=False).history[:-1]]
    assert len(values) == 4 and all(b < a for a, b in zip(values, values[1:], strict=False))
    rough = dataclasses.replace(config, sim=BASE.sim)
    problem = Problem(rough)
    done = minimise(problem, rough.strategy(), rough.budget(), jax.random.key(0))
    assert done.stop == "own criterion" and done.next_step == 2
    np.testing.assert_array_equal(done.state["x"], problem.x0)  # the uphill step undone


def test_lbfgs_compiles_its_step_once():
    """L-BFGS's jitted update and line search is one program for all its steps: the first
    step compiles it (or loads it), the later ones nothing. (optax's initial state holds a
    weak-typed leaf its updated state does not; the strategy's init makes it strong.)"""
    config = _config("lbfgs")
    st._COMPILED.clear()  # the strategies' programs of this process: built anew here
    problem, strategy = Problem(config), config.strategy()
    state = strategy.init(problem, problem.x0, jax.random.key(0))
    state, _ = strategy.step(problem.at(0), state, jax.random.key(0))
    with Compilations() as later:
        for k in (1, 2):
            state, info = strategy.step(problem.at(k), state, jax.random.key(k))
    assert not info.get("done") and later.lowered == 0, later.lowered


def test_cmaes_of_another_initial_step_shares_its_generation_program():
    """CMA-ES's generation is compiled once per problem spec and population, its initial
    step an argument: a CMA-ES of another sigma (``switch``'s restarts) compiles nothing,
    and its first generation, from the same key, is the first one's spread by the ratio of
    the steps (the covariance starts at the identity)."""
    problem, key = Problem(BASE), jax.random.key(3)
    narrow, wide = st.cmaes(sigma=0.3), st.cmaes(sigma=0.9)
    _, first = narrow.step(problem, narrow.init(problem, problem.x0, key), key)
    with Compilations() as other:
        _, second = wide.step(problem, wide.init(problem, problem.x0, key), key)
    assert other.lowered == 0, other.lowered
    np.testing.assert_allclose(second["x"] - problem.x0, 3.0 * (first["x"] - problem.x0))


def _tiny_strategy(init=None, step=None):
    def good_init(problem, x0, key):
        return {"x": np.asarray(x0, float)}

    def good_step(problem, state, key):
        return state, {"x": state["x"][None], "values": np.array([problem.value(state["x"])])}

    return Strategy("mine", init or good_init, step or good_step)


@pytest.mark.parametrize(
    ("init", "step", "match"),
    [
        (lambda p, x0, k: x0, None, "its state must be a dict with an .x."),
        (lambda p, x0, k: {"x": x0[:2]}, None, r"state\[.x.\] must be \(5,\)"),
        (None, lambda p, s, k: s, r"step must return \(state, info\)"),
        (
            None,
            lambda p, s, k: ({"x": s["x"], "extra": 1.0}, {}),
            "step changed the state.s structure",
        ),
        (
            None,
            lambda p, s, k: (s, {"x": s["x"][None]}),
            "info must be a dict with 'x' and 'values'",
        ),
        (
            None,
            lambda p, s, k: (s, {"x": s["x"], "values": [1.0]}),
            r"info\['x'\] must be \(k, 5\)",
        ),
    ],
)
def test_a_strategy_that_breaks_the_contract_is_named(init, step, match):
    problem = Problem(BASE)
    with pytest.raises(ValueError, match="strategy 'mine': " + match):
        minimise(problem, _tiny_strategy(init, step), Budget(steps=1))


def test_minimise_runs_a_user_strategy_and_counts_its_runs():
    problem = Problem(BASE)
    done = minimise(problem, _tiny_strategy(), Budget(steps=2), jax.random.key(1))
    assert done.next_step == 2 and done.stop == "steps"
    assert done.run_steps == 2 * BASE.n_train * (BASE.sim.n_steps + 1)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"optimiser": "nope"}, "optimiser: strategy='nope' is unknown"),
        ({"optimiser": "cmaes", "strategy_options": {"sigmaa": 1}}, "has no option 'sigmaa'"),
        ({"optimiser": "cmaes", "strategy_options": {"sigma": -1}}, "sigma=-1 must be a positive"),
        ({"optimiser": "adam", "strategy_options": {"sigma": 1}}, "has no option 'sigma'"),
        ({"optimiser": "switch", "strategy_options": {"first": "x"}}, "first='x' must be"),
        ({"optimiser": "nomodule:x"}, "cannot import 'nomodule'"),
        ({"budget_run_steps": 0}, "budget_run_steps=0"),
        ({"budget_wall_s": -1.0}, "budget_wall_s=-1.0"),
    ],
)
def test_bad_strategies_and_budgets_are_refused_by_name(changes, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(BASE, **changes)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"steps": 0}, "steps=0"), ({"wall_s": 0}, "wall_s=0"), ({}, "at least one of")],
)
def test_bad_budgets_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Budget(**kwargs)


def test_population_is_the_value_of_each_row():
    """One compiled call over k parameter sets equals k single evaluations (vmap against
    the plain batch), and counts k batches. In the smooth loop: in the 24 V loop the
    chattering between the limits amplifies the last-bit differences of the two programs
    to ~4% in 0.3 s (measured), as any change of floating-point order would."""
    problem = Problem(dataclasses.replace(BASE, sim=hj.SimConfig(t_final=0.3)))
    xs = problem.x0 + 0.2 * np.random.default_rng(0).standard_normal((3, problem.dim))
    batch = problem.population(xs)
    assert problem.run_steps == 3 * BASE.n_train * (BASE.sim.n_steps + 1)
    np.testing.assert_allclose(batch, [problem.value(x) for x in xs], rtol=1e-12)


@pytest.mark.parametrize("name", ["cmaes", "pycma", "random"])
def test_a_non_finite_objective_is_told_as_a_finite_penalty(name, monkeypatch):
    """A candidate whose objective is NaN (a diverged run) is recorded as not finite and
    never becomes the incumbent; the strategy goes on."""
    real = Problem.population

    def first_nan(self, xs):
        values = np.array(real(self, xs))
        values[0] = np.nan
        return values

    monkeypatch.setattr(Problem, "population", first_nan)
    if name == "cmaes":  # its generation is one compiled call: poison the traced objective
        real_function = Problem.population_function

        def poisoned(self):
            evaluate = real_function(self)
            return lambda xs, scenarios: evaluate(xs, scenarios).at[0].set(np.nan)

        monkeypatch.setattr(Problem, "population_function", poisoned)
        monkeypatch.setattr(
            st, "_COMPILED", st.Recent(32)
        )  # built afresh with the poisoned objective
    seen = []
    problem = Problem(BASE)
    bests = []

    def keep(report):
        seen.append(report.info["values"])
        bests.append(report.state["best"])

    done = minimise(problem, hj.STRATEGIES[name](), Budget(steps=2), jax.random.key(0), [keep])
    assert done.stop == "steps" and np.all(np.isfinite(bests))
    assert all(np.isnan(values[0]) for values in seen)  # the poisoned candidate was seen


def test_wall_time_budget_stops_before_the_next_step():
    done = minimise(Problem(BASE), _tiny_strategy(), Budget(wall_s=1e-9), jax.random.key(0))
    assert done.stop == "wall-time budget" and done.next_step == 0  # none starts past it


def test_a_callback_can_stop_the_run_and_the_own_criterion_ends_it():
    problem = Problem(BASE)
    done = minimise(problem, _tiny_strategy(), Budget(steps=5), callbacks=[lambda r: True])
    assert done.stop == "callback" and done.next_step == 1

    def finishing(problem, state, key):
        return state, {"x": state["x"][None], "values": np.array([1.0]), "done": True}

    done = minimise(problem, _tiny_strategy(step=finishing), Budget(steps=5))
    assert done.stop == "own criterion" and done.next_step == 1


def test_missing_packages_name_the_extra(monkeypatch):
    import builtins

    real = builtins.__import__

    def without(name, *args, **kwargs):
        if name in ("cma", "evosax"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without)
    for name in ("pycma", "cmaes", "guided_es"):
        with pytest.raises(ValueError, match=r"pip install 'heli-jax\[tune\]'"):
            hj.STRATEGIES[name]()


def test_scored_replaces_an_estimators_value_by_the_objective():
    """Adam on the smoothing estimator reports the pairs' mean; scored, the objective at the
    iterate itself, one more batch (counted)."""
    problem = Problem(dataclasses.replace(BASE, grad_mode="smoothing"))
    strategy = st.scored(st.adam())
    state = strategy.init(problem, problem.x0, jax.random.key(0))
    _, info = strategy.step(problem.at(0), state, jax.random.key(1))
    assert info["values"][0] == Problem(BASE).value(problem.x0)
    assert problem.run_steps == 3 * BASE.n_train * (BASE.sim.n_steps + 1)  # pairs + score


def test_a_run_killed_after_its_strategy_stopped_resumes_to_the_same_end(tmp_path, monkeypatch):
    """L-BFGS on the rough 24 V objective stops at step 1 (an uphill step undone). Killed
    right after that step's checkpoint, before the final row, the resumed run writes the
    final row of the stopped state instead of stepping on: the files of an uninterrupted
    run."""
    from heli_jax.tuning import loop

    config = dataclasses.replace(_config("lbfgs", steps=4), sim=BASE.sim)
    hj.tune(config, tmp_path / "full", progress=False)
    real = loop.save_state

    def dying(path, saved, spec):
        real(path, saved, spec)
        if saved.stopped and not saved.finished:
            raise KeyboardInterrupt

    monkeypatch.setattr(loop, "save_state", dying)
    with pytest.raises(KeyboardInterrupt):
        hj.tune(config, tmp_path / "cut", progress=False)
    monkeypatch.setattr(loop, "save_state", real)
    hj.tune(config, tmp_path / "cut", resume=True, progress=False)
    for file in ("gains.json", "final_gains.json"):
        assert (tmp_path / "cut" / file).read_bytes() == (tmp_path / "full" / file).read_bytes()
    assert _numbers(tmp_path / "cut") == _numbers(tmp_path / "full")


def test_the_initial_gains_are_validated_and_win_when_no_step_beats_them(tmp_path):
    """A population strategy's step 0 is not at the start (its best of a first
    generation): the initial gains are validated too, and are the result when no step's
    point beats them. The strategy here walks away from the start, +2 in every parameter a
    step (each gain's excess over its lower bound times e^2); the start's validation
    objective is that of a gradient strategy's step 0 (at the start). Its ``tune.json``
    records the user's ``Strategy`` by name, options and functions."""

    def far(problem, state, key):
        x = state["x"] + 2.0
        return {"x": x}, {"x": x[None], "values": np.array([problem.value(x)])}

    config = dataclasses.replace(BASE, steps=2, optimiser=_tiny_strategy(step=far))
    result = hj.tune(config, tmp_path / "far", progress=False)
    at_start = hj.tune(dataclasses.replace(config, optimiser="adam"), progress=False)
    assert result.start_validation == at_start.history[0]["validation"]
    validated = [row["validation"] for row in result.history if "validation" in row]
    assert len(validated) == 2 and min(validated) > result.start_validation
    for field in config.parametrisation.names:
        np.testing.assert_allclose(  # through the parametrisation: log, then exp
            getattr(result.gains, field), getattr(config.initial, field), rtol=1e-14
        )
    info = json.loads((tmp_path / "far" / "gains.json").read_text())["info"]
    assert info["step"] == -1 and info["validation_objective"] == result.start_validation
    recorded = json.loads((tmp_path / "far" / "tune.json").read_text())["optimiser"]
    assert recorded == {
        "strategy": "mine",
        "options": {},
        "code": [f"{__name__}:_tiny_strategy.<locals>.good_init", f"{__name__}:{far.__qualname__}"],
    }


class _QuadraticProblem:
    """What ``switch`` asks of a ``Problem``, on f(x) = |x|^2 with every per-run gradient
    informative: no simulation, no compilation."""

    dim = 2
    config = dataclasses.replace(BASE, per_run_clip=None)

    def with_estimator(self, estimator):
        return self

    def value_and_grad(self, x):
        x = np.asarray(x, float)
        return float(x @ x), 2 * x, {"grad_norms": np.ones(3)}

    def population(self, xs):
        return np.sum(np.asarray(xs, float) ** 2, axis=1)


def _halving(name, inits, done=False):
    """A stand-in strategy that halves x a step and counts its steps, its inits recorded;
    ``done``: it stops after every step."""

    def init(problem, x0, key):
        inits.append(np.asarray(x0, float))
        return {"x": np.asarray(x0, float), "n": np.asarray(0)}

    def step(problem, state, key):
        x = np.asarray(state["x"], float) * 0.5
        info = {"x": x[None], "values": np.array([float(x @ x)])}
        stop = {"done": True} if done else {}
        return {"x": x, "n": np.asarray(int(state["n"]) + 1)}, info | stop

    return Strategy(name, init, step)


@pytest.mark.parametrize("handback", ["resume", "restart"])
def test_switch_hands_back_to_its_first_strategy_as_told(handback):
    """Phase 1 steps until its probe (every step here) is informative and lower than the
    floor; phase 2 runs until it stops (here at once); then ``"resume"`` steps phase 1's
    state on from where it was, ``"restart"`` makes it anew (``first.init``) at phase 2's
    point."""
    firsts, seconds = [], []
    strategy = st.switch(
        _halving("first", firsts),
        _halving("second", seconds, done=True),
        probe_every=1,
        handback=handback,
    )
    problem, key = _QuadraticProblem(), jax.random.key(0)
    state = strategy.init(problem, np.array([4.0, -2.0]), key)
    state, info = strategy.step(problem, state, key)  # phase 1 -> (2, -1); switches there
    assert info["phase"] == 1 and int(state["phase"]) == 2
    np.testing.assert_array_equal(seconds[-1], [2.0, -1.0])  # second.init at first's point
    state, info = strategy.step(problem, state, key)  # phase 2 -> (1, -0.5), stops
    assert info["phase"] == 2 and int(state["phase"]) == 1
    assert float(state["floor"]) == 1.25
    if handback == "restart":
        assert len(firsts) == 2
        np.testing.assert_array_equal(firsts[-1], [1.0, -0.5])
        assert int(state["first"]["n"]) == 0
    else:
        assert len(firsts) == 1 and int(state["first"]["n"]) == 1
        np.testing.assert_array_equal(state["first"]["x"], [2.0, -1.0])
    state, info = strategy.step(problem, state, key)  # phase 1 again
    assert info["phase"] == 1
    expected = [0.5, -0.25] if handback == "restart" else [1.0, -0.5]
    np.testing.assert_array_equal(state["first"]["x"], expected)


def test_switch_makes_its_phases_with_their_options_and_records_them():
    """``first_options`` reach the first strategy (random search's candidates, from the same
    key, spread in proportion to its ``sigma``), both phases' options are recorded, and the
    record makes the same strategy again (``make_strategy``, as a TOML table would)."""
    problem, key, x0 = _QuadraticProblem(), jax.random.key(3), np.array([4.0, -2.0])
    spread = {}
    for sigma in (0.1, 1.0):
        running = st.switch("random", _halving("second", []), 5, first_options={"sigma": sigma})
        _, info = running.step(problem, running.init(problem, x0, key), key)
        spread[sigma] = np.asarray(info["x"]) - x0
        strategy = st.switch("random", first_options={"sigma": sigma}, probe_every=5)
        options = dict(strategy.options)
        assert options["first_options"] == {"sigma": sigma, "population": None}
        assert options["second_options"] == dict(st.lbfgs().options)
        assert st.make_strategy("switch", options).options == strategy.options
    np.testing.assert_allclose(spread[1.0], 10 * spread[0.1], rtol=1e-12, atol=1e-13)
    with pytest.raises(ValueError, match="first_options: strategy 'cmaes' has no option 'sig'"):
        st.switch(first_options={"sig": 1.0})
    with pytest.raises(ValueError, match="second_options=.* with a Strategy object"):
        st.switch(second=st.lbfgs(), second_options={"memory": 3})


def test_switch_restarts_its_first_strategy_with_the_restart_options():
    """``restart_options``: phase 1 runs at its own step until phase 2 stops, then is made
    anew at phase 2's point with the restart's step (random search's candidates, from one
    key, spread by each sigma in turn), which is recorded; a restart that would change the
    state's structure, or options without ``handback="restart"``, are refused."""
    problem, key, x0 = _QuadraticProblem(), jax.random.key(5), np.array([4.0, -2.0])
    strategy = st.switch(
        "random",
        _halving("second", [], done=True),
        probe_every=1,
        handback="restart",
        first_options={"sigma": 1.0},
        restart_options={"sigma": 0.1},
    )
    assert dict(strategy.options)["restart_options"] == {"sigma": 0.1, "population": None}
    state = strategy.init(problem, x0, key)
    centre = np.asarray(state["first"]["centre"])
    state, info = strategy.step(problem, state, key)  # phase 1 at sigma 1.0; switches
    noise = np.asarray(jax.random.normal(jax.random.split(key)[0], info["x"][:-1].shape))
    np.testing.assert_allclose(info["x"][:-1], centre + 1.0 * noise, rtol=1e-12)
    state, _ = strategy.step(problem, state, key)  # phase 2 stops: restart at its point
    assert int(state["restarted"]) == 1 and int(state["phase"]) == 1
    centre = np.asarray(state["first"]["centre"])
    np.testing.assert_array_equal(centre, state["x"])
    _, info = strategy.step(problem, state, key)  # phase 1 again, at sigma 0.1
    noise = np.asarray(jax.random.normal(jax.random.split(key)[0], info["x"][:-1].shape))
    np.testing.assert_allclose(info["x"][:-1], centre + 0.1 * noise, rtol=1e-12)
    same = {"mean": np.zeros(3), "C": np.eye(3)}
    st._check_same_structure(same, {"mean": np.ones(3), "C": np.eye(3)}, {"sigma": 0.3})
    for other in ({"mean": np.zeros(4), "C": np.eye(3)}, {"mean": np.zeros(3)}):
        with pytest.raises(ValueError, match="change the first strategy's state structure"):
            st._check_same_structure(same, other, {"population": 3})
    with pytest.raises(ValueError, match="restart_options=.* needs handback='restart'"):
        st.switch(restart_options={"sigma": 0.3})
    with pytest.raises(ValueError, match="restart_options: strategy 'cmaes' has no option"):
        st.switch(handback="restart", restart_options={"sig": 0.3})
    mine = _halving("cmaes", [])  # a user's strategy of a built-in's name
    with pytest.raises(ValueError, match="is not STRATEGIES\\['cmaes'\\]'s to remake"):
        st.switch(mine, handback="restart", restart_options={"sigma": 0.3})


def test_switch_refuses_an_unknown_handback():
    with pytest.raises(ValueError, match=r"switch: handback='x' must be one of"):
        st.switch(handback="x")
