"""Backlash-like hysteresis, eq. (8): the exact per-period map against numerical integration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj

A, W = 5.5, 2.3  # Fig. 2's input u(t) = 5.5 sin(2.3 t)
HALF = np.pi / W  # half period: u is monotone between consecutive reversals
PARAMS = {"fig2": ref.HYST_FIG2, "section_iv": ref.HYST_SECTION_IV}


def _u(t):
    return A * np.sin(W * t)


def _du(t):
    return A * W * np.cos(W * t)


def _ode(t_eval, hp, n_half=4, u=_u, du=_du, reversals=None):
    """Phi(t_eval) from solve_ivp on eq. (8), restarted at every reversal of u."""
    t_end = n_half * HALF
    if reversals is None:
        reversals = (np.arange(n_half) + 0.5) * HALF
    breaks = np.concatenate([[0.0], reversals[reversals < t_end], [t_end]])
    return ref.integrate_hysteresis_ode(u, du, t_eval, breaks, **hp)


def _aligned_times(per_half, n_half=4):
    """Samples that hit every extremum of u (per_half even), so u is monotone in between."""
    return np.arange(n_half * per_half + 1) * (HALF / per_half)


def _response(u, hp, u_act0=0.0):
    return np.asarray(hj.hysteresis_response(jnp.asarray(u), hj.HysteresisParams(**hp), u_act0))


def test_defaults_are_section_iv():
    """HysteresisParams() is Section IV's k_l = 1, p_d = 3.1635, k_v = 2."""
    assert hj.HysteresisParams()._asdict() == ref.HYST_SECTION_IV


@pytest.mark.parametrize("name", PARAMS)
def test_reference_closed_form_matches_ode(name):
    """Self-check of the references: eqs. (9)-(10) and the u-RK4 agree with solve_ivp on (8)."""
    hp = PARAMS[name]
    t = _aligned_times(16)
    ode = _ode(t, hp)
    np.testing.assert_allclose(ref.hysteresis_path_exact(_u(t), **hp), ode, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.hysteresis_path_rk4(_u(t), **hp), ode, rtol=0, atol=1e-9)


@pytest.mark.parametrize("per_half", [4, 16, 256])
@pytest.mark.parametrize("name", PARAMS)
def test_response_matches_ode(name, per_half):
    """hysteresis_response on samples of 5.5 sin(2.3 t) equals the ODE solution at the samples.

    The samples include every reversal, so u is monotone between samples and the
    per-sample exact map must be exact however coarse the sampling is (4 samples
    per half period included). Two full periods, Fig. 2's and Section IV's k_v.
    """
    hp = PARAMS[name]
    t = _aligned_times(per_half)
    np.testing.assert_allclose(_response(_u(t), hp), _ode(t, hp), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", PARAMS)
def test_rate_independence_across_sampling_periods(name):
    """The same path sampled coarsely (4 per half period) and finely (256) agrees where both
    have samples."""
    hp = PARAMS[name]
    coarse = _response(_u(_aligned_times(4)), hp)
    fine = _response(_u(_aligned_times(256)), hp)
    np.testing.assert_allclose(coarse, fine[::64], rtol=0, atol=1e-11)


def test_rate_independence_of_time_warped_input():
    """Eq. (8) sees the path, not the speed: a time-warped u gives the same Phi along the path.

    u2(t) = 5.5 sin(2.3 tau(t)) with tau(t) = t + 0.4 sin(t) (tau' > 0) visits the
    same values as u at another speed; the ODE solved in t for u2 must equal the
    library's response on the samples u2(t_k) (taken at the reversals too).
    """
    hp = ref.HYST_SECTION_IV

    def tau(t):
        return t + 0.4 * np.sin(t)

    def u2(t):
        return _u(tau(t))

    def du2(t):
        return _du(tau(t)) * (1.0 + 0.4 * np.cos(t))

    # Reversals of u2: tau(t) = (j + 1/2) HALF, solved by bisection.
    targets = (np.arange(4) + 0.5) * HALF
    lo, hi = np.zeros(4), np.full(4, 4 * HALF)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        below = tau(mid) < targets
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    reversals = 0.5 * (lo + hi)
    t = np.sort(np.concatenate([np.linspace(0.0, 4 * HALF, 301), reversals]))
    ode = ref.integrate_hysteresis_ode(
        u2, du2, t, np.concatenate([[0.0], reversals, [t[-1]]]), **hp
    )
    np.testing.assert_allclose(_response(u2(t), hp), ode, rtol=0, atol=1e-8)


@pytest.mark.parametrize("dt", [1e-2, 1e-3])
@pytest.mark.parametrize("name", PARAMS)
def test_unaligned_sampling_error_is_bounded_by_missed_peaks(name, dt):
    """Samples that miss the extrema only lose the excursion beyond the last sample.

    Near a peak the sampled path cuts off at most delta = A (1 - cos(W dt)) <=
    A (W dt)^2 / 2; along it |dPhi/du| <= p_d + |k_v|, and the map contracts
    afterwards, so the error is at most 2 (p_d + |k_v|) delta.
    """
    hp = PARAMS[name]
    t = np.arange(0.0, 4 * HALF, dt)
    err = np.max(np.abs(_response(_u(t), hp) - _ode(t, hp)))
    bound = 2.0 * (hp["p_d"] + abs(hp["k_v"])) * A * (W * dt) ** 2 / 2.0
    assert err < bound


@pytest.mark.parametrize("name", PARAMS)
def test_loop_is_counter_clockwise(name):
    """Fig. 2's loop direction, from the ODE: rising branch below, falling branch above.

    For rising u, eq. (8) pulls h = Phi - p_d u towards (k_v - p_d)/k_l < 0; for
    falling u towards (p_d - k_v)/k_l > 0. So at u = 0, Phi is negative on the way
    up and positive on the way down (closed-form limits up to e^{-k_l A}), and the
    signed (shoelace) area of one steady cycle in the (u, Phi) plane is positive.
    """
    hp = PARAMS[name]
    t = _aligned_times(64, n_half=6)
    u = _u(t)
    phi = _response(u, hp)
    c = (hp["p_d"] - hp["k_v"]) / hp["k_l"]
    tail = 2.0 * c * np.exp(-hp["k_l"] * A)
    rising_zero, falling_zero = 2 * 64, 3 * 64  # u = 0 at t = 2 HALF (rising), 3 HALF (falling)
    assert abs(u[rising_zero]) < 1e-12 and abs(u[falling_zero]) < 1e-12
    assert phi[rising_zero] == pytest.approx(-c, abs=tail)
    assert phi[falling_zero] == pytest.approx(c, abs=tail)
    cycle = slice(2 * 64, 4 * 64 + 1)  # one full period after the first transient
    uc, pc = u[cycle], phi[cycle]
    area = 0.5 * np.sum(uc[:-1] * pc[1:] - uc[1:] * pc[:-1])
    assert area > 0.0


@pytest.mark.parametrize("name", PARAMS)
def test_output_stays_in_envelope(name):
    """|Phi - p_d u| <= (p_d - k_v)/k_l for any path that starts inside the envelope."""
    hp = PARAMS[name]
    rng = np.random.default_rng(7)
    u = np.cumsum(rng.normal(0.0, 1.5, 3000))  # a random walk with large, irregular moves
    phi = _response(u, hp, u_act0=hp["p_d"] * u[0])
    c = (hp["p_d"] - hp["k_v"]) / hp["k_l"]
    assert np.max(np.abs(phi - hp["p_d"] * u)) <= c * (1.0 + 1e-12)
    np.testing.assert_allclose(
        phi, ref.hysteresis_path_exact(u, **hp, phi0=hp["p_d"] * u[0]), rtol=1e-12, atol=1e-10
    )


def test_start_outside_envelope_is_pulled_in():
    """From outside the envelope the excess max(|Phi - p_d u| - c, 0) shrinks at least like
    exp(-k_l * total variation of u) (each monotone move of (8) contracts h towards +-c)."""
    hp = ref.HYST_FIG2
    c = (hp["p_d"] - hp["k_v"]) / hp["k_l"]
    t = _aligned_times(32)
    u = _u(t)
    phi = _response(u, hp, u_act0=40.0)
    excess = np.maximum(np.abs(phi - hp["p_d"] * u) - c, 0.0)
    variation = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(u)))])
    assert excess[0] > 30.0
    assert np.all(excess <= excess[0] * np.exp(-hp["k_l"] * variation) * (1 + 1e-12) + 1e-12)
    assert excess[-1] == 0.0


def test_random_path_matches_u_rk4():
    """A random piecewise-monotone path vs the independent fine RK4 in u (Section IV params)."""
    hp = ref.HYST_SECTION_IV
    rng = np.random.default_rng(11)
    u = np.concatenate([[0.0], np.cumsum(rng.uniform(-2.0, 2.0, 200))])
    np.testing.assert_allclose(
        _response(u, hp, 0.7), ref.hysteresis_path_rk4(u, **hp, phi0=0.7), rtol=0, atol=1e-8
    )


def test_step_is_continuous_and_has_the_ode_slope():
    """As u+ -> u-, Phi+ -> Phi-; the one-sided slopes are eq. (8)'s k_l s (p_d u - Phi) + k_v."""
    hp = ref.HYST_SECTION_IV
    params = hj.HysteresisParams(**hp)
    phi0, u0 = 1.3, 0.8
    assert float(hj.hysteresis_step(phi0, u0, u0, params)) == phi0
    for s in (1.0, -1.0):
        slope = hp["k_l"] * s * (hp["p_d"] * u0 - phi0) + hp["k_v"]
        for eps in (1e-3, 1e-5, 1e-7):
            du = s * eps
            phi = float(hj.hysteresis_step(phi0, u0, u0 + du, params))
            quotient = (phi - phi0) / du
            # second-order term: |d^2Phi/du^2| = k_l |p_d - dPhi/du| (plus rounding / eps)
            tol = hp["k_l"] * (hp["p_d"] + abs(slope)) * eps + 1e-15 / eps
            assert quotient == pytest.approx(slope, abs=tol)


def test_step_has_finite_gradient_at_zero_move():
    """jax.grad of the map at u+ = u- (a held command) is finite for every argument."""
    grads = jax.grad(
        lambda a, b, c: hj.hysteresis_step(a, b, c, hj.HysteresisParams()), argnums=(0, 1, 2)
    )(1.0, 0.5, 0.5)
    assert all(np.isfinite(float(g)) for g in grads)


def test_per_channel_parameters_broadcast():
    """(2,) [pitch, yaw] parameters on a (T, 2) command act channel by channel."""
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(0.0, 1.0, (400, 2)), axis=0)
    per_axis = {"k_l": (1.0, 0.6), "p_d": (3.1635, 2.5), "k_v": (2.0, -0.5)}
    u_act0 = np.array([0.2, -0.4])
    got = np.asarray(
        hj.hysteresis_response(
            jnp.asarray(u),
            hj.HysteresisParams(*(jnp.asarray(v) for v in per_axis.values())),
            u_act0,
        )
    )
    assert got.shape == u.shape
    for i in range(2):
        hp = {k: v[i] for k, v in per_axis.items()}
        want = ref.hysteresis_path_exact(u[:, i], **hp, phi0=u_act0[i])
        np.testing.assert_allclose(got[:, i], want, rtol=1e-12, atol=1e-11)
    # A scalar parameter set applies to both channels alike.
    both = np.asarray(hj.hysteresis_response(jnp.asarray(u), hj.HysteresisParams()))
    for i in range(2):
        want = ref.hysteresis_path_exact(u[:, i], **ref.HYST_SECTION_IV)
        np.testing.assert_allclose(both[:, i], want, rtol=1e-12, atol=1e-11)


def test_response_first_sample_and_step_recursion():
    """Phi[0] = u_act0 and Phi[k] = hysteresis_step(Phi[k-1], u[k-1], u[k])."""
    u = np.array([0.0, 1.0, 3.0, 2.5, -1.0, -1.0, 4.0])
    phi = _response(u, ref.HYST_FIG2, u_act0=0.25)
    assert phi[0] == 0.25
    np.testing.assert_allclose(
        phi, ref.hysteresis_path_exact(u, **ref.HYST_FIG2, phi0=0.25), rtol=1e-13, atol=1e-13
    )
