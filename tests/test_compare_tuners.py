"""tuning/compare_tuners.py: every tuner at a fixed budget (run-steps and wall time), the
reaching point, Objective.fixed, the script's files and its bad-argument handling (tiny
horizons)."""

import csv
import dataclasses
import functools
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.gains_io import load_gains
from heli_jax.tuning import Objective, Parametrisation, TuneConfig

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "compare_tuners.py"
_spec = importlib.util.spec_from_file_location("compare_tuners", SCRIPT)
ct = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ct)
ROBUST = str(ct.ROOT / "configs" / "robust.toml")

TINY = TuneConfig(
    sim=hj.SimConfig(t_final=0.05, u_max=24.0),
    parametrisation=Parametrisation(names=("k", "Gamma_w")),  # 3 parameters: popsize 7
    n_train=2,
    fresh=False,
    steps=2,
    n_validation=2,
)
GUIDE = dataclasses.replace(TINY, grad_mode="reverse", truncate=0.02)
POP = 7  # ct.default_population(3); Guided ES: 8


def _guided(objective, *args, guide=None, **kwargs):
    return ct.guided_es(objective, guide, *args, **kwargs)


TUNERS = {
    "cma": ct.cma_es,
    "random": ct.random_search,
    "evosax_cma": functools.partial(ct.evosax_es, strategy="CMA_ES"),
    "evosax_sep": functools.partial(ct.evosax_es, strategy="Sep_CMA_ES"),
    "guided": _guided,
}


@pytest.fixture(scope="module")
def tiny():
    objective = Objective(TINY)
    param = TINY.parametrisation
    theta0 = param.flatten(param.init(TINY.initial))
    # the evosax tuners' jitted generations, kept between the calls on this objective
    compiled = {}
    return objective, param, theta0, np.arange(TINY.n_train), Objective(GUIDE), compiled


def _unit(tuner, tiny) -> tuple[int, list[int]]:
    """A tuner's budget unit (an evaluation, or a generation) and its records' costs."""
    cost = tiny[0].run_steps(TINY.n_train)
    if tuner in ("cma", "random"):
        return cost, [cost]
    if tuner == "guided":
        grad = tiny[4].gradient_run_steps(TINY.n_train)
        return grad + 8 * cost, [grad] + [cost] * 8
    return POP * cost, [cost] * POP


def _run(tuner, tiny, budget, rng_seed=0, **kwargs):
    objective, param, theta0, indices, guide, compiled = tiny
    extra = {"guide": guide} if tuner == "guided" else {}
    if tuner not in ("cma", "random"):
        extra["compiled"] = compiled
    return TUNERS[tuner](
        objective,
        theta0,
        param,
        TINY.seed,
        indices,
        budget,
        sigma=0.3,
        rng_seed=rng_seed,
        **extra,
        **kwargs,
    )


_SLOW_CONTRACT = ("guided", "evosax_cma")
"""Tuners whose contract test is slow; default counterparts: ``evosax_sep`` (the same evosax
wrapper and generation loop) and ``cma`` (a CMA-ES)."""


@pytest.mark.parametrize(
    "tuner",
    [pytest.param(t, marks=pytest.mark.slow) if t in _SLOW_CONTRACT else t for t in sorted(TUNERS)],
)
def test_tuner_respects_budget_is_monotone_and_deterministic(tiny, tuner):
    objective = tiny[0]
    cost = objective.run_steps(TINY.n_train)
    unit, costs = _unit(tuner, tiny)
    budget = 2 * unit + unit // 2  # two whole units and part of a third
    seen = []
    records, stop = _run(tuner, tiny, budget, on_record=seen.append)
    assert stop == "run-step budget"
    assert seen == records  # every record reported as it comes
    steps = [r["run_steps"] for r in records]
    assert steps[-1] <= budget
    # stops only when one more evaluation (pycma, random) or generation would not fit
    assert budget - steps[-1] < (cost if tuner in ("cma", "random") else unit)
    if tuner != "cma":  # pycma may end on a partial generation
        assert list(np.diff([0, *steps])) == costs * (len(steps) // len(costs))
    else:
        assert np.all(np.diff([0, *steps]) == cost)
    assert [r["evaluation"] for r in records] == list(range(1, len(records) + 1))
    walls = [r["wall_s"] for r in records]
    assert np.all(np.diff(walls) >= 0) and walls[0] >= 0
    best = [r["best"] for r in records]
    assert np.all(np.diff(best) <= 0)
    assert best == list(np.minimum.accumulate([r["objective"] for r in records]))
    assert all(r["finite"] and math.isfinite(r["objective"]) for r in records)
    # the recorded objective is the objective at the recorded theta
    for chosen in (ct.best_record(records), records[-1]):
        again = ct._evaluate(objective, chosen["theta"], TINY.parametrisation, TINY.seed, tiny[3])
        assert again == pytest.approx(chosen["objective"], rel=1e-9)
    # same seed, same records; another seed, other candidates
    repeat, _ = _run(tuner, tiny, budget)
    assert [r["objective"] for r in repeat] == [r["objective"] for r in records]
    for a, b in zip(repeat, records, strict=True):
        np.testing.assert_array_equal(a["theta"], b["theta"])
    other, _ = _run(tuner, tiny, unit, rng_seed=1)
    first = 1 if tuner == "guided" else 0  # Guided ES's first record is its mean, theta0
    assert not np.array_equal(other[first]["theta"], records[first]["theta"])


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_budget_below_one_unit_gives_no_record(tiny, tuner):
    unit, _ = _unit(tuner, tiny)
    assert _run(tuner, tiny, unit - 1) == ([], "run-step budget")


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_spent_wall_time_stops_before_the_first_unit(tiny, tuner):
    assert _run(tuner, tiny, 10**9, budget_wall_s=1e-9) == ([], "wall-time budget")


def test_wall_time_budget_stops_the_run_once_reached(tiny):
    """Evaluations start while the wall time is below the budget; the one under way ends."""
    objective = tiny[0]
    ct._evaluate(objective, tiny[2], TINY.parametrisation, TINY.seed, tiny[3])  # compiled
    budget_wall = 0.35
    records, stop = _run(
        "random", tiny, 10**9, budget_wall_s=budget_wall, on_record=lambda r: time.sleep(0.1)
    )
    assert stop == "wall-time budget"
    assert 1 <= len(records) < 10
    assert all(r["wall_s"] < budget_wall for r in records[:-1])


def test_recorder_budgets():
    rec = ct._Recorder(budget_run_steps=100, budget_wall_s=5.0)
    assert rec.fits(100) and rec.stop is None
    rec.add(60, math.nan, [0.0])
    assert rec.records[0]["objective"] == ct.PENALTY and not rec.records[0]["finite"]
    assert not rec.fits(41) and rec.stop == "run-step budget"
    assert rec.fits(40)
    rec.start -= 10.0  # 10 s later
    assert not rec.fits(1) and rec.stop == "wall-time budget"


def test_within_wall_keeps_the_evaluations_started_before_the_budget():
    records = [{"wall_s": w} for w in (1.0, 2.0, 3.0, 4.0)]
    assert ct.within_wall(records, 2.5) == records[:3]
    assert ct.within_wall(records, 2.0) == records[:2]
    assert ct.within_wall(records, 10.0) == records
    assert ct.within_wall(records, 0.5) == records[:1]


class _NaNObjective:
    """A stand-in objective: NaN on half the parameter space, a quadratic elsewhere."""

    config = TINY

    def run_steps(self, n):
        return 10 * n

    def gradient_run_steps(self, n):
        return 10 * n

    @staticmethod
    def _f(x):
        return jnp.where(x[0] > 0, jnp.nan, jnp.sum((x + 1) ** 2))

    def value(self, theta, seed, indices):
        return (float(self._f(jnp.asarray(theta["k"]))), None, None)

    def fixed(self, seed, indices):
        return lambda theta: self._f(theta["k"])

    def value_and_grad(self, theta, seed, indices, step=0):
        x = jnp.asarray(theta["k"])
        return self._f(x), {"k": 2 * (x + 1)}, {}


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_non_finite_objective_is_a_finite_penalty(tuner):
    param = Parametrisation(names=("k",))
    extra = {"guide": _NaNObjective()} if tuner == "guided" else {}
    records, _ = TUNERS[tuner](
        _NaNObjective(),
        np.zeros(2),
        param,
        0,
        np.arange(3),
        30 * 60,
        sigma=0.5,
        rng_seed=3,
        **extra,
    )
    bad = [r for r in records if not r["finite"]]
    good = [r for r in records if r["finite"]]
    assert bad and good  # both halves sampled
    assert all(r["objective"] == ct.PENALTY for r in bad)
    assert all(r["objective"] < ct.PENALTY for r in good)
    assert records[-1]["best"] == min(r["objective"] for r in good)


def test_missing_packages_name_the_extra(tiny, monkeypatch):
    monkeypatch.setitem(sys.modules, "cma", None)
    with pytest.raises(ValueError, match=r"heli-jax\[tune\]"):
        _run("cma", tiny, 10**6)
    monkeypatch.setitem(sys.modules, "evosax", None)
    for tuner in ("evosax_cma", "guided"):
        with pytest.raises(ValueError, match=r"heli-jax\[tune\]"):
            _run(tuner, tiny, 10**6)


@pytest.mark.parametrize(
    "budget, wall, sigma", [(0, 1.0, 0.3), (10, 0.0, 0.3), (10, 1.0, 0.0), (10, 1.0, math.nan)]
)
def test_tuners_refuse_bad_budget_or_sigma(tiny, budget, wall, sigma):
    objective, param, theta0, indices, guide, _ = tiny
    for name, tuner in TUNERS.items():
        extra = {"guide": guide} if name == "guided" else {}
        with pytest.raises(ValueError, match="budget_run_steps|budget_wall_s|sigma"):
            tuner(objective, theta0, param, 0, indices, budget, wall, sigma=sigma, **extra)


def test_objective_fixed_is_the_value_as_a_pure_function(tiny):
    objective, param, theta0, indices, _, _ = tiny
    aggregate = objective.fixed(TINY.seed, indices)
    theta = param.unflatten(theta0)
    assert float(aggregate(theta)) == pytest.approx(
        float(objective.value(theta, TINY.seed, indices)[0]), rel=1e-12
    )
    thetas = np.stack([theta0, theta0 + 0.2, theta0 - 0.1])
    batched = jax.jit(ct.population_objective(objective, param, TINY.seed, indices))(thetas)
    loop = [ct._evaluate(objective, x, param, TINY.seed, indices) for x in thetas]
    np.testing.assert_allclose(np.asarray(batched), loop, rtol=1e-9)


def test_default_population_and_upper_median():
    assert [ct.default_population(n) for n in (1, 2, 3, 10, 12)] == [4, 6, 7, 10, 11]
    assert ct.upper_median([3.0, 1.0, 2.0]) == 2.0
    assert ct.upper_median([4.0, 1.0]) == 4.0
    assert ct.upper_median([5.0]) == 5.0


def test_first_reaching():
    records = [
        {"run_steps": 10, "wall_s": 0.5, "best": 5.0},
        {"run_steps": 20, "wall_s": 0.7, "best": 3.0},
        {"run_steps": 30, "wall_s": 0.9, "best": 3.0},
        {"run_steps": 40, "wall_s": 1.5, "best": 1.0},
    ]
    assert ct.first_reaching(records, 5.0) == 10
    assert ct.first_reaching(records, 6.0) == 10
    assert ct.first_reaching(records, 4.0) == 20
    assert ct.first_reaching(records, 3.0) == 20
    assert ct.first_reaching(records, 1.0) == 40
    assert ct.first_reaching(records, 1.0, "wall_s") == 1.5
    assert ct.first_reaching(records, 0.5) is None
    assert ct.first_reaching([], 1.0) is None


def test_gradient_records_recover_theta_from_the_history():
    param = TINY.parametrisation
    theta = param.init(TINY.initial._replace(k=np.array([30.0, 70.0]), Gamma_w=20.0))
    natural = dict(zip(param.labels(), [30.0, 70.0, 20.0], strict=True))
    history = [
        {"step": 0, "objective": 2.0, "run_steps": 5, "wall_s": 1.0, **natural},
        {"step": 1, "objective": math.inf, "run_steps": 10, "wall_s": 1.5, **natural},
        {"step": 2, "validation": 1.0, "run_steps": 10, "wall_s": 1.6, **natural},
    ]
    records = ct.gradient_records(history, param, TINY.initial)
    assert len(records) == 2  # the last row, validation only, is no evaluation
    np.testing.assert_allclose(records[0]["theta"], param.flatten(theta), rtol=1e-12)
    assert records[1]["objective"] == ct.PENALTY and not records[1]["finite"]
    assert [r["best"] for r in records] == [2.0, 2.0]


@pytest.mark.parametrize(("name", "runs_per_step"), [("smoothing", 3), ("reverse", 1)])
def test_gradient_tuner_counts_its_steps_and_scores_its_iterates(tiny, name, runs_per_step):
    """A smoothing step counts its two perturbed batches and the scoring batch (3 n_train
    runs), a reverse-mode step its one batch; every record's objective is the objective
    at its iterate."""
    objective, param, theta0, indices, _, _ = tiny
    tuner = ct.gradient_tuners(0.02)[name]
    config = tuner.config(TINY, 3)
    assert (config.fresh, config.steps, config.grad_mode) == (False, 3, name)
    assert tuner.step_run_steps(config) == runs_per_step * objective.run_steps(TINY.n_train)
    records = ct.run_gradient_tuner(tuner, config)
    assert [r["run_steps"] for r in records] == [
        (i + 1) * tuner.step_run_steps(config) for i in range(3)
    ]
    np.testing.assert_allclose(records[0]["theta"], theta0, rtol=1e-12)
    best = [r["best"] for r in records]
    assert best == list(np.minimum.accumulate([r["objective"] for r in records]))
    assert np.all(np.diff([r["wall_s"] for r in records]) >= 0)
    for record in (records[0], records[-1]):
        again = ct._evaluate(objective, record["theta"], param, TINY.seed, indices)
        assert again == pytest.approx(record["objective"], rel=1e-9)


def test_informative_gradients():
    assert ct.informative([1.0, 2.0, 3.0], 10.0)
    assert not ct.informative([1.0, 2.0, np.inf], 10.0)
    assert not ct.informative([1.0, 1.0, np.nan], None)
    assert not ct.informative([1.0, 1.0, 10.5], 10.0)  # above 10 x the median, 1
    assert ct.informative([1.0, 1.0, 10.5], None)  # GROWTH_LIMIT, 1e3 x the median
    assert not ct.informative([1.0, 1.0, 1.5e3], None)
    assert not ct.informative([], 10.0)


def _switching(tiny, budget, probe_every):
    config = dataclasses.replace(TINY, steps=20)
    return ct.switching_descent(
        config, tiny[2], tiny[3], budget, math.inf, direction_seed=0, probe_every=probe_every
    )


def _smoothing_reference(tiny, budget):
    config = dataclasses.replace(TINY, steps=20, grad_mode="smoothing", truncate=None)
    return ct.gradient_descent(
        Objective(config), config, tiny[2], tiny[3], budget, math.inf, direction_seed=0
    )[0]


@pytest.mark.slow
def test_switching_tuner_hands_over_to_lbfgs_at_its_first_informative_probe(tiny):
    """On the tiny, non-chaotic loop the first probe (the 2nd iterate) is informative: one
    smoothing step (its pairs and score), the probe (one batch), then L-BFGS from the
    probe's iterate with the probe's value and gradient.

    Slow; default counterparts: ``test_switching_tuner_without_an_informative_probe_is_the_
    smoothing_tuner`` (the first phase and the probe) and ``test_informative_gradients``
    (the switch's test)."""
    objective, param, theta0, indices, _, _ = tiny
    run = objective.run_steps(TINY.n_train)
    budget = 12 * run
    records, stop = _switching(tiny, budget, probe_every=2)
    assert stop == "run-step budget (switched at evaluation 2)"
    steps = np.diff([0, *(r["run_steps"] for r in records)])
    assert list(steps[:2]) == [3 * run, run] and records[-1]["run_steps"] <= budget
    # phase 1 is the smoothing tuner: the same iterates
    reference = _smoothing_reference(tiny, 2 * 3 * run)
    for mine, ref in zip(records[:2], reference, strict=True):
        np.testing.assert_array_equal(mine["theta"], ref["theta"])
    # phase 2 is L-BFGS started at the probe's iterate, as if run alone
    exact = dataclasses.replace(TINY, grad_mode="reverse", truncate=None, steps=10**9)
    alone, _ = ct.lbfgs_descent(
        Objective(exact), exact, records[1]["theta"], indices, budget - 3 * run, math.inf
    )
    assert len(alone) == len(records) - 1
    for mine, ref in zip(records[1:], alone, strict=True):
        np.testing.assert_allclose(mine["theta"], ref["theta"], rtol=1e-12)
        assert mine["run_steps"] == ref["run_steps"] + 3 * run
    # every record is the objective at its iterate
    best = [r["best"] for r in records]
    assert best == list(np.minimum.accumulate([r["objective"] for r in records]))
    for record in records:
        again = ct._evaluate(objective, record["theta"], param, TINY.seed, indices)
        assert again == pytest.approx(record["objective"], rel=1e-9)


def test_switching_tuner_without_an_informative_probe_is_the_smoothing_tuner(tiny, monkeypatch):
    """A probe that never passes leaves the smoothing tuner's iterates, with each probed
    iterate scored by the probe (the exact value) in place of its forward batch."""
    monkeypatch.setattr(ct, "informative", lambda norms, clip: False)
    objective, param, theta0, indices, _, _ = tiny
    run = objective.run_steps(TINY.n_train)
    records, stop = _switching(tiny, 7 * 3 * run, probe_every=3)
    assert stop == "run-step budget"
    reference = _smoothing_reference(tiny, 7 * 3 * run)
    assert len(records) == len(reference) == 7
    for mine, ref in zip(records, reference, strict=True):
        np.testing.assert_array_equal(mine["theta"], ref["theta"])
        assert mine["run_steps"] == ref["run_steps"]
        assert mine["objective"] == pytest.approx(ref["objective"], rel=1e-9)


def test_gradient_tuner_with_an_unknown_mode_names_itself():
    tuner = ct.GradientTuner("blend", {"grad_mode": "no-such-mode"})
    with pytest.raises(ValueError, match=r"tuner 'blend'.*grad_mode.*--tuners"):
        tuner.config(TINY, 2)


def test_defaults():
    assert ct.DEFAULT_CONFIG.name == "hardware.toml"
    assert ct.DEFAULT_TUNERS == (
        "blend",
        "smoothing",
        "switch",
        "guided_es",
        "evosax_cmaes",
        "evosax_sepcmaes",
        "pycma_cmaes",
        "random_search",
    )


def test_curves_are_written_as_they_come(tmp_path):
    curves = ct._Curves(tmp_path / "curves.csv")
    record = {"evaluation": 1, "run_steps": 5, "wall_s": 0.1, "objective": 2.0, "best": 2.0}
    curves.add("x", 0, record | {"finite": True, "theta": np.zeros(2)})
    with open(tmp_path / "curves.csv") as f:  # the first record is on disk at once
        assert [r["tuner"] for r in csv.DictReader(f)] == ["x"]


@pytest.mark.slow
def test_main_writes_the_comparison(tmp_path):
    out = tmp_path / "cmp"
    tuners = ["smoothing", "switch", "evosax_cmaes", "pycma_cmaes"]
    argv = ["--out", str(out), "--config", ROBUST, "--n-train", "2", "--n-validation", "2"]
    argv += ["--t-final", "0.05", "--budget-run-steps", "2244", "--seeds", "0", "1"]
    assert ct.main([*argv, "--tuners", *tuners, "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    expected = {"curves.csv", "comparison.md", "comparison.png", "metadata.json"}
    expected |= {f"best_gains_{t}_seed{s}.json" for t in tuners for s in (0, 1)}
    assert expected <= names
    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    labels = {"smoothing": "smoothing", ct.SWITCH: ct.SWITCH_LABEL, **ct.BASELINES}
    by = {(t, s): [r for r in rows if r["tuner"] == labels[t] and r["seed"] == str(s)]
          for t in tuners for s in (0, 1)}  # fmt: skip
    # 12 parameters: population 11, one generation 11 x 2 runs x 51 samples = 1122
    assert len(by["smoothing", 0]) == 2244 // (3 * 2 * 51)  # 7 steps of 306 run-steps
    # a seed is the directions' seed: the first iterate (theta0) scores the same, the
    # later ones differ
    first = [[r["objective"] for r in by["smoothing", k]] for k in (0, 1)]
    assert first[0][0] == first[1][0] and first[0][1:] != first[1][1:]
    meta = json.loads((out / "metadata.json").read_text())
    wall = meta["config"]["budget_wall_s"]  # default: the gradient tuner's wall time
    assert wall == pytest.approx(float(by["smoothing", 0][-1]["wall_s"]))
    for (tuner, _), mine in by.items():
        assert mine and int(mine[-1]["run_steps"]) <= 2244
        # the wall budget ends a run at its first unit (a step, or a whole generation of 11,
        # evaluated in one call) that finishes past it; a record's wall_s is its unit's end
        unit = 11 if tuner in ("evosax_cmaes", "pycma_cmaes") else 1
        late = [r for r in mine if float(r["wall_s"]) >= wall]
        assert len(late) <= unit and mine[len(mine) - len(late) :] == late
    assert len(by["evosax_cmaes", 0]) in (11, 22)  # whole generations only
    results = meta["results"]
    initial = meta["initial"]["training"]
    assert float(by["smoothing", 0][0]["objective"]) == pytest.approx(initial, rel=1e-9)
    for t in tuners:
        for s in (0, 1):
            row = results[labels[t]][s]
            best = min(float(r["objective"]) for r in by[t, s])
            assert row["best_at_run_steps"] == pytest.approx(best, rel=1e-12)
            gains = load_gains(out / f"best_gains_{t}_seed{s}.json")
            assert np.all(np.asarray(gains.k) > 0)
    table = (out / "comparison.md").read_text()
    assert all(f"| {labels[t]} |" in table for t in tuners)
    assert "| CMA-ES (reference) |" in table
    target = meta["cma_target"]
    cma_best = [
        min(results[labels[t]][s]["best_at_wall"] for t in ("pycma_cmaes", "evosax_cmaes"))
        for s in (0, 1)
    ]
    assert target == max(cma_best)  # the upper median of two seeds
    assert ("reached CMA-ES's best" in table) != ("did not reach CMA-ES's best" in table)


@pytest.mark.parametrize(
    "bad",
    [
        ["--grad-steps", "0"],
        ["--budget-run-steps", "0"],
        ["--budget-wall-s", "-2"],
        ["--sigma", "-0.1"],
        ["--n-train", "0"],
        ["--seeds", "-1"],
        ["--seeds", "0", "0"],
        ["--tuners", "nope"],
        ["--guide-truncate", "0.0015"],
        ["--tuners", "smoothing", "--budget-run-steps", "100"],
        ["--tuners", "switch", "--budget-run-steps", "100"],
        ["--tuners", "evosax_cmaes", "--budget-run-steps", "1000", "--t-final", "0.05"],
        ["--config", "no/such.toml"],
    ],
)
def test_bad_argument_exits_2_with_one_line(tmp_path, capsys, bad):
    assert ct.main(["--out", str(tmp_path / "x"), "--config", ROBUST, *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare_tuners: error: ") and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_unknown_gradient_mode_fails_before_any_run(tmp_path, capsys, monkeypatch):
    def without_blend(guide_truncate):
        return {"blend": ct.GradientTuner("blend", {"grad_mode": "no-such-mode"})}

    monkeypatch.setattr(ct, "gradient_tuners", without_blend)
    assert ct.main(["--out", str(tmp_path / "x"), "--config", ROBUST, "--tuners", "blend"]) == 2
    err = capsys.readouterr().err
    assert "tuner 'blend'" in err and "--tuners" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_compilation_cache_folder_is_checked_and_used(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    argv = ["--out", str(tmp_path / "x"), "--config", ROBUST]
    assert ct.main([*argv, "--compilation-cache", str(blocker / "cache")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare_tuners: error: ") and err.count("\n") == 1
    assert not (tmp_path / "x").exists()
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = [getattr(jax.config, n) for n in names]
    try:
        ct.use_compilation_cache(tmp_path / "cache")
        assert (tmp_path / "cache").is_dir()
        assert [getattr(jax.config, n) for n in names] == [str(tmp_path / "cache"), 0.0]
    finally:
        for name, value in zip(names, before, strict=True):
            jax.config.update(name, value)
