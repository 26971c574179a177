"""Adaptive RBF-NN backstepping controller with BLF and hysteresis compensation.

Equations (20)-(36) of the paper, evaluated once per control period ``dt``:

====================  ===============  =========================================
paper                 code             meaning
====================  ===============  =========================================
z_1 (20)              z1               x_1 - x_d (rad)
alpha (26)            alpha            -k z_1 + x_d_dot (rad/s)
z_2 (22)              z2               x_2 - alpha (rad/s)
alpha_dot             alpha_dot        -k (x_2 - x_d_dot) + x_d_ddot (analytic)
O(X) (17)             O                RBF activations, X = [x_1, x_2, x_d, x_d_dot]
W_hat                 W_hat            NN weights, stored transposed: (2, n_nodes)
varpi_hat^*           varpi_hat        hysteresis-compensation gain (scalar)
omega_hat             omega_hat        estimate of omega = 1/c = 1/p_d (scalar)
psi (33)              psi              auxiliary control (rad/s^2)
nu (32)               nu               ideal input, u = G^T(x) nu (2,)
====================  ===============  =========================================

    psi = -F(x) - K_2 z_2 - z_1/(q^2 - z_1^2) - W_hat^T O(X) - tanh(z_2/b_1) varpi_hat + alpha_dot
    nu  = omega_hat (G G^T + gamma I)^{-1} psi,    u = G^T nu
    W_hat_dot     =  Gamma_w     (O(X) z_2^T - eta_w W_hat)                       (34)
    varpi_hat_dot =  Gamma_varpi (z_2^T tanh(z_2/b_1) - eta_varpi varpi_hat)      (35)
    omega_hat_dot = -Gamma_omega (z_2^T psi + eta_omega omega_hat)                (36)

``F`` and ``G`` are evaluated with the controller's *nominal* model parameters,
not the true plant's. The adaptive laws advance by one explicit Euler step per
period with the same ``z_2``, ``psi`` and ``O(X)`` the control used (a digital
controller's natural implementation).

Variants (``heli_jax.CONTROLLERS``), reading the paper's Section IV; each is a
``heli_jax.Controller`` made by ``adaptive_nn``:

* ``"proposed"`` (Case 1): everything above.
* ``"no_hysteresis_comp"`` (Case 2): the ``tanh(z_2/b_1) varpi_hat`` term is
  removed, ``varpi_hat`` held at 0.
* ``"no_compensation"`` (the other reading of Case 2's "without hysteresis
  compensation"): as ``"no_hysteresis_comp"``, and ``omega_hat`` (the estimate of the
  actuator's inverse slope) is frozen at ``omega_hat0``: law (36) is off.
* ``"adaptive"`` (Case 3): no NN, ``W_hat`` held at 0; the rest is kept.

Parameter groups beyond the paper's constants (ordinary ``Gains`` fields, saved and
loaded like the others; a scalar is broadcast to the group's shape, and the defaults
reproduce the paper's controller exactly):

* ``centre_shift`` (n_nodes, 8): each RBF centre's offset from its Halton point;
* ``rbf_width`` (n_nodes,): one width per node instead of the common one;
* ``W_hat0`` (2, n_nodes): the NN weights at t = 0 instead of zero;
* ``schedule`` (K, 12): a time schedule of the 12 ``SCHEDULE_COLUMNS``. Column ``i``'s gain
  at time t since the start is ``lower_i + (g_i - lower_i) s_i(t)``, with ``g_i`` the
  gain's value in ``Gains``, ``lower_i`` 1/2 for ``K2`` (theorem (51)) and 0 otherwise,
  and ``s_i`` the piecewise-linear interpolant of ``schedule[:, i]`` at the controller's
  knot times (``adaptive_nn(schedule_knots=...)``, default ``SCHEDULE_KNOTS``), constant
  after the last knot. With a scheduled ``k``, alpha (26) is ``-k(t) z_1 + x_d_dot`` and its
  derivative gains the term ``-k_dot(t) z_1``. The paper's stability argument assumes
  constant gains; a schedule that ends in constants satisfies it after the last knot.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.barrier import barrier_gradient
from heli_jax.plant import PlantParams, drift, input_matrix
from heli_jax.protocols import Controller
from heli_jax.rbf import rbf_activation, rbf_centres, rbf_sq_distance

__all__ = [
    "Gains",
    "ControllerState",
    "ControlAux",
    "Variant",
    "VARIANTS",
    "GAIN_SHAPES",
    "GAIN_RULES",
    "gain_shapes",
    "adaptive_nn",
    "init_controller_state",
    "control_law",
    "adaptive_update",
    "SCHEDULE_COLUMNS",
    "SCHEDULE_KNOTS",
    "schedule_weights",
    "scheduled_gains",
]


class Gains(NamedTuple):
    """Controller design constants; defaults are Section IV's where it gives them.

    Fields marked *gap* are not given by the paper; the default is documented
    here and in the README's "Paper gaps" table. Every field may be an array
    (batched, traced, differentiated). ``k``, ``K2`` and ``q`` are (2,) [pitch,
    yaw] (a scalar is broadcast to both axes); the others are scalars.
    """

    k: ArrayLike = np.array([50.0, 50.0])
    """Virtual-control gains k_i of eq. (26) (1/s), positive."""
    K2: ArrayLike = np.array([60.0, 60.0])
    """Diagonal of K_2 in eq. (33) (1/s); theorem (51) needs K2 > 1/2."""
    gamma: ArrayLike = 1.0
    """Regularisation gamma of (G G^T + gamma I)^{-1} in eq. (32)."""
    Gamma_w: ArrayLike = 64.0
    """NN adaptation rate, Gamma_w = 64 I_64 in Section IV (scalar multiple of I)."""
    Gamma_varpi: ArrayLike = 15.0
    """Adaptation rate of varpi_hat, eq. (35)."""
    Gamma_omega: ArrayLike = 15.0
    """Adaptation rate of omega_hat, eq. (36)."""
    eta_w: ArrayLike = 0.2
    """Leakage (sigma-modification) of the NN weights, eq. (34)."""
    eta_varpi: ArrayLike = 0.1
    """Leakage of varpi_hat, eq. (35)."""
    eta_omega: ArrayLike = 0.1
    """Leakage of omega_hat, eq. (36)."""
    b1: ArrayLike = 0.1
    """*gap* Width b_1 of tanh(z_2 / b_1) in (33) and (35) (rad/s)."""
    q: ArrayLike = np.array([0.09, 0.03])
    """Output-constraint bounds q_i on |z_1i| (rad), Section IV."""
    rbf_width: ArrayLike = 2.0
    """*gap* Common width b_j of the Gaussian nodes, eq. (17)."""
    omega_hat0: ArrayLike = 1.0
    """*gap* Initial value of omega_hat (estimate of 1/p_d)."""
    varpi_hat0: ArrayLike = 0.0
    """*gap* Initial value of varpi_hat."""
    rate_cutoff: ArrayLike = 0.0
    """Cut-off f_c (Hz), per axis, of the controller's filtered-derivative rate estimator where the
    loop estimates the rates (``Hardware.velocity_cutoff`` set; ``heli_jax.hardware``);
    0: the loop's ``Hardware.velocity_cutoff``. Unused with measured rates. Not in the
    paper (its Section IV measures the rates); a design constant of a rig's controller."""
    centre_shift: ArrayLike = 0.0
    """(n_nodes, 8) offsets of the RBF centres c_j of eq. (17) from their Halton points
    (``rbf.rbf_centres``; units of X: rad, rad/s), or a scalar added to every coordinate;
    the default 0: the Halton points."""
    W_hat0: ArrayLike = 0.0
    """*gap* (2, n_nodes) NN weights at t = 0 (transposed as ``ControllerState.W_hat``), or
    a scalar for every weight; Section IV starts from 0."""
    schedule: ArrayLike = 1.0
    """(K, 12) time schedule of the ``SCHEDULE_COLUMNS`` gains at the controller's K knot
    times (module docstring): multipliers of each gain's excess over its lower bound,
    positive; a scalar is one constant multiplier for all of them. The default 1: the
    gains as given."""


VECTOR_GAINS = ("k", "K2", "q", "rate_cutoff")
"""Fields of ``Gains`` that are (2,) per axis; the others are scalars (but the parameter
groups ``centre_shift``, ``W_hat0``, ``schedule`` and a per-node ``rbf_width``)."""

_SCHEDULED = (
    "k",
    "K2",
    "Gamma_w",
    "Gamma_varpi",
    "Gamma_omega",
    "eta_w",
    "eta_varpi",
    "eta_omega",
    "gamma",
    "rbf_width",
)
"""The gains a ``Gains.schedule`` schedules (the 12 constants of the default robust tuning
problem, ``k`` and ``K2`` per axis)."""


def _schedule_columns():
    """``(labels, field -> column index or slice)`` of ``Gains.schedule``'s columns."""
    labels, columns = [], {}
    for field in _SCHEDULED:
        if field in VECTOR_GAINS:
            columns[field] = slice(len(labels), len(labels) + 2)
            labels += [f"{field}_pitch", f"{field}_yaw"]
        else:
            columns[field] = len(labels)
            labels.append(field)
    return tuple(labels), columns


SCHEDULE_COLUMNS, _SCHEDULE_FIELDS = _schedule_columns()
"""``SCHEDULE_COLUMNS``: the labels of ``Gains.schedule``'s 12 columns, in order
(``k_pitch``, ``k_yaw``, ``K2_pitch``, ``K2_yaw``, ``Gamma_w``, ...)."""

SCHEDULE_KNOTS = (0.0, 0.1, 0.3, 1.0)
"""Default knot times (s since the start) of ``Gains.schedule``: dense over the first
0.3 s, where a run's transient (and the tail of the robust cost) is; constant after 1 s."""

_LOWER = {"K2": 0.5}
"""Lower bounds of gains other than 0: theorem (51)'s ``K2 > 1/2`` (the tuner's
``Controller.lower`` and the floor a schedule scales the excess over)."""


class ControllerState(NamedTuple):
    """Adaptive states of eqs. (34)-(36)."""

    W_hat: ArrayLike
    """(2, n_nodes) NN weight estimate, the transpose of the paper's (n_nodes, 2) W_hat
    (so that a batch of runs keeps the node axis contiguous); starts at zero (Section IV)."""
    varpi_hat: ArrayLike
    """() hysteresis-compensation estimate varpi_hat^*."""
    omega_hat: ArrayLike
    """() estimate of omega = 1 / c."""
    n: ArrayLike | None = None
    """() int32 control periods since the start, carried only when the gains are scheduled
    (``Gains.schedule`` not a scalar); ``None`` otherwise."""


class ControlAux(NamedTuple):
    """Intermediate signals of one control evaluation (all at time t_k)."""

    z1: ArrayLike
    """(2,) tracking error (rad)."""
    z2: ArrayLike
    """(2,) velocity error x_2 - alpha (rad/s)."""
    psi: ArrayLike
    """(2,) auxiliary control of eq. (33) (rad/s^2)."""
    O: ArrayLike
    """(n_nodes,) RBF activations."""


class Variant(NamedTuple):
    """Static switches that distinguish the paper's cases."""

    use_nn: bool
    use_hysteresis_comp: bool
    adapt_omega: bool = True


VARIANTS = {
    "proposed": Variant(use_nn=True, use_hysteresis_comp=True),
    "no_hysteresis_comp": Variant(use_nn=True, use_hysteresis_comp=False),
    "adaptive": Variant(use_nn=False, use_hysteresis_comp=True),
    "no_compensation": Variant(use_nn=True, use_hysteresis_comp=False, adapt_omega=False),
}
"""The paper's variants by name (module docstring)."""


def init_controller_state(gains: Gains, n_nodes: int, variant: Variant, dtype) -> ControllerState:
    """Initial adaptive states: ``W_hat = W_hat0`` (0 in Section IV), ``varpi_hat0``,
    ``omega_hat0``, and the period counter when the gains are scheduled.

    ``varpi_hat`` starts (and stays) at 0 in a variant without hysteresis compensation,
    ``W_hat`` at 0 in one without the NN.
    """
    varpi_hat0 = gains.varpi_hat0 if variant.use_hysteresis_comp else 0.0
    W_hat0 = gains.W_hat0 if variant.use_nn else 0.0
    return ControllerState(
        W_hat=jnp.broadcast_to(jnp.asarray(W_hat0, dtype), (2, n_nodes)),
        varpi_hat=jnp.asarray(varpi_hat0, dtype),
        omega_hat=jnp.asarray(gains.omega_hat0, dtype),
        n=jnp.zeros((), jnp.int32) if jnp.ndim(gains.schedule) else None,
    )


def schedule_weights(t, knots):
    """Weights of the piecewise-linear interpolant at time ``t`` and their time derivatives.

    Args:
      t: () time since the start (s), >= 0.
      knots: (K,) increasing knot times (s), a static sequence, K >= 2.

    Returns:
      ``(w, w_dot)``, each a tuple of K scalars: ``s(t) = sum_j w_j v_j`` interpolates the
      values ``v_j`` at ``knots``, constant ``v_{K-1}`` from the last knot on, and
      ``s_dot(t) = sum_j w_dot_j v_j`` (1/s) is its slope (of the segment [t_j, t_j+1) that
      holds t; 0 from the last knot on).
    """
    zero = jnp.zeros_like(t)
    w = [zero] * len(knots)
    w_dot = [zero] * len(knots)
    for j in range(len(knots) - 1):
        a, b = float(knots[j]), float(knots[j + 1])
        inside = (t >= a) & (t < b) if j else t < b
        lam = (t - a) / (b - a)
        w[j] = w[j] + jnp.where(inside, 1.0 - lam, 0.0)
        w[j + 1] = w[j + 1] + jnp.where(inside, lam, 0.0)
        w_dot[j] = w_dot[j] + jnp.where(inside, -1.0 / (b - a), 0.0)
        w_dot[j + 1] = w_dot[j + 1] + jnp.where(inside, 1.0 / (b - a), 0.0)
    w[-1] = w[-1] + jnp.where(t >= float(knots[-1]), 1.0, 0.0)
    return tuple(w), tuple(w_dot)


def _scaled_gains(gains: Gains, s):
    """``gains`` with every ``SCHEDULE_COLUMNS`` field's excess over its lower bound scaled
    by ``s``: a (12,) vector, or a scalar for all (exact at s = 1: ``(g - 1/2) + 1/2 = g``
    in floating point for every g >= 1/2)."""
    s = jnp.broadcast_to(jnp.asarray(s), (len(SCHEDULE_COLUMNS),))
    changes = {}
    for field, col in _SCHEDULE_FIELDS.items():
        lower = _LOWER.get(field, 0.0)
        value = jnp.asarray(getattr(gains, field))
        changes[field] = lower + (value - lower) * s[col] if lower else value * s[col]
    return gains._replace(schedule=1.0, **changes)


def scheduled_gains(gains: Gains, t, knots):
    """The gains at time ``t`` of a schedule (module docstring), and ``k_dot``.

    Args:
      gains: with ``schedule`` (K, 12), K = len(knots).
      t: () time since the start (s).
      knots: (K,) static knot times (s).

    Returns:
      ``(gains_t, k_dot)``: ``gains`` with the ``SCHEDULE_COLUMNS`` fields at time t (and a
      scalar ``schedule`` of 1), and (2,) the time derivative of k (1/s^2).
    """
    w, w_dot = schedule_weights(t, knots)
    table = gains.schedule
    s = sum(w[j] * table[j] for j in range(len(knots)))
    s_dot = sum(w_dot[j] * table[j] for j in range(len(knots)))
    k_dot = jnp.asarray(gains.k) * s_dot[0:2]
    return _scaled_gains(gains, s), k_dot


def control_law(
    x,
    reference_sample,
    state: ControllerState,
    gains: Gains,
    model: PlantParams,
    centres,
    variant: Variant,
    rbf_ref=None,
    k_dot=None,
):
    """Control input of eqs. (20)-(33) at one sampling instant.

    Args:
      x: (4,) measured state [theta, phi, theta_dot, phi_dot].
      reference_sample: ``(x_d, x_d_dot, x_d_ddot)``, each (2,).
      state: adaptive states.
      gains: design constants.
      model: the controller's nominal plant parameters (for F and G).
      centres: (n_nodes, 8) RBF centres.
      variant: static switches.
      rbf_ref: (n_nodes,) the reference's part of the RBF distances,
        ``rbf_sq_distance([x_d, x_d_dot], centres[:, 4:])``, if precomputed (a batch of
        runs shares it); computed here when ``None``.
      k_dot: (2,) time derivative of a scheduled k (1/s^2), adding ``-k_dot z_1`` to
        alpha_dot; ``None``: constant k.

    Returns:
      ``(u, aux)``: u (2,) commanded voltage [V_p, V_y] before saturation, and
      the ``ControlAux`` signals the adaptive laws need.
    """
    x_d, x_d_dot, x_d_ddot = reference_sample
    x1, x2 = x[:2], x[2:]
    k, K2 = gains.k, gains.K2
    z1 = x1 - x_d
    alpha = -k * z1 + x_d_dot
    z2 = x2 - alpha
    alpha_dot = -k * (x2 - x_d_dot) + x_d_ddot
    if k_dot is not None:
        alpha_dot = alpha_dot - k_dot * z1
    if rbf_ref is None:
        rbf_ref = rbf_sq_distance(jnp.concatenate([x_d, x_d_dot]), centres[:, 4:])
    O = rbf_activation(x, centres, gains.rbf_width, rbf_ref)  # X = [x_1, x_2, x_d, x_d_dot]
    psi = -drift(x, model) - K2 * z2 - barrier_gradient(z1, gains.q) + alpha_dot
    if variant.use_nn:
        psi = psi - state.W_hat @ O
    if variant.use_hysteresis_comp:
        psi = psi - jnp.tanh(z2 / gains.b1) * state.varpi_hat
    G = input_matrix(x, model)
    nu = state.omega_hat * _solve_regularised(G, gains.gamma, psi)
    u = jnp.stack([G[0, 0] * nu[0] + G[1, 0] * nu[1], G[0, 1] * nu[0] + G[1, 1] * nu[1]])
    return u, ControlAux(z1=z1, z2=z2, psi=psi, O=O)


def _solve_regularised(G, gamma, rhs):
    """``(G G^T + gamma I)^{-1} rhs`` for 2x2 G by the closed-form inverse.

    ``G G^T + gamma I`` is symmetric positive definite for gamma > 0. Entries are
    written out (no matrix products), which batches into plain vector operations.
    """
    a = G[0, 0] ** 2 + G[0, 1] ** 2 + gamma
    b = G[0, 0] * G[1, 0] + G[0, 1] * G[1, 1]
    d = G[1, 0] ** 2 + G[1, 1] ** 2 + gamma
    det = a * d - b * b
    return jnp.stack([d * rhs[0] - b * rhs[1], a * rhs[1] - b * rhs[0]]) / det


def _norm(W):
    """Frobenius norm of ``W`` with a zero (not NaN) derivative at ``W = 0`` (where the NN
    weights start: ``W_hat0`` is differentiable)."""
    sq = jnp.sum(W * W)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def _dot2(a, b):
    """``a . b`` of two (2,) vectors, written out: batched, ``a @ b`` would become a batched
    dot product, much slower on a CPU than two multiplies and an add."""
    return a[0] * b[0] + a[1] * b[1]


def adaptive_update(
    state: ControllerState, aux: ControlAux, gains: Gains, dt, variant: Variant
) -> ControllerState:
    """One explicit Euler step of the adaptive laws (34)-(36) over the period ``dt``."""
    z2, psi, O = aux.z2, aux.psi, aux.O
    W_hat, varpi_hat, omega_hat = state.W_hat, state.varpi_hat, state.omega_hat
    if variant.use_nn:
        W_hat = W_hat + dt * gains.Gamma_w * (z2[:, None] * O[None, :] - gains.eta_w * W_hat)
    if variant.use_hysteresis_comp:
        varpi_dot = gains.Gamma_varpi * (
            _dot2(z2, jnp.tanh(z2 / gains.b1)) - gains.eta_varpi * varpi_hat
        )
        varpi_hat = varpi_hat + dt * varpi_dot
    if variant.adapt_omega:
        omega_hat = omega_hat - dt * gains.Gamma_omega * (
            _dot2(z2, psi) + gains.eta_omega * omega_hat
        )
    n = None if state.n is None else state.n + 1
    return ControllerState(W_hat=W_hat, varpi_hat=varpi_hat, omega_hat=omega_hat, n=n)


_POSITIVE = (lambda v: v > 0, "must be positive")
_NON_NEGATIVE = (lambda v: v >= 0, "must be non-negative")


def gain_shapes(n_nodes: int = 64, n_knots: int = len(SCHEDULE_KNOTS)) -> dict:
    """Allowed shapes of each ``Gains`` field for a controller of ``n_nodes`` RBF nodes and
    ``n_knots`` schedule knots: ``k``, ``K2``, ``q``, ``rate_cutoff`` per axis, the
    parameter groups scalar or full-size, the rest scalars."""
    shapes = {f: ((), (2,)) if f in VECTOR_GAINS else ((),) for f in Gains._fields}
    shapes["rbf_width"] = ((), (n_nodes,))
    shapes["centre_shift"] = ((), (n_nodes, 8))
    shapes["W_hat0"] = ((), (2, n_nodes))
    shapes["schedule"] = ((), (n_knots, len(SCHEDULE_COLUMNS)))
    return shapes


GAIN_SHAPES = gain_shapes()
"""Allowed shapes of each ``Gains`` field for the paper's 64 nodes (``gain_shapes``)."""

GAIN_RULES = {
    "k": _POSITIVE,
    "K2": _POSITIVE,
    "Gamma_w": _POSITIVE,
    "Gamma_varpi": _POSITIVE,
    "Gamma_omega": _POSITIVE,
    "eta_w": _NON_NEGATIVE,
    "eta_varpi": _NON_NEGATIVE,
    "eta_omega": _NON_NEGATIVE,
    "q": (lambda v: v > 0, "must be positive (rad)"),
    "b1": _POSITIVE,
    "rbf_width": _POSITIVE,
    "gamma": _NON_NEGATIVE,
    "rate_cutoff": (lambda v: v >= 0, "must be non-negative (Hz; 0: the loop's cut-off)"),
    "schedule": _POSITIVE,
}
"""Value rules of the ``Gains`` fields (checked before anything is traced)."""


@functools.cache
def adaptive_nn(
    variant: str = "proposed",
    *,
    n_nodes: int = 64,
    centre_range: float = 1.0,
    schedule_knots: tuple = SCHEDULE_KNOTS,
) -> Controller:
    """The paper's controller (eqs. 20-36) as a ``heli_jax.Controller``.

    Args:
      variant: one of ``VARIANTS`` (module docstring); also the controller's name.
      n_nodes: number of RBF nodes (64 in the paper), on the first points of a Halton
        set (``rbf.rbf_centres``), offset by ``Gains.centre_shift``.
      centre_range: half-width of the box [-r, r]^8 holding the RBF centres.
      schedule_knots: knot times (s, increasing from 0, at least two) of a
        ``Gains.schedule`` (module docstring).

    Returns:
      A ``Controller`` taking ``Gains``, with the parameter groups (``Controller.groups``)
      ``"centres"`` (``centre_shift``, (n_nodes, 8)), ``"widths"`` (``rbf_width``,
      (n_nodes,)), ``"W_hat0"`` ((2, n_nodes)) and ``"schedule"`` ((K, 12)). The same
      arguments give the same object (cached); ``heli_jax.CONTROLLERS`` holds the four
      variants with the paper's 64 nodes and the default knots.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant={variant!r} is unknown; choose one of {list(VARIANTS)}")
    if not (isinstance(n_nodes, int) and not isinstance(n_nodes, bool) and n_nodes >= 1):
        raise ValueError(f"n_nodes={n_nodes!r} must be a positive integer")
    if not (isinstance(centre_range, (int, float)) and 0 < centre_range < float("inf")):
        raise ValueError(f"centre_range={centre_range!r} must be a positive number")
    knots = tuple(float(t) for t in np.ravel(np.asarray(schedule_knots, float)))
    if len(knots) < 2 or knots[0] != 0.0 or not all(np.diff(knots) > 0):
        raise ValueError(
            f"schedule_knots={schedule_knots!r} must be at least two increasing times from 0 (s)"
        )
    switches = VARIANTS[variant]
    centres_np = rbf_centres(n_nodes, 8, centre_range)
    shapes = gain_shapes(n_nodes, len(knots))

    def centres_of(gains, dtype):
        return jnp.asarray(centres_np, dtype) + jnp.asarray(gains.centre_shift, dtype)

    def init(gains, dtype):
        return init_controller_state(gains, n_nodes, switches, dtype)

    def shared(ref, gains):
        """(n_nodes,) the reference's part of the RBF distances, shared by a batch."""
        centres = centres_of(gains, ref[0].dtype)
        return rbf_sq_distance(jnp.concatenate(ref[:2]), centres[:, 4:])

    def law(x_meas, ref, state, gains, model, dt, rbf_ref=None):
        centres = centres_of(gains, x_meas.dtype)
        k_dot = None
        if state.n is not None:
            gains, k_dot = scheduled_gains(gains, state.n.astype(x_meas.dtype) * dt, knots)
        else:  # a scalar schedule: one constant multiplier
            gains = _scaled_gains(gains, gains.schedule)
        u, aux = control_law(x_meas, ref, state, gains, model, centres, switches, rbf_ref, k_dot)
        state_next = adaptive_update(state, aux, gains, dt, switches)
        checked = (aux.z2, aux.psi, state_next.varpi_hat, state_next.omega_hat)
        return u, state_next, {"z2": aux.z2, "checked": checked}

    def records(state):
        return {
            "W_hat_norm": _norm(state.W_hat),
            "varpi_hat": state.varpi_hat,
            "omega_hat": state.omega_hat,
        }

    default = (n_nodes, centre_range, knots) == (64, 1.0, SCHEDULE_KNOTS)
    suffix = ""
    if not default:
        suffix = f"[{n_nodes}, {centre_range}]"
        if knots != SCHEDULE_KNOTS:
            suffix = f"[{n_nodes}, {centre_range}, knots={list(knots)}]"
    return Controller(
        name=variant + suffix,
        init=init,
        law=law,
        default_gains=Gains,
        shapes=shapes,
        rules=GAIN_RULES,
        shared=shared if switches.use_nn else None,
        records=records,
        lower=dict(_LOWER),
        free=("varpi_hat0", "centre_shift", "W_hat0"),
        fixed=("q",),
        groups={  # each group tunes its field at the field's full-size shape
            group: (field, shapes[field][1])
            for group, field in (
                ("centres", "centre_shift"),
                ("widths", "rbf_width"),
                ("W_hat0", "W_hat0"),
                ("schedule", "schedule"),
            )
        },
    )
