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
import os
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from heli_jax.chunked import ChunkedJob, run_chunked
from heli_jax.config import SimConfig, check_int
from heli_jax.uncertainty import Uncertainty

__all__ = ["Sensitivity", "dgsm_indices", "sensitivity", "sobol_indices"]

NUM_RESAMPLES = 200
"""Bootstrap resamples of the confidence intervals (Sobol's and DGSM's)."""
CONF_LEVEL = 0.95
"""Confidence level of the intervals."""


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


def _salib():
    """SALib's Sobol sampler and analysis modules."""
    try:
        from SALib.analyze import sobol as analyze
        from SALib.sample import sobol as sample
    except ImportError as err:
        raise ValueError(
            f"Sobol indices need SALib ({err}): pip install 'heli-jax[sensitivity]'"
        ) from None
    return sample, analyze


def _saltelli(bounds, n: int, seed: int):
    """``(problem, design)``: SALib's problem of the box ``bounds`` (d, 2) and its Saltelli
    design of ``n`` base samples, (n (d + 2), d) points."""
    sample, _ = _salib()
    _power_of_two("n", n)
    bounds = np.asarray(bounds, float)
    problem = {
        "num_vars": len(bounds),
        "names": [f"x{j}" for j in range(len(bounds))],
        "bounds": bounds.tolist(),
    }
    return problem, sample.sample(problem, n, calc_second_order=False, seed=seed)


def _sobol(problem, design, values, seed, num_resamples, conf_level) -> SobolIndices:
    """SALib's indices of ``values`` (m,), the function at the points of ``design``."""
    _, analyze = _salib()
    values = np.asarray(values, float)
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
        # SALib draws its bootstrap from NumPy's global state for a falsy seed (0): a
        # SeedSequence is never falsy and seeds the generator default_rng(seed) would
        seed=np.random.SeedSequence(seed),
    )
    return SobolIndices(
        *(np.asarray(result[k], float) for k in ("S1", "S1_conf", "ST", "ST_conf")), values
    )


def sobol_indices(
    evaluate: Callable,
    bounds,
    n: int,
    *,
    seed: int = 0,
    num_resamples: int = NUM_RESAMPLES,
    conf_level: float = CONF_LEVEL,
) -> SobolIndices:
    """First-order and total Sobol indices of ``evaluate`` over the box ``bounds``.

    Args:
      evaluate: ``X (m, d) -> (m,)`` values at m points.
      bounds: (d, 2) lower and upper bound of each coordinate (uniform).
      n: base samples of the Saltelli design, a power of two: ``n (d + 2)`` evaluations.
      seed: the design's scrambling and the bootstrap's seed.
      num_resamples, conf_level: SALib's bootstrap.
    """
    problem, design = _saltelli(bounds, n, seed)
    return _sobol(problem, design, evaluate(design), seed, num_resamples, conf_level)


def _dgsm_sample(bounds, n: int, seed: int):
    """``(x, rng)``: ``n`` uniform points of the box ``bounds`` (d, 2), (n, d), and the
    generator that drew them (its bootstrap continues from it)."""
    check_int("n", n, "must be an integer >= 2", 2)
    bounds = np.asarray(bounds, float)
    rng = np.random.default_rng(seed)
    return bounds[:, 0] + (bounds[:, 1] - bounds[:, 0]) * rng.uniform(size=(n, len(bounds))), rng


def _dgsm(values, grads, bounds, rng, num_resamples, conf_level) -> DGSM:
    """The DGSM indices of the values (n,) and gradients (n, d) at ``_dgsm_sample``'s
    points, bootstrapped with its ``rng``."""
    n = len(values)
    values, grads = np.asarray(values, float), np.asarray(grads, float)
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
    bounds = np.asarray(bounds, float)
    width = bounds[:, 1] - bounds[:, 0]
    bound = width**2 * nu / (math.pi**2 * variance) if variance > 0 else np.full_like(nu, np.inf)
    return DGSM(nu, nu_conf, bound, variance, int(np.sum(~keep)))


def dgsm_indices(
    values_and_grads: Callable,
    bounds,
    n: int,
    *,
    seed: int = 0,
    num_resamples: int = NUM_RESAMPLES,
    conf_level: float = CONF_LEVEL,
) -> DGSM:
    """DGSM indices of a function from its exact gradients at ``n`` uniform points.

    Args:
      values_and_grads: ``X (n, d) -> (values (n,), gradients (n, d))``.
      bounds: (d, 2) bounds of each coordinate.
      n: the sample size.
      seed, num_resamples, conf_level: the sample's and the bootstrap's.
    """
    x, rng = _dgsm_sample(bounds, n, seed)
    return _dgsm(*values_and_grads(x), bounds, rng, num_resamples, conf_level)


def _erfinv(p: float) -> float:
    from scipy.special import erfinv

    return float(erfinv(p))


_STUDY = ChunkedJob("[sensitivity]", "study.json", "sensitivity study", "runs")
"""A sensitivity study as a chunked job (``heli_jax.chunked``): ``study.json``,
``chunks/``: the Saltelli design's chunks, then the DGSM sample's."""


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
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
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
      chunk: runs per compiled batch at most (the last padded), and per chunk file:
        programs compiled once (``worst_case.box_programs``).
      out_dir: if given, the study's folder: ``study.json`` (its spec, with the program
        fingerprint) and ``chunks/chunk_NNNNN.npz``, one checked file per chunk of the
        design, then of the DGSM sample, as it finishes (``heli_jax.chunked``).
      resume: continue the study held by ``out_dir``, computing only the chunks missing
        (or bad); the result is that of an uninterrupted study, bitwise.
      dry_run: every check, then None (a command checks before it writes).

    Raises:
      ValueError: a bad argument (named), an unknown spec, a box of zero width, an
        ``out_dir`` holding another study (or this one, without ``resume``).
    """
    from scipy.stats import spearmanr

    from heli_jax.worst_case import (
        box_job,
        box_programs,
        checked_search,
        chunk_layout,
        prepared_box,
        run_rows,
    )

    cfg, uncertainty, spec = checked_search(cfg, uncertainty, spec)
    _power_of_two("n", n)
    check_int("n_gradient", n_gradient, "must be an integer >= 2", 2)
    check_int("seed", seed, "must be a non-negative integer", 0)
    check_int("chunk", chunk, "must be a positive integer", 1)
    reference, inputs, box = prepared_box(gains, cfg, uncertainty, reference, model)
    if dry_run:
        return None
    programs = box_programs(cfg, uncertainty, spec, masked=False)
    bounds = np.stack([-box.half_width, box.half_width], axis=1)
    problem, design = _saltelli(bounds, n, seed)
    x_grad, rng = _dgsm_sample(bounds, n_gradient, seed)
    batch, sizes = chunk_layout(len(design), chunk)
    batch_grad, sizes_grad = chunk_layout(n_gradient, chunk)

    def compute(c):
        """Chunk c: of the design (values, outside the assumptions), then of the DGSM
        sample (values, gradients)."""
        if c < len(sizes):
            values, valid = run_rows(programs.forward, design, c * batch, batch, seed, cfg, inputs)
            return {"values": values, "outside": ~valid}
        start = (c - len(sizes)) * batch_grad
        (values, _), grads = run_rows(
            programs.gradient, x_grad, start, batch_grad, seed, cfg, inputs
        )
        return {"values": values, "grads": grads}

    out = None if out_dir is None else Path(out_dir)
    options = {"n": n, "n_gradient": n_gradient, "seed": seed, "chunk": chunk}
    job = (
        {}
        if out is None
        else box_job(programs, cfg, uncertainty, spec, reference, inputs, box, options)
    )
    chunks = run_chunked(
        _STUDY, job, out, sizes + sizes_grad, compute, resume=resume, progress=False
    )
    parts = chunks.parts
    values = np.concatenate([p["values"] for p in parts[: len(sizes)]])
    n_outside = int(sum(np.sum(p["outside"]) for p in parts[: len(sizes)]))
    sobol = _sobol(problem, design, values, seed, NUM_RESAMPLES, CONF_LEVEL)
    gradient = parts[len(sizes) :]
    dgsm = _dgsm(
        np.concatenate([p["values"] for p in gradient]),
        np.concatenate([p["grads"] for p in gradient]),
        bounds,
        rng,
        NUM_RESAMPLES,
        CONF_LEVEL,
    )
    constant = np.ptp(dgsm.nu) == 0 or np.ptp(sobol.ST) == 0
    rho = math.nan if constant else float(spearmanr(dgsm.nu, sobol.ST).statistic)
    runs = len(sobol.values) + n_gradient
    return Sensitivity(box.names, sobol, dgsm, rho, runs, n_outside)
