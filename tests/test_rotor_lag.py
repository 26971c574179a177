"""experiments/rotor_lag.py: the 6-state rotor-lag plant (its right-hand side, its limit
tau -> 0, the lag inside the closed loop) and the script end to end."""

import csv
import importlib.util
import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.plant import plant_rhs

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "rotor_lag.py"
_spec = importlib.util.spec_from_file_location("rotor_lag_script", SCRIPT)
rl = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = rl  # an importable module: study files name the plant by it
_spec.loader.exec_module(rl)


def test_rhs_is_the_rigid_body_driven_by_v_and_a_first_order_lag():
    """x_dot[:4] = plant_rhs(x[:4], v, PlantParams(...)) and v_dot = (u_act - v) / tau,
    exactly, for any state, input, torque and (non-nominal) parameters."""
    rng = np.random.default_rng(0)
    p = rl.LagParams(*(v * (1 + 0.2 * rng.uniform(-1, 1)) for v in rl.LagParams()))
    body = hj.PlantParams(*p[:-1])
    for _ in range(5):
        x = jnp.asarray(rng.normal(size=6) * [0.5, 1.0, 2.0, 2.0, 10.0, 10.0])
        u_act = jnp.asarray(rng.uniform(-24, 24, size=2))
        torque = jnp.asarray(rng.normal(size=2) * 1e-2)
        got = rl.lag_rhs(x, u_act, p)
        assert got.shape == (6,)
        np.testing.assert_array_equal(got[:4], plant_rhs(x[:4], x[4:], body))
        np.testing.assert_array_equal(got[4:], (u_act - x[4:]) / p.tau)
        with_torque = rl.lag_rhs(x, u_act, p, torque)
        np.testing.assert_array_equal(with_torque[:4], plant_rhs(x[:4], x[4:], body, torque))
        np.testing.assert_array_equal(with_torque[4:], got[4:])
    assert rl.ROTOR_LAG.n_states == 6 and "tau" not in rl.ROTOR_LAG.uncertain
    assert rl.plant_for(0.0) == (hj.AERO, hj.PlantParams())


def test_lag_in_the_loop_follows_the_held_actuator_output_in_closed_form():
    """In a closed loop, v starts at 0 and over each control period relaxes towards the held
    actuator output: v_{k+1} = u_act_k + (v_k - u_act_k) exp(-dt / tau) (RK4 with
    plant_dt = tau / 80: a relative error of the decay below 1e-11 per step)."""
    tau, dt = 0.02, 1e-3
    cfg = hj.SimConfig(t_final=0.2, dt=dt, plant_dt=2.5e-4, u_max=24.0, plant_model=rl.ROTOR_LAG)
    traj = hj.simulate(hj.Gains(), cfg, plant=rl.LagParams(tau=tau))
    assert int(traj.status) == 0
    v, u_act = np.asarray(traj.x)[:, 4:], np.asarray(traj.u_act)
    np.testing.assert_array_equal(v[0], 0.0)
    expected = u_act[:-1] + (v[:-1] - u_act[:-1]) * np.exp(-dt / tau)
    np.testing.assert_allclose(v[1:], expected, rtol=0, atol=1e-9 * np.abs(u_act).max())
    assert np.abs(u_act).max() > 1.0  # a real input, not a trivial zero


def test_small_tau_tracks_the_aero_trajectory():
    """tau = 0.1 ms (plant step 10 us): the angles stay within 0.5% and the rates within 2%
    of the AERO trajectory's own scale (max abs), and halving tau halves the gap: the lag
    plant converges to the AERO at first order in tau."""
    cfg = hj.SimConfig(t_final=0.3, plant_dt=1e-5, u_max=24.0)
    x0 = jnp.array([0.03, -0.01, 0.0, 0.0])
    aero = np.asarray(hj.simulate(hj.Gains(), cfg, x0=x0).x)
    lag_cfg = hj.SimConfig(t_final=0.3, plant_dt=1e-5, u_max=24.0, plant_model=rl.ROTOR_LAG)
    gaps = []
    for tau in (1e-4, 5e-5):
        traj = hj.simulate(hj.Gains(), lag_cfg, plant=rl.LagParams(tau=tau), x0=x0)
        assert int(traj.status) == 0
        x = np.asarray(traj.x)
        gaps.append(np.abs(x[:, :4] - aero).max(axis=0) / np.abs(aero).max(axis=0))
    assert np.all(gaps[0][:2] < 5e-3) and np.all(gaps[0][2:] < 2e-2), gaps[0]
    np.testing.assert_allclose(gaps[1] / gaps[0], 0.5, rtol=0.1)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_script_end_to_end_and_resume(tmp_path):
    out = tmp_path / "lag"
    argv = ["--out", str(out), "--runs", "16", "--t-final", "0.5", "--taus", "0,10"]
    assert rl.main(argv) == 0
    rows = _rows(out / "rotor_lag.csv")
    assert [(r["tau_ms"], r["controller"]) for r in rows] == [
        ("0", "proposed"),
        ("0", "lqr"),
        ("10", "proposed"),
        ("10", "lqr"),
    ]
    for r in rows:
        assert int(r["n_runs"]) == 16
        k = int(r["n_failed"])
        assert 0 <= k <= 16 and float(r["p_fail"]) == pytest.approx(k / 16)
        assert float(r["p_fail_ci95_low"]) <= k / 16 <= float(r["p_fail_ci95_high"])
        if k < 16:
            assert 0 < float(r["median_rms_z1_pitch_mrad"]) <= float(r["p95_rms_z1_pitch_mrad"])
    table = (out / "rotor_lag.md").read_text()
    assert table.count("\n| 0 |") == 2 and table.count("\n| 10 |") == 2
    assert len(json.loads((out / "rotor_lag.json").read_text())) == 4
    assert (out / "rotor_lag.png").stat().st_size > 0
    assert json.loads((out / "metadata.json").read_text())["config"]["taus_ms"] == [0.0, 10.0]
    for tau in ("tau_0ms", "tau_10ms"):
        for name in ("proposed", "lqr"):
            assert (out / "studies" / tau / name / "results.npz").exists()
    # the same scenarios at every tau: the draws do not depend on the plant model
    a = hj.load_study(out / "studies" / "tau_0ms" / "lqr").scenarios
    b = hj.load_study(out / "studies" / "tau_10ms" / "lqr").scenarios
    np.testing.assert_array_equal(a.x0, b.x0)
    np.testing.assert_array_equal(a.plant.Kpp, b.plant.Kpp)
    np.testing.assert_array_equal(b.plant.tau, 0.01)
    # finished studies are read back, not rerun, and give the same table
    assert rl.main([*argv, "--resume"]) == 0
    assert _rows(out / "rotor_lag.csv") == rows


@pytest.mark.parametrize(
    "argv, word",
    [(["--taus", "0.5"], "plant steps"), (["--taus", "-1"], "--taus"), (["--runs", "0"], "--runs")],
)
def test_script_refuses_bad_input(tmp_path, capsys, argv, word):
    assert rl.main(["--out", str(tmp_path / "x"), *argv]) == 2
    assert word in capsys.readouterr().err
