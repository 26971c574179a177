"""Backlash-like hysteresis of the actuators, eqs. (8)-(11).

Eq. (8), ``dPhi/dt = k_l |du/dt| (p_d u - Phi) + k_v du/dt``, is rate independent:
``Phi`` depends on the path of ``u``, not on its speed. Over an interval where ``u``
moves monotonically from ``u-`` to ``u+`` it therefore has the exact solution
(``s = sign(u+ - u-)``, ``e = exp(-k_l |u+ - u-|)``)

    Phi+ = p_d u+ + s (k_v - p_d)/k_l + (Phi- - p_d u- - s (k_v - p_d)/k_l) e,

which is eq. (10) evaluated in closed form. Under a zero-order-hold command the
input jumps once per control period, so one application of this map per period
is exact for any sample time: there is no ``du/dt`` to estimate, the loop is the
same whatever ``dt`` is, and the map is continuous in ``u+`` (it reduces to
``Phi-`` as ``u+ -> u-``) and differentiable away from ``u+ = u-``.

The hysteresis output is called ``u_act`` (actuator output) in code; the paper's
``Phi`` would otherwise clash with the yaw angle ``phi``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = ["HysteresisParams", "HYSTERESIS_RULES", "hysteresis_step", "hysteresis_response"]


class HysteresisParams(NamedTuple):
    """Parameters of eq. (8); defaults are those of Section IV.

    Each field is a scalar (both channels alike, the paper's Assumption 1) or a
    (2,) array [pitch, yaw]. Validity requires ``k_l > 0`` and ``p_d > k_v``
    (and ``p_d > 0``). Fig. 2 of the paper uses ``k_v = 0.345`` instead of 2.
    """

    k_l: ArrayLike = 1.0
    """Rate of approach to the slope line (1/V)."""
    p_d: ArrayLike = 3.1635
    """Slope p_d of the hysteresis (V/V); the paper's c of Assumption 1."""
    k_v: ArrayLike = 2.0
    """Initial slope k_v after a reversal (V/V)."""


HYSTERESIS_RULES = {
    "k_l": (lambda v: v > 0, "must be positive"),
    "p_d": (lambda v: v > 0, "must be positive"),
}
"""Value rules of the ``HysteresisParams`` fields (checked on concrete parameters)."""


def hysteresis_step(u_act_prev, u_prev, u_next, hysteresis: HysteresisParams):
    """Exact solution of eq. (8) for a monotone move of the command.

    Args:
      u_act_prev: actuator output Phi(u-) before the move (V), any shape.
      u_prev: command u- before the move (V), same shape.
      u_next: command u+ after the move (V), same shape.
      hysteresis: parameters, broadcastable against the arrays.

    Returns:
      Actuator output Phi(u+) (V), same shape as ``u_next``.
    """
    k_l, p_d, k_v = hysteresis
    du = u_next - u_prev
    s = jnp.sign(du)
    offset = s * (k_v - p_d) / k_l
    decay = jnp.exp(-k_l * jnp.abs(du))
    return p_d * u_next + offset + (u_act_prev - p_d * u_prev - offset) * decay


def hysteresis_response(u, hysteresis: HysteresisParams = HysteresisParams(), u_act0=0.0):
    """Hysteresis output for a sampled command held (or linear) between samples.

    Args:
      u: (T,) or (T, m) sampled command (V). Between samples the command is
        monotone (a zero-order hold jump or a linear ramp give the same output).
      hysteresis: parameters, broadcastable against ``u[0]``.
      u_act0: initial actuator output Phi(u[0]) (V), broadcastable against ``u[0]``.

    Returns:
      Phi, same shape as ``u``, with ``Phi[0] = u_act0`` and
      ``Phi[k] = hysteresis_step(Phi[k-1], u[k-1], u[k])``.
    """
    u = jnp.asarray(u)
    u_act0 = jnp.broadcast_to(jnp.asarray(u_act0, u.dtype), u.shape[1:])

    def step(carry, u_pair):
        u_act = hysteresis_step(carry, u_pair[0], u_pair[1], hysteresis)
        return u_act, u_act

    _, tail = jax.lax.scan(step, u_act0, (u[:-1], u[1:]))
    return jnp.concatenate([u_act0[None], tail])
