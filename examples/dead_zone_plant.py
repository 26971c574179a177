"""A user plant with nested parameters: the Quanser AERO behind a motor dead-zone of
uncertain width.

Each motor produces no thrust until its voltage exceeds a threshold ``w`` (static
friction of the rotor, the drive's deadband); above it the thrust grows as before:

    u_eff = sign(u_act) max(|u_act| - w, 0)    per channel,
    x_dot = heli_jax.plant_rhs(x, u_eff, base)  (eqs. (1)-(7) with Table I's parameters).

``DeadZoneParams`` nests the AERO's ``PlantParams`` (``base``) beside the width; its leaves
are named by path (``"base.Jp"``, ``"width"``), and the uncertain ones are the AERO's and
the width. A Monte Carlo study draws all of them:

    import heli_jax as hj
    from examples.dead_zone_plant import DEAD_ZONE, DeadZoneParams
    cfg = hj.SimConfig(plant_model=DEAD_ZONE)
    traj = hj.simulate(hj.Gains(), cfg, plant=DeadZoneParams(width=0.5))
    study = hj.monte_carlo(0, 256, hj.Gains(), cfg)   # base.Jp, ..., width: +-20%
"""

from typing import NamedTuple

import jax.numpy as jnp

import heli_jax as hj
from heli_jax.plant import UNCERTAIN_PLANT_FIELDS


class DeadZoneParams(NamedTuple):
    base: hj.PlantParams = hj.PlantParams()  # the AERO's Table I
    width: float = 0.3  # dead-zone half-width w (V), both motors


def dead_zone(u_act, width):
    """``sign(u) max(|u| - w, 0)``: the voltage past the dead-zone (V)."""
    return jnp.sign(u_act) * jnp.maximum(jnp.abs(u_act) - width, 0.0)


def rhs(x, u_act, p: DeadZoneParams):
    return hj.plant_rhs(x, dead_zone(u_act, p.width), p.base)


_POSITIVE = (lambda v: v > 0, "must be positive")
DEAD_ZONE = hj.Plant(
    "aero_dead_zone",
    rhs,
    params=DeadZoneParams(),
    rules={
        "base.Jp": _POSITIVE,
        "base.Jy": _POSITIVE,
        "base.Ma": _POSITIVE,
        "width": (lambda v: v >= 0, "must be non-negative (V)"),
    },
    uncertain=(*(f"base.{f}" for f in UNCERTAIN_PLANT_FIELDS), "width"),
    assumptions=lambda p: (p.base.Jp > 0) & (p.base.Jy > 0) & (p.base.Ma > 0) & (p.width >= 0),
)
