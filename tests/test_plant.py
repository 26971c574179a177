"""Plant dynamics, eqs. (1)-(7) (erratum corrected), and the RK4 integrator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj
from heli_jax.integrator import rk4, rk4_step


def _random_params(rng, spread=0.3):
    """Table I with every value scaled by a factor in [1 - spread, 1 + spread]."""
    return {k: v * (1.0 + spread * rng.uniform(-1.0, 1.0)) for k, v in ref.TABLE_I.items()}


def _random_state(rng):
    """Any pitch/yaw angle and fast rates, so that every nonlinear term matters."""
    return np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10.0, 10.0, 2)])


_rhs = jax.jit(hj.plant_rhs)
_drift = jax.jit(hj.drift)
_input_matrix = jax.jit(hj.input_matrix)


def test_table_i_defaults():
    """PlantParams() carries the paper's Table I (and g = 9.81)."""
    assert hj.PlantParams()._asdict() == ref.TABLE_I


@pytest.mark.parametrize("seed", range(50))
def test_plant_rhs_matches_numpy_reference(seed):
    """plant_rhs equals the term-by-term NumPy eqs. (1)-(2) at random states, inputs, params."""
    rng = np.random.default_rng(seed)
    params = ref.TABLE_I if seed == 0 else _random_params(rng)
    x, u = _random_state(rng), rng.uniform(-30.0, 30.0, 2)
    got = np.asarray(_rhs(jnp.asarray(x), jnp.asarray(u), hj.PlantParams(**params)))
    want = ref.plant_rhs(x, u, params)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)


def test_drift_and_input_matrix_match_reference():
    """F(x) and G(x) separately, and x_ddot = F + G u_act (eq. 4 without uncertainty)."""
    rng = np.random.default_rng(123)
    for _ in range(20):
        params = _random_params(rng)
        p = hj.PlantParams(**params)
        x, u = _random_state(rng), rng.uniform(-30.0, 30.0, 2)
        F, G = np.asarray(_drift(jnp.asarray(x), p)), np.asarray(_input_matrix(jnp.asarray(x), p))
        np.testing.assert_allclose(F, ref.drift(x, params), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(G, ref.input_matrix(x, params), rtol=1e-12, atol=0)
        np.testing.assert_allclose(
            F + G @ u, ref.plant_rhs(x, u, params)[2:], rtol=1e-12, atol=1e-13
        )


def test_centrifugal_term_uses_yaw_rate_not_yaw_angle():
    """Erratum 1: the pitch centrifugal torque depends on phi_dot^2 (and l_n^2), not phi^2.

    Changing the yaw angle alone must not change the pitch acceleration, and the
    centrifugal part equals -M_a l_n^2 phi_dot^2 sin cos / (J_p + M_a l_n^2).
    """
    p = ref.TABLE_I
    base = np.array([0.4, 0.0, 0.0, 0.0])
    moved_yaw = np.array([0.4, 1.3, 0.0, 0.0])
    spinning = np.array([0.4, 0.0, 0.0, 3.0])
    u0 = jnp.zeros(2)
    params = hj.PlantParams(**p)
    a_base = np.asarray(_rhs(jnp.asarray(base), u0, params))
    a_moved = np.asarray(_rhs(jnp.asarray(moved_yaw), u0, params))
    a_spin = np.asarray(_rhs(jnp.asarray(spinning), u0, params))
    assert a_moved[2] == pytest.approx(a_base[2], rel=1e-14)
    ml2 = p["Ma"] * p["ln"] ** 2
    expected = -ml2 * 9.0 * np.sin(0.4) * np.cos(0.4) / (p["Jp"] + ml2)
    assert a_spin[2] - a_base[2] == pytest.approx(expected, rel=1e-9)


def _library_trajectory(x0, u_act, params, dt, n_steps, n_substeps=1):
    """x_0..x_n by the library's RK4 under a constant actuator output, in a lax.scan."""
    p = hj.PlantParams(**params)
    step = rk4(lambda x: hj.plant_rhs(x, jnp.asarray(u_act), p), dt, n_substeps)

    def body(x, _):
        x_next = step(x)
        return x_next, x_next

    _, xs = jax.lax.scan(body, jnp.asarray(x0, jnp.float64), None, length=n_steps)
    return np.concatenate([np.asarray(x0, float)[None], np.asarray(xs)])


def test_open_loop_rk4_matches_dop853():
    """Open loop at u_act = [12, 8] V for 3 s: RK4 (dt = 1 ms) vs DOP853 (tol 1e-12).

    RK4's global error is O(dt^4) ~ 1e-12 x (derivative scale), so 1e-9 is tight.
    """
    x0, u = np.array([0.1, -0.2, 0.5, 0.3]), np.array([12.0, 8.0])
    dt, n = 1e-3, 3000
    got = _library_trajectory(x0, u, ref.TABLE_I, dt, n)
    want = ref.open_loop_solve_ivp(x0, u, ref.TABLE_I, np.arange(n + 1) * dt)
    assert np.max(np.abs(want[:, 2])) > 1.0  # the pitch really moves (falls and spins up)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_rk4_is_fourth_order():
    """The error at t = 2 s vs a DOP853 reference falls as dt^4 (slope of log-log fit)."""
    x0, u = np.array([0.1, -0.2, 0.5, 0.3]), np.array([12.0, 8.0])
    t_end = 2.0
    exact = ref.open_loop_solve_ivp(x0, u, ref.TABLE_I, np.array([0.0, t_end]), 1e-13, 1e-13)[-1]
    ns = np.array([20, 40, 80, 160])
    errors = [
        np.max(np.abs(_library_trajectory(x0, u, ref.TABLE_I, t_end / n, n)[-1] - exact))
        for n in ns
    ]
    slope = np.polyfit(np.log(t_end / ns), np.log(errors), 1)[0]
    assert abs(slope - 4.0) < 0.2, (slope, errors)


def test_rk4_substeps_equal_numpy_rk4():
    """rk4(f, dt, n) takes n classical RK4 steps of dt/n (checked against NumPy RK4)."""
    x0, u = np.array([0.3, 0.1, -1.0, 2.0]), np.array([20.0, -5.0])
    p = ref.TABLE_I
    for n_sub in (1, 3):
        got = _library_trajectory(x0, u, p, 0.05, 1, n_substeps=n_sub)[-1]
        want = x0.copy()
        for _ in range(n_sub):
            want = ref.rk4_step(lambda s: ref.plant_rhs(s, u, p), want, 0.05 / n_sub)
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)


def test_rk4_step_is_exact_for_cubic_polynomials():
    """Classical RK4 integrates x_dot = 3 t^2 (as an autonomous system) exactly."""

    def f(y):
        return jnp.array([1.0, 3.0 * y[0] ** 2])

    y = rk4_step(f, jnp.array([0.5, 0.0]), 0.7)
    assert float(y[1]) == pytest.approx(1.2**3 - 0.5**3, rel=1e-14)
