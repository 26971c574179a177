"""A user's controller or plant that breaks its contract is named before anything compiles:
``law`` must return ``(u, state_next)`` with u a (2,) array of the loop's dtype and
``state_next`` of ``init``'s structure, shapes and dtypes; ``rhs`` must return x_dot of the
state's shape and dtype. Nothing of a user's output is broadcast or cast (it used to be:
a (1,) or scalar u drove both channels, an int32 u was truncated)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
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


def test_an_init_that_is_not_arrays_is_named():
    bad = dataclasses.replace(PID, name="mine", init=lambda gains, dtype: "state")
    with pytest.raises(ValueError, match="controller 'mine': init must return a pytree of arrays"):
        hj.simulate(PIDGains(), hj.SimConfig(controller=bad, **SIM))
