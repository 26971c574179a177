"""Robustness study: one Monte Carlo study with its report and plots, optionally a sweep
of the uncertainty level and a comparison of the paper's three controllers on the same
scenarios.

Layout of the output folder::

    report.md  robustness.json  metadata.json
    bands.png  histograms.png  [failure_vs_level.png]  [controllers.png]
    study/                      the main study (monte_carlo output, resumable)
    sweep/level_NNNN/           one study per uncertainty level, NNNN in per mille
    controllers/NAME/           one study per controller (with compare)
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path

import jax

from heli_jax.config import SimConfig
from heli_jax.controller import Gains
from heli_jax.controllers import CONTROLLERS, PAPER_CONTROLLERS
from heli_jax.montecarlo import _check_args, monte_carlo
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.plotting import (
    plot_controller_comparison,
    plot_failure_vs_level,
    plot_histograms,
    plot_quantile_bands,
    save_figure,
)
from heli_jax.report import report_markdown, study_statistics
from heli_jax.rollout import output_bound
from heli_jax.uncertainty import Uncertainty

__all__ = ["robustness_study"]


def _cell(stats: dict, key: str, level: int, fmt: str) -> str:
    """One quantile row ``[pitch, yaw]`` of ``study_statistics`` as a table cell; ``-`` when
    no run stayed ok."""
    values = stats[key][level] if stats[key] else ["-", "-"]
    return ", ".join(format(v, fmt) if isinstance(v, float) else v for v in values)


def robustness_study(
    out_dir: str | os.PathLike,
    *,
    seed: int = 0,
    n_runs: int = 1024,
    gains: Gains = Gains(),
    cfg: SimConfig = SimConfig(),
    uncertainty: Uncertainty | None = None,
    chunk_size: int | None = None,
    sweep_levels: Sequence[float] | None = None,
    sweep_runs: int | None = None,
    compare: bool = False,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run the studies and write the report and the figures into ``out_dir``.

    Args:
      out_dir: output folder.
      seed, n_runs, gains, cfg, uncertainty, chunk_size: the main study (see
        ``monte_carlo``).
      sweep_levels: relative uncertainty levels (e.g. 0, 0.1, ..., 0.5) at which to
        estimate the failure probability; each level scales every relative scale of
        ``uncertainty`` to that level (initial-state spread unchanged).
      sweep_runs: runs per sweep level (default ``n_runs``).
      compare: also run every controller of ``CONTROLLERS`` on the same scenarios.
      resume: resume every (sub)study found in ``out_dir``.
      progress: progress lines on stderr.

    Returns:
      The dict written to ``robustness.json``.
    """
    _check_args(seed, n_runs, chunk_size, 0, gains, cfg)
    if jax.process_count() > 1 and (sweep_levels is not None or compare):
        raise ValueError("a multi-process run supports the main study only (no sweep, compare)")
    uncertainty = Uncertainty() if uncertainty is None else uncertainty
    if sweep_levels is not None:
        bad = [lv for lv in sweep_levels if not lv >= 0.0]
        if bad or len(sweep_levels) == 0:
            raise ValueError(f"sweep_levels={list(sweep_levels)!r} must be non-negative levels")
    if sweep_runs is not None and sweep_runs <= 0:
        raise ValueError(f"sweep_runs={sweep_runs!r} must be a positive integer")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def study(sub: str, config: SimConfig, unc: Uncertainty, runs: int):
        if progress:
            print(f"[robustness] {sub}: {runs} runs, controller {config.controller}", flush=True)
        return monte_carlo(
            seed,
            runs,
            gains,
            config,
            unc,
            chunk_size,
            out_dir=out / sub,
            resume=resume and (out / sub / "study.json").exists(),
            progress=progress,
        )

    def stats_of(r):
        return study_statistics(
            r.summary, output_bound(gains), cfg.u_max, cfg.t_final, r.scenarios.in_assumptions
        )

    main = study("study", cfg, uncertainty, n_runs)
    if not main.complete:  # another process of a multi-process study will assemble it
        return {}
    stats = stats_of(main)
    title = f"{cfg.controller} controller, {n_runs} runs, seed {seed}"
    save_figure(
        plot_quantile_bands(
            main.t_record,
            main.z1_record,
            output_bound(gains),
            f"Tracking error across scenarios: {title}",
        ),
        out / "bands.png",
    )
    save_figure(
        plot_histograms(main.summary, output_bound(gains), cfg.u_max, cfg.t_final, title),
        out / "histograms.png",
    )
    result = {"main": stats}
    report = report_markdown(stats, f"Monte Carlo study: {title}")

    if sweep_levels is not None:
        runs = n_runs if sweep_runs is None else sweep_runs
        base = max(d.scale for _, d in (*uncertainty.plant, *uncertainty.hysteresis)) or 1.0
        rows = []
        for level in sweep_levels:
            r = study(
                f"sweep/level_{round(1000 * level):04d}",
                cfg,
                uncertainty.scaled(level / base),
                runs,
            )
            rows.append({"level": level, **stats_of(r)})
        result["sweep"] = rows
        save_figure(
            plot_failure_vs_level(
                [r["level"] for r in rows],
                [r["p_fail"] for r in rows],
                [r["p_fail_ci95"] for r in rows],
                f"{cfg.controller}, {runs} runs per level",
            ),
            out / "failure_vs_level.png",
        )
        report += "\n## Failure probability against the uncertainty level\n\n"
        report += (
            "| level | runs | failures | P(fail) | 95% interval | median RMS z1 / q "
            "| outside assumptions |\n|---|---|---|---|---|---|---|\n"
        )
        for r in rows:
            report += (
                f"| {r['level']:.0%} | {r['n_runs']} | {r['n_failed']} | "
                f"{r['p_fail']:.4f} | [{r['p_fail_ci95'][0]:.4f}, "
                f"{r['p_fail_ci95'][1]:.4f}] | {_cell(r, 'rms_z1_over_q', 1, '.3f')} "
                f"| {r['n_outside_assumptions']} |\n"
            )

    if compare:
        summaries, rows = {}, {}
        for name in PAPER_CONTROLLERS:
            r = (
                main
                if CONTROLLERS[name] is cfg.controller
                else study(
                    f"controllers/{name}",
                    dataclasses.replace(cfg, controller=name),
                    uncertainty,
                    n_runs,
                )
            )
            summaries[name] = r.summary
            rows[name] = stats_of(r)
        result["controllers"] = rows
        save_figure(
            plot_controller_comparison(
                summaries, output_bound(gains), f"Same {n_runs} scenarios, seed {seed}"
            ),
            out / "controllers.png",
        )
        report += "\n## The paper's controllers on the same scenarios\n\n"
        report += (
            "| controller | failures | median RMS z1 / q | 95% RMS z1 / q "
            "| median peak abs u (V) | median RMS u (V) | median time at the limit |\n"
            "|---|---|---|---|---|---|---|\n"
        )
        for name, s in rows.items():
            report += (
                f"| {name} | {s['n_failed']} | {_cell(s, 'rms_z1_over_q', 1, '.3f')} "
                f"| {_cell(s, 'rms_z1_over_q', 2, '.3f')} | {_cell(s, 'max_abs_u', 1, '.1f')} "
                f"| {_cell(s, 'rms_u', 1, '.2f')} | {_cell(s, 'sat_fraction', 1, '.3f')} |\n"
            )

    atomic_write_text(out / "robustness.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(out / "report.md", report)
    write_metadata(
        out,
        {
            "seed": seed,
            "n_runs": n_runs,
            "sim_config": cfg,
            "gains": gains,
            "uncertainty": uncertainty.describe(),
            "sweep_levels": sweep_levels,
            "sweep_runs": sweep_runs,
            "compare": compare,
        },
        seed=seed,
    )
    return result
