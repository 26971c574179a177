"""Classical controllers to compare the paper's against: LQR with integral action, PD with
gravity compensation, sliding-mode control.

Each is a ``heli_jax.Controller`` (``LQR``, ``PD``, ``SMC``; by name ``"lqr"``, ``"pd"``,
``"smc"`` in ``heli_jax.CONTROLLERS``) and takes its own gains NamedTuple (``LQRGains``,
``PDGains``, ``SMCGains``), with an output-bound field ``q`` like ``Gains.q`` (the rollout
flags a run that leaves ``|z1_i| < q_i``; the baselines do not use it in their law).

Symbols (per axis [pitch, yaw], at the sampling instant, from the *measured* state):

======================  ==========================================================
``z1 = x1 - x_d``       tracking error (rad)
``e2 = x2 - x_d_dot``   rate error (rad/s); recorded as ``Trajectory.z2`` for baselines
``xi``                  integral of ``z1`` (rad s), LQR only, forward Euler per period
``c``                   ``actuator_gain``: nominal slope of the actuator, command V to
                        actuator V (the hysteresis slope ``p_d``; eq. 8's output follows
                        ``p_d u`` up to a bounded offset)
``F, G``                drift and input matrix of the controller's nominal model (eq. 6-7)
======================  ==========================================================

* LQR (``lqr_gains``): the Quanser courseware design for this platform. The model is
  linearised at the hover operating point ``x* = 0`` with the actuator output
  ``Phi* = G(0)^{-1} (-F(0))`` that holds the body against gravity, ``x_dot ~ A dx + B du``
  with ``B = c dPhi/du``, augmented with ``xi_dot = z1`` and the continuous algebraic
  Riccati equation solved by SciPy; ``K = R^{-1} B_a^T P``. Law
  ``u = u* - K [z1, e2, xi]`` with ``u* = Phi* / c``. No anti-windup.
* PD with gravity compensation: ``u = G(x)^{-1} (-Kp z1 - Kd e2 + g(x)) / c`` with
  ``g(x) = [M_a g l_n cos(theta) / (J_p + M_a l_n^2), 0]`` the gravity acceleration the
  motors must hold (``G^{-1}`` maps accelerations to actuator volts).
* Sliding-mode control: surface ``s = e2 + lam z1``; equivalent control from the nominal
  model plus a boundary-layer switching term,
  ``u = G(x)^{-1} (-F(x) + x_d_ddot - lam e2 - k_s s - eta tanh(s / boundary)) / c``.

Default gains and how they were chosen: each is designed from the nominal model so that
the paper's sine reference is tracked with a peak error well inside ``q`` and a command
inside 24 V with ideal sensing, and keeps working under the ``"hardware"`` preset (encoder
quantisation fed through a filtered derivative bounds the usable rate gain). LQR: Bryson's
rule (``Q_ii = 1 / (acceptable deviation)^2``, ``R = 1 / (acceptable command)^2``) with
0.02 / 0.01 rad on the angles, 0.5 rad/s on the rates, 0.01 rad s on the integrals and
10 V on the commands. PD: critically damped with natural frequency 8 rad/s on both axes
(``Kp = 64``, ``Kd = 16``). SMC: ``lam = 8`` 1/s, ``k_s = 8`` 1/s, ``eta = 1`` rad/s^2
(of the order of the backlash offset the hysteresis adds), ``boundary = 0.2`` rad/s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.controller import Gains
from heli_jax.hysteresis import HysteresisParams
from heli_jax.plant import PlantParams, _inertias, drift, input_matrix, plant_rhs
from heli_jax.protocols import Controller

__all__ = [
    "LQRGains",
    "PDGains",
    "SMCGains",
    "LQRState",
    "LQR",
    "PD",
    "SMC",
    "LQR_Q",
    "LQR_R",
    "hover_input",
    "linearise",
    "augment_integral",
    "lqr_gains",
]

_P_D = HysteresisParams().p_d
_Q_BOUND = Gains().q

LQR_Q = np.diag([1 / 0.02**2, 1 / 0.01**2, 1 / 0.5**2, 1 / 0.5**2, 1 / 0.01**2, 1 / 0.01**2])
"""Default LQR state weight on ``[z1 (2), e2 (2), xi (2)]`` (Bryson's rule, see module)."""
LQR_R = np.diag([1 / 10.0**2, 1 / 10.0**2])
"""Default LQR input weight on ``[V_p, V_y]`` (1 / (10 V)^2)."""


class LQRGains(NamedTuple):
    """LQR with integral action; ``lqr_gains()`` computes the default."""

    K: ArrayLike
    """(2, 6) feedback on ``[z1, e2, xi]`` (V/rad, V s/rad, V/(rad s))."""
    u0: ArrayLike
    """(2,) command at the operating point (V)."""
    q: ArrayLike = _Q_BOUND
    """(2,) output bounds on |z1| for the violation flag (rad)."""
    rate_cutoff: ArrayLike = 0.0
    """(2,) cut-off (Hz) of the rate estimator, as ``Gains.rate_cutoff`` (0: the loop's)."""


class PDGains(NamedTuple):
    """PD with gravity compensation; defaults critically damped at 8 rad/s."""

    Kp: ArrayLike = np.array([64.0, 64.0])
    """(2,) proportional gain on z1 (1/s^2)."""
    Kd: ArrayLike = np.array([16.0, 16.0])
    """(2,) derivative gain on e2 (1/s)."""
    actuator_gain: ArrayLike = _P_D
    """Nominal actuator slope c (V/V)."""
    q: ArrayLike = _Q_BOUND
    """(2,) output bounds on |z1| for the violation flag (rad)."""
    rate_cutoff: ArrayLike = 0.0
    """(2,) cut-off (Hz) of the rate estimator, as ``Gains.rate_cutoff`` (0: the loop's)."""


class SMCGains(NamedTuple):
    """Boundary-layer sliding-mode control."""

    lam: ArrayLike = np.array([8.0, 8.0])
    """(2,) slope of the sliding surface s = e2 + lam z1 (1/s)."""
    k_s: ArrayLike = np.array([8.0, 8.0])
    """(2,) linear reaching gain (1/s)."""
    eta: ArrayLike = np.array([1.0, 1.0])
    """(2,) switching gain (rad/s^2)."""
    boundary: ArrayLike = np.array([0.2, 0.2])
    """(2,) boundary-layer width of tanh(s / boundary) (rad/s)."""
    actuator_gain: ArrayLike = _P_D
    """Nominal actuator slope c (V/V)."""
    q: ArrayLike = _Q_BOUND
    """(2,) output bounds on |z1| for the violation flag (rad)."""
    rate_cutoff: ArrayLike = 0.0
    """(2,) cut-off (Hz) of the rate estimator, as ``Gains.rate_cutoff`` (0: the loop's)."""


class LQRState(NamedTuple):
    """Controller state of the LQR."""

    xi: ArrayLike
    """(2,) integral of z1 (rad s)."""


def hover_input(model: PlantParams = PlantParams()):
    """Actuator output ``Phi* = G(0)^{-1} (-F(0))`` (V) that holds ``x = 0`` at rest."""
    x0 = np.zeros(4)
    G = np.asarray(input_matrix(x0, model), float)
    return np.linalg.solve(G, -np.asarray(drift(x0, model), float))


def linearise(model: PlantParams = PlantParams(), actuator_gain=_P_D):
    """Jacobians of the plant at the hover point, with respect to state and command.

    Args:
      model: the nominal plant.
      actuator_gain: slope c of the actuator (command V -> actuator V).

    Returns:
      ``(A (4, 4), B (4, 2), u0 (2,))`` as float64 NumPy arrays: ``x_dot ~ A dx + B du``
      about ``x = 0``, ``u = u0`` (``u0 = Phi* / c``, see ``hover_input``). Computed with
      ``jax.jacobian`` of ``plant_rhs``.
    """
    phi0 = jnp.asarray(hover_input(model))
    x0 = jnp.zeros(4)
    model64 = PlantParams(*(jnp.asarray(v, jnp.float64) for v in model))
    A = jax.jacobian(plant_rhs, 0)(x0, phi0, model64)
    B = jax.jacobian(plant_rhs, 1)(x0, phi0, model64) * actuator_gain
    return np.asarray(A), np.asarray(B), np.asarray(phi0) / actuator_gain


def augment_integral(A, B):
    """``(A_a (6, 6), B_a (6, 2))`` of ``[x, xi]`` with ``xi_dot = x1`` (the angles)."""
    A_a = np.zeros((6, 6))
    A_a[:4, :4] = A
    A_a[4:, :2] = np.eye(2)
    return A_a, np.vstack([B, np.zeros((2, 2))])


def lqr_gains(
    Q=LQR_Q,
    R=LQR_R,
    *,
    model: PlantParams = PlantParams(),
    actuator_gain=_P_D,
    q=_Q_BOUND,
) -> LQRGains:
    """Design the LQR with integral action (see the module docstring).

    Args:
      Q: (6, 6) state weight on ``[z1, e2, xi]``.
      R: (2, 2) input weight.
      model: nominal plant to linearise (Table I by default).
      actuator_gain: nominal actuator slope c.
      q: output bounds for the violation flag.

    Returns:
      ``LQRGains(K = R^{-1} B_a^T P, u0, q)`` with P from
      ``scipy.linalg.solve_continuous_are``.
    """
    import scipy.linalg  # here, not with heli_jax: a third of a second of every start

    A, B, u0 = linearise(model, actuator_gain)
    A_a, B_a = augment_integral(A, B)
    Q, R = np.asarray(Q, float), np.asarray(R, float)
    P = scipy.linalg.solve_continuous_are(A_a, B_a, Q, R)
    return LQRGains(K=np.linalg.solve(R, B_a.T @ P), u0=u0, q=np.asarray(q, float))


def _solve2(G, rhs):
    """``G^{-1} rhs`` for a 2x2 G by the closed-form inverse (written out, batches well)."""
    det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
    return jnp.stack([G[1, 1] * rhs[0] - G[0, 1] * rhs[1], G[0, 0] * rhs[1] - G[1, 0] * rhs[0]]) / (
        det
    )


def _errors(x, reference_sample):
    x_d, x_d_dot, x_d_ddot = reference_sample
    return x[:2] - x_d, x[2:] - x_d_dot, x_d_ddot


def lqr_law(x, reference_sample, state: LQRState, gains: LQRGains, model, dt):
    """``u = u0 - K [z1, e2, xi]``; ``xi`` advances by ``dt z1``. Returns ``(u, e2, state)``."""
    z1, e2, _ = _errors(x, reference_sample)
    e = jnp.concatenate([z1, e2, state.xi])
    u = gains.u0 - jnp.stack([jnp.sum(gains.K[0] * e), jnp.sum(gains.K[1] * e)])
    return u, e2, LQRState(xi=state.xi + dt * z1)


def pd_law(x, reference_sample, state, gains: PDGains, model, dt):
    """PD with gravity compensation (module docstring). Returns ``(u, e2, state)``."""
    z1, e2, _ = _errors(x, reference_sample)
    j_p, _ = _inertias(x[0], model)
    gravity = jnp.stack([model.Ma * model.g * model.ln * jnp.cos(x[0]) / j_p, jnp.zeros_like(x[0])])
    accel = -gains.Kp * z1 - gains.Kd * e2 + gravity
    return _solve2(input_matrix(x, model), accel) / gains.actuator_gain, e2, state


def smc_law(x, reference_sample, state, gains: SMCGains, model, dt):
    """Boundary-layer sliding-mode control (module docstring). Returns ``(u, e2, state)``."""
    z1, e2, x_d_ddot = _errors(x, reference_sample)
    s = e2 + gains.lam * z1
    accel = (
        -drift(x, model)
        + x_d_ddot
        - gains.lam * e2
        - gains.k_s * s
        - gains.eta * jnp.tanh(s / gains.boundary)
    )
    return _solve2(input_matrix(x, model), accel) / gains.actuator_gain, e2, state


def _baseline_law(law):
    """The ``Controller.law`` of a baseline: ``u``, the next state, and as signals the rate
    error ``e2`` (recorded as ``Trajectory.z2``) and the values checked for finiteness."""

    def controller_law(x_meas, ref, state, gains, model, dt):
        u, e2, state_next = law(x_meas, ref, state, gains, model, dt)
        return u, state_next, {"z2": e2, "checked": (e2, u, *jax.tree.leaves(state_next))}

    return controller_law


_VEC = ((), (2,))
_POSITIVE = (lambda v: v > 0, "must be positive")
_NON_NEGATIVE = (lambda v: v >= 0, "must be non-negative")
_BOUND = (lambda v: v > 0, "must be positive (rad)")
_CUTOFF = (lambda v: v >= 0, "must be non-negative (Hz; 0: the loop's cut-off)")

LQR = Controller(
    name="lqr",
    init=lambda gains, dtype: LQRState(xi=jnp.zeros(2, dtype)),
    law=_baseline_law(lqr_law),
    default_gains=lqr_gains,
    shapes={"K": ((2, 6),), "u0": ((2,),), "q": _VEC, "rate_cutoff": _VEC},
    rules={"q": _BOUND, "rate_cutoff": _CUTOFF},
    free=("K", "u0"),
)
"""LQR with integral action (``LQRGains``; default ``lqr_gains()``)."""

PD = Controller(
    name="pd",
    init=lambda gains, dtype: (),
    law=_baseline_law(pd_law),
    default_gains=PDGains,
    shapes={"Kp": _VEC, "Kd": _VEC, "actuator_gain": ((),), "q": _VEC, "rate_cutoff": _VEC},
    rules={
        "Kp": _POSITIVE,
        "Kd": _NON_NEGATIVE,
        "actuator_gain": _POSITIVE,
        "q": _BOUND,
        "rate_cutoff": _CUTOFF,
    },
)
"""PD with gravity compensation (``PDGains``)."""

SMC = Controller(
    name="smc",
    init=lambda gains, dtype: (),
    law=_baseline_law(smc_law),
    default_gains=SMCGains,
    shapes={
        "lam": _VEC,
        "k_s": _VEC,
        "eta": _VEC,
        "boundary": _VEC,
        "actuator_gain": ((),),
        "q": _VEC,
        "rate_cutoff": _VEC,
    },
    rules={
        "lam": _POSITIVE,
        "k_s": _NON_NEGATIVE,
        "eta": _NON_NEGATIVE,
        "boundary": _POSITIVE,
        "actuator_gain": _POSITIVE,
        "q": _BOUND,
        "rate_cutoff": _CUTOFF,
    },
)
"""Boundary-layer sliding-mode control (``SMCGains``)."""
