"""Desired trajectories x_d(t): values and the analytic derivatives alpha_dot relies on."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj

TIMES = np.linspace(0.0, 6.0, 61)


def _check_against_numpy(lib_ref, np_ref):
    for t in TIMES:
        got = [np.asarray(a) for a in lib_ref(jnp.asarray(t))]
        for g, w in zip(got, np_ref(float(t)), strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-15)


def test_sine_defaults_are_section_iv():
    """Default x_d = [(5 pi/36) sin t, (pi/18) sin t] and its derivatives."""
    _check_against_numpy(hj.SineReference(), ref.sine_reference())


def test_sine_with_phase_and_frequency():
    lib = hj.SineReference(amplitude=(0.1, -0.2), omega=2.5, phase=0.3)
    _check_against_numpy(lib, ref.sine_reference((0.1, -0.2), 2.5, 0.3))


def test_setpoint_matches_quintic():
    lib = hj.SetpointReference(target=(0.2, -0.1), start=(0.05, 0.0), t_rise=2.5)
    _check_against_numpy(lib, ref.setpoint_reference((0.2, -0.1), (0.05, 0.0), 2.5))


@pytest.mark.parametrize(
    "lib",
    [
        hj.SineReference(),
        hj.SineReference(omega=3.0, phase=1.0),
        hj.SetpointReference(),
        hj.SetpointReference(t_rise=0.7),
    ],
)
def test_derivatives_are_consistent(lib):
    """x_d_dot and x_d_ddot equal central finite differences of x_d and x_d_dot."""
    h = 1e-6
    for t in TIMES[1:]:
        if isinstance(lib, hj.SetpointReference) and abs(t - float(lib.t_rise)) < 2 * h:
            continue
        x_p, v_p, _ = (np.asarray(a) for a in lib(t + h))
        x_m, v_m, _ = (np.asarray(a) for a in lib(t - h))
        _, v, a = (np.asarray(a) for a in lib(t))
        np.testing.assert_allclose((x_p - x_m) / (2 * h), v, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose((v_p - v_m) / (2 * h), a, rtol=1e-6, atol=1e-7)


def test_derivatives_equal_autodiff():
    """The analytic derivatives agree with jax.jacfwd of x_d(t) (twice)."""
    for lib in (hj.SineReference(omega=1.7), hj.SetpointReference(t_rise=3.0)):
        for t in (0.4, 1.3, 2.9):
            v = jax.jacfwd(lambda s, lib=lib: lib(s)[0])(t)
            a = jax.jacfwd(jax.jacfwd(lambda s, lib=lib: lib(s)[0]))(t)
            np.testing.assert_allclose(np.asarray(v), np.asarray(lib(t)[1]), rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(np.asarray(a), np.asarray(lib(t)[2]), rtol=1e-12, atol=1e-14)


def test_setpoint_is_twice_continuously_differentiable_at_the_ends():
    """Position, velocity and acceleration are continuous at t = 0 and t = t_rise."""
    lib = hj.SetpointReference(target=(0.2, 0.3), t_rise=2.0)
    for t0 in (0.0, 2.0):
        below = [np.asarray(a) for a in lib(t0 - 1e-9)]
        above = [np.asarray(a) for a in lib(t0 + 1e-9)]
        for b, a in zip(below, above, strict=True):
            np.testing.assert_allclose(b, a, atol=1e-7)
    np.testing.assert_allclose(np.asarray(lib(10.0)[0]), [0.2, 0.3], rtol=0, atol=0)
