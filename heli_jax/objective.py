"""Tuning objective: a per-run cost from a ``Summary`` and its aggregate over a batch.

Per run (axes i = pitch, yaw; every term dimensionless):

    J = w_track   sum_i (rms z1_i / q_i)^2                         tracking
      + w_effort  sum_i (rms u_i / u_ref)^2                        control effort
      + w_chatter sum_i (mean |du_i| / u_ref)^2                    chattering
      + w_sat     sum_i sat_time_i / t_final                       time at the limit
      + w_bound   sum_i relu(max|z1_i| / q_i - m)^2 / (1 - m)^2    nearing the bound
      + w_violate [status != 0]                                    violation / divergence

``u_ref`` is the voltage limit ``u_max`` (24 V by default where the loop has none).
The saturation and violation terms are counts: their gradient is zero, the other
terms carry the gradient. A failed run's statistics are those of its frozen
trajectory (state held, reference moving on), finite by construction: J stays finite
and a failure costs far more than ``w_violate``, the more the earlier it fails.

Aggregates over n runs: ``"mean"``; ``"cvar"``, CVaR_beta, the mean of the
``ceil((1 - beta) n)`` largest costs (the expected cost in the worst (1 - beta)
tail); ``"smooth_max"``, ``tau log mean exp(J / tau)``, between the mean
(``tau -> inf``) and the maximum (``tau -> 0``). ``mean_weight`` adds
``mean_weight * mean(J)`` to any of them (a tail measure alone ignores the typical run).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from heli_jax.batch import Summary
from heli_jax.checks import check_real

__all__ = ["CostWeights", "run_cost", "aggregate", "describe", "tail_size", "AGGREGATES"]

AGGREGATES = ("mean", "cvar", "smooth_max")


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights of the per-run cost (see the module docstring) and the batch aggregate.

    Attributes:
      tracking: ``w_track``.
      effort: ``w_effort``.
      chatter: ``w_chatter``.
      saturation: ``w_sat``.
      bound: ``w_bound``.
      bound_margin: ``m`` in (0, 1): the fraction of the bound q beyond which the peak
        error is penalised.
      violation: ``w_violate``.
      aggregate: one of ``AGGREGATES``.
      beta: CVaR level in (0, 1) (``"cvar"``).
      tau: temperature > 0 of ``"smooth_max"``.
      mean_weight: weight >= 0 of the added batch mean (0: the aggregate alone).
      u_ref: reference voltage (V) when the loop has no limit.
    """

    tracking: float = 10.0
    effort: float = 0.01
    chatter: float = 1.0
    saturation: float = 0.1
    bound: float = 1.0
    bound_margin: float = 0.5
    violation: float = 10.0
    aggregate: str = "cvar"
    beta: float = 0.9
    tau: float = 0.01
    mean_weight: float = 0.0
    u_ref: float = 24.0

    def __post_init__(self):
        for name in (
            "tracking",
            "effort",
            "chatter",
            "saturation",
            "bound",
            "violation",
            "mean_weight",
        ):
            check_real(
                f"weights.{name}",
                getattr(self, name),
                "must be a non-negative number",
                lambda v: v >= 0,
            )
        if not isinstance(self.aggregate, str) or self.aggregate not in AGGREGATES:
            raise ValueError(
                f"weights.aggregate={self.aggregate!r} is unknown; choose one of {AGGREGATES}"
            )
        for name, lo, hi in (("bound_margin", 0.0, 1.0), ("beta", 0.0, 1.0)):
            check_real(
                f"weights.{name}",
                getattr(self, name),
                f"must lie in ({lo:g}, {hi:g})",
                lambda v, lo=lo, hi=hi: lo < v < hi,
            )
        for name in ("tau", "u_ref"):
            check_real(
                f"weights.{name}", getattr(self, name), "must be a positive number", lambda v: v > 0
            )


def run_cost(summary: Summary, q, u_max: float | None, t_final: float, weights: CostWeights):
    """Per-run cost J (n,) (or () for an unbatched ``Summary``).

    Args:
      summary: per-run statistics, fields (n, 2) / (n,) or (2,) / ().
      q: (2,) output bounds (rad) that normalise the tracking error.
      u_max: the loop's voltage limit (V), or None (then ``weights.u_ref``).
      t_final: horizon (s).
      weights: ``CostWeights``.
    """
    q = jnp.asarray(q)
    u_ref = weights.u_ref if u_max is None else u_max
    near = jnp.maximum(summary.max_abs_z1 / q - weights.bound_margin, 0.0)
    terms = (
        weights.tracking * (summary.rms_z1 / q) ** 2
        + weights.effort * (summary.rms_u / u_ref) ** 2
        + weights.chatter * (summary.mean_abs_du / u_ref) ** 2
        + weights.saturation * summary.sat_time / t_final
        + weights.bound * (near / (1.0 - weights.bound_margin)) ** 2
    )
    failed = (summary.status != 0).astype(terms.dtype)
    return jnp.sum(terms, axis=-1) + weights.violation * failed


def aggregate(costs, weights: CostWeights):
    """The batch objective from per-run costs (n,): mean, CVaR_beta or smooth maximum, plus
    ``mean_weight`` times the mean."""
    costs = jnp.asarray(costs)
    return _tail(costs, weights) + weights.mean_weight * jnp.mean(costs)


def describe(weights: CostWeights) -> str:
    """The aggregate in words, e.g. ``"CVaR_0.9 + 3 x mean"``."""
    name = {
        "mean": "mean",
        "cvar": f"CVaR_{weights.beta:g}",
        "smooth_max": f"smooth max (tau {weights.tau:g})",
    }[weights.aggregate]
    return name + (f" + {weights.mean_weight:g} x mean" if weights.mean_weight else "")


def tail_size(n: int, beta: float) -> int:
    """Number of runs, ``ceil((1 - beta) n)`` (at least 1), whose mean is CVaR_beta."""
    return max(1, math.ceil((1.0 - beta) * n - 1e-9))


def _tail(costs, weights: CostWeights):
    if weights.aggregate == "mean":
        return jnp.mean(costs)
    if weights.aggregate == "cvar":
        return jnp.mean(jnp.sort(costs)[-tail_size(costs.shape[0], weights.beta) :])
    tau = weights.tau
    top = jnp.max(costs)
    return top + tau * jnp.log(jnp.mean(jnp.exp((costs - top) / tau)))
