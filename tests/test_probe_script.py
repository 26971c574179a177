"""tuning/probe_cma.py: the probe's function, its outputs, resume, refusals."""

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.tuning import Objective, Parametrisation, TuneConfig

pytest.importorskip("cma")

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "probe_cma.py"
_spec = importlib.util.spec_from_file_location("probe_script", SCRIPT)
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)

TINY = ["--t-final", "0.05", "--runs", "4", "--popsize", "3"]


def _rows(out):
    with open(out / "history.csv") as f:
        return list(csv.DictReader(f))


def test_probe_function_is_one_at_the_initial_gains_and_penalises_worse_tracking():
    """f = CVaR ratio + penalty * sum relu(median ratio - 1): exactly 1 at the initial gains;
    at k halved (slower error decay) the ratios are those of the batch statistics (CVaR by
    NumPy: the largest of 6 costs at beta = 0.9) and f adds the penalty for each median
    ratio above 1."""
    cfg = hj.SimConfig(t_final=0.1, u_max=24.0)
    param = Parametrisation(names=("k",))
    config = TuneConfig(sim=cfg, parametrisation=param, n_train=6)
    objective = Objective(config)
    idx = np.arange(6)
    f = probe.probe_objective(objective, param, config.seed, idx, penalty=10.0)
    theta0 = param.init(config.initial)
    value, ratio, med = f(param.flatten(theta0))
    assert value == pytest.approx(1.0, rel=1e-12) and ratio == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(med, 1.0, rtol=1e-12)

    theta1 = param.init(config.initial._replace(k=np.array([25.0, 25.0])))
    value, ratio, med = f(param.flatten(theta1))
    _, c0, s0 = objective.value(theta0, config.seed, idx)
    _, c1, s1 = objective.value(theta1, config.seed, idx)
    assert ratio == pytest.approx(np.max(np.asarray(c1)) / np.max(np.asarray(c0)), rel=1e-12)
    expected = np.median(np.asarray(s1.rms_z1), 0) / np.median(np.asarray(s0.rms_z1), 0)
    np.testing.assert_allclose(med, expected, rtol=1e-12)
    assert np.any(med > 1.0)
    penalty = 10.0 * np.sum(np.maximum(expected - 1.0, 0.0))
    assert value == pytest.approx(ratio + penalty, rel=1e-12)


def test_probe_writes_loadable_gains_and_resumes(tmp_path):
    out = tmp_path / "p"
    assert probe.main([*TINY, "--generations", "2", "--out", str(out)]) == 0
    first = _rows(out)
    assert [int(r["generation"]) for r in first] == [1, 2]
    best = [float(r["f"]) for r in first]
    assert best[1] <= best[0]  # best so far
    gains = hj.load_gains(out / "gains.json")
    assert gains.rbf_width > 0 and gains.gamma > 0  # the extra tuned gains are in the file
    assert probe.main([*TINY, "--generations", "3", "--out", str(out), "--resume"]) == 0
    rows = _rows(out)
    assert len(rows) == 3 and rows[:2] == first


@pytest.mark.parametrize(
    "argv, word",
    [
        (["--runs", "0"], "--runs=0"),
        (["--sigma", "-1"], "--sigma"),
        (["--extra", "rbf_widht"], "rbf_widht"),
        (["--t-final", "-1"], "t_final"),
    ],
)
def test_probe_refuses_bad_input_in_one_line(tmp_path, capsys, argv, word):
    assert probe.main([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("probe_cma: error:") and word in err and "\n" not in err
    assert not (tmp_path / "x").exists()
