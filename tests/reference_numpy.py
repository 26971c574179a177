"""Independent plain-NumPy/SciPy references for the test suite.

Everything here is written directly from the paper's equations and
``/work/shared/MODEL-NOTES.md`` with Python floats and NumPy, without calling
``heli_jax``. The tests compare the JAX library against these functions.

* ``plant_rhs``: eqs. (1)-(2) with the erratum of eq. (6) corrected.
* ``hysteresis_exact``: eqs. (9)-(10) with the integral of (10) done by hand.
* ``integrate_hysteresis_ode``: SciPy ``solve_ivp`` on eq. (8) in time.
* ``hysteresis_path_rk4``: a fine RK4 of eq. (8) written in the path variable u.
* ``closed_loop``: a slow, per-step closed loop (controller (20)-(36), ZOH
  command, exact hysteresis, RK4 plant, explicit-Euler adaptive laws).

Parameters are plain ``dict``s of floats (per-axis quantities as 2-sequences);
the tests build the library's NamedTuples from the same dicts.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

# Table I of the paper (g is not in the table; 9.81 m/s^2).
TABLE_I = {
    "Jp": 0.0215,
    "Jy": 0.0237,
    "Ma": 1.0750,
    "Dp": 0.0071,
    "Dy": 0.0220,
    "ln": 0.0071,
    "Kpp": 0.0011,
    "Kpy": 0.0021,
    "Kyp": -0.0027,
    "Kyy": 0.0022,
    "g": 9.81,
}

# Section IV's hysteresis (k_v = 2) and Fig. 2's (k_v = 0.345).
HYST_SECTION_IV = {"k_l": 1.0, "p_d": 3.1635, "k_v": 2.0}
HYST_FIG2 = {"k_l": 1.0, "p_d": 3.1635, "k_v": 0.345}

# Section IV's controller constants, plus the documented gap defaults of
# heli_jax.controller.Gains (b1, rbf_width, omega_hat0, varpi_hat0).
SECTION_IV_GAINS = {
    "k": (50.0, 50.0),
    "K2": (60.0, 60.0),
    "gamma": 1.0,
    "Gamma_w": 64.0,
    "Gamma_varpi": 15.0,
    "Gamma_omega": 15.0,
    "eta_w": 0.2,
    "eta_varpi": 0.1,
    "eta_omega": 0.1,
    "b1": 0.1,
    "q": (0.09, 0.03),
    "rbf_width": 2.0,
    "omega_hat0": 1.0,
    "varpi_hat0": 0.0,
}

# Section III / IV reading of the cases (see heli_jax.controller docstring):
# name -> (use NN term and W_hat law, use tanh(z2/b1) varpi_hat term and its law,
#          adapt omega_hat by law (36)).
VARIANTS = {
    "proposed": (True, True, True),
    "no_hysteresis_comp": (True, False, True),
    "adaptive": (False, True, True),
    "no_compensation": (True, False, False),
}


# --------------------------------------------------------------------------- plant


def drift(x, p) -> np.ndarray:
    """F(x) of eq. (6), corrected: pitch centrifugal term M_a l_n^2 phi_dot^2 sin cos."""
    theta, theta_dot, phi_dot = float(x[0]), float(x[2]), float(x[3])
    s, c = math.sin(theta), math.cos(theta)
    ml2 = p["Ma"] * p["ln"] ** 2
    j_pitch = p["Jp"] + ml2
    j_yaw = p["Jy"] + ml2 * c * c
    f_pitch = -p["Ma"] * p["g"] * p["ln"] * c - p["Dp"] * theta_dot - ml2 * phi_dot**2 * s * c
    f_yaw = -p["Dy"] * phi_dot + 2.0 * ml2 * phi_dot * theta_dot * s * c
    return np.array([f_pitch / j_pitch, f_yaw / j_yaw])


def input_matrix(x, p) -> np.ndarray:
    """G(x) of eq. (7)."""
    c = math.cos(float(x[0]))
    ml2 = p["Ma"] * p["ln"] ** 2
    j_pitch = p["Jp"] + ml2
    j_yaw = p["Jy"] + ml2 * c * c
    return np.array(
        [[p["Kpp"] / j_pitch, p["Kpy"] / j_pitch], [p["Kyp"] / j_yaw, p["Kyy"] / j_yaw]]
    )


def plant_rhs(x, u_act, p) -> np.ndarray:
    """First-order form of eqs. (1)-(2), erratum corrected, written term by term.

    (Jp + Ma ln^2) th_dd = Kpp u_p + Kpy u_y - Ma g ln cos th - Dp th_d
                           - Ma ln^2 ph_d^2 sin th cos th
    (Jy + Ma ln^2 cos^2 th) ph_dd = Kyp u_p + Kyy u_y - Dy ph_d
                           + 2 Ma ln^2 ph_d th_d sin th cos th
    """
    theta, theta_dot, phi_dot = float(x[0]), float(x[2]), float(x[3])
    u_p, u_y = float(u_act[0]), float(u_act[1])
    s, c = math.sin(theta), math.cos(theta)
    ml2 = p["Ma"] * p["ln"] ** 2
    theta_ddot = (
        p["Kpp"] * u_p
        + p["Kpy"] * u_y
        - p["Ma"] * p["g"] * p["ln"] * c
        - p["Dp"] * theta_dot
        - ml2 * phi_dot**2 * s * c
    ) / (p["Jp"] + ml2)
    phi_ddot = (
        p["Kyp"] * u_p
        + p["Kyy"] * u_y
        - p["Dy"] * phi_dot
        + 2.0 * ml2 * phi_dot * theta_dot * s * c
    ) / (p["Jy"] + ml2 * c * c)
    return np.array([theta_dot, phi_dot, theta_ddot, phi_ddot])


def rk4_step(f, x, h):
    """Classical RK4 step, plain NumPy."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0


def open_loop_solve_ivp(x0, u_act, p, t_eval, rtol=1e-12, atol=1e-12):
    """High-accuracy open-loop trajectory under a constant actuator output (DOP853)."""
    sol = solve_ivp(
        lambda _t, x: plant_rhs(x, u_act, p),
        (0.0, float(t_eval[-1])),
        np.asarray(x0, float),
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    assert sol.success, sol.message
    return sol.y.T


# ---------------------------------------------------------------------- hysteresis


def hysteresis_exact(phi0, u0, u, k_l, p_d, k_v):
    """Eqs. (9)-(10) for a monotone move of u from u0 to u (scalars).

    With s = sgn(du/dt) (constant on a monotone move) the integral of (10) is
    int_{u0}^{u} (k_v - p_d) e^{k_l s zeta} dzeta
        = (k_v - p_d) (e^{k_l s u} - e^{k_l s u0}) / (k_l s),
    so h(u) = (phi0 - p_d u0) e^{-k_l s (u - u0)} + (k_v - p_d)(1 - e^{-k_l s (u - u0)})/(k_l s)
    and Phi(u) = p_d u + h(u).
    """
    if u == u0:
        return float(phi0)
    s = 1.0 if u > u0 else -1.0
    e = math.exp(-k_l * s * (u - u0))
    h = (phi0 - p_d * u0) * e + (k_v - p_d) * (1.0 - e) / (k_l * s)
    return p_d * u + h


def hysteresis_path_exact(u_samples, k_l, p_d, k_v, phi0=0.0):
    """``hysteresis_exact`` applied along a sampled path (monotone between samples)."""
    u_samples = np.asarray(u_samples, float)
    out = np.empty_like(u_samples)
    out[0] = phi0
    for i in range(1, len(u_samples)):
        out[i] = hysteresis_exact(out[i - 1], u_samples[i - 1], u_samples[i], k_l, p_d, k_v)
    return out


def hysteresis_path_rk4(u_samples, k_l, p_d, k_v, phi0=0.0, n_sub=200):
    """Fine RK4 of eq. (8) written in the path variable u.

    On a monotone piece, dividing (8) by du/dt gives the linear ODE
    dPhi/du = k_l s (p_d u - Phi) + k_v with s = sgn(du); integrate it from
    each sample to the next in ``n_sub`` RK4 steps.
    """
    u_samples = np.asarray(u_samples, float)
    out = np.empty_like(u_samples)
    phi = float(phi0)
    out[0] = phi
    for i in range(1, len(u_samples)):
        a, b = u_samples[i - 1], u_samples[i]
        if b != a:
            s = 1.0 if b > a else -1.0
            h = (b - a) / n_sub

            def f(uu, ph, s=s):
                return k_l * s * (p_d * uu - ph) + k_v

            uu = a
            for _ in range(n_sub):
                k1 = f(uu, phi)
                k2 = f(uu + 0.5 * h, phi + 0.5 * h * k1)
                k3 = f(uu + 0.5 * h, phi + 0.5 * h * k2)
                k4 = f(uu + h, phi + h * k3)
                phi += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
                uu += h
        out[i] = phi
    return out


def integrate_hysteresis_ode(u_fun, du_fun, t_eval, breakpoints, k_l, p_d, k_v, phi0=0.0):
    """Integrate eq. (8), dPhi/dt = k_l |du/dt| (p_d u - Phi) + k_v du/dt, in time.

    ``solve_ivp`` (DOP853, rtol = atol = 1e-13) runs separately on each interval
    between consecutive ``breakpoints`` (the reversal instants of u, where |du/dt|
    has a kink), so every piece has a smooth right-hand side.

    Returns Phi at ``t_eval`` (which must lie within [breakpoints[0], breakpoints[-1]]).
    """

    def rhs(t, phi):
        du = du_fun(t)
        return [k_l * abs(du) * (p_d * u_fun(t) - phi[0]) + k_v * du]

    t_eval = np.asarray(t_eval, float)
    out = np.full(t_eval.shape, np.nan)
    phi = float(phi0)
    for a, b in zip(breakpoints[:-1], breakpoints[1:], strict=True):
        sol = solve_ivp(
            rhs, (a, b), [phi], method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True
        )
        assert sol.success, sol.message
        sel = (t_eval >= a) & (t_eval <= b)
        out[sel] = sol.sol(t_eval[sel])[0]
        phi = float(sol.y[0, -1])
    assert np.all(np.isfinite(out)), "t_eval outside the breakpoints"
    return out


# ----------------------------------------------------------------------- references


def sine_reference(amplitude=(5.0 * math.pi / 36.0, math.pi / 18.0), omega=1.0, phase=0.0):
    """x_d = A sin(omega t + phase) and its two derivatives (Section IV default)."""
    a = np.asarray(amplitude, float)

    def ref(t):
        arg = omega * t + phase
        return a * np.sin(arg), a * omega * np.cos(arg), -a * omega**2 * np.sin(arg)

    return ref


def setpoint_reference(target=(0.2, 0.3), start=(0.0, 0.0), t_rise=2.0):
    """Quintic smoothstep s(r) = 10 r^3 - 15 r^4 + 6 r^5 from start to target, then hold."""
    start = np.asarray(start, float)
    delta = np.asarray(target, float) - start

    def ref(t):
        if t <= 0.0:
            return start.copy(), np.zeros(2), np.zeros(2)
        if t >= t_rise:
            return start + delta, np.zeros(2), np.zeros(2)
        r = t / t_rise
        s = 10 * r**3 - 15 * r**4 + 6 * r**5
        ds = (30 * r**2 - 60 * r**3 + 30 * r**4) / t_rise
        dds = (60 * r - 180 * r**2 + 120 * r**3) / t_rise**2
        return start + delta * s, delta * ds, delta * dds

    return ref


# ---------------------------------------------------------------------- closed loop


SCHEDULE_COLUMNS = (
    ("k", 0),
    ("k", 1),
    ("K2", 0),
    ("K2", 1),
    ("Gamma_w", None),
    ("Gamma_varpi", None),
    ("Gamma_omega", None),
    ("eta_w", None),
    ("eta_varpi", None),
    ("eta_omega", None),
    ("gamma", None),
    ("rbf_width", None),
)


def _scheduled(base, schedule, knots, t):
    """The gains at time t of a (K, 12) schedule (``closed_loop``), and k, K2, k_dot."""
    schedule = np.asarray(schedule, float)
    knots = np.asarray(knots, float)
    out = dict(base)
    out["k"] = np.array(np.broadcast_to(np.asarray(base["k"], float), (2,)))
    out["K2"] = np.array(np.broadcast_to(np.asarray(base["K2"], float), (2,)))
    k_dot = np.zeros(2)
    seg = np.searchsorted(knots, t, side="right") - 1
    for i, (name, axis) in enumerate(SCHEDULE_COLUMNS):
        s_i = np.interp(t, knots, schedule[:, i])
        lower = 0.5 if name == "K2" else 0.0
        if axis is None:
            out[name] = lower + (np.asarray(base[name], float) - lower) * s_i
        else:
            g = out[name][axis]
            out[name][axis] = lower + (g - lower) * s_i
            if name == "k" and seg < len(knots) - 1:
                slope = (schedule[seg + 1, i] - schedule[seg, i]) / (knots[seg + 1] - knots[seg])
                k_dot[axis] = g * slope
    return out, out["k"], out["K2"], k_dot


def closed_loop(
    *,
    n_steps,
    dt,
    centres,
    controller="proposed",
    u_max=None,
    n_substeps=1,
    gains=SECTION_IV_GAINS,
    plant=TABLE_I,
    model=TABLE_I,
    hysteresis=HYST_SECTION_IV,
    x0=(0.0, 0.0, 0.0, 0.0),
    reference=None,
    W_hat0=None,
    schedule=None,
    schedule_knots=None,
):
    """Slow per-step closed loop of the paper, one control period at a time.

    Per period k (t_k = k dt): z1 = x1 - x_d (20); alpha = -k z1 + x_d_dot (26);
    z2 = x2 - alpha (22); alpha_dot = -k (x2 - x_d_dot) + x_d_ddot;
    O_j = exp(-|X - c_j|^2 / b^2), X = [x1, x2, x_d, x_d_dot] (17), (31);
    psi (33) with the nominal model's F; nu = omega_hat (G G^T + gamma I)^{-1} psi (32);
    u = G^T nu; optional clip to [-u_max, u_max]; the actuator moves along the
    exact hysteresis from (u_{k-1}, Phi_{k-1}) to u_k (u_{-1} = Phi_{-1} = 0);
    adaptive laws (34)-(36) by one explicit Euler step; ``n_substeps`` RK4 steps of
    the true plant with Phi_k held. If x_{k+1} is non-finite or leaves |z1| < q (checked against
    x_d(t_{k+1})), the run fails at t_{k+1} and the state is frozen at x_k.

    Parameter groups: ``centres`` may be any (n_nodes, 8) array (shifted centres),
    ``gains["rbf_width"]`` one width per node, ``W_hat0`` the (n_nodes, 2) initial NN
    weights, and ``schedule`` (K, 12) with ``schedule_knots`` (K,) a time schedule: at t_k
    the gain of column i (k_pitch, k_yaw, K2_pitch, K2_yaw, Gamma_w, Gamma_varpi,
    Gamma_omega, eta_w, eta_varpi, eta_omega, gamma, rbf_width) is
    ``lower + (g - lower) * np.interp(t_k, knots, schedule[:, i])`` (lower 1/2 for K2), and
    alpha_dot gains ``-k_dot z1`` with k_dot the slope of the segment holding t_k.

    Returns a dict with ``t, x, x_d, z1, z2, u, u_act, W_hat_norm, varpi_hat,
    omega_hat`` ((T, ...) arrays, T = n_steps + 1, the quantities of period k at
    index k, adaptive states before their update), ``status`` (0 ok, 1 bound,
    2 non-finite), ``t_fail`` and ``fail_index`` (the last recorded live period,
    or None). After a failure only ``x`` is filled (frozen); the rest is NaN.
    """
    reference = sine_reference() if reference is None else reference
    use_nn, use_hc, adapt_omega = VARIANTS[controller]
    centres = np.asarray(centres, float)
    n_nodes = centres.shape[0]
    k_gain = np.broadcast_to(np.asarray(gains["k"], float), (2,))
    K2 = np.broadcast_to(np.asarray(gains["K2"], float), (2,))
    q = np.broadcast_to(np.asarray(gains["q"], float), (2,))
    hyst = [
        {
            name: float(np.broadcast_to(np.asarray(v, float), (2,))[i])
            for name, v in hysteresis.items()
        }
        for i in range(2)
    ]

    T = n_steps + 1
    rec = {
        "t": np.full(T, np.nan),
        "x": np.full((T, 4), np.nan),
        "x_d": np.full((T, 2), np.nan),
        "z1": np.full((T, 2), np.nan),
        "z2": np.full((T, 2), np.nan),
        "u": np.full((T, 2), np.nan),
        "u_act": np.full((T, 2), np.nan),
        "W_hat_norm": np.full(T, np.nan),
        "varpi_hat": np.full(T, np.nan),
        "omega_hat": np.full(T, np.nan),
    }
    x = np.asarray(x0, float).copy()
    W = np.zeros((n_nodes, 2))
    varpi = float(gains["varpi_hat0"]) if use_hc else 0.0
    omega = float(gains["omega_hat0"])
    u_prev = np.zeros(2)
    u_act_prev = np.zeros(2)
    status, t_fail, fail_index = 0, math.inf, None

    if W_hat0 is not None:
        W = np.array(W_hat0, float).reshape(n_nodes, 2) if use_nn else W
    base = dict(gains)
    for k in range(T):
        t = k * dt
        rec["t"][k] = t
        rec["x"][k] = x
        if status != 0:
            continue
        k_dot = np.zeros(2)
        if schedule is not None:
            gains, k_gain, K2, k_dot = _scheduled(base, schedule, schedule_knots, t)
        x_d, x_d_dot, x_d_ddot = reference(t)
        x1, x2 = x[:2], x[2:]
        z1 = x1 - x_d
        alpha = -k_gain * z1 + x_d_dot
        z2 = x2 - alpha
        alpha_dot = -k_gain * (x2 - x_d_dot) + x_d_ddot - k_dot * z1
        X = np.concatenate([x1, x2, x_d, x_d_dot])
        width = np.broadcast_to(np.asarray(gains["rbf_width"], float), (n_nodes,))
        O = np.array(
            [math.exp(-np.sum((X - c) ** 2) / width[j] ** 2) for j, c in enumerate(centres)]
        )
        barrier = np.array([z1[i] / (q[i] ** 2 - z1[i] ** 2) for i in range(2)])
        psi = -drift(x, model) - K2 * z2 - barrier + alpha_dot
        if use_nn:
            psi = psi - W.T @ O
        if use_hc:
            psi = psi - np.tanh(z2 / gains["b1"]) * varpi
        G = input_matrix(x, model)
        nu = omega * np.linalg.solve(G @ G.T + gains["gamma"] * np.eye(2), psi)
        u = G.T @ nu
        if u_max is not None:
            u = np.minimum(np.maximum(u, -u_max), u_max)
        u_act = np.array(
            [hysteresis_exact(u_act_prev[i], u_prev[i], u[i], **hyst[i]) for i in range(2)]
        )
        rec["x_d"][k] = x_d
        rec["z1"][k] = z1
        rec["z2"][k] = z2
        rec["u"][k] = u
        rec["u_act"][k] = u_act
        rec["W_hat_norm"][k] = math.sqrt(float(np.sum(W * W)))
        rec["varpi_hat"][k] = varpi
        rec["omega_hat"][k] = omega

        # Adaptive laws (34)-(36), explicit Euler over one period.
        W_next = W + dt * gains["Gamma_w"] * (np.outer(O, z2) - gains["eta_w"] * W) if use_nn else W
        varpi_next = (
            varpi
            + dt
            * gains["Gamma_varpi"]
            * (float(z2 @ np.tanh(z2 / gains["b1"])) - gains["eta_varpi"] * varpi)
            if use_hc
            else varpi
        )
        omega_next = (
            omega - dt * gains["Gamma_omega"] * (float(z2 @ psi) + gains["eta_omega"] * omega)
            if adapt_omega
            else omega
        )

        x_next = x
        for _ in range(n_substeps):
            x_next = rk4_step(lambda s, ua=u_act: plant_rhs(s, ua, plant), x_next, dt / n_substeps)
        if k == n_steps:
            break
        finite = np.all(np.isfinite(x_next)) and np.all(np.isfinite(W_next))
        finite = finite and math.isfinite(varpi_next) and math.isfinite(omega_next)
        z1_next = x_next[:2] - reference((k + 1) * dt)[0]
        if not (finite and np.all(np.abs(z1_next) < q)):
            status = 1 if finite else 2
            t_fail = (k + 1) * dt
            fail_index = k
            continue
        x, W, varpi, omega = x_next, W_next, varpi_next, omega_next
        u_prev, u_act_prev = u, u_act

    rec.update(status=status, t_fail=t_fail, fail_index=fail_index)
    return rec
