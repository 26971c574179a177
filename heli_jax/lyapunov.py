"""Finite-time Lyapunov exponent (FTLE) of the closed loop: a chaos diagnostic.

The loop is a discrete map of its carry, ``s_{k+1} = f_k(s_k)`` (``rollout.closed_loop``'s
period step, one control period ``[t_k, t_k+1)``). A tangent ``v_k`` of the carry is
propagated along the run with ``jax.jvp`` of that step, ``v_{k+1} = (df_k/ds)(s_k) v_k``, and
renormalised after every period (Benettin's method), so that

    log_growth(t_k) = sum_{j<k} log(|v_{j+1}| / |v_j|),    exponent = log_growth(T) / T,

the largest FTLE over ``[0, T]`` (1/s) for almost every initial tangent. A random initial
tangent (``tangent_seed``) aligns with the most expanding direction within a few times
``1 / (lambda_1 - lambda_2)``.

Tangent coordinates. The tangent has one component per element of every floating-point
leaf of ``rollout.LoopState``: the plant state ``x``, the actuator's state ``act`` (the
backlash's output ``u_act`` and previous command ``u``), the controller's state (the
paper's ``W_hat``, ``varpi_hat``, ``omega_hat``; the LQR's integral ``xi``) and the
hardware states (the pending delayed command, the velocity filter's previous angles and
rate estimate). Left out: the records ``LoopState.u_act`` and ``u`` (copies of what the
actuator's state holds, read only by the record), the integer ``status`` and the failure
time ``t_fail``, bookkeeping that no period's dynamics read
(``t_fail`` is piecewise constant, and a select carries its tangent unchanged: it would be
a spurious neutral direction). Integer leaves of a user controller's state are left out too.

The Jacobian is the one automatic differentiation uses (the one the tuner's exact gradients
multiply): the encoder quantiser is straight-through (derivative 1), the sensor noise is a
fixed realisation (``noise_key``), the saturation ``clip`` has derivative 0 at the limit, and
``hysteresis_step`` at a command that does not move (``du = 0`` exactly: at rest, or held at
the voltage limit) differentiates ``sign(du)`` and ``|du|`` as 0, so its slope there is
``p_d``, not the one-sided slopes ``k_v -+ k_l (u_act - p_d u)`` of eq. (8).

Norm. The leaves have different units, so the norm is a scaled Euclidean norm: each
component is divided by a typical magnitude (``Scales``: the output bound ``q`` for angles,
1 rad/s for rates, 24 V for voltages, 1 for the controller's and any other states), and
the initial tangent is a unit vector in these coordinates. The exponent does not depend
on the norm as ``T -> oo`` (two norms differ by a bounded factor); the log-growth over a
short window and the horizon do. In SI units (rad against V) the command's Jacobian makes
any loop look explosive: the LQR's gains map 1 rad of angle to 360-870 V of command in one
period, and with the plain Euclidean norm over all leaves every run tried, the stable ones
included, grew by more than 10^3 within 50 periods (most within four). With the default
scales a stable loop's largest transient growth (from the random initial tangent) was e^2
to e^4.

Horizon. A perturbation of the gains (or of the state) at time s is amplified by
``exp(log_growth(t) - log_growth(s))`` at t. A reverse-mode gradient of a cost over
``[0, T]`` sums such products over every pair ``s <= t``; once one of them exceeds
``growth_limit`` (1e3), the gradient is dominated by the loop's chaotic sensitivity (it
measures how a perturbation is amplified, not how the cost depends smoothly on the gains)
and stops being informative. ``horizon`` is therefore the first time t at which
``log_growth(t) - min_{s<=t} log_growth(s) > log(growth_limit)`` (per period, +inf if
never). It is the first crossing of ``log(growth_limit)`` by ``log_growth`` itself when
``log_growth`` never decreases; a run that first contracts and then turns expanding gets
the time its expansion reaches the limit, not a time delayed by the early contraction.

Neutral and slow directions. The actuator's hysteresis (8) is rate independent: its memory
(``u_act - p_d u`` in the linearisation) decays by ``exp(-k_l |u_k - u_{k-1}|)`` a period
while the command moves, and is held while it does not. Tracking Section IV's sine the
command moves by about 0.01 V a period, the memory decays at about 10 /s, and the exponent
of a stable loop is that of its slowest mode instead: the LQR's integral mode (-1.0 /s at
hover) and, for the paper's controller, the leakage of the adaptive estimates
(``Gamma_varpi eta_varpi = Gamma_omega eta_omega = 1.5 /s``): -0.6 to -1.8 /s measured over
5-20 s (-0.5 to -0.6 /s with ``eta_varpi = eta_omega = 0.03``). A loop that comes to rest at a
setpoint, though, has a truly neutral direction (a family of equilibria: the same actuator
output from different commands), so its exponent tends to 0 from below like ``O(1/T)``,
not to a negative number. ``plant_exponent`` is the growth rate of the tangent's plant-state
part ``(1/T) log(|P v_T| / |P v_0|)`` (``P``: the components of ``x``, scaled): the exponent
itself when the most expanding direction moves the plant (in the chattering runs measured
the two agree within 0.2 /s), and the decay rate of the slowest plant-visible mode when the
leading direction lives in the actuator's and the controller's memory alone; at finite T it
differs from the exponent by ``(1/T) log`` of the change of the plant part's share. At
rest, the LQR's neutral direction (integral state and command shifted together, the same
actuator output) does not move the plant, and its plant exponent is negative (-1.0 /s at
hover); the paper's controller has no integral action, its equilibria move the plant (a
steady-state offset that depends on the actuator's memory), and both its exponents tend to
0 at rest. A chaotic run is one whose exponent is clearly positive (+2 to +30 /s measured
for chattering at the 24 V limit) and, for gradients, one whose horizon is finite.

Transient chaos. The exponent is a time average over ``[0, T]``. The paper's gains at the
24 V limit of the ideal loop chatter in their first second only (the initial error drives
the command into the limits), growing the tangent at several hundred /s while they do, and
then track smoothly: over 20 s their exponent is +2 to +19 /s, and ``max_log_growth`` (the
largest amplification of any window: 10^31 to 10^174 in those runs, the magnitude their
exact gradients reach) and ``horizon`` (0.07-0.26 s) describe them better than the
average.

Failed runs. A run that leaves the output bound or goes non-finite is frozen by the rollout
(``where(keep, new, old)``): its state is held, and the select carries its tangent
unchanged, so the tangent neither grows nor decays after the failure. Those periods are
not counted: ``exponent`` is the log-growth over the run's live periods divided by their
duration (NaN if it failed in its first period), ``log_growth`` is constant after the
failure, and ``status`` (``heli_jax.STATUS``) says the run failed; statistics over runs
should exclude runs with ``status != 0`` (``experiments/lyapunov.py`` does).

Cost: one forward-mode Jacobian-vector product of the period step per period: a batch took
1.7-2.5 times ``simulate_batch`` on the same runs (the tangent has the carry's size: 10
numbers for the LQR, 138 for the paper's controller with 64 nodes, 144 on the hardware
preset).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.batch import padded_size
from heli_jax.checks import check_int, check_real
from heli_jax.config import SimConfig, numeric_leaf
from heli_jax.devices import place_batch, shard_devices
from heli_jax.hardware import SensorState
from heli_jax.rollout import (
    HardwareState,
    LoopState,
    closed_loop,
    noise_keys,
    output_bound,
    prepare_inputs,
    scan_periods,
)

__all__ = [
    "FTLE",
    "Scales",
    "lyapunov",
    "lyapunov_batch",
    "carry_floats",
    "with_carry_floats",
    "carry_scales",
    "initial_tangent",
    "DEFAULT_SCALES",
    "GROWTH_LIMIT",
    "RECORD_EVERY",
]

GROWTH_LIMIT = 1e3
"""Default amplification beyond which a gradient is taken as uninformative (``horizon``)."""

RECORD_EVERY = 16
"""Default periods between two samples of ``FTLE.log_growth`` (one ``LANES`` group)."""


class FTLE(NamedTuple):
    """The finite-time Lyapunov exponent of a run (``lyapunov``), or of n runs
    (``lyapunov_batch``: a leading axis n on every field but ``t``)."""

    exponent: ArrayLike
    """() largest FTLE over the run's live periods (1/s); NaN if it failed at once."""
    log_growth: ArrayLike
    """(n_records,) cumulative log-growth ``log(|v(t)| / |v(0)|)`` of the tangent at ``t``
    (scaled norm, ``Scales``)."""
    t: ArrayLike
    """(n_records,) record times (s): every ``record_every`` periods from 0, then t_final."""
    horizon: ArrayLike
    """() first time some window's growth exceeds ``growth_limit`` (s); +inf if none did."""
    status: ArrayLike
    """() int32 status of the run (``heli_jax.STATUS``): 0 for a run that never failed."""
    plant_exponent: ArrayLike
    """() growth rate of the tangent's plant-state part over the live periods (1/s)."""
    max_log_growth: ArrayLike
    """() largest log-amplification of any window, ``max_{s<=t} log_growth(t) -
    log_growth(s)`` over the periods: the order of magnitude by which a perturbation (and
    an exact gradient) can grow."""


class Scales(NamedTuple):
    """Typical magnitudes dividing the tangent's components: the units of its norm.

    Every leaf element of the carry is divided by the scale of its kind (``carry_scales``).
    """

    angle: ArrayLike | None = None
    """Angles: plant ``x[:2]``, the velocity filter's previous angles (rad), () or (2,);
    ``None``: the gains' output bound q (the largest admissible tracking error)."""
    rate: ArrayLike = 1.0
    """Rates: plant ``x[2:4]``, the filtered rate estimate (rad/s), () or (2,)."""
    voltage: ArrayLike = 24.0
    """The actuator's state (the backlash's output and previous command) and the pending
    command (V), () or (2,): the AERO's limit."""
    other: ArrayLike = 1.0
    """Everything else, (): the controller's state, plant states beyond ``x[:4]``."""


DEFAULT_SCALES = Scales()
"""The default ``Scales``: q (rad), 1 rad/s, 24 V, 1."""


def _dynamic(state: LoopState) -> LoopState:
    """The carry without its bookkeeping (``status``, ``t_fail``) and records (``u_act``,
    ``u``: the actuator's memory is its state ``act``)."""
    return state._replace(status=None, t_fail=None, u_act=None, u=None)


def _is_float(leaf) -> bool:
    return jnp.issubdtype(jnp.result_type(leaf), jnp.inexact)


def carry_floats(state: LoopState) -> list:
    """The leaves of ``state`` the tangent has, in a fixed order (``x`` first): every
    floating-point leaf but ``t_fail``."""
    return [a for a in jax.tree.leaves(_dynamic(state)) if _is_float(a)]


def with_carry_floats(state: LoopState, floats) -> LoopState:
    """``state`` with its ``carry_floats`` replaced by ``floats`` (same order and shapes)."""
    leaves, treedef = jax.tree.flatten(_dynamic(state))
    new = iter(floats)
    dynamic = jax.tree.unflatten(treedef, [next(new) if _is_float(a) else a for a in leaves])
    return dynamic._replace(status=state.status, t_fail=state.t_fail, u_act=state.u_act, u=state.u)


def carry_scales(state: LoopState, scales: Scales) -> list:
    """The scale of every component of ``carry_floats(state)`` (same shapes), from
    ``scales`` with ``angle`` given (an array, not ``None``)."""

    def like(a, value):
        return jnp.broadcast_to(jnp.asarray(value, jnp.result_type(a)), jnp.shape(a))

    x = state.x
    sensor, pending = state.hw.sensor, state.hw.pending
    tree = state._replace(
        x=jnp.concatenate(
            [like(x[:2], scales.angle), like(x[2:4], scales.rate), like(x[4:], scales.other)]
        ),
        act=jax.tree.map(lambda a: like(a, scales.voltage), state.act),
        ctrl=jax.tree.map(lambda a: like(a, scales.other), state.ctrl),
        hw=HardwareState(
            pending=None if pending is None else like(pending, scales.voltage),
            sensor=None
            if sensor is None
            else SensorState(like(sensor.y_prev, scales.angle), like(sensor.v, scales.rate)),
        ),
    )
    return carry_floats(tree)


def initial_tangent(state: LoopState, scale: list, key) -> list:
    """The random initial tangent of ``carry_floats(state)``: leaf i's components are standard
    normal draws from ``jax.random.split(key, n_leaves)[i]``, the whole scaled to a unit
    vector in the coordinates of ``scale`` (``carry_scales``), then multiplied by ``scale``
    (a tangent in the carry's own units)."""
    floats = carry_floats(state)
    keys = jax.random.split(key, len(floats))
    w = [
        jax.random.normal(k, jnp.shape(a), jnp.result_type(a))
        for k, a in zip(keys, floats, strict=True)
    ]
    w_norm = jnp.sqrt(sum(jnp.sum(a**2) for a in w))
    return [a / w_norm * s for a, s in zip(w, scale, strict=True)]


def _norm(v, scales) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum((a / s) ** 2) for a, s in zip(v, scales, strict=True)))


def _ftle_run(
    cfg: SimConfig,
    record_every: int,
    gains,
    plant,
    model,
    hysteresis,
    x0,
    reference,
    noise_key,
    tangent_key,
    log_limit,
    scales: Scales,
) -> FTLE:
    """The ``FTLE`` of one run from prepared inputs (``prepare_inputs``)."""
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    n_steps = cfg.n_steps
    init, inputs, step = closed_loop(cfg, gains, plant, model, hysteresis, reference, noise_key)
    state0 = init(x0)
    scale = carry_scales(state0, scales)
    v0 = initial_tangent(state0, scale, tangent_key)

    def period(carry, shared):
        state, v, lg, lg_min, max_growth, horizon, n_live = carry

        def advance(floats):
            new = step(with_carry_floats(state, floats), shared)[0]
            return carry_floats(new), new

        _, v_new, new = jax.jvp(advance, (carry_floats(state),), (v,), has_aux=True)
        growth = _norm(v_new, scale)
        live = (shared.k < n_steps) & (new.status == 0)  # a frozen run's tangent is held
        lg_next = lg + jnp.where(live, jnp.log(growth), 0.0)
        lg_min = jnp.minimum(lg_min, lg_next)
        max_growth = jnp.maximum(max_growth, lg_next - lg_min)
        crossed = jnp.isinf(horizon) & (max_growth > log_limit)
        horizon = jnp.where(crossed, (shared.k + 1).astype(dtype) * dt, horizon)
        v = [jnp.where(live, a / growth, b) for a, b in zip(v_new, v, strict=True)]
        n_live = n_live + live.astype(jnp.int32)
        return (new, v, lg_next, lg_min, max_growth, horizon, n_live), lg

    zero = jnp.zeros((), dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    carry0 = (state0, v0, zero, zero, zero, inf, jnp.zeros((), jnp.int32))
    block = min(record_every, n_steps)
    carry, records = scan_periods(period, carry0, inputs, n_steps, block, first_only=True)
    state, v, lg, _, max_growth, horizon, n_live = carry
    t_live = n_live.astype(dtype) * dt
    # |v_T| = |v_0| = 1: the plant part's growth is the whole tangent's plus the change of
    # the plant part's share (x is the first float leaf of the carry).
    plant_lg = lg + jnp.log(_norm(v[:1], scale[:1]) / _norm(v0[:1], scale[:1]))
    t = jnp.concatenate(
        [jnp.arange(records.shape[0], dtype=dtype) * (block * dt), jnp.full(1, cfg.t_final, dtype)]
    )
    return FTLE(
        exponent=jnp.where(n_live > 0, lg / t_live, jnp.nan),
        log_growth=jnp.concatenate([records, lg[None]]),
        t=t,
        horizon=horizon,
        status=state.status,
        plant_exponent=jnp.where(n_live > 0, plant_lg / t_live, jnp.nan),
        max_log_growth=max_growth,
    )


@functools.partial(jax.jit, static_argnums=(0, 1))
def _single(cfg, record_every, gains, plant, model, hysteresis, x0, reference, key, *rest):
    return _ftle_run(cfg, record_every, gains, plant, model, hysteresis, x0, reference, key, *rest)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _batch(cfg, record_every, gains, plant, model, hysteresis, x0, reference, keys, *rest):
    def one(plant_i, hysteresis_i, x0_i, key_i):
        return _ftle_run(
            cfg, record_every, gains, plant_i, model, hysteresis_i, x0_i, reference, key_i, *rest
        )

    out = jax.vmap(one)(plant, hysteresis, x0, keys)
    return out._replace(t=out.t[0])  # the record times are common to all runs


def _options(tangent_seed, record_every, growth_limit, scales, gains, dtype):
    """Checked ``(tangent key, record_every, log(growth_limit), scales as arrays)``."""
    seed = check_int("tangent_seed", tangent_seed, "must be an integer in [0, 2**63)", 0, 2**63 - 1)
    record_every = check_int("record_every", record_every, "must be a positive integer", 1)
    limit = check_real(
        "growth_limit",
        growth_limit,
        "must be a finite number > 1 (an amplification)",
        lambda v: v > 1,
    )
    if not isinstance(scales, Scales):
        raise ValueError(f"scales must be a heli_jax.lyapunov.Scales, got {type(scales).__name__}")
    if scales.angle is None:
        scales = scales._replace(angle=output_bound(gains))
    resolved = {}
    for field, value in scales._asdict().items():
        label = f"scales.{field}"
        value = numeric_leaf(label, value)
        if np.shape(value) not in ((), (2,)) or (field == "other" and np.ndim(value)):
            expected = "()" if field == "other" else "() or (2,)"
            raise ValueError(f"{label} has shape {np.shape(value)}; expected {expected}")
        if not isinstance(value, jax.core.Tracer):
            array = np.asarray(value, float)
            if not np.all(np.isfinite(array) & (array > 0)):
                raise ValueError(f"{label}={array.tolist()} must be positive and finite")
        resolved[field] = jnp.asarray(value, dtype)
    return (
        jax.random.key(seed),
        record_every,
        jnp.log(jnp.asarray(limit, dtype)),
        Scales(**resolved),
    )


def lyapunov(
    gains=None,
    cfg: SimConfig = SimConfig(),
    *,
    plant=None,
    model=None,
    hysteresis=None,
    x0=None,
    reference=None,
    noise_key=None,
    tangent_seed: int = 0,
    record_every: int = RECORD_EVERY,
    growth_limit: float = GROWTH_LIMIT,
    scales: Scales = DEFAULT_SCALES,
) -> FTLE:
    """The largest finite-time Lyapunov exponent of one run (module docstring).

    Args:
      gains, cfg, plant, model, hysteresis, x0, reference, noise_key: the run, as for
        ``heli_jax.simulate`` (same defaults); ``cfg.t_final`` is the horizon T. With
        sensor noise, the exponent is that of the noise realisation of ``noise_key``.
      tangent_seed: seed of the random initial tangent (a unit vector in the scaled
        coordinates of ``scales``).
      record_every: periods between two samples of ``log_growth``.
      growth_limit: amplification (> 1) that defines ``horizon``.
      scales: typical magnitudes of the carry's components (``Scales``), the units of the
        tangent's norm.

    Returns:
      ``FTLE`` with scalar fields and ``log_growth``, ``t`` of ``ceil(n_steps /
      record_every) + 1`` samples.

    Raises:
      ValueError: naming the field, for invalid inputs (as ``simulate``) or options.
    """
    inputs = prepare_inputs(gains, cfg, plant, model, hysteresis, x0, reference, record=False)
    options = _options(tangent_seed, record_every, growth_limit, scales, inputs[0], cfg.dtype)
    key, record_every, *rest = options
    return _single(cfg, record_every, *inputs, noise_keys(cfg, noise_key), key, *rest)


def lyapunov_batch(
    gains,
    cfg: SimConfig,
    *,
    plant,
    hysteresis,
    x0,
    noise_key=None,
    model=None,
    reference=None,
    tangent_seed: int = 0,
    record_every: int = RECORD_EVERY,
    growth_limit: float = GROWTH_LIMIT,
    scales: Scales = DEFAULT_SCALES,
) -> FTLE:
    """``lyapunov`` of n scenarios, vectorised (and sharded) as ``simulate_batch`` runs them.

    Args:
      gains: shared controller constants (unbatched).
      cfg: static settings (the program is compiled once per ``cfg`` and ``record_every``).
      plant: true plants, every field with a leading axis n.
      hysteresis: true hysteresis, every field (n,) or (n, 2).
      x0: (n, 4) or (n, n_states) initial states.
      noise_key: sensor-noise seeds as for ``simulate_batch`` (an (n,) array of keys, or one
        int / key from which run i gets ``fold_in(key, i)``); unused without noise.
      model, reference: shared, as for ``simulate_batch``.
      tangent_seed, record_every, growth_limit, scales: as for ``lyapunov``; every run
        starts from the same initial tangent, so run i's result is that of ``lyapunov`` on
        scenario i.

    Returns:
      ``FTLE`` with fields (n,), ``log_growth`` (n, n_records) and ``t`` (n_records,).

    Raises:
      ValueError: naming the field, for invalid inputs or options.
    """
    shape = jnp.shape(x0)
    if len(shape) != 2:
        raise ValueError(f"x0 has shape {tuple(shape)}; expected (n, 4) or (n, n_states)")
    n = shape[0]
    gains, plant, model, hysteresis, x0, reference = prepare_inputs(
        gains, cfg, plant, model, hysteresis, x0, reference, batch_shape=(n,)
    )
    key, record_every, *rest = _options(
        tangent_seed, record_every, growth_limit, scales, gains, cfg.dtype
    )
    keys = noise_keys(cfg, noise_key, n)
    devices = shard_devices(gains, plant, model, hysteresis, x0, reference, keys, rest)
    n_pad = padded_size(n, 1 if devices is None else len(devices))
    plant, hysteresis, x0, keys = jax.tree.map(
        lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], n_pad - n, axis=0)]),
        (plant, hysteresis, x0, keys),
    )
    if devices is not None:
        (plant, hysteresis, x0, keys), (gains, model, reference, key, rest) = place_batch(
            devices, (plant, hysteresis, x0, keys), (gains, model, reference, key, rest)
        )
    out = _batch(
        cfg, record_every, gains, plant, model, hysteresis, x0, reference, keys, key, *rest
    )
    return out._replace(**{f: getattr(out, f)[:n] for f in FTLE._fields if f != "t"})
