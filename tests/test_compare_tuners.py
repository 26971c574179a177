"""tuning/compare_tuners.py, a harness over ``heli_jax.STRATEGIES``: its files, its budgets
(run-steps, whole generations), the target and reaching analysis read back from the
curves, resuming from the runs already done, and its bad-argument handling (tiny
horizons). The strategies themselves are tested in tests/test_strategies.py."""

import argparse
import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from heli_jax.gains_io import load_gains
from heli_jax.tuning.records import first_reaching, median_time, upper_median

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "compare_tuners.py"
_spec = importlib.util.spec_from_file_location("compare_tuners", SCRIPT)
ct = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ct)
ROBUST = str(ct.ROOT / "configs" / "robust.toml")
# 12 parameters: population 11; an evaluation is 2 runs x 51 samples = 102 run-steps
ARGV = ["--config", ROBUST, "--n-train", "2", "--n-validation", "2", "--t-final", "0.05"]
BUDGET = 2244  # 22 evaluations: two generations of 11


def _rows(out):
    with open(out / "curves.csv") as f:
        return list(csv.DictReader(f))


def test_main_writes_the_comparison_and_resumes(tmp_path):
    """Both CMA-ES implementations, two seeds: the files, whole generations, the target and
    reaching columns, resume. ``switch`` and ``blend`` through the same harness: the slow
    test below; their budgets and records: ``test_strategies.py``'s contract test, which
    fails when either breaks them."""
    _comparison(tmp_path, ["cmaes", "pycma"])


@pytest.mark.slow
def test_main_compares_gradient_and_population_tuners(tmp_path):
    _comparison(tmp_path, ["switch", "blend", "cmaes", "pycma"])


def _comparison(tmp_path, tuners):
    out = tmp_path / "cmp"
    argv = ["--out", str(out), *ARGV, "--budget-run-steps", str(BUDGET), "--seeds", "0", "1"]
    argv.append("--warm")  # programs kept between runs; the cold default: the test below
    assert ct.main([*argv, "--tuners", *tuners, "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    expected = {"curves.csv", "comparison.md", "comparison.png", "metadata.json", "runs"}
    expected |= {f"best_gains_{t}_seed{s}.json" for t in tuners for s in (0, 1)}
    assert expected <= names
    rows = _rows(out)
    by = {
        (t, s): [r for r in rows if r["tuner"] == ct.TUNERS[t].label and r["seed"] == str(s)]
        for t in tuners
        for s in (0, 1)
    }
    for (t, _), mine in by.items():
        # a step starts while the previous step's cost still fits: switch's probing steps
        # cost one batch (2 runs x 51 samples) more than the generation before them
        assert mine and int(mine[-1]["run_steps"]) <= BUDGET + (102 if t == "switch" else 0)
        spent = [int(r["run_steps"]) for r in mine]
        assert spent == sorted(spent)
    assert len(by["cmaes", 0]) == 22 and len(by["pycma", 0]) == 22  # whole generations
    if "blend" in tuners:  # 3 runs a step (the pairs and the scoring batch): 306 run-steps
        assert len(by["blend", 0]) == BUDGET // 306
    # a seed is the strategy's own randomness: CMA-ES samples differently
    assert [r["objective"] for r in by["cmaes", 0]] != [r["objective"] for r in by["cmaes", 1]]
    meta = json.loads((out / "metadata.json").read_text())
    results = meta["results"]
    for t in tuners:
        for s in (0, 1):
            row = results[ct.TUNERS[t].label][s]
            assert row["best"] == pytest.approx(min(float(r["objective"]) for r in by[t, s]))
            assert np.all(np.asarray(load_gains(out / f"best_gains_{t}_seed{s}.json").k) > 0)
    cma_best = [
        min(results[ct.TUNERS[t].label][s]["best"] for t in ("cmaes", "pycma")) for s in (0, 1)
    ]
    assert meta["cma_target"] == max(cma_best)  # the upper median of two seeds
    table = (out / "comparison.md").read_text()
    assert "| CMA-ES (reference) |" in table and "2 seeds (0 1)" in table
    for t in tuners:
        reached = sum(
            first_reaching(
                [{"best": float(r["best"]), "run_steps": 1} for r in by[t, s]], meta["cma_target"]
            )
            is not None
            for s in (0, 1)
        )
        assert f"| {ct.TUNERS[t].label} |" in table and f"| {reached}/2 |" in table
    # resumed: every run already done is read back, none rerun
    before = (out / "comparison.md").read_text()
    assert ct.main([*argv, "--tuners", *tuners, "--quiet", "--resume"]) == 0
    assert (out / "comparison.md").read_text() == before
    assert ct.main([*argv, "--tuners", *tuners, "--quiet"]) == 2  # without --resume: refused


def test_each_run_starts_cold_unless_warm_is_asked(tmp_path, monkeypatch):
    cleared = []
    monkeypatch.setattr(ct, "_cold", lambda: cleared.append(1))
    argv = [*ARGV, "--budget-run-steps", str(BUDGET), "--seeds", "0", "1", "--quiet"]
    argv += ["--tuners", "random", "cmaes"]
    assert ct.main(["--out", str(tmp_path / "cold"), *argv]) == 0
    assert len(cleared) == 4  # before each of the 2 tuners x 2 seeds
    assert (
        "every run starts with no program in memory"
        in (tmp_path / "cold" / "comparison.md").read_text()
    )
    assert ct.main(["--out", str(tmp_path / "warm"), *argv, "--warm"]) == 0
    assert len(cleared) == 4
    assert "--warm" in (tmp_path / "warm" / "comparison.md").read_text()
    assert json.loads((tmp_path / "warm" / "compare.json").read_text())["warm"] is True


def test_sigma_of_and_population_of_give_one_tuner_its_own():
    args = argparse.Namespace(
        sigma=0.3, sigma_of=[("switch", 0.6)], population_of=[("switch", 24)], guide_truncate=0.02
    )
    mine, other = ct._tuner_args(args, "switch"), ct._tuner_args(args, "cmaes")
    assert (mine.sigma, other.sigma, args.sigma) == (0.6, 0.3, 0.3)
    assert (mine.population, other.population) == (24, None)
    assert dict(ct.TUNERS["cmaes"].make(other).options) == {"sigma": 0.3, "population": None}
    first = dict(ct.TUNERS["switch"].make(mine).options)["first_options"]
    assert first == {"sigma": 0.6, "population": 24}


def test_records_helpers():
    records = [{"best": b, "run_steps": 10 * i} for i, b in enumerate([5.0, 3.0, 3.0, 1.0])]
    assert first_reaching(records, 3.0) == 10 and first_reaching(records, 0.5) is None
    assert upper_median([3, 1, 2]) == 2 and upper_median([4, 1, 3, 2]) == 3
    # half the seeds (rounded up) never reaching a target: not reached
    assert median_time([1.0, 2.0, math.inf, math.inf]) == math.inf
    assert median_time([1.0, 2.0, 3.0, math.inf]) == 2.5


@pytest.mark.parametrize(
    "bad",
    [
        ["--grad-steps", "0"],
        ["--budget-run-steps", "0"],
        ["--budget-wall-s", "-2"],
        ["--sigma", "-0.1"],
        ["--sigma-of", "pycma=0", "--tuners", "pycma"],
        ["--sigma-of", "cmaes=0.6", "--tuners", "pycma"],
        ["--sigma-of", "pycma", "--tuners", "pycma"],
        ["--population-of", "pycma=1", "--tuners", "pycma"],
        ["--population-of", "lbfgs=12", "--tuners", "lbfgs"],
        ["--population-of", "pycma=x", "--tuners", "pycma"],
        ["--n-train", "0"],
        ["--seeds", "-1"],
        ["--seeds", "0", "0"],
        ["--tuners", "nope"],
        ["--tuners", "blend", "--budget-run-steps", "100"],
        ["--config", "no/such.toml"],
        ["--compilation-cache", ""],
    ],
)
def test_bad_argument_exits_2_with_one_line(tmp_path, capsys, bad):
    assert ct.main(["--out", str(tmp_path / "x"), *ARGV, *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare_tuners: error: ") and err.count("\n") == 1
    assert not (tmp_path / "x").exists()
