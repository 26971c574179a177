"""2-DOF helicopter (Quanser AERO) rigid-body dynamics, eqs. (1)-(7).

Symbols and names
-----------------
====================  ==========  ======================================
paper                 code        meaning (unit)
====================  ==========  ======================================
theta, phi            x[0], x[1]  pitch, yaw angle (rad)
theta_dot, phi_dot    x[2], x[3]  pitch, yaw rate (rad/s)
x_1 = [x11, x12]      x[:2]       angles
x_2 = [x21, x22]      x[2:]       rates
Phi(u)                u_act       actuator (hysteresis) output (V)
F(x), G(x)            F, G        drift (rad/s^2) and input matrix
====================  ==========  ======================================

The equations implemented are (1)-(2) with the erratum of eq. (6) corrected: the
centrifugal pitch torque is ``M_a l_n^2 phi_dot^2 sin(theta) cos(theta)`` (yaw
*rate*, ``l_n`` squared), as the Lagrangian gives and as eq. (2)'s Coriolis term
``2 M_a l_n^2 phi_dot theta_dot sin cos`` already has.

    (J_p + M_a l_n^2) theta_ddot = K_pp u_p + K_py u_y - M_a g l_n cos(theta)
                                   - D_p theta_dot - M_a l_n^2 phi_dot^2 sin cos
    (J_y + M_a l_n^2 cos^2 theta) phi_ddot = K_yp u_p + K_yy u_y - D_y phi_dot
                                   + 2 M_a l_n^2 phi_dot theta_dot sin cos

so that ``x_dot = [x_2, F(x) + G(x) u_act]`` (eqs. (3)-(4) without the
uncertainty terms: the uncertainty is the difference between the true
``PlantParams`` and the controller's nominal model).
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import jax.numpy as jnp
from jax.typing import ArrayLike

from heli_jax.protocols import Plant, load_object

__all__ = [
    "PlantParams",
    "AERO",
    "PLANTS",
    "resolve_plant",
    "extend_params",
    "aero_params",
    "UNCERTAIN_PLANT_FIELDS",
    "PLANT_RULES",
    "drift",
    "input_matrix",
    "plant_rhs",
]


class PlantParams(NamedTuple):
    """Physical parameters of the helicopter; defaults are the paper's Table I.

    Every field accepts a scalar or an array (a leading batch axis for Monte
    Carlo, a tracer under ``jax.grad``). Units are SI.
    """

    Jp: ArrayLike = 0.0215
    """Pitch moment of inertia J_p (kg m^2)."""
    Jy: ArrayLike = 0.0237
    """Yaw moment of inertia J_y (kg m^2)."""
    Ma: ArrayLike = 1.0750
    """Mass M_a (kg)."""
    Dp: ArrayLike = 0.0071
    """Pitch viscous friction D_p (N m s/rad; Table I's "N/V" is an erratum)."""
    Dy: ArrayLike = 0.0220
    """Yaw viscous friction D_y (N m s/rad)."""
    ln: ArrayLike = 0.0071
    """Distance l_n of the centre of mass from the pivot (m)."""
    Kpp: ArrayLike = 0.0011
    """Pitch torque per pitch-motor volt K_pp (N m/V)."""
    Kpy: ArrayLike = 0.0021
    """Pitch torque per yaw-motor volt K_py (N m/V)."""
    Kyp: ArrayLike = -0.0027
    """Yaw torque per pitch-motor volt K_yp (N m/V)."""
    Kyy: ArrayLike = 0.0022
    """Yaw torque per yaw-motor volt K_yy (N m/V)."""
    g: ArrayLike = 9.81
    """Gravitational acceleration (m/s^2); not in Table I."""


def _inertias(theta, p: PlantParams):
    """Effective inertias ``(J_p + M_a l_n^2, J_y + M_a l_n^2 cos^2 theta)`` (kg m^2)."""
    mlsq = p.Ma * p.ln**2
    return p.Jp + mlsq, p.Jy + mlsq * jnp.cos(theta) ** 2


def _torques(x, p: PlantParams):
    """Pitch and yaw torques at zero input (N m) and the effective inertias (kg m^2)."""
    theta, theta_dot, phi_dot = x[0], x[2], x[3]
    s, c = jnp.sin(theta), jnp.cos(theta)
    j_p, j_y = _inertias(theta, p)
    mlsq = p.Ma * p.ln**2
    tau_p = -p.Ma * p.g * p.ln * c - p.Dp * theta_dot - mlsq * phi_dot**2 * s * c
    tau_y = -p.Dy * phi_dot + 2.0 * mlsq * phi_dot * theta_dot * s * c
    return tau_p, tau_y, j_p, j_y


def drift(x, p: PlantParams):
    """Drift acceleration F(x) of eq. (6), corrected (see module docstring).

    Args:
      x: (4,) state [theta, phi, theta_dot, phi_dot] (rad, rad/s).
      p: plant parameters.

    Returns:
      (2,) [pitch, yaw] angular acceleration at zero input (rad/s^2).
    """
    tau_p, tau_y, j_p, j_y = _torques(x, p)
    return jnp.stack([tau_p / j_p, tau_y / j_y])


def input_matrix(x, p: PlantParams):
    """Input matrix G(x) of eq. (7).

    Args:
      x: (4,) state (only theta = x[0] enters).
      p: plant parameters.

    Returns:
      (2, 2) matrix mapping [u_p, u_y] (V) to angular acceleration (rad/s^2).
    """
    j_p, j_y = _inertias(x[0], p)
    return jnp.stack([jnp.stack([p.Kpp / j_p, p.Kpy / j_p]), jnp.stack([p.Kyp / j_y, p.Kyy / j_y])])


def plant_rhs(x, u_act, plant: PlantParams, torque=None):
    """Right-hand side of eqs. (1)-(2) in first-order form, eqs. (3)-(4).

    Written out per axis (no 2x2 matrix product), which keeps a batch of runs a
    set of plain vector operations.

    Args:
      x: (4,) state [theta, phi, theta_dot, phi_dot] (rad, rad/s).
      u_act: (2,) actuator output Phi(u) = [pitch, yaw] motor voltage (V).
      plant: the (true) plant parameters.
      torque: optional (2,) external input torque [pitch, yaw] (N m) added to the
        right-hand sides of eqs. (1)-(2) (a disturbance); ``None`` for none.

    Returns:
      (4,) state derivative x_dot.
    """
    p = plant
    tau_p, tau_y, j_p, j_y = _torques(x, p)
    if torque is not None:
        tau_p, tau_y = tau_p + torque[0], tau_y + torque[1]
    theta_ddot = (tau_p + p.Kpp * u_act[0] + p.Kpy * u_act[1]) / j_p
    phi_ddot = (tau_y + p.Kyp * u_act[0] + p.Kyy * u_act[1]) / j_y
    return jnp.stack([x[2], x[3], theta_ddot, phi_ddot])


UNCERTAIN_PLANT_FIELDS = ("Jp", "Jy", "Ma", "Dp", "Dy", "ln", "Kpp", "Kpy", "Kyp", "Kyy")
"""Plant fields a float ``Uncertainty.plant`` level applies to (``g`` is not uncertain)."""

PLANT_RULES = {
    "Jp": (lambda v: v > 0, "must be positive (kg m^2)"),
    "Jy": (lambda v: v > 0, "must be positive (kg m^2)"),
    "Ma": (lambda v: v > 0, "must be positive (kg)"),
}
"""Value rules of the ``PlantParams`` fields (checked on concrete parameters)."""


def _physical(p: PlantParams):
    """Positive inertias and mass (the assumptions a Monte Carlo draw is counted against)."""
    return jnp.all(p.Jp > 0) & jnp.all(p.Jy > 0) & jnp.all(p.Ma > 0)


AERO = Plant(
    name="aero",
    rhs=plant_rhs,
    params=PlantParams(),
    n_states=4,
    shapes={},
    rules=PLANT_RULES,
    uncertain=UNCERTAIN_PLANT_FIELDS,
    assumptions=_physical,
    accepts_torque=True,
)
"""The Quanser AERO of eqs. (1)-(7) (erratum of eq. (6) corrected), Table I's parameters:
the default ``SimConfig.plant_model``."""

PLANTS = {"aero": AERO}
"""The built-in plants by name."""


def nominal_plant(plant_model: Plant, model: PlantParams):
    """The nominal true plant that a study's relative draws multiply: for the AERO, the
    controller's nominal ``model`` (the controller's model is right on average); for any
    other plant, its own ``params``."""
    return model if plant_model is AERO else plant_model.params


def resolve_plant(spec, field: str = "plant_model") -> Plant:
    """The ``Plant`` that ``spec`` names: a ``Plant``, a built-in name (``PLANTS``) or
    ``"package.module:attribute"`` (``protocols.load_object``).

    Raises:
      ValueError: naming ``field`` and ``spec``.
    """
    return load_object(spec, Plant, PLANTS, field)


def extend_params(typename: str, doc: str = "", **extra: float) -> type:
    """A NamedTuple type for a plant built on the AERO: ``PlantParams``' fields (Table I
    defaults) followed by ``extra`` (name -> default value), for a user ``Plant``'s params.

    ``LagParams = extend_params("LagParams", tau=0.01)``; ``aero_params`` recovers the
    ``PlantParams`` part of an instance (for ``plant_rhs``).
    """
    clash = sorted(set(extra) & set(PlantParams._fields))
    if clash:
        raise ValueError(f"extend_params: {clash[0]!r} is already a field of PlantParams")
    defaults = [*PlantParams(), *extra.values()]
    kind = collections.namedtuple(typename, [*PlantParams._fields, *extra], defaults=defaults)
    kind.__doc__ = doc or f"PlantParams' fields (Table I), then {', '.join(extra)}."
    return kind


def aero_params(params) -> PlantParams:
    """The ``PlantParams`` part (the first fields) of an ``extend_params`` instance."""
    return PlantParams(*params[: len(PlantParams._fields)])
