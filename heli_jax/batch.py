"""Batched rollout with statistics accumulated inside the scan (memory independent of T).

``simulate_batch`` runs n scenarios that share the gains, the controller's nominal
model and the reference, and differ in the true plant, the hysteresis and the
initial state. Each run accumulates its own statistics in the scan carry; a
decimated trajectory can be recorded for quantile bands. Runs are independent
lanes of one vectorised program: a run that fails is flagged and frozen and never
changes another run's numbers.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from heli_jax.config import SimConfig
from heli_jax.controller import Gains
from heli_jax.rollout import (
    LANES,
    closed_loop,
    noise_keys,
    output_bound,
    prepare_inputs,
    scan_periods,
)

__all__ = ["Summary", "simulate_batch", "padded_size", "summary_rollout"]


class Summary(NamedTuple):
    """Per-run statistics over the whole horizon (leading axis n = runs).

    For a failed run (``status != 0``) the statistics include the frozen part of
    the horizon (state held at its last valid value); they stay finite.
    """

    rms_z1: ArrayLike
    """(n, 2) RMS tracking error over [0, t_final] (rad)."""
    max_abs_z1: ArrayLike
    """(n, 2) peak |z1| (rad)."""
    max_abs_z1_settled: ArrayLike
    """(n, 2) peak |z1| over the second half of the horizon, the samples at t_k >= t_final
    / 2 (rad): what is left once the loop has settled (the ``settle`` spec)."""
    rms_u: ArrayLike
    """(n, 2) RMS command (V)."""
    max_abs_u: ArrayLike
    """(n, 2) peak |u| (V), after saturation."""
    sat_time: ArrayLike
    """(n, 2) time the applied command spent at the voltage limit (s); 0 without a limit."""
    mean_abs_du: ArrayLike
    """(n, 2) mean |u_k - u_(k-1)| over the applied commands k = 0..n_steps-1, with
    u_(-1) = 0 (V per period): a measure of chattering (a period-2 oscillation between the
    limits gives ~u_max, smooth tracking of Section IV's sine ~1e-3)."""
    status: ArrayLike
    """(n,) int32, see ``heli_jax.STATUS``."""
    t_fail: ArrayLike
    """(n,) failure time (s), +inf for runs that never failed."""


class _Acc(NamedTuple):
    sum_z1sq: ArrayLike
    max_z1: ArrayLike
    max_z1_settled: ArrayLike
    sum_usq: ArrayLike
    max_u: ArrayLike
    n_sat: ArrayLike
    sum_du: ArrayLike
    soft_z1: ArrayLike = None
    """(2,) with ``soft_max``: sum_t exp((|z1(t)| - max_z1) / tau), the running max
    factored out (``_soft_add``)."""
    soft_z1_settled: ArrayLike = None
    """(2,) the same over the settled samples, against ``max_z1_settled``."""


def _soft_add(total, peak, new_peak, value, tau):
    """``sum exp((a - new_peak) / tau)`` over the samples a so far and ``value``, from the sum
    ``total`` against the previous ``peak``: the log-sum-exp kept without overflow."""
    return total * jnp.exp((peak - new_peak) / tau) + jnp.exp((value - new_peak) / tau)


def simulate_batch(
    gains: Gains,
    cfg: SimConfig,
    *,
    plant,
    hysteresis,
    x0,
    model=None,
    reference=None,
    record_every: int | None = None,
    noise_key=None,
):
    """Simulate n scenarios and return their per-run ``Summary``.

    Args:
      gains: shared controller constants (unbatched; may be traced): ``Gains``, or the
        baseline's gains for ``cfg.controller`` in ``"lqr"``, ``"pd"``, ``"smc"``.
      cfg: static settings.
      plant: true plants, every field with a leading axis n.
      hysteresis: true hysteresis, every field (n,) or (n, 2).
      x0: (n, 4) initial states.
      model: the controller's nominal model (unbatched), Table I by default.
      reference: shared reference (unbatched), ``SineReference()`` by default.
      record_every: if set, also return the decimated trajectory: samples
        ``z1``, ``u`` at ``t = j * record_every * dt``.
      noise_key: sensor-noise seeds (with ``cfg.hardware`` noise only): an (n,) array of
        keys, one per run, or one int / key from which run i gets ``fold_in(key, i)``
        (default seed 0).

    Returns:
      ``Summary``, or ``(Summary, (t (T',), z1 (n, T', 2), u (n, T', 2)))`` with
      ``record_every``. The batch is padded internally to ``padded_size(n, D)`` runs (see
      there); the padding is dropped from the result.

    With several local devices (``jax.local_devices()``, one per CPU core by default, see
    ``heli_jax.devices``), the D devices each run an equal share of the padded batch
    (``jax.sharding``: per-run inputs split along the runs, shared ones replicated), and
    the arrays returned are committed to those devices; the numbers are bitwise those of
    one device. Called with traced inputs (under ``jax.jit``, ``jax.grad``, ``jax.vmap``...)
    the batch is not sharded (D = 1): it runs where the enclosing transformation places
    it (and XLA compiles it as part of that program).
    """
    n = _batch_size(x0)
    if record_every is not None and not (isinstance(record_every, int) and record_every >= 1):
        raise ValueError(f"record_every={record_every!r} must be a positive integer or None")
    gains, plant, model, hysteresis, x0, reference = prepare_inputs(
        gains, cfg, plant, model, hysteresis, x0, reference, batch_shape=(n,)
    )
    keys = noise_keys(cfg, noise_key, n)
    from heli_jax.devices import place_batch, shard_devices

    devices = shard_devices(gains, plant, model, hysteresis, x0, reference, keys)
    n_pad = padded_size(n, 1 if devices is None else len(devices))
    plant, hysteresis, x0, keys = _pad_runs((plant, hysteresis, x0, keys), n_pad)
    if devices is not None:
        (plant, hysteresis, x0, keys), (gains, model, reference) = place_batch(
            devices, (plant, hysteresis, x0, keys), (gains, model, reference)
        )
    out = _batch_rollout(cfg, record_every, gains, plant, model, hysteresis, x0, reference, keys)
    if record_every is None:
        return _first_runs(out, n)
    summary, (t, z1, u) = out
    summary, z1, u = _first_runs((summary, z1, u), n)
    return summary, (t, z1, u)


@functools.partial(jax.jit, static_argnums=1)
def _pad_runs(tree, n_pad: int):
    """Every leaf of ``tree`` (leading axis n) padded to ``n_pad`` rows by repeating its
    last: one program for the whole tree, not one per leaf."""
    return jax.tree.map(
        lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], n_pad - a.shape[0], axis=0)]), tree
    )


@functools.partial(jax.jit, static_argnums=1)
def _first_runs(tree, n: int):
    """The first ``n`` rows of every leaf of ``tree``, in one program."""
    return jax.tree.map(lambda a: a[:n], tree)


def padded_size(n: int, devices: int = 1) -> int:
    """Smallest multiple of ``LANES * devices`` that holds n runs.

    XLA's CPU code handles the runs of a batch in SIMD groups and the remainder that
    does not fill a group with other instructions, which round differently in the last
    bit. Padding every device's share to whole groups puts every run in a full group,
    so a run's numbers are bitwise the same whatever the batch size, chunk size or
    device count. (A saturated, chattering loop would otherwise amplify a last-bit
    difference to visible ones within a second.)
    """
    group = LANES * devices
    return -(-n // group) * group


def _batch_size(x0) -> int:
    shape = jnp.shape(x0)
    if len(shape) != 2 or shape[1] != 4:
        raise ValueError(f"x0 has shape {tuple(shape)}; expected (n, 4)")
    return shape[0]


@functools.partial(jax.jit, static_argnums=(0, 1))
def _batch_rollout(
    cfg: SimConfig, record_every, gains, plant, model, hysteresis, x0, reference, noise_key=None
):
    def one(plant_i, hysteresis_i, x0_i, key_i):
        return summary_rollout(
            cfg,
            gains,
            plant_i,
            model,
            hysteresis_i,
            x0_i,
            reference,
            key_i,
            record_every=record_every,
        )

    out = jax.vmap(one)(plant, hysteresis, x0, noise_key)
    if record_every is None:
        return out
    summary, (t, z1, u) = out
    return summary, (t[0], z1, u)  # the sample times are common to all runs


def summary_rollout(
    cfg: SimConfig,
    gains,
    plant,
    model,
    hysteresis,
    x0,
    reference,
    noise_key=None,
    *,
    record_every: int | None = None,
    checkpoint_every: int | None = None,
    truncate_every: int | None = None,
    soft_max: float | None = None,
):
    """One run's ``Summary`` (unbatched fields) from prepared inputs (``prepare_inputs``).

    The building block of ``simulate_batch`` (which ``vmap``s it) and of gradient-based
    tuning. Two static options shape reverse-mode differentiation and leave the values
    unchanged (bitwise, for B >= 2):

    * ``checkpoint_every = B``: the scan runs as ``ceil(T / B)`` blocks of B periods, each
      under ``jax.checkpoint`` (and each period within it); the backward pass stores the
      loop state at block boundaries, recomputes one block at a time storing the loop
      state of each of its periods, and recomputes each period's intermediates in its
      backward step, so memory grows like ``T / B + B`` loop states instead of T steps'
      intermediates (B ~ sqrt(T) is the usual choice). With B = 1, XLA inlines the
      one-period blocks and may round the reference samples differently in the last bit.
    * ``truncate_every = W``: truncated backpropagation through time. The gradient does not
      flow through the loop state across the boundaries ``t = j W dt``, j >= 1
      (``stop_gradient`` on the carry); each window still sees the gains directly, and
      the first one the initial state's dependence on them (``omega_hat0``...). It
      bounds the growth of gradients in a loop whose linearisation is unstable (a
      saturated, chattering loop) at the price of a bias.

    Args:
      cfg: static settings.
      gains, plant, model, hysteresis, x0, reference: one scenario, prepared.
      noise_key: the run's sensor-noise key (with ``cfg.hardware`` noise only).
      record_every: also return ``(t, z1, u)`` sampled every ``record_every`` periods;
        not combined with the two gradient options.
      soft_max: a temperature T > 0 (a fraction of the bound q, ``output_bound(gains)``):
        also return the ``Summary`` whose peaks ``max_abs_z1`` and ``max_abs_z1_settled``
        are smooth, the log-sum-exp ``tau log sum_t exp(|z1_i(t)| / tau)`` over the same
        samples with ``tau = T q_i``: a surrogate of the peak that is >= it and within
        ``tau log(n_samples)`` of it, whose gradient weighs every sample within a few tau
        of the peak instead of the peak's sample alone (a worst-case search's surrogate,
        ``heli_jax.worst_case``). The other fields are the exact ones.

    Returns:
      ``Summary`` with scalar / (2,) fields, or ``(Summary, record)``, or with
      ``soft_max`` ``(Summary, smooth Summary)``.
    """
    dtype = jnp.dtype(cfg.dtype)
    init, inputs, step = closed_loop(cfg, gains, plant, model, hysteresis, reference, noise_key)
    n_samples = cfg.n_steps + 1
    zeros2 = jnp.zeros(2, dtype)
    u_lim = jnp.inf if cfg.u_max is None else cfg.u_max
    k_settled = -(-cfg.n_steps // 2)  # the first sample at t_k >= t_final / 2

    if soft_max is not None and (record_every is not None or not soft_max > 0):
        raise ValueError(f"soft_max={soft_max!r} must be > 0, and without record_every")
    tau = None if soft_max is None else soft_max * output_bound(gains).astype(dtype)

    def accumulate(carry, shared):
        state, acc = carry
        u_prev = state.u
        state, s = step(state, shared)
        k = shared.k
        valid = k < n_samples
        settled = valid & (k >= k_settled)
        applied = k < cfg.n_steps  # the command of the last sample is computed, not applied
        z1sq, usq, abs_z1 = s.z1**2, s.u**2, jnp.abs(s.z1)
        max_z1 = jnp.where(valid, jnp.maximum(acc.max_z1, abs_z1), acc.max_z1)
        max_z1_settled = jnp.where(
            settled, jnp.maximum(acc.max_z1_settled, abs_z1), acc.max_z1_settled
        )
        soft = {}
        if tau is not None:
            add = _soft_add(acc.soft_z1, acc.max_z1, max_z1, abs_z1, tau)
            add_settled = _soft_add(
                acc.soft_z1_settled, acc.max_z1_settled, max_z1_settled, abs_z1, tau
            )
            soft = {
                "soft_z1": jnp.where(valid, add, acc.soft_z1),
                "soft_z1_settled": jnp.where(settled, add_settled, acc.soft_z1_settled),
            }
        acc = _Acc(
            sum_z1sq=acc.sum_z1sq + jnp.where(valid, z1sq, 0.0),
            max_z1=max_z1,
            max_z1_settled=max_z1_settled,
            sum_usq=acc.sum_usq + jnp.where(valid, usq, 0.0),
            max_u=jnp.where(valid, jnp.maximum(acc.max_u, jnp.abs(s.u)), acc.max_u),
            n_sat=acc.n_sat + jnp.where(applied & (jnp.abs(s.u) >= u_lim), 1, 0),
            sum_du=acc.sum_du + jnp.where(applied, jnp.abs(s.u - u_prev), 0.0),
            **soft,
        )
        return (state, acc), s

    acc0 = _Acc(zeros2, zeros2, zeros2, zeros2, zeros2, jnp.zeros(2, jnp.int32), zeros2)
    if tau is not None:
        acc0 = acc0._replace(soft_z1=zeros2, soft_z1_settled=zeros2)
    carry0 = (init(x0), acc0)
    record = None
    if record_every is not None:
        if checkpoint_every is not None or truncate_every is not None:
            raise ValueError("record_every cannot be combined with checkpoint_every/truncate_every")
        (state, acc), record = scan_periods(
            accumulate, carry0, inputs, n_samples, record_every, first_only=True
        )
        record = (record.t, record.z1, record.u)
    else:
        state, acc = _scan_blocks(
            accumulate, carry0, inputs, n_samples, checkpoint_every, truncate_every
        )
    summary = Summary(
        rms_z1=jnp.sqrt(acc.sum_z1sq / n_samples),
        max_abs_z1=acc.max_z1,
        max_abs_z1_settled=acc.max_z1_settled,
        rms_u=jnp.sqrt(acc.sum_usq / n_samples),
        max_abs_u=acc.max_u,
        sat_time=acc.n_sat.astype(dtype) * cfg.dt,
        mean_abs_du=acc.sum_du / cfg.n_steps,
        status=state.status,
        t_fail=state.t_fail,
    )
    if tau is not None:
        smooth = summary._replace(
            max_abs_z1=acc.max_z1 + tau * jnp.log(acc.soft_z1),
            max_abs_z1_settled=acc.max_z1_settled + tau * jnp.log(acc.soft_z1_settled),
        )
        return summary, smooth
    return summary if record is None else (summary, record)


def _scan_blocks(accumulate, carry0, inputs, n_samples: int, checkpoint_every, truncate_every):
    """Run ``accumulate`` over k = 0..n_samples-1 (``rollout.scan_periods``, in blocks of
    ``checkpoint_every`` periods each under ``jax.checkpoint`` if set) with the truncation
    of ``summary_rollout``.

    Truncation is a select per period, ``state <- where(k = j W, stop_gradient(state),
    state)``: the same values, no cotangent across the boundary, no nested loop.
    """
    for name, value in (("checkpoint_every", checkpoint_every), ("truncate_every", truncate_every)):
        if value is not None and not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{name}={value!r} must be a positive integer or None")

    def period(carry, shared):
        if truncate_every is not None:
            state, acc = carry
            cut = (shared.k > 0) & (shared.k % truncate_every == 0)
            state = jax.tree.map(lambda a: jnp.where(cut, jax.lax.stop_gradient(a), a), state)
            carry = (state, acc)
        return accumulate(carry, shared)[0], None

    remat = checkpoint_every is not None
    return scan_periods(period, carry0, inputs, n_samples, checkpoint_every, remat=remat)[0]
