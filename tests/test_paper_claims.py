"""The paper's qualitative claims (Section IV), asserted on the reproduction at the paper's
20 s horizon: the written metrics, recomputed here from the saved trajectories."""

import json

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.paper import reproduce_paper

CASES = ("case1", "case2", "case2b", "case3")
Q = np.asarray(hj.Gains().q)


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """reproduce_paper at 20 s: metrics.json and the steady RMS error (10-20 s), peak
    |z1| and status recomputed in NumPy from trajectories.npz."""
    out = tmp_path_factory.mktemp("paper")
    result = reproduce_paper(out, t_final=20.0, log=lambda line: None)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(result))
    with np.load(out / "trajectories.npz") as d:
        traj = {k: d[k] for k in d.files}
    rms, peak = {}, {}
    for name in CASES:
        t, z1 = traj[f"{name}_t"], traj[f"{name}_z1"]
        assert t[-1] == pytest.approx(20.0) and z1.shape == (20001, 2)
        assert np.all(np.isfinite(z1)), name
        steady = t >= 10.0 - 1e-12
        assert np.count_nonzero(steady) == 10001
        rms[name] = np.sqrt(np.mean(z1[steady] ** 2, axis=0))
        peak[name] = np.max(np.abs(z1), axis=0)
        np.testing.assert_allclose(
            metrics["cases"][name]["rms_z1_steady"], rms[name], rtol=1e-12, err_msg=name
        )
        np.testing.assert_allclose(
            metrics["cases"][name]["max_abs_z1"], peak[name], rtol=1e-12, err_msg=name
        )
    return metrics, rms, peak


def test_every_case_stays_inside_its_bounds(paper):
    """Theorem 1's output constraint: |z1_i| < q_i over the whole run, status ok."""
    metrics, _, peak = paper
    for name in CASES:
        assert metrics["cases"][name]["status"] == 0, name
        assert metrics["cases"][name]["t_fail"] is None, name
        assert np.all(peak[name] < Q), (name, peak[name])


def test_case1_tracks_best_on_both_axes(paper):
    """Case 1 (NN + hysteresis compensation) has the lowest steady RMS error on both axes,
    below Case 2 (without hysteresis compensation) and Case 3 (adaptive, no NN)."""
    _, rms, _ = paper
    for other in ("case2", "case2b", "case3"):
        assert np.all(rms["case1"] < rms[other]), (other, rms["case1"], rms[other])


def test_case3_is_about_one_and_a_half_times_case1(paper):
    """Dropping the NN (Case 3) costs about 1.5x Case 1's steady RMS error on each axis."""
    metrics, rms, _ = paper
    ratio = rms["case3"] / rms["case1"]
    assert np.all((ratio > 1.3) & (ratio < 1.8)), ratio
    np.testing.assert_allclose(metrics["rms_z1_steady_ratio_to_case1"]["case3"], ratio, rtol=1e-12)


def test_without_any_compensation_the_error_is_far_larger(paper):
    """Case 2's second reading (no compensation at all, omega_hat frozen): more than 5x
    Case 1's steady RMS error on both axes (Fig. 4's degraded tracking)."""
    metrics, rms, _ = paper
    ratio = rms["case2b"] / rms["case1"]
    assert np.all(ratio > 5.0), ratio
    np.testing.assert_allclose(metrics["rms_z1_steady_ratio_to_case1"]["case2b"], ratio, rtol=1e-12)
