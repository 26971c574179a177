"""The smallest controller a user can write: ``hj.Controller(name, init, law)``, nothing
more. A PID per axis whose gains are a plain dict (no gains type, no defaults, no rules):

    z1 = x[:2] - x_d,   u = u0 - Kp z1 - Ki xi - Kd (x[2:] - x_d_dot),   xi <- xi + dt z1

Every command runs it on the gains it is given (``gains=`` in Python, ``[initial]`` in a
tuning TOML, a gains file whose ``"gains"`` hold every entry); one that needs defaults
(``--gain`` without ``--gains``) says so in one line.

    import heli_jax as hj
    from examples.bare_pid import BARE_PID, GAINS
    traj = hj.simulate(GAINS, hj.SimConfig(controller=BARE_PID))
"""

import jax.numpy as jnp
import numpy as np

import heli_jax as hj


def init(gains, dtype):
    return jnp.zeros(2, dtype)  # xi, the integral of z1 (rad s)


def law(x, ref, xi, gains, model, dt):
    x_d, x_d_dot, _ = ref
    z1 = x[:2] - x_d
    u = gains["u0"] - gains["Kp"] * z1 - gains["Ki"] * xi - gains["Kd"] * (x[2:] - x_d_dot)
    return u, xi + dt * z1


BARE_PID = hj.Controller("bare_pid", init, law)

GAINS = {  # those of examples/pid_controller.py (V/rad, V/(rad s), V s/rad, V)
    "Kp": np.array([400.0, 800.0]),
    "Ki": np.array([1000.0, 2000.0]),
    "Kd": np.array([40.0, 80.0]),
    "u0": np.array([6.4364, 7.8992]),
}
