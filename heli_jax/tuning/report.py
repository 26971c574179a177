"""The report of a finished tuning run: ``tuning_report`` draws its figures (objective
history, gain trajectories, validation bands with the initial and the tuned gains)
and writes ``tuning.md``; ``validation_statistics`` summarises a held-out Monte Carlo
validation of tuned gains (``tuning/validate.py``, ``tuning/validate_hardware.py``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from heli_jax.objective import aggregate, describe, run_cost
from heli_jax.outputs import atomic_write_text
from heli_jax.rollout import output_bound
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.estimators import Objective
from heli_jax.tuning.loop import TuneResult, natural


def tuning_report(result: TuneResult, config: TuneConfig, out_dir, reference=None) -> dict:
    """Figures and ``tuning.md`` for a finished tuning run in ``out_dir``.

    ``history.png`` (objective against iteration and compute), ``gains.png`` (per-gain
    trajectories), ``bands_initial.png`` / ``bands_tuned.png`` (5/50/95% bands of z1 on the
    validation scenarios with the initial and the tuned gains).

    Returns:
      ``{"initial": validation objective of the initial gains, "best": ..., "best_step":
      ...}`` (``best_step`` -1: the initial gains).
    """
    from heli_jax.batch import simulate_batch
    from heli_jax.plotting import (
        plot_gain_trajectories,
        plot_quantile_bands,
        plot_tuning_history,
        save_figure,
    )

    out = Path(out_dir)
    param = config.parametrisation
    rows = [r for r in result.history if r.get("validation") not in (None, "")]
    values = natural(param.init(config.initial), param, config.initial)
    start = dict(zip(param.labels(), values, strict=True))
    start |= {"validation": result.start_validation, "step": -1}
    best = min([*rows, start], key=lambda r: r["validation"])  # NaN: never the least
    save_figure(plot_tuning_history(result.history, "Tuning objective"), out / "history.png")
    scalars, groups = _split_labels(param)
    save_figure(plot_gain_trajectories(result.history, scalars, "Tuned gains"), out / "gains.png")
    objective = Objective(config, reference=reference)
    plant, hyst, x0, keys = objective.scenarios(
        config.validation_seed, np.arange(config.n_validation)
    )
    for name, gains in (("initial", config.initial), ("tuned", result.gains)):
        _, (t, z1, _) = simulate_batch(
            gains,
            config.sim,
            plant=plant,
            hysteresis=hyst,
            x0=x0,
            reference=reference,
            record_every=20,
            noise_key=keys,
        )
        save_figure(
            plot_quantile_bands(
                t,
                z1,
                np.asarray(output_bound(config.initial)),
                f"{name} gains, {config.n_validation} validation scenarios",
            ),
            out / f"bands_{name}.png",
        )
    lines = [
        "# Tuning run",
        "",
        f"Validation objective ({describe(config.weights)}, {config.n_validation} held-out "
        f"scenarios, seed {config.validation_seed}): {start['validation']:.4g} with the initial "
        f"gains, best {best['validation']:.4g} "
        + ("with the initial gains." if best is start else f"at step {best['step']}."),
        "",
        "| gain | initial | tuned |",
        "|---|---|---|",
    ]
    lines += [
        f"| {label} | {float(start[label]):.4g} | {float(best[label]):.4g} |" for label in scalars
    ]
    for name, labels in groups.items():
        first = np.array([float(start[label]) for label in labels])
        tuned = np.array([float(best[label]) for label in labels])
        change = np.abs(tuned - first).max()
        lines.append(
            f"| {name} ({len(labels)} entries, range) | {first.min():.4g} .. {first.max():.4g} "
            f"| {tuned.min():.4g} .. {tuned.max():.4g} (largest change {change:.3g}) |"
        )
    atomic_write_text(out / "tuning.md", "\n".join(lines) + "\n")
    return {"initial": start["validation"], "best": best["validation"], "best_step": best["step"]}


def _split_labels(param) -> tuple[list[str], dict[str, list[str]]]:
    """The labels of the scalar and per-axis fields (plotted, tabled one by one) and, by
    field, those of the larger ones (parameter groups, gain matrices: summarised)."""
    scalars, groups, labels = [], {}, iter(param.labels())
    for name in param.names:
        mine = [next(labels) for _ in range(math.prod(param.shape(name)))]
        if len(mine) <= 2:
            scalars += mine
        else:
            groups[name] = mine
    return scalars, groups


def validation_statistics(summary, q, sim, weights) -> dict:
    """Statistics of a held-out validation study under a tuning configuration's cost.

    Args:
      summary: the study's per-run ``Summary`` (n runs).
      q: (2,) output bound of the gains (rad).
      sim: the loop (``SimConfig``: its ``u_max`` and ``t_final``).
      weights: the per-run cost (``CostWeights``); CVaR is that of the tail alone (its
        ``beta``, no ``mean_weight``).

    Returns:
      JSON-able numbers: ``n_runs``, ``violations``, ``cvar``, ``mean_cost``,
      ``median_cost``, ``peak_u`` (V), and per axis [pitch, yaw] ``median_rms_z1``,
      ``p95_rms_z1`` (rad), ``median_rms_u`` (V), ``median_sat_time`` (s),
      ``median_sat_fraction`` (of ``t_final``), ``median_mean_abs_du`` (V); and
      ``median_rms_u_both``, the median of the per-run RMS of u over both axes (V).
    """
    s = summary
    costs = np.asarray(run_cost(s, np.asarray(q), sim.u_max, sim.t_final, weights))
    cvar = dataclasses.replace(weights, aggregate="cvar", mean_weight=0.0)
    rms_u = np.asarray(s.rms_u)
    sat_time = np.median(np.asarray(s.sat_time), axis=0)
    return {
        "n_runs": int(len(costs)),
        "violations": int(np.sum(np.asarray(s.status) != 0)),
        "cvar": float(aggregate(costs, cvar)),
        "mean_cost": float(np.mean(costs)),
        "median_cost": float(np.median(costs)),
        "median_rms_z1": np.median(np.asarray(s.rms_z1), axis=0).tolist(),
        "p95_rms_z1": np.quantile(np.asarray(s.rms_z1), 0.95, axis=0).tolist(),
        "peak_u": float(np.max(np.asarray(s.max_abs_u))),
        "median_rms_u": np.median(rms_u, axis=0).tolist(),
        "median_rms_u_both": float(np.median(np.sqrt(np.mean(rms_u**2, axis=1)))),
        "median_sat_time": sat_time.tolist(),
        "median_sat_fraction": (sat_time / sim.t_final).tolist(),
        "median_mean_abs_du": np.median(np.asarray(s.mean_abs_du), axis=0).tolist(),
    }
