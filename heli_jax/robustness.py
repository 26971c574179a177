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
import math
import os
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from heli_jax.config import SimConfig, check_int
from heli_jax.controller import Gains
from heli_jax.controllers import CONTROLLERS, PAPER_CONTROLLERS, spec_of
from heli_jax.montecarlo import N_RECORD, _check_args, monte_carlo, plan_study
from heli_jax.outputs import atomic_write_text, claim_folder, claim_output, write_metadata
from heli_jax.plant import PlantParams, nominal_plant
from heli_jax.plotting import (
    plot_controller_comparison,
    plot_failure_vs_level,
    plot_histograms,
    plot_quantile_bands,
    save_figure,
)
from heli_jax.progress import note
from heli_jax.reference import SineReference, initial_angles
from heli_jax.report import SUMMARY_COLUMNS, report_markdown, study_statistics, uncertain_lines
from heli_jax.rollout import check_loop, output_bound, prepare_inputs
from heli_jax.uncertainty import Uncertainty, sample_scenarios

__all__ = ["robustness_study"]

MAX_SWEEP_LEVEL = 10.0
"""Sweep levels lie in [0, MAX_SWEEP_LEVEL): each names its folder ``level_NNNN`` in per
mille (four digits)."""


def _level_folder(level: float) -> str:
    return f"sweep/level_{round(1000 * level):04d}"


def _check_sweep(sweep_levels, sweep_runs) -> list[float] | None:
    """The sweep levels as floats, checked: finite, in [0, MAX_SWEEP_LEVEL), and naming
    distinct folders (two levels that round to the same per mille are refused)."""
    if sweep_runs is not None:
        check_int("sweep_runs", sweep_runs, "must be a positive integer, at most 2**32", 1, 2**32)
    if sweep_levels is None:
        return None
    rule = f"must be a non-empty list of finite levels in [0, {MAX_SWEEP_LEVEL:g})"
    try:
        given = list(sweep_levels)
        levels = [float(lv) for lv in given if not isinstance(lv, str | bytes | bool)]
        levels = levels if len(levels) == len(given) else None  # text or booleans
    except (TypeError, ValueError):
        levels = None
    if not levels or not all(math.isfinite(lv) and 0 <= lv < MAX_SWEEP_LEVEL for lv in levels):
        shown = sweep_levels if levels is None else levels
        raise ValueError(f"sweep_levels={shown!r} {rule}")
    seen: dict[str, float] = {}
    for level in levels:
        folder = _level_folder(level)
        if folder in seen:
            raise ValueError(
                f"sweep_levels={levels!r}: levels {seen[folder]!r} and {level!r} both make "
                f"{folder} (levels are named in per mille); give distinct levels"
            )
        seen[folder] = level
    return levels


def _check_study(seed: int, n_runs: int, gains, cfg: SimConfig, uncertainty, chunk_size) -> None:
    """The checks ``monte_carlo`` makes before it writes, for one study of the run: the
    arguments, then gains, configuration and initial-state range on one drawn scenario."""
    _check_args(seed, n_runs, chunk_size, 0, gains, cfg)
    if not isinstance(uncertainty, Uncertainty):
        raise ValueError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
    reference = SineReference()
    probe = sample_scenarios(
        seed,
        np.arange(1),
        uncertainty.for_plant(cfg.plant_model, cfg.actuator),
        plant=nominal_plant(cfg.plant_model, PlantParams()),
        q=np.asarray(output_bound(gains)),
        x_d0=initial_angles(reference),
        plant_model=cfg.plant_model,
        actuator=cfg.actuator,
    )
    model = PlantParams()
    prepare_inputs(
        gains, cfg, probe.plant, model, probe.hysteresis, probe.x0, reference, batch_shape=(1,)
    )
    check_loop(gains, cfg)  # the controller's and plant's code, traced abstractly


def _check_folder(folder: Path, seed, n_runs, gains, cfg, uncertainty, chunk_size, resume):
    """Refuse now (``outputs.claim_folder`` without writing) a study folder that its
    ``monte_carlo`` would refuse later, after other studies of the run were written."""
    if not (folder / "study.json").exists():
        return
    plan = plan_study(
        seed,
        n_runs,
        gains,
        cfg,
        uncertainty,
        chunk_size,
        model=None,
        plant=None,
        reference=None,
        out_dir=folder,
        n_record=N_RECORD,
        devices=None,
    )
    started = any((folder / "chunks").glob("chunk_*.npz"))
    claim_folder(folder, "study.json", plan.spec, resume, started, "study", write=False)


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
      progress: progress lines on stderr (``heli_jax.progress``).

    Every study of the run (main, sweep levels, controllers) is checked before the first
    file is written; ``out_dir`` is then claimed (``outputs.claim_output``, command
    ``montecarlo``): a folder of another command or of another main study is refused.

    Returns:
      The dict written to ``robustness.json``.
    """
    if jax.process_count() > 1 and (sweep_levels is not None or compare):
        raise ValueError("a multi-process run supports the main study only (no sweep, compare)")
    uncertainty = Uncertainty() if uncertainty is None else uncertainty
    _check_study(seed, n_runs, gains, cfg, uncertainty, chunk_size)
    sweep_levels = _check_sweep(sweep_levels, sweep_runs)
    # every study of the run: (folder under out_dir, configuration, uncertainty, runs)
    studies = [("study", cfg, uncertainty, n_runs)]
    if sweep_levels is not None:
        base = max(d.scale for _, d in (*uncertainty.plant, *uncertainty.hysteresis)) or 1.0
        runs = n_runs if sweep_runs is None else sweep_runs
        _check_args(seed, runs, chunk_size, 0, gains, cfg)
        levels = {level: uncertainty.scaled(level / base) for level in sweep_levels}
        studies += [(_level_folder(v), cfg, levels[v], runs) for v in sweep_levels]
    if compare:
        for name in PAPER_CONTROLLERS:
            if CONTROLLERS[name] is not cfg.controller:
                other = dataclasses.replace(cfg, controller=name)
                _check_study(seed, n_runs, gains, other, uncertainty, chunk_size)
                studies.append((f"controllers/{name}", other, uncertainty, n_runs))
    main_study = {
        "seed": seed,
        "n_runs": n_runs,
        "chunk_size": chunk_size,
        "sim_config": cfg,
        "gains": gains,
        "uncertainty": uncertainty.describe(),
    }
    out = Path(out_dir)
    for sub, config, unc, runs in studies:  # a study that would be refused: before any write
        _check_folder(out / sub, seed, runs, gains, config, unc, chunk_size, resume)
    out = claim_output(out_dir, "montecarlo", main_study, resume=resume, what="study")

    def study(sub: str, config: SimConfig, unc: Uncertainty, runs: int):
        note(f"[robustness] {sub}: {runs} runs, controller {config.controller.name}", progress)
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
    title = (
        f"controller {spec_of(cfg.controller)} on plant {spec_of(cfg.plant_model)}, "
        f"{n_runs} runs, seed {seed}"
    )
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
    report += "\n" + uncertain_lines(uncertainty.for_plant(cfg.plant_model, cfg.actuator)) + "\n"

    if sweep_levels is not None:
        rows = []
        for level in sweep_levels:
            r = study(_level_folder(level), cfg, levels[level], runs)
            rows.append({"level": level, **stats_of(r)})
        result["sweep"] = rows
        save_figure(
            plot_failure_vs_level(
                [r["level"] for r in rows],
                [r["p_fail"] for r in rows],
                [r["p_fail_ci95"] for r in rows],
                f"{spec_of(cfg.controller)}, {runs} runs per level",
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
            "| median peak abs u (V) | median RMS u (V) | median fraction of time at the limit |\n"
            "|---|---|---|---|---|---|---|\n"
        )
        for name, s in rows.items():
            report += (
                f"| {name} | {s['n_failed']} | {_cell(s, 'rms_z1_over_q', 1, '.3f')} "
                f"| {_cell(s, 'rms_z1_over_q', 2, '.3f')} | {_cell(s, 'max_abs_u', 1, '.1f')} "
                f"| {_cell(s, 'rms_u', 1, '.2f')} | {_cell(s, 'sat_fraction', 1, '.3f')} |\n"
            )

    report += "\n## Columns of summary.csv\n\n" + "\n".join(SUMMARY_COLUMNS) + "\n"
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
