"""The extension points: ``Controller`` and ``Plant`` objects, their registry and files."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.controllers import resolve_controller, spec_of
from heli_jax.tuning import Parametrisation, TuneConfig, tune


class OffsetGains(NamedTuple):
    u0: jnp.ndarray = np.array([2.0, 1.0])
    q: jnp.ndarray = np.array([0.5, 0.5])


def _constant_controller(name: str, scale: float) -> hj.Controller:
    """Open loop: ``u = scale * u0``, no state."""

    def law(x_meas, ref, state, gains, model, dt):
        return scale * gains.u0, state

    return hj.Controller(name, lambda gains, dtype: (), law, default_gains=OffsetGains)


def test_every_builtin_is_a_controller_object():
    assert set(hj.CONTROLLERS) == {
        "proposed",
        "no_hysteresis_comp",
        "adaptive",
        "no_compensation",
        "lqr",
        "pd",
        "smc",
    }
    for name, controller in hj.CONTROLLERS.items():
        assert isinstance(controller, hj.Controller)
        assert hj.SimConfig(controller=name).controller is controller
        assert spec_of(controller) == name


def test_a_new_controller_object_never_reuses_a_compiled_loop():
    """Two controllers with the same name (and the same code path) but other laws: each run
    gives its own law's command, so neither reuses the other's compiled loop."""
    cfg_a = hj.SimConfig(t_final=0.01, controller=_constant_controller("same", 1.0))
    cfg_b = hj.SimConfig(t_final=0.01, controller=_constant_controller("same", 2.0))
    assert cfg_a != cfg_b and hash(cfg_a.controller) != hash(cfg_b.controller)
    u_a = np.asarray(hj.simulate(OffsetGains(), cfg_a).u)
    u_b = np.asarray(hj.simulate(OffsetGains(), cfg_b).u)
    np.testing.assert_array_equal(u_a[0], [2.0, 1.0])
    np.testing.assert_array_equal(u_b[0], [4.0, 2.0])


def test_a_new_plant_object_never_reuses_a_compiled_loop():
    def still(x, u_act, params):
        return jnp.zeros_like(x)

    def drifting(x, u_act, params):
        return jnp.zeros_like(x).at[0].set(params.Ma)

    ctrl = _constant_controller("open", 0.0)
    x_end = []
    for rhs in (still, drifting):
        cfg = hj.SimConfig(
            t_final=0.01, controller=ctrl, plant_model=hj.Plant("p", rhs, hj.PlantParams())
        )
        x_end.append(np.asarray(hj.simulate(OffsetGains(), cfg).x[-1]))
    np.testing.assert_array_equal(x_end[0], np.zeros(4))
    np.testing.assert_allclose(x_end[1][0], 0.01 * hj.PlantParams().Ma, rtol=1e-12)


def test_user_plant_with_extra_states_and_its_own_params():
    """A 5-state plant whose 5th state integrates the pitch actuator (closed form: with a
    constant actuator output the 5th state grows linearly)."""

    class P(NamedTuple):
        rate: float = 3.0

    def rhs(x, u_act, params):
        return jnp.concatenate([jnp.zeros(4, x.dtype), params.rate * u_act[:1]])

    plant = hj.Plant("integrator", rhs, params=P(), n_states=5)
    cfg = hj.SimConfig(t_final=0.1, controller=_constant_controller("open", 1.0), plant_model=plant)
    hysteresis = hj.HysteresisParams(k_l=1.0, p_d=3.0, k_v=0.0)
    traj = hj.simulate(OffsetGains(), cfg, hysteresis=hysteresis)
    assert traj.x.shape == (cfg.n_steps + 1, 5)
    u_act = np.asarray(traj.u_act)[:-1, 0]
    want = np.concatenate([[0.0], np.cumsum(cfg.dt * 3.0 * u_act)])
    np.testing.assert_allclose(np.asarray(traj.x)[:, 4], want, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="plant must be a P"):
        hj.simulate(OffsetGains(), cfg, plant=hj.PlantParams())
    with pytest.raises(ValueError, match="x0 has shape"):
        hj.simulate(OffsetGains(), cfg, x0=np.zeros(3))


def test_disturbed_hardware_needs_a_plant_that_takes_torque():
    plant = hj.Plant("no torque", lambda x, u, p: jnp.zeros_like(x), hj.PlantParams())
    with pytest.raises(ValueError, match="^hardware.disturbance="):
        hj.preset("hardware", plant_model=plant)


def test_no_compensation_freezes_omega_hat_and_varpi_hat():
    gains = hj.Gains(omega_hat0=0.8)
    # the loop of test_closed_loop.py::test_rollout_matches_numpy_closed_loop[no_compensation-None]
    cfg = hj.SimConfig(t_final=0.4, controller="no_compensation")
    traj = hj.simulate(gains, cfg)
    np.testing.assert_array_equal(np.asarray(traj.omega_hat), 0.8)
    np.testing.assert_array_equal(np.asarray(traj.varpi_hat), 0.0)
    assert float(np.asarray(traj.W_hat_norm)[-1]) > 0.0  # the NN still adapts


def test_adaptive_nn_factory_is_cached_and_validated():
    assert hj.adaptive_nn("proposed") is hj.CONTROLLERS["proposed"]
    assert hj.adaptive_nn("proposed", n_nodes=32) is hj.adaptive_nn("proposed", n_nodes=32)
    with pytest.raises(ValueError, match="^variant="):
        hj.adaptive_nn("fancy")
    with pytest.raises(ValueError, match="^n_nodes="):
        hj.adaptive_nn("proposed", n_nodes=0)
    traj = hj.simulate(cfg=hj.SimConfig(t_final=0.01, controller=hj.adaptive_nn(n_nodes=8)))
    assert int(traj.status) == 0


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("pid", "is unknown"),
        ("no_such_module_xyz:PID", "cannot import"),
        ("heli_jax.plant:AERO", "a Plant, not a Controller"),
        ("heli_jax.plant:NOPE", "missing"),
        (3, "must be a heli_jax.Controller"),
    ],
)
def test_bad_controller_specs_are_named(spec, message):
    with pytest.raises(ValueError, match=f"^controller={spec!r}.*{message}"):
        hj.SimConfig(controller=spec)


def test_controller_by_module_attribute():
    assert resolve_controller("heli_jax.baselines:LQR") is hj.LQR


def _perturbed(gains):
    """Every field moved off its default (so a round trip that drops a field fails)."""
    return type(gains)(*(np.asarray(v, float) * 1.25 + 0.01 for v in gains))


@pytest.mark.parametrize("name", list(hj.CONTROLLERS))
def test_gains_files_round_trip_every_builtin(name, tmp_path):
    gains = _perturbed(hj.default_gains(name))
    if name in ("proposed", "no_hysteresis_comp", "adaptive", "no_compensation"):
        gains = gains._replace(k=np.array([40.0, 45.0]), q=np.array([0.1, 0.05]))
    path = tmp_path / "g.json"
    hj.save_gains(path, gains, {"why": "test"}, controller=name)
    back = hj.load_gains(path)
    assert type(back) is type(gains)
    for want, got in zip(gains, back, strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert hj.load_gains(path, controller=name) is not None
    other = "pd" if name != "pd" else "smc"
    with pytest.raises(ValueError, match="holds gains of controller"):
        hj.load_gains(path, controller=other)


def test_gains_file_of_a_user_controller(tmp_path):
    path = tmp_path / "g.json"
    hj.save_gains(path, hj.PDGains(), controller="heli_jax.baselines:PD")
    assert isinstance(hj.load_gains(path), hj.PDGains)
    assert '"controller": "heli_jax.baselines:PD"' in path.read_text()
    with pytest.raises(ValueError, match="gains must be a PDGains"):
        hj.save_gains(path, hj.Gains(), controller="pd")


def test_legacy_gains_file_is_the_paper_controller():
    gains = hj.load_gains("tuning/results/robust_gains.json")
    assert isinstance(gains, hj.Gains)


def test_tune_a_baseline_with_the_same_tuner(tmp_path):
    """The PD's gains tuned by the gradient tuner: the saved gains are PDGains, only the
    tuned fields moved, and the history's first row holds the initial values."""
    sim = hj.SimConfig(t_final=0.2, controller="pd", u_max=24.0)
    config = TuneConfig(
        sim=sim,
        parametrisation=Parametrisation(names=("Kp", "Kd"), controller="pd"),
        steps=2,
        n_train=2,
        n_validation=2,
        validate_every=1,
        grad_group=2,
        learning_rate=0.1,
    )
    result = tune(config, tmp_path / "tune", progress=False)
    saved = hj.load_gains(tmp_path / "tune" / "gains.json")
    assert isinstance(saved, hj.PDGains) and isinstance(result.final_gains, hj.PDGains)
    np.testing.assert_array_equal(result.final_gains.q, hj.PDGains().q)
    assert not np.allclose(result.final_gains.Kp, hj.PDGains().Kp)
    assert result.history[0]["Kp_pitch"] == pytest.approx(64.0)
    with pytest.raises(ValueError, match="fixed"):
        Parametrisation(names=("q",), controller="pd")
    with pytest.raises(ValueError, match="unknown for controller 'pd'"):
        Parametrisation(names=("k",), controller="pd")
    with pytest.raises(ValueError, match="parametrisation is for controller"):
        dataclasses.replace(config, parametrisation=Parametrisation())


def test_lqr_gain_matrix_is_one_parameter_per_entry():
    param = Parametrisation(names=("K",), controller="lqr")
    theta = param.init(hj.lqr_gains())
    assert theta["K"].shape == (2, 6) and len(param.labels()) == 12
    np.testing.assert_array_equal(param.unflatten(param.flatten(theta))["K"], theta["K"])
    gains = param.gains(theta, hj.lqr_gains())
    np.testing.assert_array_equal(np.asarray(gains.K), hj.lqr_gains().K)  # K is free: identity


@pytest.mark.slow
def test_gradient_through_a_user_controller():
    """d/d(scale) of the final pitch rate of an open-loop plant: closed form by FD.

    Slow; default counterpart: ``test_user_extensions.py::test_grad_wrt_Kp_matches_finite_
    difference_of_reference`` (the gradient through a user controller's law, against central
    differences of an independent NumPy loop)."""

    def run(u0):
        traj = hj.simulate(
            OffsetGains(u0=u0),
            hj.SimConfig(t_final=0.05, controller=_constant_controller("open", 1.0)),
        )
        return traj.x[-1, 2]

    u0 = jnp.array([2.0, 1.0])
    grad = jax.grad(run)(u0)
    eps = 1e-6
    fd = [(run(u0.at[i].add(eps)) - run(u0.at[i].add(-eps))) / (2 * eps) for i in range(2)]
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fd), rtol=1e-5)


def test_extend_params_adds_fields_after_table_i():
    Lag = hj.extend_params("Lag", tau=0.01)
    p = Lag(Jp=0.03)
    assert Lag._fields == (*hj.PlantParams._fields, "tau")
    assert p.tau == 0.01 and p.Jp == 0.03 and p.Ma == hj.PlantParams().Ma
    assert hj.aero_params(p) == hj.PlantParams(Jp=0.03)
    with pytest.raises(ValueError, match="'Jp' is already a field"):
        hj.extend_params("Bad", Jp=1.0)
