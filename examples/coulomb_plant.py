"""A user plant: the Quanser AERO of ``heli_jax`` plus Coulomb friction on the yaw axis.

The yaw equation of ``heli_jax.plant`` gains a smoothed dry-friction torque,

    (J_y + M_a l_n^2 cos^2 theta) phi_ddot = ... - Fc_y tanh(phi_dot / v_eps),

smooth (so the loop stays differentiable) and within 1% of ``Fc_y sign(phi_dot)`` once
``|phi_dot| > 2.65 v_eps``. ``CoulombParams`` holds the fields of ``heli_jax.PlantParams``
(Table I) followed by ``Fc_y`` and ``v_eps``; a Monte Carlo study perturbs the uncertain
fields of the AERO and the friction torque.

    import heli_jax as hj
    from examples.coulomb_plant import COULOMB, CoulombParams
    cfg = hj.SimConfig(plant_model=COULOMB)
    traj = hj.simulate(hj.Gains(), cfg, plant=CoulombParams(Fc_y=3e-3))
"""

import jax.numpy as jnp

import heli_jax as hj

CoulombParams = hj.extend_params(
    "CoulombParams",
    Fc_y=2e-3,  # Coulomb friction torque on yaw (N m)
    v_eps=0.05,  # smoothing rate of tanh(phi_dot / v_eps) (rad/s)
)


def rhs(x, u_act, p):
    x_dot = hj.plant_rhs(x, u_act, hj.aero_params(p))
    j_yaw = p.Jy + p.Ma * p.ln**2 * jnp.cos(x[0]) ** 2
    return x_dot.at[3].add(-p.Fc_y * jnp.tanh(x[3] / p.v_eps) / j_yaw)


_POSITIVE = (lambda v: v > 0, "must be positive")
COULOMB = hj.Plant(
    "aero_coulomb",
    rhs,
    params=CoulombParams(),
    rules={
        "Jp": _POSITIVE,
        "Jy": _POSITIVE,
        "Ma": _POSITIVE,
        "Fc_y": (lambda v: v >= 0, "must be non-negative (N m)"),
        "v_eps": (lambda v: v > 0, "must be positive (rad/s)"),
    },
    # in_assumptions of a Monte Carlo draw: a physical body and a dissipative friction
    assumptions=lambda p: (p.Jp > 0) & (p.Jy > 0) & (p.Ma > 0) & (p.Fc_y >= 0),
    uncertain=("Jp", "Jy", "Ma", "Dp", "Dy", "ln", "Kpp", "Kpy", "Kyp", "Kyy", "Fc_y"),
)
