"""Input validation: a ValueError that names the offending field, before anything is traced."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

SHORT = hj.SimConfig(t_final=0.01)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": -1e-3}, "dt"),
        ({"dt": math.nan}, "dt"),
        ({"dt": math.inf}, "dt"),
        ({"t_final": 0.0}, "t_final"),
        ({"t_final": -1.0}, "t_final"),
        ({"t_final": math.nan}, "t_final"),
        ({"t_final": 0.0105}, "t_final"),  # 10.5 periods
        ({"t_final": 1.0, "dt": 0.3}, "t_final"),
        ({"controller": "pid"}, "controller"),
        ({"dtype": "float16"}, "dtype"),
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": -24.0}, "u_max"),
        ({"u_max": math.inf}, "u_max"),
        ({"n_substeps": 0}, "n_substeps"),
        ({"n_substeps": 1.5}, "n_substeps"),
        ({"plant_model": "nope"}, "plant_model"),
    ],
)
def test_simconfig_rejects(kwargs, field):
    """SimConfig raises ValueError whose message starts with the field name."""
    with pytest.raises(ValueError, match=f"^{field}="):
        hj.SimConfig(**kwargs)


def test_t_final_far_below_dt_is_rejected():
    """t_final = 1e-13 s with dt = 1 ms is zero periods, not 'a positive multiple of dt'."""
    with pytest.raises(ValueError, match="t_final"):
        hj.SimConfig(t_final=1e-13, dt=1e-3)


def test_valid_configs_are_accepted():
    """Edge cases that are valid: the paper's 20 s at 1 ms, one period, 24 V, float32."""
    assert hj.SimConfig().n_steps == 20000
    assert hj.SimConfig(t_final=1e-3).n_steps == 1
    assert hj.SimConfig(t_final=0.3, dt=0.1).n_steps == 3  # 0.3/0.1 = 2.9999999999999996
    hj.SimConfig(u_max=24.0, dtype="float32", controller="adaptive")


def _field_pattern(name):
    return re.escape(name) + r"\b"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"plant": hj.PlantParams(Jp=math.nan)}, "plant.Jp"),
        ({"plant": hj.PlantParams(Dy=math.inf)}, "plant.Dy"),
        ({"plant": hj.PlantParams(Ma=0.0)}, "plant.Ma"),
        ({"plant": hj.PlantParams(Jy=-0.02)}, "plant.Jy"),
        ({"model": hj.PlantParams(Jp=math.nan)}, "model.Jp"),
        ({"model": hj.PlantParams(Jy=0.0)}, "model.Jy"),
        ({"gains": hj.Gains(k=(50.0, 50.0, 50.0))}, "gains.k"),
        ({"gains": hj.Gains(K2=np.ones((2, 2)))}, "gains.K2"),
        ({"gains": hj.Gains(Gamma_w=np.ones(2))}, "gains.Gamma_w"),
        ({"gains": hj.Gains(q=(0.09, 0.0))}, "gains.q"),
        ({"gains": hj.Gains(q=-0.1)}, "gains.q"),
        ({"gains": hj.Gains(b1=0.0)}, "gains.b1"),
        ({"gains": hj.Gains(rbf_width=-2.0)}, "gains.rbf_width"),
        ({"gains": hj.Gains(gamma=-1.0)}, "gains.gamma"),
        ({"gains": hj.Gains(eta_w=math.nan)}, "gains.eta_w"),
        ({"hysteresis": hj.HysteresisParams(k_l=0.0)}, "hysteresis.k_l"),
        ({"hysteresis": hj.HysteresisParams(k_l=(1.0, -1.0))}, "hysteresis.k_l"),
        ({"hysteresis": hj.HysteresisParams(p_d=-1.0, k_v=-2.0)}, "hysteresis.p_d"),
        ({"hysteresis": hj.HysteresisParams(p_d=2.0, k_v=2.0)}, "hysteresis.p_d"),
        ({"hysteresis": hj.HysteresisParams(p_d=(3.1635, 1.5))}, "hysteresis.p_d"),
        ({"hysteresis": hj.HysteresisParams(k_v=(2.0, 4.0))}, "hysteresis.k_v"),
        ({"hysteresis": hj.HysteresisParams(p_d=np.ones(3))}, "hysteresis.p_d"),
        ({"x0": jnp.asarray([0.1, 0.0, 0.0, 0.0])}, "x0"),
        ({"x0": jnp.asarray([0.0, -0.03, 0.0, 0.0])}, "x0"),
        ({"x0": jnp.asarray([0.0, 0.0, 0.0])}, "x0"),
        ({"x0": jnp.asarray([0.0, 0.0, math.nan, 0.0])}, "x0"),
        ({"reference": hj.SineReference(amplitude=(0.1, 0.1, 0.1))}, "reference.amplitude"),
        ({"reference": hj.SetpointReference(t_rise=0.0)}, "reference.t_rise"),
        ({"reference": hj.SetpointReference(target=(0.2, math.nan))}, "reference.target"),
    ],
)
def test_simulate_rejects(kwargs, field):
    """simulate raises ValueError naming the offending argument and field."""
    gains = kwargs.pop("gains", hj.Gains())
    with pytest.raises(ValueError, match=_field_pattern(field)):
        hj.simulate(gains, SHORT, **kwargs)


def test_initial_state_outside_bound_names_q():
    """The message says which bound is violated (q) and by what (x0)."""
    with pytest.raises(ValueError, match=r"x0.*q"):
        hj.simulate(hj.Gains(), SHORT, x0=jnp.asarray([0.1, 0.0, 0.0, 0.0]))


def test_initial_state_is_checked_against_the_reference_at_t0():
    """x0 is checked against x_d(0), not against 0: a set-point start of 0.5 rad is fine there."""
    ref = hj.SetpointReference(target=(0.6, 0.0), start=(0.5, 0.0))
    traj = hj.simulate(hj.Gains(), SHORT, x0=jnp.asarray([0.5, 0.0, 0.0, 0.0]), reference=ref)
    assert int(traj.status) == 0
    with pytest.raises(ValueError, match="x0"):
        hj.simulate(hj.Gains(), SHORT, x0=jnp.zeros(4), reference=ref)


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((hj.Gains(), "fast"), {}, "cfg"),
        (((50.0, 60.0),), {}, "gains"),
        ((hj.Gains(),), {"plant": {"Jp": 0.02}}, "plant"),
        ((hj.Gains(),), {"hysteresis": (1.0, 3.0, 2.0)}, "hysteresis"),
        ((hj.Gains(),), {"reference": lambda t: t}, "reference"),
    ],
)
def test_simulate_rejects_wrong_types(args, kwargs, name):
    with pytest.raises(ValueError, match=name):
        hj.simulate(*args, **kwargs)


def test_shape_checks_run_under_jit_and_grad():
    """Traced gains skip value checks but not shape checks (config.py's contract)."""

    def cost(g):
        return jnp.sum(hj.simulate(g, SHORT).z1 ** 2)

    arrays = hj.Gains(*(jnp.asarray(v, jnp.float64) for v in hj.Gains()))
    with pytest.raises(ValueError, match=_field_pattern("gains.k")):
        jax.jit(cost)(arrays._replace(k=jnp.ones(3)))
    with pytest.raises(ValueError, match=_field_pattern("gains.K2")):
        jax.grad(cost)(arrays._replace(K2=jnp.ones((2, 2))))
    # a traced, valid gain set runs
    assert np.isfinite(float(jax.jit(cost)(arrays._replace(k=jnp.asarray([40.0, 45.0])))))
