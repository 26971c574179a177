"""A model-based sliding-mode controller, written as a user's own ``heli_jax.Controller``
from the plant's model terms ``hj.drift`` (F(x) of eq. (6)) and ``hj.input_matrix``
(G(x) of eq. (7)).

With the tracking error ``e = x[:2] - x_d``, its rate ``e_dot = x[2:] - x_d_dot`` and the
sliding variable ``s = e_dot + lam e`` (per axis [pitch, yaw]):

    v = x_d_ddot - lam e_dot - K tanh(s / phi),      u = G(x)^-1 (v - F(x)) / p_d

so that, on the controller's nominal model and with the actuator's asymptotic slope
``p_d`` (Section IV's ``HysteresisParams().p_d``), ``s_dot = -K tanh(s / phi)``: s is
driven to a boundary layer of width ~phi and e decays at rate lam inside it. ``model`` is
the controller's nominal ``PlantParams`` (never the true plant).

    import heli_jax as hj
    from examples.model_based_smc import MODEL_SMC, ModelSMCGains
    traj = hj.simulate(ModelSMCGains(), hj.SimConfig(controller=MODEL_SMC))
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import heli_jax as hj

P_D = float(hj.HysteresisParams().p_d)  # the actuator's nominal slope (V/V)


class ModelSMCGains(NamedTuple):
    lam: np.ndarray = np.array([20.0, 20.0])  # 1/s
    K: np.ndarray = np.array([10.0, 10.0])  # rad/s^2
    phi: np.ndarray = np.array([0.5, 0.5])  # boundary layer (rad/s)
    q: np.ndarray = np.array([0.09, 0.03])  # output bound |z1| < q (rad)


def law(x, ref, state, gains, model, dt):
    x_d, x_d_dot, x_d_ddot = ref
    e, e_dot = x[:2] - x_d, x[2:] - x_d_dot
    s = e_dot + gains.lam * e
    v = x_d_ddot - gains.lam * e_dot - gains.K * jnp.tanh(s / gains.phi)
    u = jnp.linalg.solve(hj.input_matrix(x, model), v - hj.drift(x, model)) / P_D
    return u, state


MODEL_SMC = hj.Controller(
    "model_smc",
    lambda gains, dtype: (),  # a static law: no state
    law,
    default_gains=ModelSMCGains,
    shapes={"lam": ((2,),), "K": ((2,),), "phi": ((2,),), "q": ((2,),)},
)
