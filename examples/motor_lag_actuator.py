"""A user actuator: each motor drive as a first-order lag with a static gain, in place of
the paper's backlash-like hysteresis.

Sampled at the control period ``dt`` with the command ``u_k`` held over it, the drive's
output follows

    u_act_k = a u_act_{k-1} + (1 - a) gain u_k,    a = exp(-dt / tau)    per channel,

and ``u_act_k`` is what the plant receives over ``[t_k, t_k+1)`` (V). ``gain`` plays the
part of the hysteresis slope ``p_d`` (Section IV's 3.1635 V/V by default, so that the
paper's nominal model still holds in steady state) and ``tau`` is the drive's time
constant. Both are per channel (a scalar for both, or [pitch, yaw]) and uncertain: a
Monte Carlo study's ``Uncertainty.hysteresis`` draws them.

    import heli_jax as hj
    from examples.motor_lag_actuator import LAG, LagParams
    cfg = hj.SimConfig(actuator=LAG)
    traj = hj.simulate(hj.Gains(), cfg, hysteresis=LagParams(tau=0.05))
"""

from typing import NamedTuple

import jax.numpy as jnp

import heli_jax as hj


class LagParams(NamedTuple):
    gain: float = 3.1635  # static gain (V/V), the hysteresis slope p_d of Section IV
    tau: float = 0.01  # time constant (s)


def init(params: LagParams, dtype):
    return jnp.zeros(2, dtype)  # the drive's output before the first command (V)


def step(u_act_prev, u, params: LagParams, dt):
    a = jnp.exp(-dt / params.tau)
    u_act = a * u_act_prev + (1.0 - a) * params.gain * u
    return u_act, u_act


_POSITIVE = (lambda v: v > 0, "must be positive")
LAG = hj.Actuator(
    "motor_lag",
    init,
    step,
    params=LagParams(),
    rules={"gain": _POSITIVE, "tau": (lambda v: v > 0, "must be positive (s)")},
    assumptions=lambda p: jnp.all(p.gain > 0) & jnp.all(p.tau > 0),
)
