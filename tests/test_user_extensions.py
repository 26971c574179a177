"""User-defined controllers and plants (``examples/``): the PID controller on the AERO with yaw
Coulomb friction, checked against the independent NumPy loop of ``reference_user_numpy``
through ``simulate``, ``simulate_batch``, ``monte_carlo``, ``jax.grad``, the tuner and the CLI.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_user_numpy as uref

import heli_jax as hj
from heli_jax.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from examples.coulomb_plant import COULOMB, CoulombParams  # noqa: E402
from examples.pid_controller import PID, PIDGains  # noqa: E402

RTOL = 1e-9


def _gains_dict(gains) -> dict:
    return {f: np.asarray(v, float) for f, v in gains._asdict().items()}


def _params_dict(params, i=None) -> dict:
    """A parameter NamedTuple (or run i of a batch of them) as a dict of floats/arrays."""
    pick = (lambda v: np.asarray(v, float)) if i is None else (lambda v: np.asarray(v, float)[i])
    return {f: pick(v) for f, v in params._asdict().items()}


def _rel_err(got, want) -> float:
    """Largest deviation relative to the signal's scale."""
    got, want = np.asarray(got), np.asarray(want)
    return float(np.max(np.abs(got - want)) / np.max(np.abs(want)))


def _assert_close(got, want, name, rtol=RTOL):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, (name, got.shape, want.shape)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.max(np.abs(want)), err_msg=name)


def _cfg(**kw):
    return hj.SimConfig(controller=PID, plant_model=COULOMB, **kw)


# ------------------------------------------------------------------ the objects themselves


def test_example_objects():
    assert isinstance(PID, hj.Controller) and PID.name == "pid"
    assert isinstance(COULOMB, hj.Plant) and COULOMB.name == "aero_coulomb"
    assert isinstance(PID.default_gains(), PIDGains)
    assert CoulombParams._fields[:11] == hj.PlantParams._fields
    assert tuple(CoulombParams())[:11] == tuple(float(v) for v in hj.PlantParams())
    assert "Fc_y" in COULOMB.uncertain and "g" not in COULOMB.uncertain
    assert _cfg().controller is PID


def test_plant_rhs_matches_reference():
    """The JAX right-hand side equals the NumPy one; with Fc_y = 0 it is the AERO's."""
    rng = np.random.default_rng(1)
    p = CoulombParams()
    for _ in range(20):
        x, u_act = rng.normal(size=4), 20 * rng.normal(size=2)
        got = COULOMB.rhs(jnp.asarray(x), jnp.asarray(u_act), p)
        _assert_close(got, uref.coulomb_rhs(x, u_act, uref.COULOMB_PLANT), "rhs", 1e-13)
        aero = hj.plant_rhs(jnp.asarray(x), jnp.asarray(u_act), hj.PlantParams())
        np.testing.assert_array_equal(COULOMB.rhs(x, u_act, p._replace(Fc_y=0.0)), aero)


def test_invalid_gains_and_params_name_the_field():
    with pytest.raises(ValueError, match="Kp"):
        hj.simulate(PIDGains(Kp=np.array([-1.0, 1.0])), _cfg(t_final=0.01))
    with pytest.raises(ValueError, match="v_eps"):
        hj.simulate(PIDGains(), _cfg(t_final=0.01), plant=CoulombParams(v_eps=0.0))


# ------------------------------------------------------------------------- simulate


@pytest.mark.parametrize(("t_final", "u_max"), [(2.0, None), (6.0, 24.0)])
def test_simulate_matches_numpy_reference(t_final, u_max):
    cfg = _cfg(t_final=t_final, u_max=u_max)
    traj = hj.simulate(PIDGains(), cfg)
    want = uref.closed_loop(n_steps=cfg.n_steps, gains=_gains_dict(PIDGains()), u_max=u_max)
    assert int(traj.status) == want["status"] == 0
    assert np.asarray(traj.x).shape == (cfg.n_steps + 1, 4)
    np.testing.assert_allclose(np.asarray(traj.t), want["t"], rtol=1e-15, atol=1e-15)
    for name in ("x", "u", "u_act", "z1", "z2", "x_d"):
        _assert_close(getattr(traj, name), want[name], name)
    if u_max is not None:  # the derivative kick of the start saturates the yaw command
        assert np.max(np.abs(want["u"])) == u_max


def test_simulate_failure_is_flagged_and_frozen_like_the_reference():
    """Weak gains leave the yaw bound: same failure time, same frozen records."""
    gains = PIDGains(Kp=np.array([50.0, 50.0]), Ki=np.array([10.0, 10.0]), Kd=np.array([5.0, 5.0]))
    cfg = _cfg(t_final=2.0)  # test_simulate_matches_numpy_reference's compiled loop
    traj = hj.simulate(gains, cfg)
    want = uref.closed_loop(n_steps=cfg.n_steps, gains=_gains_dict(gains))
    assert want["status"] == 1
    assert int(traj.status) == want["status"]
    assert float(traj.t_fail) == pytest.approx(want["t_fail"])
    for name in ("x", "u", "u_act", "z1"):
        _assert_close(getattr(traj, name), want[name], name)


# -------------------------------------------------------------------- simulate_batch


def _three_scenarios():
    base = CoulombParams()
    scale = {
        "Jy": (1.0, 1.1, 0.9),
        "Kyy": (1.0, 0.95, 1.05),
        "Dy": (1.0, 1.2, 0.8),
        "Fc_y": (1.0, 2.0, 0.25),
        "v_eps": (1.0, 0.5, 2.0),
    }
    plant = CoulombParams(
        *(
            np.asarray(v, float) * np.asarray(scale.get(f, (1.0, 1.0, 1.0)))
            for f, v in base._asdict().items()
        )
    )
    hysteresis = hj.HysteresisParams(
        k_l=np.array([[1.0, 1.0], [1.1, 0.9], [0.9, 1.2]]),
        p_d=np.array([[3.1635, 3.1635], [3.0, 3.3], [3.4, 2.9]]),
        k_v=np.array([[2.0, 2.0], [2.2, 1.8], [1.9, 2.1]]),
    )
    x0 = np.array([[0.0, 0.0, 0.0, 0.0], [0.02, -0.01, 0.0, 0.0], [-0.03, 0.005, 0.1, -0.05]])
    return plant, hysteresis, x0


def test_simulate_batch_matches_reference_per_scenario():
    plant, hysteresis, x0 = _three_scenarios()
    cfg = _cfg(t_final=2.0)
    summary, (t, z1, u) = hj.simulate_batch(
        PIDGains(), cfg, plant=plant, hysteresis=hysteresis, x0=x0, record_every=1
    )
    np.testing.assert_allclose(np.asarray(t), np.arange(cfg.n_steps + 1) * cfg.dt, atol=1e-15)
    for i in range(3):
        want = uref.closed_loop(
            n_steps=cfg.n_steps,
            gains=_gains_dict(PIDGains()),
            plant=_params_dict(plant, i),
            hysteresis=_params_dict(hysteresis, i),
            x0=x0[i],
        )
        assert want["status"] == 0 and int(summary.status[i]) == 0
        _assert_close(z1[i], want["z1"], f"z1[{i}]")
        _assert_close(u[i], want["u"], f"u[{i}]")
        _assert_close(summary.rms_z1[i], uref.rms_z1(want), f"rms_z1[{i}]")
        _assert_close(summary.max_abs_z1[i], np.abs(want["z1"]).max(0), f"max_abs_z1[{i}]")
        _assert_close(summary.rms_u[i], np.sqrt(np.mean(want["u"] ** 2, 0)), f"rms_u[{i}]")
    # the scenarios really differ
    assert np.min(np.abs(np.diff(np.asarray(summary.rms_z1), axis=0))) > 0


# ----------------------------------------------------------------------- monte carlo


def test_monte_carlo_runs_and_scenario_0_matches_reference():
    cfg = _cfg(t_final=1.0)
    result = hj.monte_carlo(7, 32, PIDGains(), cfg, out_dir=None, progress=False)
    s = result.summary
    for name in ("rms_z1", "max_abs_z1", "rms_u", "max_abs_u", "mean_abs_du"):
        value = np.asarray(getattr(s, name))
        assert value.shape[0] == 32 and np.all(np.isfinite(value)), name
    assert np.all(np.isin(np.asarray(s.status), (0, 1, 2)))
    scen = result.scenarios
    assert isinstance(scen.plant, CoulombParams)
    fc = np.asarray(scen.plant.Fc_y)
    assert np.ptp(fc) > 0 and np.all(np.abs(fc / 2e-3 - 1) <= 0.2 + 1e-12)  # +-20% uniform
    np.testing.assert_array_equal(np.asarray(scen.plant.v_eps), 0.05)  # not uncertain
    np.testing.assert_array_equal(np.asarray(scen.plant.g), 9.81)
    for i in (0, 1):
        want = uref.closed_loop(
            n_steps=cfg.n_steps,
            gains=_gains_dict(PIDGains()),
            plant=_params_dict(scen.plant, i),
            hysteresis=_params_dict(scen.hysteresis, i),
            x0=np.asarray(scen.x0)[i],
        )
        assert int(s.status[i]) == want["status"]
        _assert_close(s.rms_z1[i], uref.rms_z1(want), f"rms_z1[{i}]")
        _assert_close(s.max_abs_z1[i], np.abs(want["z1"]).max(0), f"max_abs_z1[{i}]")


# -------------------------------------------------------------------------- gradient


def _cost_numpy(gains, t_final, plant=uref.COULOMB_PLANT):
    rec = uref.closed_loop(n_steps=round(t_final / 1e-3), gains=_gains_dict(gains), plant=plant)
    assert rec["status"] == 0
    return float(np.sum(rec["z1"] ** 2))


FC_Y0 = CoulombParams().Fc_y  # the plant's default friction (N m)


@pytest.fixture(scope="module")
def pid_cost_and_grads():
    """The 1 s tracking cost sum_k |z1_k|^2 of the PID on the Coulomb plant and its gradient
    with respect to the gain Kp and the plant's friction Fc_y, from one reverse pass."""
    cfg = _cfg(t_final=1.0)

    def cost(kp, fc):
        traj = hj.simulate(PIDGains(Kp=kp), cfg, plant=CoulombParams(Fc_y=fc))
        return jnp.sum(traj.z1**2)

    kp0 = jnp.asarray(PIDGains().Kp, jnp.float64)
    value, (g_kp, g_fc) = jax.value_and_grad(cost, argnums=(0, 1))(kp0, jnp.asarray(FC_Y0))
    return float(value), np.asarray(g_kp), float(g_fc)


def test_grad_wrt_Kp_matches_finite_difference_of_reference(pid_cost_and_grads):
    kp0 = np.asarray(PIDGains().Kp, float)
    value, grad, _ = pid_cost_and_grads
    assert value == pytest.approx(_cost_numpy(PIDGains(), 1.0), rel=1e-9)
    fd = np.zeros(2)
    for i in range(2):
        h = 1e-4 * kp0[i]
        e = np.zeros(2)
        e[i] = h
        fd[i] = (
            _cost_numpy(PIDGains(Kp=kp0 + e), 1.0) - _cost_numpy(PIDGains(Kp=kp0 - e), 1.0)
        ) / (2 * h)
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5)


def test_grad_wrt_friction_matches_finite_difference_of_reference(pid_cost_and_grads):
    """The user plant's own parameter is differentiable like the AERO's."""
    _, _, grad = pid_cost_and_grads
    assert uref.COULOMB_PLANT["Fc_y"] == FC_Y0  # the same plant as the NumPy loop's default
    h = 1e-7
    fd = (
        _cost_numpy(PIDGains(), 1.0, dict(uref.COULOMB_PLANT, Fc_y=FC_Y0 + h))
        - _cost_numpy(PIDGains(), 1.0, dict(uref.COULOMB_PLANT, Fc_y=FC_Y0 - h))
    ) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)


# ------------------------------------------------------------------------------- CLI


TUNE_TOML = """\
[simulation]
t_final = 1.0
dt = 0.001
controller = "examples.pid_controller:PID"
plant_model = "examples.coulomb_plant:COULOMB"
u_max = "none"

[tunable]
names = ["Kp", "Kd"]

[optimiser]
steps = 2

[gradient]
grad_group = 4

[scenarios]
n_train = 4
n_validation = 4
validate_every = 1
"""


@pytest.mark.slow
def test_cli_tune_user_controller_writes_loadable_gains(tmp_path, monkeypatch, capsys):
    """Slow; default counterparts: ``test_cli_runs.py::test_tune_command_writes_gains_history_
    and_resumes_a_finished_run`` (the tune command) and ``test_cli_simulate_user_controller_
    from_repo_root`` (a user controller named on the command line)."""
    monkeypatch.chdir(ROOT)
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    out = tmp_path / "tuned"
    assert cli_main(["tune", "--config", str(config), "--out", str(out), "--quiet"]) == 0, (
        capsys.readouterr().err
    )
    doc = json.loads((out / "gains.json").read_text())
    assert doc["controller"] == "examples.pid_controller:PID"
    gains = hj.load_gains(out / "gains.json")
    assert isinstance(gains, PIDGains)
    default = PIDGains()
    for name in ("Ki", "u0", "q"):  # not tuned: the initial values
        np.testing.assert_allclose(getattr(gains, name), getattr(default, name), rtol=1e-12)
    for name in ("Kp", "Kd"):
        value = np.asarray(getattr(gains, name), float)
        assert value.shape == (2,) and np.all(np.isfinite(value)) and np.all(value > 0)
    hj.simulate(gains, _cfg(t_final=0.01))  # the loaded gains are accepted
    tune_json = json.loads((out / "tune.json").read_text())
    assert tune_json["sim"]["plant_model"] == "examples.coulomb_plant:COULOMB"


def _console_script() -> list[str]:
    script = Path(sys.executable).parent / "heli-jax"
    return [str(script)] if script.exists() else [sys.executable, "-m", "heli_jax.cli"]


# 2 s: the loop test_simulate_matches_numpy_reference compiles (the persistent cache holds it)
_USER_SIMULATE = ["simulate", "--controller", "examples.pid_controller:PID", "--t-final", "2"]


def _simulate_from_repo_root(*extra):
    proc = subprocess.run(
        [*_console_script(), *_USER_SIMULATE, *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr


def test_cli_simulate_user_controller_and_plant_from_repo_root(tmp_path):
    _simulate_from_repo_root("--plant", "examples.coulomb_plant:COULOMB", "--out", str(tmp_path))
    with np.load(tmp_path / "trajectory.npz") as traj:
        want = uref.closed_loop(n_steps=2000, gains=_gains_dict(PIDGains()))
        _assert_close(traj["x"], want["x"], "x")  # the Coulomb plant, its default friction


@pytest.mark.slow
def test_cli_simulate_user_controller_on_the_default_plant(tmp_path):
    """Slow; default counterpart: ``test_cli_simulate_user_controller_and_plant_from_repo_
    root`` (the same controller from the command line) and ``test_simulate_matches_numpy_
    reference`` (the AERO without friction is the Coulomb plant with Fc_y = 0)."""
    _simulate_from_repo_root("--out", str(tmp_path))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["status"] == 0
    with np.load(tmp_path / "trajectory.npz") as traj:
        want = uref.closed_loop(
            n_steps=2000, gains=_gains_dict(PIDGains()), plant=dict(uref.COULOMB_PLANT, Fc_y=0.0)
        )
        _assert_close(traj["x"], want["x"], "x")  # the default plant: the AERO, no friction


@pytest.mark.slow
def test_run_user_models_script(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "run_user_models.py"), "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Monte Carlo, 64 scenarios" in proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == 0
    assert np.all(np.asarray(metrics["max_abs_z1"]) < 0.5 * np.asarray(PIDGains().q))
    assert (out / "trajectory.npz").exists() and (out / "montecarlo").is_dir()


# ------------------------------------------------------------- a model-based controller


def _model_smc():
    from examples.model_based_smc import MODEL_SMC, ModelSMCGains

    return ModelSMCGains(), hj.SimConfig(t_final=1.0, controller=MODEL_SMC, u_max=24.0)


def test_a_model_based_controller_from_drift_and_input_matrix_matches_numpy():
    """examples/model_based_smc.py, built on ``hj.drift`` and ``hj.input_matrix``, in its
    1 s loop at 24 V: the trajectory equals the independent NumPy loop of the same law on
    the NumPy model terms of ``tests/reference_numpy.py`` (state, command and actuator
    output to 1e-9 relative), and the run stays inside its bound."""
    import functools

    from examples.model_based_smc import P_D

    gains, cfg = _model_smc()
    traj = hj.simulate(gains, cfg)
    assert int(traj.status) == 0
    want = uref.closed_loop(
        n_steps=cfg.n_steps,
        gains=_gains_dict(gains),
        plant=uref.ref.TABLE_I,
        rhs=uref.ref.plant_rhs,
        u_max=24.0,
        law=functools.partial(uref.model_smc_law, p_d=P_D),
    )
    assert want["status"] == 0
    for name in ("x", "u", "u_act"):
        _assert_close(getattr(traj, name), want[name], name)


@pytest.mark.slow
def test_the_gradient_through_a_model_based_controller_matches_differences():
    """The gradient of examples/model_based_smc.py's 1 s tracking cost in ``lam`` matches
    central differences.

    Slow; default counterparts: ``test_grad_wrt_Kp_matches_finite_difference_of_reference``
    (the gradient through a user controller's law) and ``test_baselines.py::test_baseline_
    gradient_matches_finite_differences`` (through ``input_matrix`` and the 24 V clip)."""
    gains, cfg = _model_smc()

    def cost(lam):
        return jnp.sum(hj.simulate(gains._replace(lam=lam), cfg).z1 ** 2)

    lam = jnp.asarray(gains.lam)
    grad = jax.grad(cost)(lam)
    h = 1e-5
    for j in range(2):
        e = jnp.zeros(2).at[j].set(h)
        fd = (cost(lam + e) - cost(lam - e)) / (2 * h)
        np.testing.assert_allclose(grad[j], fd, rtol=1e-5)
