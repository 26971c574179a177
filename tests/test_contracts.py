"""A user's controller, plant or reference that breaks its contract is named before anything
compiles: ``law`` must return ``(u, state_next)`` with u a (2,) array of the loop's dtype and
``state_next`` of ``init``'s structure, shapes and dtypes (and signals, if any, ``z2`` (2,)
and ``checked`` floating arrays); ``rhs`` must return x_dot of the state's shape and dtype;
a reference's ``sample`` three (2,) arrays of the loop's dtype. Nothing of a user's output
is broadcast or cast (it used to be: a (1,) or scalar u drove both channels, an int32 u
was truncated)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from examples.coulomb_plant import COULOMB
from examples.coulomb_plant import rhs as coulomb_rhs
from examples.pid_controller import PID, PIDGains
from examples.pid_controller import law as pid_law

SIM = {"t_final": 0.01}


def _law(change):
    def law(x, ref, xi, gains, model, dt):
        u, xi_next = pid_law(x, ref, xi, gains, model, dt)
        return change(u, xi_next)

    return law


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda u, s: (u[:1], s), r"u must be a \(float64\) array of shape \(2,\).*float64 \(1,\)"),
        (lambda u, s: (jnp.sum(u), s), r"float64 \(\)"),
        (lambda u, s: (1.0, s), "a Python float"),
        (lambda u, s: u, r"law must return \(u, state_next\)"),
        (lambda u, s: (u.astype(jnp.int32), s), r"int32 \(2,\)"),
        (lambda u, s: (jnp.concatenate([u, u[:1]]), s), r"float64 \(3,\)"),
        (lambda u, s: (u, s[:1]), "state_next must have init's structure, shapes and dtypes"),
        (lambda u, s: (u, (s, s)), "state_next must have init's structure"),
    ],
)
def test_a_law_that_breaks_the_contract_is_named(change, says):
    bad = dataclasses.replace(PID, name="mine", law=_law(change))
    with pytest.raises(ValueError, match=f"controller 'mine': .*{says}"):
        hj.simulate(PIDGains(), hj.SimConfig(controller=bad, **SIM))


@pytest.mark.parametrize(
    ("rhs", "says"),
    [
        (lambda x, u, p: 0.0, "a Python float"),
        (lambda x, u, p: coulomb_rhs(x, u, p)[:3], r"float64 \(3,\)"),
        (lambda x, u, p: coulomb_rhs(x, u, p).astype(jnp.float32), r"float32 \(4,\)"),
    ],
)
def test_a_plant_rhs_that_breaks_the_contract_is_named(rhs, says):
    bad = dataclasses.replace(COULOMB, name="mine", rhs=rhs)
    with pytest.raises(ValueError, match=f"plant 'mine': rhs must return x_dot.*{says}"):
        hj.simulate(hj.Gains(), hj.SimConfig(plant_model=bad, **SIM))


@pytest.mark.parametrize(
    ("signals", "says"),
    [
        (
            {"z2": jnp.zeros(3)},
            r"'z2' must be a \(float64\) array of shape \(2,\), got float64 \(3,\)",
        ),
        ({"z2": jnp.zeros(2, jnp.float32)}, r"float32 \(2,\)"),
        ({"checked": (jnp.zeros(2, jnp.int32),)}, r"'checked' must be a tuple of floating arrays"),
        ({"z3": jnp.zeros(2)}, r"keys 'z2' and/or 'checked', got keys \['z3'\]"),
        ([1.0], "must be a mapping"),
    ],
)
def test_a_laws_signals_that_break_the_contract_are_named(signals, says):
    bad = dataclasses.replace(PID, name="mine", law=_law(lambda u, s: (u, s, signals)))
    with pytest.raises(ValueError, match=f"controller 'mine': law's signals.*{says}"):
        hj.simulate(PIDGains(), hj.SimConfig(controller=bad, **SIM))


def _moved(t, p):
    return (jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))


@pytest.mark.parametrize(
    ("sample", "says"),
    [
        (
            lambda t, p: _moved(t, p)[:2],
            r"must return \(x_d, x_d_dot, x_d_ddot\), got a tuple of length 2",
        ),
        (
            lambda t, p: (jnp.zeros(1), *_moved(t, p)[1:]),
            r"x_d must be an array of shape \(2,\).*float64 \(1,\)",
        ),
        (lambda t, p: (*_moved(t, p)[:2], 0.0), r"x_d_ddot must be .*a Python float"),
        (lambda t, p: (*_moved(t, p)[:2], jnp.zeros(2, jnp.float32)), r"x_d_ddot .*float32 \(2,\)"),
        (lambda t, p: 1 / 0, "sample raised ZeroDivisionError"),
    ],
)
def test_a_reference_that_breaks_the_contract_is_named(sample, says):
    bad = hj.Reference("mine", sample)
    with pytest.raises(ValueError, match=f"reference 'mine': .*{says}"):
        hj.simulate(PIDGains(), hj.SimConfig(controller=PID, **SIM), reference=bad)


def test_an_init_that_is_not_arrays_is_named():
    bad = dataclasses.replace(PID, name="mine", init=lambda gains, dtype: "state")
    with pytest.raises(ValueError, match="controller 'mine': init must return a pytree of arrays"):
        hj.simulate(PIDGains(), hj.SimConfig(controller=bad, **SIM))


class BareGains(NamedTuple):
    kp: jnp.ndarray
    kd: jnp.ndarray


def test_a_controller_of_name_init_and_law_alone_runs_and_says_what_needs_defaults():
    """``hj.Controller(name, init, law)``: simulate, simulate_batch and jax.grad run on the
    gains given, against a NumPy loop of the same law; what needs default gains (a run
    without gains, a gains file, a tuner's parametrisation) says so in one line."""
    import jax

    def law(x_meas, ref, state, gains, model, dt):
        u = -gains.kp * (x_meas[:2] - ref[0]) - gains.kd * (x_meas[2:] - ref[1])
        return u, state

    pd = hj.Controller("bare_pd", lambda gains, dtype: (), law)
    gains = BareGains(jnp.array([40.0, 60.0]), jnp.array([4.0, 6.0]))
    cfg = hj.SimConfig(t_final=0.1, controller=pd)
    traj = hj.simulate(gains, cfg)
    assert int(traj.status) == 0
    x, want = np.zeros(4), []
    ref = hj.SineReference()
    for k in range(cfg.n_steps):  # the same law in NumPy on the recorded states
        x = np.asarray(traj.x[k])
        x_d, x_d_dot, _ = (np.asarray(a) for a in ref(k * cfg.dt))
        want.append(
            -np.array([40.0, 60.0]) * (x[:2] - x_d) - np.array([4.0, 6.0]) * (x[2:] - x_d_dot)
        )
    np.testing.assert_allclose(
        np.asarray(traj.u[: cfg.n_steps]), np.array(want), rtol=1e-12, atol=1e-12
    )
    batch = hj.simulate_batch(
        gains,
        cfg,
        plant=jax.tree.map(lambda a: jnp.stack([a, a]), hj.PlantParams()),
        hysteresis=jax.tree.map(lambda a: jnp.stack([a, a]), hj.HysteresisParams()),
        x0=jnp.zeros((2, 4)),
    )
    np.testing.assert_allclose(batch.rms_z1[0], np.sqrt(np.mean(np.asarray(traj.z1) ** 2, 0)))
    grad = jax.grad(lambda g: jnp.sum(hj.simulate(g, cfg).z1 ** 2))(gains)
    assert np.all(np.isfinite(np.asarray(grad.kp))) and np.any(np.asarray(grad.kp) != 0)
    for call in (
        lambda: hj.simulate(None, cfg),
        lambda: hj.default_gains(pd),
        lambda: hj.TuneConfig(sim=cfg),
    ):
        with pytest.raises(ValueError, match="controller 'bare_pd' has no default_gains, which"):
            call()
