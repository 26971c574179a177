"""tuning/compare_tuners.py: CMA-ES and random search at a fixed budget, the reaching
point, the script's files and its bad-argument handling (tiny horizons)."""

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.gains_io import load_gains
from heli_jax.tuning import Objective, Parametrisation, TuneConfig

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "compare_tuners.py"
_spec = importlib.util.spec_from_file_location("compare_tuners", SCRIPT)
ct = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ct)

TINY = TuneConfig(
    sim=hj.SimConfig(t_final=0.05, u_max=24.0),
    parametrisation=Parametrisation(names=("k", "Gamma_w")),  # 3 parameters: popsize 7
    n_train=2,
    fresh=False,
    steps=2,
    n_validation=2,
)
TUNERS = {"cma": ct.cma_es, "random": ct.random_search}


@pytest.fixture(scope="module")
def tiny():
    objective = Objective(TINY)
    param = TINY.parametrisation
    theta0 = param.flatten(param.init(TINY.initial))
    return objective, param, theta0, np.arange(TINY.n_train)


def _run(tuner, tiny, budget, rng_seed=0):
    objective, param, theta0, indices = tiny
    return TUNERS[tuner](
        objective, theta0, param, TINY.seed, indices, budget, sigma=0.3, rng_seed=rng_seed
    )


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_baseline_respects_budget_is_monotone_and_deterministic(tiny, tuner):
    objective = tiny[0]
    cost = objective.run_steps(TINY.n_train)
    budget = 16 * cost + cost // 2  # two full CMA-ES generations and a partial third
    records = _run(tuner, tiny, budget)
    assert records, "no evaluation within the budget"
    steps = [r["run_steps"] for r in records]
    assert steps[-1] <= budget
    assert budget - steps[-1] < cost  # stops only when one more evaluation would not fit
    assert np.all(np.diff(steps) == cost)  # every evaluation counts its n_train runs
    assert steps[0] == cost
    assert [r["evaluation"] for r in records] == list(range(1, len(records) + 1))
    walls = [r["wall_s"] for r in records]
    assert np.all(np.diff(walls) >= 0) and walls[0] >= 0
    best = [r["best"] for r in records]
    assert np.all(np.diff(best) <= 0)
    assert best == list(np.minimum.accumulate([r["objective"] for r in records]))
    assert all(r["finite"] and math.isfinite(r["objective"]) for r in records)
    # the recorded objective is the objective at the recorded theta
    chosen = ct.best_record(records)
    assert chosen["objective"] == best[-1]
    again = ct._evaluate(objective, chosen["theta"], TINY.parametrisation, TINY.seed, tiny[3])
    assert again == pytest.approx(chosen["objective"], rel=1e-12)
    # same seed, same records; another seed, other candidates
    repeat = _run(tuner, tiny, budget)
    assert [r["objective"] for r in repeat] == [r["objective"] for r in records]
    for a, b in zip(repeat, records, strict=True):
        np.testing.assert_array_equal(a["theta"], b["theta"])
    other = _run(tuner, tiny, 2 * cost, rng_seed=1)
    assert not np.array_equal(other[0]["theta"], records[0]["theta"])


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_budget_below_one_evaluation_gives_no_record(tiny, tuner):
    cost = tiny[0].run_steps(TINY.n_train)
    assert _run(tuner, tiny, cost - 1) == []


class _NaNObjective:
    """A stand-in objective: NaN on half the parameter space, a quadratic elsewhere."""

    def run_steps(self, n):
        return 10 * n

    def value(self, theta, seed, indices):
        x = np.concatenate([np.atleast_1d(np.asarray(v)) for v in theta.values()])
        return (np.nan if x[0] > 0 else float(np.sum((x + 1) ** 2)), None, None)


@pytest.mark.parametrize("tuner", sorted(TUNERS))
def test_non_finite_objective_is_a_finite_penalty(tuner):
    param = Parametrisation(names=("k",))
    records = TUNERS[tuner](
        _NaNObjective(), np.zeros(2), param, 0, np.arange(3), 30 * 40, sigma=0.5, rng_seed=3
    )
    bad = [r for r in records if not r["finite"]]
    good = [r for r in records if r["finite"]]
    assert bad and good  # both halves sampled
    assert all(r["objective"] == ct.PENALTY for r in bad)
    assert all(r["objective"] < ct.PENALTY for r in good)
    assert records[-1]["best"] == min(r["objective"] for r in good)


def test_missing_cma_names_the_extra(tiny, monkeypatch):
    monkeypatch.setitem(sys.modules, "cma", None)
    with pytest.raises(ValueError, match=r"heli-jax\[tune\]"):
        _run("cma", tiny, 10**6)


@pytest.mark.parametrize("budget, sigma", [(0, 0.3), (10, 0.0), (10, -1.0), (10, math.nan)])
def test_baselines_refuse_bad_budget_or_sigma(tiny, budget, sigma):
    objective, param, theta0, indices = tiny
    for tuner in TUNERS.values():
        with pytest.raises(ValueError, match="budget_run_steps|sigma"):
            tuner(objective, theta0, param, 0, indices, budget, sigma=sigma)


def test_first_reaching():
    records = [
        {"run_steps": 10, "best": 5.0},
        {"run_steps": 20, "best": 3.0},
        {"run_steps": 30, "best": 3.0},
        {"run_steps": 40, "best": 1.0},
    ]
    assert ct.first_reaching(records, 5.0) == 10
    assert ct.first_reaching(records, 6.0) == 10
    assert ct.first_reaching(records, 4.0) == 20
    assert ct.first_reaching(records, 3.0) == 20
    assert ct.first_reaching(records, 1.0) == 40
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


@pytest.mark.parametrize(
    ("config", "runs_per_step"), [("robust.toml", 3), ("robust_truncated.toml", 1)]
)
def test_main_writes_the_comparison(tmp_path, config, runs_per_step):
    """Both estimators of the committed configs; a smoothing step counts its two perturbed
    batches and the scoring batch (3 n_train runs), a reverse-mode step one batch."""
    out = tmp_path / "cmp"
    argv = ["--out", str(out), "--grad-steps", "2", "--n-train", "2", "--n-validation", "2"]
    argv += ["--config", str(ct.ROOT / "configs" / config)]
    assert ct.main([*argv, "--t-final", "0.05", "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    expected = {"curves.csv", "comparison.md", "comparison.png", "metadata.json"}
    expected |= {f"best_gains_{s}.json" for s in ("gradient", "cmaes", "random_search")}
    assert expected <= names
    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    by = {t: [r for r in rows if r["tuner"] == t] for t in ct.TUNERS}
    assert len(by["gradient"]) == 2
    grad_total = int(by["gradient"][-1]["run_steps"])
    assert grad_total == 2 * runs_per_step * 2 * 51  # 2 steps, 2 scenarios, 51 samples
    for name in ("CMA-ES", "random search"):
        assert by[name] and int(by[name][-1]["run_steps"]) <= 3 * grad_total
    meta = json.loads((out / "metadata.json").read_text())
    results = {r["tuner"]: r for r in meta["results"]}
    # the gradient tuner's first evaluation is the initial gains on the same training sample
    initial = results["initial gains"]["training"]
    assert float(by["gradient"][0]["objective"]) == pytest.approx(initial, rel=1e-9)
    for name in ct.TUNERS:
        best = min(float(r["objective"]) for r in by[name])
        assert results[name]["training"] == pytest.approx(best, rel=1e-12)
        gains = load_gains(out / f"best_gains_{ct._slug(name)}.json")
        assert np.all(np.asarray(gains.k) > 0)
    table = (out / "comparison.md").read_text()
    assert all(f"| {name} |" in table for name in ct.TUNERS)
    assert ("ratio R_g / R_c = " in table) != ("gradient did not reach CMA-ES's best" in table)


@pytest.mark.parametrize(
    "bad",
    [
        ["--grad-steps", "0"],
        ["--budget-factor", "0"],
        ["--budget-factor", "-2"],
        ["--sigma", "-0.1"],
        ["--n-train", "0"],
        ["--grad-steps", "3", "--budget-factor", "0.1"],
    ],
)
def test_bad_argument_exits_2_with_one_line(tmp_path, capsys, bad):
    assert ct.main(["--out", str(tmp_path / "x"), *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare_tuners: error: ") and err.count("\n") == 1
    assert not (tmp_path / "x").exists()
