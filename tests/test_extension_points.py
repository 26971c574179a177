"""Every part of the loop is the user's to replace: a controller written against ``(name,
init, law)`` only (``examples/bare_pid.py``, dict gains), a plant whose params nest the
AERO's (``examples/dead_zone_plant.py``), an actuator (``examples/motor_lag_actuator.py``)
and a reference (``examples/waypoint_reference.py``), each checked against the independent
NumPy loop of ``reference_user_numpy`` (trajectories to 1e-9, gradients against central
differences) through ``simulate``, ``simulate_batch``, ``monte_carlo``, ``jax.grad`` and
``heli-jax tune``. ``rollout.py`` itself never asks which of them it runs.
"""

import ast
import functools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_user_numpy as uref
from scipy.interpolate import CubicSpline

import heli_jax as hj
from heli_jax.cli import main as cli_main
from heli_jax.gains_io import gains_from_dict
from heli_jax.tuning import load_tune_config

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from examples.bare_pid import BARE_PID, GAINS  # noqa: E402
from examples.dead_zone_plant import DEAD_ZONE, DeadZoneParams  # noqa: E402
from examples.motor_lag_actuator import LAG, LagParams  # noqa: E402
from examples.pid_controller import PID, PIDGains  # noqa: E402
from examples.waypoint_reference import WAYPOINTS, Waypoints, load_waypoints  # noqa: E402

RTOL = 1e-9
T_FINAL = 0.5
N_STEPS = 500


def _assert_close(got, want, name, rtol=RTOL):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, (name, got.shape, want.shape)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.max(np.abs(want)), err_msg=name)


def _dead_zone_dict(params: DeadZoneParams, i=None) -> dict:
    """A ``DeadZoneParams`` (or run i of a batch) as the NumPy loop's flat dict."""
    pick = (lambda v: float(np.asarray(v))) if i is None else (lambda v: float(np.asarray(v)[i]))
    return {**{f: pick(v) for f, v in params.base._asdict().items()}, "width": pick(params.width)}


def _numpy_bare(plant=uref.DEAD_ZONE_PLANT, gains=GAINS, **kw):
    return uref.closed_loop(
        n_steps=kw.pop("n_steps", N_STEPS),
        gains={**gains, "q": np.array([0.09, 0.03])},
        plant=plant,
        rhs=uref.dead_zone_rhs,
        **kw,
    )


def _numpy_pid(n_steps=N_STEPS, **kw):
    """The NumPy loop of examples/pid_controller.py's PID on the AERO (Table I)."""
    gains = {f: np.asarray(v) for f, v in PIDGains()._asdict().items()}
    return uref.closed_loop(
        n_steps=n_steps, gains=gains, plant=uref.ref.TABLE_I, rhs=uref.ref.plant_rhs, **kw
    )


BARE_CFG = hj.SimConfig(t_final=T_FINAL, controller=BARE_PID, plant_model=DEAD_ZONE)


# --------------------------------------- a bare controller on a plant with nested params


def test_the_bare_controller_on_the_nested_plant_matches_numpy():
    traj = hj.simulate(GAINS, BARE_CFG)
    want = _numpy_bare()
    assert int(traj.status) == want["status"] == 0
    for name in ("x", "z1", "u", "u_act"):
        _assert_close(getattr(traj, name), want[name], name)
    assert traj.records == {}  # a controller without records records nothing


def test_a_batch_and_a_monte_carlo_study_of_the_nested_plant_match_numpy():
    """``simulate_batch`` over three plants (its statistics and its record every 20 periods,
    the record of ``heli-jax tune``'s report), and ``monte_carlo``, which draws every
    ``Plant.uncertain`` leaf by path (``base.Jp``..., ``width``) and no other."""
    widths, jp = np.array([0.0, 0.3, 0.6]), np.array([0.0215, 0.019, 0.024])
    base = jax.tree.map(lambda a: np.full(3, a, float), hj.PlantParams())._replace(Jp=jp)
    plants = DeadZoneParams(base=base, width=widths)
    hyst = jax.tree.map(lambda a: np.full((3, 2), a, float), hj.HysteresisParams())
    summary, (_, z1, _) = hj.simulate_batch(
        GAINS, BARE_CFG, plant=plants, hysteresis=hyst, x0=np.zeros((3, 4)), record_every=20
    )
    for i in range(3):
        want = _numpy_bare(_dead_zone_dict(plants, i))
        _assert_close(summary.rms_z1[i], uref.rms_z1(want), f"rms_z1[{i}]")
        _assert_close(z1[i], want["z1"][::20], f"z1[{i}] every 20 periods")

    study = hj.monte_carlo(3, 16, GAINS, BARE_CFG, progress=False)
    drawn = study.scenarios.plant
    assert isinstance(drawn, DeadZoneParams)
    assert np.ptp(np.asarray(drawn.width)) > 0 and np.ptp(np.asarray(drawn.base.Jp)) > 0
    assert np.all(np.abs(np.asarray(drawn.width) / 0.3 - 1) <= 0.2 + 1e-12)
    np.testing.assert_array_equal(np.asarray(drawn.base.g), 9.81)  # not uncertain
    for i in (0, 5):
        want = _numpy_bare(
            _dead_zone_dict(drawn, i),
            hysteresis={
                f: np.asarray(v)[i] for f, v in study.scenarios.hysteresis._asdict().items()
            },
            x0=np.asarray(study.scenarios.x0)[i],
        )
        assert int(study.summary.status[i]) == want["status"]
        _assert_close(study.summary.rms_z1[i], uref.rms_z1(want), f"study rms_z1[{i}]")


def test_gradients_through_the_bare_controller_and_the_nested_plant_match_differences():
    def cost(kp, width):
        plant = DeadZoneParams(width=width)
        return jnp.sum(hj.simulate({**GAINS, "Kp": kp}, BARE_CFG, plant=plant).z1 ** 2)

    def cost_numpy(kp, width):
        rec = _numpy_bare(dict(uref.DEAD_ZONE_PLANT, width=width), gains={**GAINS, "Kp": kp})
        return float(np.sum(rec["z1"] ** 2))

    kp0, w0 = GAINS["Kp"], 0.3
    value, (g_kp, g_w) = jax.value_and_grad(cost, argnums=(0, 1))(jnp.asarray(kp0), w0)
    assert float(value) == pytest.approx(cost_numpy(kp0, w0), rel=RTOL)
    h = 1e-6
    fd_w = (cost_numpy(kp0, w0 + h) - cost_numpy(kp0, w0 - h)) / (2 * h)
    assert float(g_w) == pytest.approx(fd_w, rel=1e-5)
    e = np.array([1e-4 * kp0[0], 0.0])
    fd_kp = (cost_numpy(kp0 + e, w0) - cost_numpy(kp0 - e, w0)) / (2 * e[0])
    assert float(g_kp[0]) == pytest.approx(fd_kp, rel=1e-5)


# the loop of BARE_CFG (0.5 s, no voltage limit): its report's batch is the one
# test_a_batch_and_a_monte_carlo_study_of_the_nested_plant_match_numpy compiles
TUNE_TOML = """\
[simulation]
t_final = 0.5
controller = "examples.bare_pid:BARE_PID"
plant_model = "examples.dead_zone_plant:DEAD_ZONE"
u_max = "none"

[initial]
Kp = [400.0, 800.0]
Ki = [1000.0, 2000.0]
Kd = [40.0, 80.0]
u0 = [6.4364, 7.8992]

[tunable]
names = ["Kp", "Kd"]

[optimiser]
steps = 1

[gradient]
grad_group = 2

[scenarios]
n_train = 2
n_validation = 2
"""


def test_heli_jax_tune_runs_the_bare_controller_on_the_nested_plant(tmp_path, monkeypatch):
    """The tuner's parametrisation comes from ``[initial]`` (there are no defaults); the
    gains file it writes is a dict of every gain, loaded back as one."""
    monkeypatch.chdir(ROOT)
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    out = tmp_path / "tuned"
    assert cli_main(["tune", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "gains.json").read_text())
    assert doc["controller"] == "examples.bare_pid:BARE_PID" and doc["type"] == "dict"
    gains = hj.load_gains(out / "gains.json")
    assert sorted(gains) == ["Kd", "Ki", "Kp", "u0"]
    np.testing.assert_array_equal(gains["Ki"], GAINS["Ki"])  # not tuned
    assert np.all(np.isfinite(gains["Kp"])) and np.all(gains["Kp"] > 0)
    assert load_tune_config(config).sim == BARE_CFG
    rec = _numpy_bare(gains={k: np.asarray(v) for k, v in gains.items()})
    traj = hj.simulate(gains, BARE_CFG)
    _assert_close(traj.x, rec["x"], "x with the tuned gains")


def test_a_gains_file_of_the_bare_controller_holds_every_gain(tmp_path):
    """Without defaults, a file's gains are the whole dict: one that lacks a gain the law
    reads is named when the loop is traced, before anything runs."""
    path = tmp_path / "g.json"
    hj.save_gains(path, GAINS, controller=BARE_PID)
    loaded = hj.load_gains(path, BARE_PID)
    assert all(np.array_equal(loaded[k], GAINS[k]) for k in GAINS)
    doc = json.loads(path.read_text())
    del doc["gains"]["Kd"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"controller 'examples.bare_pid:BARE_PID': law raised"):
        hj.simulate(hj.load_gains(path, BARE_PID), BARE_CFG)
    shapes = dict.fromkeys(GAINS, ((2,),))  # a controller that declares its gains' shapes
    declared = hj.Controller("declared", BARE_PID.init, BARE_PID.law, shapes=shapes)
    with pytest.raises(ValueError, match="gain 'Kd' of controller 'declared' is missing"):
        gains_from_dict(doc["gains"], controller=declared)


# ------------------------------------------------------------------------ a user actuator


def test_a_user_actuator_replaces_the_hysteresis_and_matches_numpy():
    cfg = hj.SimConfig(t_final=T_FINAL, controller=PID, actuator=LAG)
    lag = LagParams(gain=np.array([3.1, 3.25]), tau=np.array([0.005, 0.01]))
    traj = hj.simulate(PIDGains(), cfg, hysteresis=lag)
    want = _numpy_pid(actuator=uref.lag_actuator(lag.gain, lag.tau, cfg.dt))
    assert int(traj.status) == want["status"] == 0
    for name in ("x", "u", "u_act"):
        _assert_close(getattr(traj, name), want[name], name)


def test_the_gradient_through_a_user_actuator_matches_differences():
    cfg = hj.SimConfig(t_final=T_FINAL, controller=PID, actuator=LAG)

    def cost(tau):
        return jnp.sum(hj.simulate(PIDGains(), cfg, hysteresis=LagParams(tau=tau)).z1 ** 2)

    tau0 = LagParams().tau

    def cost_numpy(tau):
        rec = _numpy_pid(actuator=uref.lag_actuator(3.1635, tau, cfg.dt))
        return float(np.sum(rec["z1"] ** 2))

    h = 1e-7
    fd = (cost_numpy(tau0 + h) - cost_numpy(tau0 - h)) / (2 * h)
    assert float(jax.grad(cost)(tau0)) == pytest.approx(fd, rel=1e-5)


@pytest.mark.slow
def test_a_monte_carlo_study_draws_the_user_actuators_parameters_per_channel():
    """Slow; default counterparts: ``test_every_sampler_honours_plant_uncertain_and_says_how_
    to_declare_a_parameter`` (the sampler of the study draws the actuator's parameters per
    channel, and refuses a parameter it does not have) and ``test_a_batch_and_a_monte_carlo_
    study_of_the_nested_plant_match_numpy`` (a study of user parts)."""
    cfg = hj.SimConfig(t_final=0.05, controller=PID, actuator=LAG)
    study = hj.monte_carlo(0, 16, PIDGains(), cfg, hj.Uncertainty(hysteresis=0.1), progress=False)
    drawn = study.scenarios.hysteresis
    assert isinstance(drawn, LagParams) and np.shape(drawn.tau) == (16, 2)
    assert np.all(np.abs(np.asarray(drawn.tau) / LagParams().tau - 1) <= 0.1 + 1e-12)
    assert np.ptp(np.asarray(drawn.gain)[:, 0] - np.asarray(drawn.gain)[:, 1]) > 0
    with pytest.raises(ValueError, match=r"'k_l' is not an uncertain parameter of Actuator"):
        hj.monte_carlo(0, 4, PIDGains(), cfg, hj.Uncertainty(hysteresis={"k_l": 0.1}))


def test_an_actuator_that_breaks_its_contract_is_named():
    import dataclasses

    bad = dataclasses.replace(LAG, name="mine", step=lambda s, u, p, dt: (jnp.zeros(3), s))
    with pytest.raises(ValueError, match=r"actuator 'mine': step's u_act must be .*\(3,\)"):
        hj.simulate(PIDGains(), hj.SimConfig(t_final=0.01, controller=PID, actuator=bad))
    with pytest.raises(ValueError, match="hysteresis must be a LagParams"):
        hj.simulate(
            PIDGains(),
            hj.SimConfig(t_final=0.01, controller=PID, actuator=LAG),
            hysteresis=hj.HysteresisParams(),
        )
    with pytest.raises(ValueError, match=r"hysteresis.tau=-0.1 must be positive"):
        hj.simulate(
            PIDGains(),
            hj.SimConfig(t_final=0.01, controller=PID, actuator=LAG),
            hysteresis=LagParams(tau=-0.1),
        )


# ------------------------------------------------------------------------ a user reference


WAYPOINT_FILE = "t,pitch,yaw\n0,0,0\n0.2,0.03,0.01\n0.35,-0.02,0.02\n0.5,0.01,-0.01\n"


def _waypoints(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text(WAYPOINT_FILE)
    return load_waypoints(path)


def test_the_waypoint_reference_is_scipys_clamped_spline_and_its_derivatives(tmp_path):
    ref = _waypoints(tmp_path)
    spline = CubicSpline(ref.params.t, ref.params.x, bc_type="clamped")
    sample = jax.jit(ref.sample)  # the function the loop traces, compiled once for every t
    params = jax.tree.map(jnp.asarray, ref.params)
    for t in np.linspace(0.0, 0.5, 23, endpoint=False):
        got = sample(jnp.asarray(t), params)
        for d in range(3):
            np.testing.assert_allclose(got[d], spline(t, d), rtol=1e-12, atol=1e-12)
    held = sample(jnp.asarray(np.float64(0.7)), params)
    np.testing.assert_allclose(held[0], ref.params.x[-1], rtol=1e-15)
    np.testing.assert_array_equal(held[1], 0.0)

    cfg = hj.SimConfig(t_final=T_FINAL, controller=PID)
    traj = hj.simulate(PIDGains(), cfg, reference=ref)
    want = _numpy_pid(reference=_held_spline(spline))
    for name in ("x_d", "x", "u"):
        _assert_close(getattr(traj, name), want[name], name)


def _held_spline(spline):
    """The NumPy loop's reference of a spline over [0, 0.5] s, held from its last point."""
    return lambda t: tuple(
        spline(min(t, 0.5), d) if t < 0.5 else (spline(0.5) if d == 0 else np.zeros(2))
        for d in range(3)
    )


@pytest.mark.slow
def test_the_gradient_through_the_waypoints_matches_differences(tmp_path):
    """d/da of the run's sum of z1^2, a the pitch waypoint at 0.2 s (the waypoints are the
    loop's traced inputs): ``jax.grad`` against central differences of the NumPy loop on
    SciPy's spline through the moved waypoints.

    Slow; default counterparts: ``test_the_gradient_through_a_user_actuator_matches_
    differences`` (reverse mode through a user part's traced params, against the NumPy
    loop) and ``test_other_waypoints_reuse_the_compiled_loop`` (the waypoints are traced
    inputs of the loop)."""
    ref = _waypoints(tmp_path)
    cfg = hj.SimConfig(t_final=T_FINAL, controller=PID)  # the loop of the tests above
    t_w, x_w = np.asarray(ref.params.t), np.asarray(ref.params.x)

    def cost(a):
        x = jnp.asarray(x_w).at[1, 0].set(a)
        moved = ref.replace(Waypoints(t=jnp.asarray(t_w), x=x))
        return jnp.sum(hj.simulate(PIDGains(), cfg, reference=moved).z1 ** 2)

    def cost_numpy(a):
        x = x_w.copy()
        x[1, 0] = a
        rec = _numpy_pid(reference=_held_spline(CubicSpline(t_w, x, bc_type="clamped")))
        return float(np.sum(rec["z1"] ** 2))

    a0, h = float(x_w[1, 0]), 1e-6
    fd = (cost_numpy(a0 + h) - cost_numpy(a0 - h)) / (2 * h)
    assert float(jax.grad(cost)(a0)) == pytest.approx(fd, rel=1e-6)


def test_other_waypoints_reuse_the_compiled_loop(tmp_path):
    cfg = hj.SimConfig(t_final=T_FINAL, controller=PID)  # the loop of the test above
    ref = _waypoints(tmp_path)
    hj.simulate(PIDGains(), cfg, reference=ref)
    moved = ref.replace(Waypoints(t=ref.params.t, x=0.5 * ref.params.x))
    with jax.log_compiles():  # nothing compiles: the waypoints are the loop's traced inputs
        before = hj.rollout._rollout._cache_size()
        hj.simulate(PIDGains(), cfg, reference=moved)
    assert hj.rollout._rollout._cache_size() == before


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("t,pitch,yaw\n0,0,0\n", "at least two rows"),
        ("t,pitch,yaw\n0,0,0\n1,0\n", "numeric rows"),
        ("t,pitch,yaw\n0,0,0\n0,0.1,0\n", "increase strictly"),
        ("t,pitch,yaw\n0.5,0,0\n1,0.1,0\n", "start at 0"),
        ("t,pitch,yaw\n0,0,0\n1,nan,0\n", "finite"),
    ],
)
def test_a_bad_waypoint_file_is_named(tmp_path, text, says):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"waypoint file '{path}'.*{says}"):
        load_waypoints(path)
    with pytest.raises(ValueError, match="does not exist"):
        load_waypoints(tmp_path / "missing.csv")


# -------------------------------------------------- defaults, records, and the rollout itself


def test_every_sampler_honours_plant_uncertain_and_says_how_to_declare_a_parameter():
    """A float level covers the plant's and the actuator's ``uncertain`` leaves (the
    actuator's drawn per channel), a named parameter must be one of them."""
    scen = hj.sample_scenarios(0, np.arange(8), hj.Uncertainty(), plant_model=DEAD_ZONE)
    assert np.ptp(np.asarray(scen.plant.width)) > 0  # a float level covers Plant.uncertain
    np.testing.assert_array_equal(np.asarray(scen.plant.base.g), 9.81)
    lag = hj.sample_scenarios(0, np.arange(8), hj.Uncertainty(hysteresis=0.1), actuator=LAG)
    drawn = lag.hysteresis
    assert isinstance(drawn, LagParams) and np.shape(drawn.tau) == (8, 2)
    assert np.all(np.abs(np.asarray(drawn.tau) / LagParams().tau - 1) <= 0.1 + 1e-12)
    assert np.ptp(np.asarray(drawn.gain)[:, 0] - np.asarray(drawn.gain)[:, 1]) > 0
    with pytest.raises(ValueError, match=r"'k_l' is not an uncertain parameter of Actuator"):
        hj.sample_scenarios(0, np.arange(8), hj.Uncertainty(hysteresis={"k_l": 0.1}), actuator=LAG)
    with pytest.raises(ValueError, match=r"unknown parameter 'd'.*Plant\(uncertain=\.\.\.\)"):
        hj.Uncertainty(plant={"d": 0.1})
    with pytest.raises(ValueError, match=r"'Jp' is not an uncertain parameter.*'base.Jp'"):
        hj.Uncertainty(plant={"Jp": 0.1}).for_plant(DEAD_ZONE)
    with pytest.raises(ValueError, match=r"uncertain parameter 'base.c' is not a leaf"):
        hj.Plant("p", DEAD_ZONE.rhs, params=DeadZoneParams(), uncertain=("base.c",))


def test_records_are_a_mapping_of_any_names():
    import dataclasses

    def records(xi):
        return {"xi_pitch": xi[0], "xi_norm": jnp.sqrt(jnp.sum(xi**2))}

    pid = dataclasses.replace(PID, name="pid_records", records=records)
    cfg = hj.SimConfig(t_final=0.2, controller=pid)
    traj = hj.simulate(PIDGains(), cfg)
    want = _numpy_pid(n_steps=200)
    assert sorted(traj.records) == ["xi_norm", "xi_pitch"]
    _assert_close(traj.records["xi_pitch"], want["xi"][:, 0], "xi_pitch")
    _assert_close(traj.records["xi_norm"], np.linalg.norm(want["xi"], axis=1), "xi_norm")
    bad = dataclasses.replace(PID, name="bad", records=lambda xi: (xi[0],))
    with pytest.raises(ValueError, match="controller 'bad': records must return a mapping"):
        hj.simulate(PIDGains(), dataclasses.replace(cfg, controller=bad))
    clash = dataclasses.replace(PID, name="clash", records=lambda xi: {"u": xi[0]})
    with pytest.raises(ValueError, match="name 'u' must be a string other than a Trajectory"):
        hj.simulate(PIDGains(), dataclasses.replace(cfg, controller=clash))


def test_rollout_has_no_branch_on_which_part_it_runs():
    """``rollout.py`` calls the configured controller, plant, actuator and reference and
    imports none of the built-ins but the defaults' names (``SINE``, the nominal model's
    type): no ``is AERO``, no hysteresis of its own, no table of reference types."""
    source = (ROOT / "heli_jax" / "rollout.py").read_text()
    tree = ast.parse(source)
    imported = {
        (node.module, alias.name)
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    builtins = {"AERO", "BACKLASH", "SETPOINT", "SineReference", "SetpointReference", "LQR", "PD"}
    builtins |= {"SMC", "adaptive_nn", "hysteresis_step", "plant_rhs", "HysteresisParams"}
    assert not {name for _, name in imported} & builtins
    for pattern in (" is AERO", " is BACKLASH", "isinstance(reference", "_REFERENCE_SHAPES"):
        assert pattern not in source, pattern
    for module in hj.__dict__.values():  # no other module of the library asks for the AERO
        path = getattr(module, "__file__", None)
        if path and Path(path).parent == ROOT / "heli_jax" and Path(path).name != "plant.py":
            assert " is AERO" not in Path(path).read_text(), path


def test_the_command_line_takes_a_user_actuator_and_reference(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "sim"
    argv = ["simulate", "--controller", "examples.pid_controller:PID", "--t-final", "0.05"]
    argv += ["--actuator", "examples.motor_lag_actuator:LAG", "--out", str(out)]
    argv += ["--reference", "examples.waypoint_reference:WAYPOINTS"]
    assert cli_main(argv) == 0
    want = hj.simulate(
        PIDGains(), hj.SimConfig(t_final=0.05, controller=PID, actuator=LAG), reference=WAYPOINTS
    )
    with np.load(out / "trajectory.npz") as traj:
        np.testing.assert_array_equal(traj["x"], np.asarray(want.x))
        np.testing.assert_array_equal(traj["u_act"], np.asarray(want.u_act))
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["config"]["sim_config"]["actuator"] == "examples.motor_lag_actuator:LAG"
    assert meta["config"]["reference"]["reference"] == "waypoints"
    bad = [*argv[:-4], "--out", str(tmp_path / "bad"), "--reference", "examples.bare_pid:BARE_PID"]
    assert cli_main(bad) == 2  # a Controller, not a Reference: refused before writing
    assert not (tmp_path / "bad").exists()


def test_params_and_states_of_any_pytree_give_the_same_loop():
    """The dead-zone plant with its params as a registered dataclass or as a dict, and the
    bare PID with its integral in a dict state, run the NamedTuple version's trajectory."""
    import dataclasses

    @functools.partial(
        jax.tree_util.register_dataclass, data_fields=["base", "width"], meta_fields=[]
    )
    @dataclasses.dataclass
    class Boxed:
        base: hj.PlantParams
        width: float

    def dict_rhs(x, u_act, p):
        return DEAD_ZONE.rhs(x, u_act, DeadZoneParams(p["base"], p["w"]))

    plants = [
        hj.Plant(
            "boxed",
            lambda x, u, p: DEAD_ZONE.rhs(x, u, DeadZoneParams(p.base, p.width)),
            params=Boxed(hj.PlantParams(), 0.3),
        ),
        hj.Plant("dict", dict_rhs, params={"base": hj.PlantParams(), "w": 0.3}),
    ]
    want = hj.simulate(GAINS, BARE_CFG)
    for plant in plants:
        got = hj.simulate(GAINS, dataclasses.replace(BARE_CFG, plant_model=plant))
        np.testing.assert_array_equal(np.asarray(got.x), np.asarray(want.x), err_msg=plant.name)
    assert plants[1].uncertain[-1] == "w" and "base.Jp" in plants[0].uncertain

    def law(x, ref, state, gains, model, dt):
        u, xi = BARE_PID.law(x, ref, state["xi"], gains, model, dt)
        return u, {"xi": xi}

    dict_state = hj.Controller("dict_state", lambda g, dtype: {"xi": jnp.zeros(2, dtype)}, law)
    got = hj.simulate(GAINS, dataclasses.replace(BARE_CFG, controller=dict_state))
    np.testing.assert_array_equal(np.asarray(got.u), np.asarray(want.u))


def test_the_worst_case_box_covers_the_nested_and_the_actuator_leaves():
    from heli_jax.worst_case import scenario_box

    cfg = hj.SimConfig(t_final=0.05, plant_model=DEAD_ZONE, actuator=LAG)
    box = scenario_box(hj.Uncertainty(), cfg, q=np.array([0.09, 0.03]), x_d0=np.zeros(2))
    assert "plant.width" in box.names and "plant.base.Jp" in box.names
    assert "hysteresis.tau[1]" in box.names and "plant.base.g" not in box.names
    xi = np.zeros(len(box.names))
    xi[box.names.index("plant.width")] = 1.0  # the upper face: +20%
    plant, lag, x0 = box.scenario(jnp.asarray(xi))
    assert isinstance(plant, DeadZoneParams) and isinstance(lag, LagParams)
    assert float(plant.width) == pytest.approx(0.36, rel=1e-12)
    np.testing.assert_allclose(np.asarray(lag.tau), [LagParams().tau] * 2, rtol=1e-15)
