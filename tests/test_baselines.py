"""Baseline controllers: the LQR design against python-control, the laws against NumPy
re-implementations of their formulas, and each baseline in the rollout."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj
from heli_jax.baselines import (
    LQR_Q,
    LQR_R,
    augment_integral,
    linearise,
    pd_law,
    smc_law,
)

P = ref.TABLE_I
C = float(hj.HysteresisParams().p_d)
SINE = ref.sine_reference()


def _fd_jacobians(x0, u_act0, h=1e-6):
    """Central finite differences of the NumPy plant (independent of JAX)."""
    A, B = np.zeros((4, 4)), np.zeros((4, 2))
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        A[:, j] = (ref.plant_rhs(x0 + e, u_act0, P) - ref.plant_rhs(x0 - e, u_act0, P)) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        B[:, j] = (ref.plant_rhs(x0, u_act0 + e, P) - ref.plant_rhs(x0, u_act0 - e, P)) / (2 * h)
    return A, B


def test_linearisation_matches_finite_differences_and_holds_hover():
    A, B, u0 = linearise()
    x0 = np.zeros(4)
    np.testing.assert_allclose(ref.plant_rhs(x0, C * u0, P), 0.0, atol=1e-12)  # at rest
    A_fd, B_fd = _fd_jacobians(x0, C * u0)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(B, C * B_fd, rtol=1e-6, atol=1e-9)


def test_lqr_gain_equals_python_control():
    """K = R^-1 B^T P of the augmented linearisation equals control.lqr's."""
    A, B, _ = linearise()
    A_a, B_a = augment_integral(A, B)
    K_ref, _, eig = control.lqr(A_a, B_a, LQR_Q, LQR_R)
    gains = hj.lqr_gains()
    np.testing.assert_allclose(gains.K, np.asarray(K_ref), rtol=1e-8, atol=1e-10)
    assert np.all(np.real(np.linalg.eigvals(A_a - B_a @ gains.K)) < 0)
    Q2, R2 = np.diag([10.0, 20.0, 1.0, 2.0, 5.0, 7.0]), np.diag([0.3, 0.1])
    K2_ref, _, _ = control.lqr(A_a, B_a, Q2, R2)
    np.testing.assert_allclose(hj.lqr_gains(Q2, R2).K, np.asarray(K2_ref), rtol=1e-8, atol=1e-10)


def _random_states(n, seed=3):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.4, -0.5, -1.0, -1.0], [0.4, 0.5, 1.0, 1.0], (n, 4))


def test_pd_law_matches_formula():
    """u = G^-1 (-Kp z1 - Kd e2 + [M g l cos(theta) / (Jp + M l^2), 0]) / c."""
    g = hj.PDGains(Kp=np.array([30.0, 70.0]), Kd=np.array([9.0, 14.0]))
    for i, x in enumerate(_random_states(5)):
        t = 0.37 * i
        x_d, xd_dot, xd_ddot = SINE(t)
        z1, e2 = x[:2] - x_d, x[2:] - xd_dot
        j_p = P["Jp"] + P["Ma"] * P["ln"] ** 2
        accel = (
            -g.Kp * z1 - g.Kd * e2 + np.array([P["Ma"] * P["g"] * P["ln"] * np.cos(x[0]) / j_p, 0])
        )
        want = np.linalg.solve(ref.input_matrix(x, P), accel) / C
        u, e2_got, _ = pd_law(jnp.asarray(x), hj.SineReference()(t), (), g, hj.PlantParams(), 1e-3)
        np.testing.assert_allclose(u, want, rtol=1e-12)
        np.testing.assert_allclose(e2_got, e2, rtol=1e-12, atol=1e-15)


def test_smc_law_matches_formula():
    """u = G^-1 (-F + x_d_ddot - lam e2 - k_s s - eta tanh(s / boundary)) / c."""
    g = hj.SMCGains()
    for i, x in enumerate(_random_states(5, seed=4)):
        t = 0.41 * i
        x_d, xd_dot, xd_ddot = SINE(t)
        z1, e2 = x[:2] - x_d, x[2:] - xd_dot
        s = e2 + g.lam * z1
        accel = (
            -ref.drift(x, P) + xd_ddot - g.lam * e2 - g.k_s * s - g.eta * np.tanh(s / g.boundary)
        )
        want = np.linalg.solve(ref.input_matrix(x, P), accel) / C
        u, _, _ = smc_law(jnp.asarray(x), hj.SineReference()(t), (), g, hj.PlantParams(), 1e-3)
        np.testing.assert_allclose(u, want, rtol=1e-12)


def test_lqr_in_rollout_matches_its_law_and_integrates_z1():
    """Recorded commands are u0 - K [z1, e2, xi] with xi the running sum of dt z1."""
    gains = hj.default_gains("lqr")
    cfg = hj.SimConfig(t_final=0.5, controller="lqr")
    traj = hj.simulate(gains, cfg)
    z1 = np.asarray(traj.z1)
    xi = np.concatenate([np.zeros((1, 2)), np.cumsum(cfg.dt * z1, axis=0)[:-1]])
    e = np.concatenate([z1, np.asarray(traj.z2), xi], axis=1)
    np.testing.assert_allclose(traj.u, gains.u0 - e @ np.asarray(gains.K).T, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["lqr", "pd", "smc"])
def test_default_baselines_track_the_sine_within_24_volts(name):
    gains = hj.default_gains(name)
    assert isinstance(gains, hj.CONTROLLERS[name].gains_type)
    traj = hj.simulate(gains, hj.SimConfig(controller=name, u_max=24.0))
    assert int(traj.status) == 0
    steady = np.asarray(traj.t) >= 10.0
    assert np.all(np.abs(np.asarray(traj.z1)[steady]) < 0.25 * np.asarray(gains.q))
    assert np.max(np.abs(np.asarray(traj.u))) <= 24.0


def test_default_gains_of_the_paper_controllers():
    for name in ("proposed", "no_hysteresis_comp", "adaptive", "no_compensation"):
        assert hj.default_gains(name) == hj.Gains()
    with pytest.raises(ValueError, match="controller='pid'"):
        hj.default_gains("pid")


@pytest.mark.parametrize(
    ("gains", "controller"),
    [(hj.Gains(), "lqr"), (hj.PDGains(), "smc"), (hj.SMCGains(), "proposed")],
)
def test_gains_of_another_controller_are_rejected(gains, controller):
    cfg = hj.SimConfig(t_final=0.01, controller=controller)
    with pytest.raises(ValueError, match=f"gains must be a .* for controller '{controller}'"):
        hj.simulate(gains, cfg)
    with pytest.raises(ValueError, match="gains must be a"):
        hj.monte_carlo(0, 2, gains, cfg, progress=False)


@pytest.mark.parametrize(
    ("gains", "field"),
    [
        (hj.PDGains(Kp=-1.0), "gains.Kp"),
        (hj.PDGains(actuator_gain=0.0), "gains.actuator_gain"),
        (hj.SMCGains(boundary=0.0), "gains.boundary"),
        (hj.SMCGains(lam=(1.0, 2.0, 3.0)), "gains.lam"),
        (hj.lqr_gains()._replace(K=np.ones((2, 4))), "gains.K"),
        (hj.lqr_gains()._replace(q=np.array([0.1, -0.1])), "gains.q"),
    ],
)
def test_bad_baseline_gains_name_the_field(gains, field):
    controller = {hj.PDGains: "pd", hj.SMCGains: "smc", hj.LQRGains: "lqr"}[type(gains)]
    with pytest.raises(ValueError, match=field):
        hj.simulate(gains, hj.SimConfig(t_final=0.01, controller=controller))


def test_baseline_gradient_matches_finite_differences():
    cfg = hj.SimConfig(t_final=0.5, controller="pd", u_max=24.0)

    def loss(kp):
        traj = hj.simulate(hj.PDGains(Kp=kp), cfg)
        return jnp.mean(traj.z1**2)

    kp = jnp.array([64.0, 64.0])
    grad = jax.grad(loss)(kp)
    h = 1e-3
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (loss(kp + e) - loss(kp - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5)


@pytest.mark.slow
def test_baselines_in_monte_carlo():
    """A Monte Carlo study of the SMC: every run ok, and each run's RMS error and peak
    command equal NumPy statistics of hj.simulate on that run's scenario (1e-9 relative:
    the 24 V limit is active, where batched and single programs round differently).

    Slow; default counterpart: ``test_user_extensions.py::test_monte_carlo_runs_and_
    scenario_0_matches_reference`` (a study of a controller other than the paper's, with
    gains of its own type: each run's statistics against a reference loop)."""
    cfg = hj.SimConfig(t_final=1.0, controller="smc", u_max=24.0)
    gains = hj.default_gains("smc")
    r = hj.monte_carlo(0, 8, gains, cfg, progress=False, n_record=0)
    assert r.summary.rms_z1.shape == (8, 2) and np.all(r.summary.status == 0)
    s = r.scenarios
    for i in (0, 5):
        traj = hj.simulate(
            gains,
            cfg,
            plant=type(s.plant)(*(np.asarray(v)[i] for v in s.plant)),
            hysteresis=type(s.hysteresis)(*(np.asarray(v)[i] for v in s.hysteresis)),
            x0=s.x0[i],
        )
        z1, u = np.asarray(traj.z1), np.asarray(traj.u)
        np.testing.assert_allclose(r.summary.rms_z1[i], np.sqrt(np.mean(z1**2, 0)), rtol=1e-9)
        np.testing.assert_allclose(r.summary.max_abs_u[i], np.abs(u).max(0), rtol=1e-9)
        assert np.all(np.abs(z1) < np.asarray(gains.q))
