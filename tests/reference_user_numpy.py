"""Independent plain-NumPy reference of a user-defined closed loop: PID on the AERO with yaw
Coulomb friction (``examples/pid_controller.py`` on ``examples/coulomb_plant.py``), and the
loops of the other user parts of ``examples/`` (a dead-zone plant, a motor-lag actuator, a
model-based sliding-mode law).

Written from the equations in float64 Python/NumPy, without ``heli_jax``. It reuses the
paper's rigid-body equations and the exact hysteresis map of ``reference_numpy`` (also
NumPy-only) and adds:

* the plant: eqs. (1)-(2) with a smoothed Coulomb torque on yaw,
  ``(J_y + M_a l_n^2 cos^2 theta) phi_ddot = ... - Fc_y tanh(phi_dot / v_eps)``;
* the controller, from the state sampled at t_k:
  ``z1 = x1 - x_d``, ``u = u0 - Kp z1 - Ki xi - Kd (x2 - x_d_dot)``, ``xi <- xi + dt z1``.

One period k (t_k = k dt): u_k = law(x_k); optional clip to [-u_max, u_max]; the actuator
moves along the exact hysteresis from (u_{k-1}, Phi_{k-1}) to Phi_k (u_{-1} = Phi_{-1} = 0);
``n_substeps`` RK4 steps of the plant with Phi_k held give x_{k+1}. If x_{k+1} is not finite
or leaves |x1 - x_d(t_{k+1})| < q, the run fails at t_{k+1}: from then on the plant state and
the integral are frozen at their last valid values, the recorded command and actuator output
keep those of the failing period, and z1 keeps being recorded against the moving x_d.

Parameters are plain dicts of floats (per-axis quantities as 2-sequences).
"""

from __future__ import annotations

import math

import numpy as np
import reference_numpy as ref

# Table I (reference_numpy.TABLE_I) plus the Coulomb friction of the user plant.
COULOMB_PLANT = dict(ref.TABLE_I, Fc_y=2e-3, v_eps=0.05)

HYSTERESIS = ref.HYST_SECTION_IV


def coulomb_rhs(x, u_act, p) -> np.ndarray:
    """x_dot of eqs. (1)-(2) (erratum corrected) plus the yaw Coulomb torque."""
    x_dot = ref.plant_rhs(x, u_act, p)
    theta, phi_dot = float(x[0]), float(x[3])
    j_yaw = p["Jy"] + p["Ma"] * p["ln"] ** 2 * math.cos(theta) ** 2
    x_dot[3] -= p["Fc_y"] * math.tanh(phi_dot / p["v_eps"]) / j_yaw
    return x_dot


def pid_law(x, reference_sample, xi, gains, dt):
    """``(u, xi_next)`` of the per-axis PID from the state x (ideal sensing)."""
    x_d, x_d_dot, _ = reference_sample
    z1 = np.asarray(x[:2], float) - x_d
    e2 = np.asarray(x[2:], float) - x_d_dot
    u = _vec(gains["u0"]) - _vec(gains["Kp"]) * z1 - _vec(gains["Ki"]) * xi - _vec(gains["Kd"]) * e2
    return u, xi + dt * z1


def model_smc_law(x, reference_sample, xi, gains, dt, p_d):
    """``(u, xi)`` of examples/model_based_smc.py's sliding-mode law on Table I's model
    terms: ``s = e_dot + lam e``, ``v = x_d_ddot - lam e_dot - K tanh(s / phi)``,
    ``u = G(x)^-1 (v - F(x)) / p_d`` (a static law: ``xi`` is passed through)."""
    x_d, x_d_dot, x_d_ddot = reference_sample
    x = np.asarray(x, float)
    e, e_dot = x[:2] - x_d, x[2:] - x_d_dot
    s = e_dot + gains["lam"] * e
    v = x_d_ddot - gains["lam"] * e_dot - gains["K"] * np.tanh(s / gains["phi"])
    g, f = ref.input_matrix(x, ref.TABLE_I), ref.drift(x, ref.TABLE_I)
    return np.linalg.solve(g, v - f) / p_d, xi


def _vec(value) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, float), (2,)).copy()


def closed_loop(
    *,
    n_steps,
    dt=1e-3,
    gains,
    plant=COULOMB_PLANT,
    hysteresis=HYSTERESIS,
    x0=(0.0, 0.0, 0.0, 0.0),
    u_max=None,
    n_substeps=1,
    reference=None,
    rhs=coulomb_rhs,
    actuator=None,
    law=pid_law,
):
    """Simulate the PID / Coulomb-plant loop for ``n_steps`` periods.

    ``law(x, reference_sample, xi, gains, dt) -> (u, xi_next)`` is the controller (default
    the PID; ``xi`` is its (2,) state, zero at the start).

    ``rhs(x, u_act, plant)`` is the plant (default the Coulomb one); ``actuator``, when
    given, is ``(state0, step)`` with ``step(state, u) -> (u_act, state_next)`` in place of
    the exact hysteresis (its state advances wherever the hysteresis memory does).

    Returns a dict of (T, ...) arrays, T = n_steps + 1, the quantities of period k at index
    k: ``t, x, x_d, z1, z2`` (the rate error x2 - x_d_dot), ``u``, ``u_act``, ``xi`` (the
    integral before its update); and ``status`` (0 ok, 1 bound, 2 non-finite), ``t_fail``
    (inf if none).
    """
    reference = ref.sine_reference() if reference is None else reference
    q = _vec(gains["q"])
    hyst = [{name: float(_vec(v)[i]) for name, v in hysteresis.items()} for i in range(2)]

    T = n_steps + 1
    rec = {
        "t": np.zeros(T),
        "x": np.zeros((T, 4)),
        "x_d": np.zeros((T, 2)),
        "z1": np.zeros((T, 2)),
        "z2": np.zeros((T, 2)),
        "u": np.zeros((T, 2)),
        "u_act": np.zeros((T, 2)),
        "xi": np.zeros((T, 2)),
    }
    x = np.asarray(x0, float).copy()
    xi = np.zeros(2)
    u_prev, u_act_prev = np.zeros(2), np.zeros(2)
    act = None if actuator is None else actuator[0]
    status, t_fail = 0, math.inf

    for k in range(T):
        t = k * dt
        sample = reference(t)
        u, xi_next = law(x, sample, xi, gains, dt)
        if u_max is not None:
            u = np.clip(u, -u_max, u_max)
        if actuator is None:
            u_act = np.array(
                [ref.hysteresis_exact(u_act_prev[i], u_prev[i], u[i], **hyst[i]) for i in range(2)]
            )
        else:
            u_act, act_next = actuator[1](act, u)
        rec["t"][k] = t
        rec["x"][k] = x
        rec["x_d"][k] = sample[0]
        rec["z1"][k] = x[:2] - sample[0]
        rec["z2"][k] = x[2:] - sample[1]
        rec["xi"][k] = xi
        if status != 0:  # frozen: the failing period's command and actuator output are held
            rec["u"][k], rec["u_act"][k] = u_prev, u_act_prev
            continue
        rec["u"][k], rec["u_act"][k] = u, u_act
        if k == n_steps:  # the last sample's command is computed, not applied
            break
        x_next = x
        for _ in range(n_substeps):
            x_next = ref.rk4_step(lambda s, ua=u_act: rhs(s, ua, plant), x_next, dt / n_substeps)
        finite = bool(np.all(np.isfinite(x_next)) and np.all(np.isfinite(u_act)))
        finite = finite and bool(np.all(np.isfinite(u)) and np.all(np.isfinite(xi_next)))
        z1_next = x_next[:2] - reference((k + 1) * dt)[0]
        u_prev, u_act_prev = u, u_act
        if actuator is not None:
            act = act_next
        if not (finite and np.all(np.abs(z1_next) < q)):
            status = 1 if finite else 2
            t_fail = (k + 1) * dt
            continue
        x, xi = x_next, xi_next

    rec.update(status=status, t_fail=t_fail)
    return rec


def rms_z1(rec) -> np.ndarray:
    """(2,) RMS of z1 over every recorded sample (the batch ``Summary.rms_z1``)."""
    return np.sqrt(np.mean(rec["z1"] ** 2, axis=0))


# A user plant with nested parameters (examples/dead_zone_plant.py): Table I behind a motor
# dead-zone of half-width ``width`` (V).
DEAD_ZONE_PLANT = dict(ref.TABLE_I, width=0.3)


def dead_zone_rhs(x, u_act, p) -> np.ndarray:
    """x_dot of eqs. (1)-(2) driven by ``sign(u) max(|u| - w, 0)`` per motor."""
    u_eff = np.array([math.copysign(max(abs(float(v)) - p["width"], 0.0), v) for v in u_act])
    return ref.plant_rhs(x, u_eff, p)


def lag_actuator(gain, tau, dt):
    """A user actuator (examples/motor_lag_actuator.py) as ``(state0, step)``: per channel
    ``u_act_k = a u_act_{k-1} + (1 - a) gain u_k``, ``a = exp(-dt / tau)``."""
    gain, tau = _vec(gain), _vec(tau)
    a = np.exp(-dt / tau)

    def step(u_act_prev, u):
        u_act = a * u_act_prev + (1.0 - a) * gain * np.asarray(u, float)
        return u_act, u_act

    return np.zeros(2), step
