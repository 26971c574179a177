"""A PID controller per axis, written as a user's own ``heli_jax.Controller``.

From the measured state ``x = [theta, phi, theta_dot, phi_dot]`` and the reference sample
``(x_d, x_d_dot, x_d_ddot)`` at ``t_k``:

    z1 = x[:2] - x_d,   u = u0 - Kp z1 - Ki xi - Kd (x[2:] - x_d_dot),   xi <- xi + dt z1

(per axis [pitch, yaw], V), with ``xi`` the forward-Euler integral of z1. The default gains
track the default sine reference inside the output bound on the AERO over 20 s (peak
|z1| below half of q, also with the 24 V limit and with yaw Coulomb friction).

    import heli_jax as hj
    from examples.pid_controller import PID, PIDGains
    traj = hj.simulate(PIDGains(), hj.SimConfig(controller=PID))
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import heli_jax as hj


class PIDGains(NamedTuple):
    Kp: np.ndarray = np.array([400.0, 800.0])  # V/rad
    Ki: np.ndarray = np.array([1000.0, 2000.0])  # V/(rad s)
    Kd: np.ndarray = np.array([40.0, 80.0])  # V s/rad
    # Hover command: heli_jax.baselines.hover_input() / p_d (HysteresisParams().p_d = 3.1635).
    u0: np.ndarray = np.array([6.4364, 7.8992])  # V
    q: np.ndarray = np.array([0.09, 0.03])  # output bound |z1| < q (rad)


def init(gains, dtype):
    return jnp.zeros(2, dtype)  # xi, the integral of z1 (rad s)


def law(x, ref, xi, gains, model, dt):
    x_d, x_d_dot, _ = ref
    z1 = x[:2] - x_d
    u = gains.u0 - gains.Kp * z1 - gains.Ki * xi - gains.Kd * (x[2:] - x_d_dot)
    return u, xi + dt * z1


_VEC = ((), (2,))
PID = hj.Controller(
    "pid",
    init,
    law,
    default_gains=PIDGains,
    shapes={"Kp": _VEC, "Ki": _VEC, "Kd": _VEC, "u0": ((2,),), "q": _VEC},
    rules={
        "Kp": (lambda v: v > 0, "must be positive"),
        "Ki": (lambda v: v >= 0, "must be non-negative"),
        "Kd": (lambda v: v > 0, "must be positive"),
        "q": (lambda v: v > 0, "must be positive (rad)"),
    },
    free=("u0",),  # the hover command has no sign constraint for the tuner
)
