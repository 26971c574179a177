"""tuning/ladder.py: the analysis against hand-made records and closed forms, the refusals,
and (slow) a small ladder end to end with its resume."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tuning"))
_spec = importlib.util.spec_from_file_location("ladder_script", ROOT / "tuning" / "ladder.py")
ladder = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ladder)


def _records(pairs):
    """Records of (wall_s, objective) evaluations, one run-step each second."""
    out, best = [], math.inf
    for i, (wall, value) in enumerate(pairs):
        best = min(best, value)
        out.append({"run_steps": 10 * (i + 1), "wall_s": wall, "objective": value, "best": best})
    return out


def test_crossover_is_the_log_log_interpolation_through_one():
    # ratio 2 at n = 10, 1/2 at n = 1000: log r is linear in log n, 0 at n = 100
    kind, n = ladder.crossover([10, 1000], [2.0, 0.5])
    assert kind == "at" and n == pytest.approx(100.0, rel=1e-12)
    assert ladder.crossover([10, 100], [0.5, 0.1]) == ("below", 10)
    assert ladder.crossover([10, 100], [2.0, math.inf]) == ("above", 100)
    assert ladder.crossover([10, 100, 1000], [math.inf, 0.5, 0.1]) == ("at", 100)


def test_rung_analysis_target_times_and_ratio():
    """T is the upper median of CMA-ES's bests (3 seeds: 1.0, 2.0, 3.0 -> 2.0); a tuner's
    time to T is the median over seeds of its first record at or below T."""
    runs = {
        "cma": {
            0: _records([(1.0, 5.0), (4.0, 1.0)]),
            1: _records([(1.0, 5.0), (6.0, 2.0)]),
            2: _records([(1.0, 3.0)]),
        },
        "gradient": {s: _records([(0.5, 4.0), (1.0 + s, 1.5)]) for s in range(3)},
        "lbfgs": {s: _records([(3.0, 1.9)]) for s in range(3)},
        "smoothing": {s: _records([(1.0, 9.0)]) for s in range(3)},
        "random": {s: _records([(1.0, 2.0 if s == 0 else 9.0)]) for s in range(3)},
    }
    res = ladder.rung_analysis(runs, [0, 1, 2])
    assert res["target"] == 2.0
    assert res["tuners"]["cma"]["wall_to_target"] == 6.0  # seeds reach it at 4, 6, never
    assert res["tuners"]["gradient"]["wall_to_target"] == 2.0  # at 1, 2, 3
    assert res["tuners"]["smoothing"]["wall_to_target"] == math.inf
    assert res["tuners"]["random"]["wall_to_target"] == math.inf  # one seed of three
    assert res["tuners"]["lbfgs"]["wall_ratio"] == pytest.approx(3.0 / 6.0)
    assert res["best_gradient_tuner"] == "gradient"  # the faster of the two to T
    assert res["wall_ratio"] == pytest.approx(2.0 / 6.0)
    assert res["run_step_ratio"] == pytest.approx(10.0 / 20.0)  # L-BFGS's, at its 1st record


def test_bootstrap_of_identical_seeds_has_no_spread():
    runs = {
        n: {
            "cma": {s: _records([(float(n), 1.0)]) for s in range(5)},
            "gradient": {s: _records([(10.0, 1.0)]) for s in range(5)},
            "smoothing": {s: _records([(1.0, 9.0)]) for s in range(5)},
            "random": {s: _records([(1.0, 9.0)]) for s in range(5)},
        }
        for n in (1, 100)
    }
    # ratio 10 at n = 1 and 0.1 at n = 100: crossover at 10 in every draw
    boot = ladder.bootstrap_crossover(runs, list(range(5)), 20, np.random.default_rng(0))
    assert boot["p2.5"] == pytest.approx(10.0) and boot["p97.5"] == pytest.approx(10.0)
    assert boot["below_first_rung"] == boot["above_last_rung"] == 0.0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rungs", "13"], "--rungs"),
        (["--seeds", "0"], "--seeds"),
        (["--problems", "ideal"], "--problems"),
        (["--budget-wall-s", "0"], "--budget-wall-s"),
        (["--n-train", "0"], "--n-train"),
    ],
)
def test_bad_options_are_refused_in_one_line(tmp_path, capsys, argv, message):
    assert ladder.main(["--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_small_ladder_end_to_end_and_resume(tmp_path):
    out = tmp_path / "ladder"
    argv = ["--out", str(out), "--rungs", "12", "60", "--problems", "smooth", "--seeds", "0", "1"]
    argv += ["--budget-wall-s", "1", "--t-final", "0.05", "--n-train", "1", "--bootstrap", "20"]
    assert ladder.main([*argv, "--quiet"]) == 0
    for name in ("curves.csv", "runs.json", "ladder.json", "ladder.md", "ladder.png"):
        assert (out / name).exists(), name
    doc = json.loads((out / "ladder.json").read_text())
    rungs = doc["problems"]["smooth"]["rungs"]
    assert set(rungs) == {"12", "60"}
    for res in rungs.values():
        cma = res["tuners"]["cma"]
        assert math.isfinite(cma["wall_to_target"])  # CMA-ES reaches its own upper median
    runs = json.loads((out / "runs.json").read_text())["runs"]
    assert len(runs) == 2 * (1 + 1 + 2 + 2 + 2)  # the exact tuners once, the others per seed
    gains = ladder.hj.load_gains(out / "best_gains_smooth_n60.json")
    assert np.shape(gains.schedule) == (4, 12)
    csv_before = (out / "curves.csv").read_text()
    assert ladder.main([*argv, "--quiet", "--resume"]) == 0
    assert (out / "curves.csv").read_text() == csv_before  # nothing rerun
