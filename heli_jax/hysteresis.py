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

``BACKLASH`` is this model as the loop's ``heli_jax.Actuator`` (the default
``SimConfig.actuator``): its state is the previous output and command ``(Phi-, u-)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.protocols import Actuator, load_object

__all__ = [
    "HysteresisParams",
    "HYSTERESIS_RULES",
    "hysteresis_step",
    "hysteresis_response",
    "BACKLASH",
    "ACTUATORS",
    "resolve_actuator",
]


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


def check_slopes(hysteresis: HysteresisParams) -> None:
    """Eq. (8)'s ``p_d > k_v`` on concrete parameters.

    Raises:
      ValueError: naming both fields.
    """
    p_d, k_v = np.asarray(hysteresis.p_d, float), np.asarray(hysteresis.k_v, float)
    if not np.all(p_d > k_v):
        raise ValueError(
            f"hysteresis.p_d={p_d.tolist()} must exceed hysteresis.k_v={k_v.tolist()} (eq. 8)"
        )


def _backlash_init(hysteresis: HysteresisParams, dtype):
    zeros = jnp.zeros(2, dtype)
    return zeros, zeros  # (Phi-, u-): at rest before the first command


def _backlash_step(state, u, hysteresis: HysteresisParams, dt):
    u_act_prev, u_prev = state
    u_act = hysteresis_step(u_act_prev, u_prev, u, hysteresis)
    return u_act, (u_act, u)


def _backlash_assumptions(h: HysteresisParams):
    """``k_l > 0``, ``p_d > 0`` and eq. (8)'s ``p_d > k_v`` on both channels."""
    return jnp.all(h.k_l > 0) & jnp.all(h.p_d > h.k_v) & jnp.all(h.p_d > 0)


BACKLASH = Actuator(
    name="backlash",
    init=_backlash_init,
    step=_backlash_step,
    params=HysteresisParams(),
    rules=HYSTERESIS_RULES,
    check=check_slopes,
    assumptions=_backlash_assumptions,
)
"""The backlash-like hysteresis of eq. (8), exact under the zero-order hold: the default
``SimConfig.actuator``, Section IV's parameters."""

ACTUATORS = {"backlash": BACKLASH}
"""The built-in actuators by name."""


def resolve_actuator(spec, field: str = "actuator") -> Actuator:
    """The ``Actuator`` that ``spec`` names: an ``Actuator``, a built-in name
    (``ACTUATORS``) or ``"package.module:attribute"``.

    Raises:
      ValueError: naming ``field`` and ``spec``.
    """
    return load_object(spec, Actuator, ACTUATORS, field)
