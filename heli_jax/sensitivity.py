"""Global sensitivity: which uncertain parameter matters for a specification's robustness.

Two estimates over the uncertainty box of ``worst_case.scenario_box`` (every uncertain plant
and hysteresis parameter and the initial angles, as coordinates ``xi_j`` in ``[-w_j, w_j]``):

* **Sobol indices** (variance-based): the first-order index ``S1_j`` (the share of the
  robustness's variance explained by ``xi_j`` alone) and the total index ``ST_j`` (with all
  its interactions), from SALib's Saltelli design of ``n`` base samples (``n (d + 2)``
  runs, simulated as batches) and its analysis, with bootstrap confidence intervals
  (``sobol_indices``). SALib is the method's reference implementation, used here rather
  than a copy of its estimators.
* **DGSM indices** (derivative-based global sensitivity measures, Sobol and Kucherenko):
  ``nu_j = E[(d r / d xi_j)^2]`` over the box, from the exact per-run gradient (one reverse
  pass per run through the checkpointed loop, ``dgsm_indices``), with a bootstrap
  interval, and the bound it gives on the total index, ``ST_j <= (2 w_j)^2 nu_j / (pi^2
  Var r)`` for a uniform coordinate. A differentiable simulator gets them from ``m``
  reverse passes instead of the ``m (d + 1)`` runs of finite differences.

``sensitivity`` runs both on the loop and reports the Spearman rank correlation of the
DGSM ranking with the Sobol total-index ranking. ``tests/test_sensitivity.py`` checks the
pipeline on the Ishigami function against its analytic indices first.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.config import SimConfig, check_int
from heli_jax.uncertainty import Uncertainty, in_assumptions
from heli_jax.user_code import user_call

__all__ = ["Sensitivity", "dgsm_indices", "sensitivity", "sobol_indices"]


class SobolIndices(NamedTuple):
    """``sobol_indices``'s result, every field (d,) but ``values``."""

    S1: np.ndarray
    S1_conf: np.ndarray
    """Half-widths of the bootstrap confidence intervals of ``S1`` (SALib's)."""
    ST: np.ndarray
    ST_conf: np.ndarray
    values: np.ndarray
    """(n (d + 2),) the function at the design's points."""


class DGSM(NamedTuple):
    """``dgsm_indices``'s result, every field (d,) but ``variance``."""

    nu: np.ndarray
    """E[(df/dx_j)^2] over the box."""
    nu_conf: np.ndarray
    """Half-widths of the bootstrap confidence intervals of ``nu``."""
    bound: np.ndarray
    """(b_j - a_j)^2 nu_j / (pi^2 Var f): an upper bound on the total Sobol index of a
    uniform coordinate (Lamboni et al. 2013)."""
    variance: float
    """Var f over the same sample."""
    n_dropped: int
    """Points whose gradient was not finite (a run that left the model's domain), left out."""


class Sensitivity(NamedTuple):
    """What ``sensitivity`` returns: the indices of each box coordinate."""

    names: tuple
    """(d,) the coordinates (``plant.Jp``, ``hysteresis.k_l[0]``, ``x0.theta``, ...)."""
    sobol: SobolIndices
    dgsm: DGSM
    spearman: float
    """Spearman rank correlation of ``dgsm.nu`` with ``sobol.ST`` (nan if constant)."""
    runs: int
    """Forward runs of the Sobol design plus reverse passes of the DGSM sample."""
    n_outside: int
    """Runs of the design outside the model's assumptions (``Scenarios.in_assumptions``),
    simulated as drawn, as in a Monte Carlo study."""


def _power_of_two(name: str, n) -> None:
    check_int(name, n, "must be a power of two >= 2 (the Sobol sequence's balance)", 2)
    if n & (n - 1):
        raise ValueError(f"{name}={n} must be a power of two >= 2 (the Sobol sequence's balance)")


def sobol_indices(
    evaluate: Callable,
    bounds,
    n: int,
    *,
    seed: int = 0,
    num_resamples: int = 200,
    conf_level: float = 0.95,
) -> SobolIndices:
    """First-order and total Sobol indices of ``evaluate`` over the box ``bounds``.

    Args:
      evaluate: ``X (m, d) -> (m,)`` values at m points.
      bounds: (d, 2) lower and upper bound of each coordinate (uniform).
      n: base samples of the Saltelli design, a power of two: ``n (d + 2)`` evaluations.
      seed: the design's scrambling and the bootstrap's seed.
      num_resamples, conf_level: SALib's bootstrap.
    """
    try:
        from SALib.analyze import sobol as analyze
        from SALib.sample import sobol as sample
    except ImportError as err:
        raise ValueError(
            f"Sobol indices need SALib ({err}): pip install 'heli-jax[sensitivity]'"
        ) from None

    _power_of_two("n", n)
    bounds = np.asarray(bounds, float)
    problem = {
        "num_vars": len(bounds),
        "names": [f"x{j}" for j in range(len(bounds))],
        "bounds": bounds.tolist(),
    }
    design = sample.sample(problem, n, calc_second_order=False, seed=seed)
    values = np.asarray(evaluate(design), float)
    if values.shape != (len(design),) or not np.all(np.isfinite(values)):
        raise ValueError(
            f"evaluate must return {len(design)} finite values, got shape {values.shape}"
            + ("" if values.shape != (len(design),) else " with non-finite entries")
        )
    result = analyze.analyze(
        problem,
        values,
        calc_second_order=False,
        num_resamples=num_resamples,
        conf_level=conf_level,
        seed=seed,
    )
    return SobolIndices(
        *(np.asarray(result[k], float) for k in ("S1", "S1_conf", "ST", "ST_conf")), values
    )


def dgsm_indices(
    values_and_grads: Callable,
    bounds,
    n: int,
    *,
    seed: int = 0,
    num_resamples: int = 200,
    conf_level: float = 0.95,
) -> DGSM:
    """DGSM indices of a function from its exact gradients at ``n`` uniform points.

    Args:
      values_and_grads: ``X (n, d) -> (values (n,), gradients (n, d))``.
      bounds: (d, 2) bounds of each coordinate.
      n: the sample size.
      seed, num_resamples, conf_level: the sample's and the bootstrap's.
    """
    check_int("n", n, "must be an integer >= 2", 2)
    bounds = np.asarray(bounds, float)
    rng = np.random.default_rng(seed)
    x = bounds[:, 0] + (bounds[:, 1] - bounds[:, 0]) * rng.uniform(size=(n, len(bounds)))
    values, grads = (np.asarray(a, float) for a in values_and_grads(x))
    keep = np.all(np.isfinite(grads), axis=1) & np.isfinite(values)
    values, grads = values[keep], grads[keep]
    if len(values) < 2:
        raise ValueError(f"fewer than 2 of the n={n} points have a finite value and gradient")
    n = len(values)
    squares = grads**2
    nu = squares.mean(axis=0)
    resampled = squares[rng.integers(0, n, size=(num_resamples, n))].mean(axis=1)
    z = math.sqrt(2.0) * _erfinv(conf_level)
    nu_conf = z * resampled.std(axis=0, ddof=1)
    variance = float(values.var(ddof=1))
    width = bounds[:, 1] - bounds[:, 0]
    bound = width**2 * nu / (math.pi**2 * variance) if variance > 0 else np.full_like(nu, np.inf)
    return DGSM(nu, nu_conf, bound, variance, int(np.sum(~keep)))


def _erfinv(p: float) -> float:
    from scipy.special import erfinv

    return float(erfinv(p))


def sensitivity(
    gains=None,
    cfg: SimConfig | None = None,
    uncertainty: Uncertainty | None = None,
    spec="bound",
    *,
    n: int = 256,
    n_gradient: int = 256,
    seed: int = 0,
    chunk: int = 512,
    reference=None,
    model=None,
    dry_run: bool = False,
) -> Sensitivity | None:
    """Sobol and DGSM indices of ``spec``'s robustness over ``uncertainty``'s box for
    ``gains`` in the loop ``cfg`` (module docstring).

    Args:
      gains: the controller's gains (default: its defaults).
      cfg: the loop (default ``SimConfig(u_max=24.0)``).
      uncertainty: the box (default ``Uncertainty()``: +-20%); uniform or truncated normal
        coordinates (both over their box: Sobol and DGSM assume uniform inputs).
      spec: a ``Spec``, a name in ``SPECS`` or ``"package.module:attribute"``.
      n: base samples of the Saltelli design (a power of two): ``n (d + 2)`` runs.
      n_gradient: runs of the DGSM sample (one reverse pass each).
      seed: the design's, the DGSM sample's and the sensor noise's seed.
      chunk: runs per compiled batch at most (the last padded): programs compiled once.
      dry_run: every check, then None (a command checks before it writes).

    Raises:
      ValueError: a bad argument (named), an unknown spec, a box of zero width.
    """
    from heli_jax.batch import summary_rollout
    from heli_jax.uncertainty import scenario_noise_keys
    from heli_jax.worst_case import checked_search, prepared_box

    cfg, uncertainty, spec = checked_search(cfg, uncertainty, spec)
    _power_of_two("n", n)
    check_int("n_gradient", n_gradient, "must be an integer >= 2", 2)
    check_int("seed", seed, "must be a non-negative integer", 0)
    check_int("chunk", chunk, "must be a positive integer", 1)
    _, gains_p, model_p, ref_p, q, box = prepared_box(gains, cfg, uncertainty, reference, model)
    if dry_run:
        return None
    blocks = math.isqrt(cfg.n_steps) + 1
    noisy = cfg.hardware.noisy

    def robustness(xi, key):
        plant, hyst, x0 = box.scenario(xi)
        summary = summary_rollout(
            cfg, gains_p, plant, model_p, hyst, x0, ref_p, key, checkpoint_every=blocks
        )
        return user_call(spec, "robustness", spec, summary, q, cfg)

    def outside(xi):
        plant, hyst, _ = box.scenario(xi)
        return ~in_assumptions(plant, hyst, cfg.plant_model)

    axes = (0, 0 if noisy else None)
    forward = jax.jit(jax.vmap(lambda xi, key: (robustness(xi, key), outside(xi)), axes))
    gradient = jax.jit(jax.vmap(jax.value_and_grad(robustness), axes))

    def batched(program, x):
        """``program`` over the rows of x in chunks of ``chunk`` runs, or of all of them
        rounded up to 16 when fewer (the last chunk padded)."""
        out, size = [], min(chunk, -(-len(x) // 16) * 16)
        for start in range(0, len(x), size):
            rows = np.asarray(x[start : start + size])
            pad = np.concatenate([rows, np.repeat(rows[-1:], size - len(rows), 0)])
            index = start + np.arange(size)
            keys = scenario_noise_keys(seed, index) if noisy else None
            result = program(jnp.asarray(pad, cfg.dtype), keys)
            m = len(rows)
            out.append(jax.tree.map(lambda a: np.asarray(a)[:m], result))  # noqa: B023
        return jax.tree.map(lambda *parts: np.concatenate(parts), *out)

    bounds = np.stack([-box.half_width, box.half_width], axis=1)
    flagged = []

    def evaluate(x):
        values, out = batched(forward, x)
        flagged.append(int(np.sum(out)))
        return values

    sobol = sobol_indices(evaluate, bounds, n, seed=seed)
    dgsm = dgsm_indices(lambda x: batched(gradient, x), bounds, n_gradient, seed=seed)
    from scipy.stats import spearmanr

    constant = np.ptp(dgsm.nu) == 0 or np.ptp(sobol.ST) == 0
    rho = math.nan if constant else float(spearmanr(dgsm.nu, sobol.ST).statistic)
    runs = len(sobol.values) + n_gradient
    return Sensitivity(box.names, sobol, dgsm, rho, runs, flagged[0])
