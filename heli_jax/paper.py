"""Reproduction of the paper's Section IV (Fig. 2, Cases 1-3: Figs. 3, 4, 9, and Fig. 8) and of
its Section V experiments (Cases 1-2: Figs. 6, 7, 8) with the ``"hardware"`` preset."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from heli_jax.config import PRESETS, SimConfig, preset
from heli_jax.controller import Gains
from heli_jax.hysteresis import HysteresisParams, hysteresis_response
from heli_jax.metrics import metrics_markdown, trajectory_metrics
from heli_jax.outputs import atomic_write_text, claim_output, save_npz, write_metadata
from heli_jax.plotting import (
    plot_case,
    plot_error_comparison,
    plot_error_overlay,
    plot_hysteresis_loop,
    save_figure,
)
from heli_jax.progress import Progress, announce_run, echo
from heli_jax.reference import SineReference
from heli_jax.rollout import prepare_inputs, simulate

__all__ = ["PAPER_CASES", "HARDWARE_CASES", "reproduce_paper", "reproduce_hardware"]

PAPER_CASES = {
    "case1": ("proposed", "fig3_case1.png", "Case 1: proposed control (Fig. 3)"),
    "case2": (
        "no_hysteresis_comp",
        "fig4_case2.png",
        "Case 2: without hysteresis compensation (Fig. 4)",
    ),
    "case2b": (
        "no_compensation",
        "fig4b_case2_no_compensation.png",
        "Case 2, second reading: no compensation, omega_hat frozen (Fig. 4)",
    ),
    "case3": ("adaptive", "fig9_case3.png", "Case 3: adaptive control, no NN (Fig. 9)"),
}
"""Case name -> (controller, figure file, title). Case 2 ("without hysteresis
compensation") has two readings: ``case2`` drops the ``varpi_hat`` term, ``case2b`` also
freezes ``omega_hat`` (the estimate of the actuator's inverse slope) at its initial value."""

EARLY_WINDOW = 2.0
"""Start of the run (s) over which the input's oscillation is measured (Fig. 4 shows the
input of Case 2 oscillating at the start)."""

HARDWARE_CASES = {
    "case1": ("proposed", "fig6_case1_hardware.png", "Case 1: proposed control (Fig. 6)"),
    "case2": (
        "no_hysteresis_comp",
        "fig7_case2_hardware.png",
        "Case 2: without hysteresis compensation (Fig. 7)",
    ),
}
"""Section V's experiments: case name -> (controller, figure file, title)."""


def reproduce_paper(
    out_dir: str | os.PathLike,
    *,
    t_final: float = 20.0,
    dt: float = 1e-3,
    dtype: str = "float64",
    gains: Gains = Gains(),
    log: Callable[[str], None] = echo,
    progress: bool = True,
) -> dict:
    """Run the paper's simulation study and write its figures and metrics into ``out_dir``.

    Writes ``fig2_hysteresis.png``, ``fig3_case1.png``, ``fig4_case2.png``,
    ``fig4b_case2_no_compensation.png``, ``fig9_case3.png``, ``fig8_error_comparison.png``,
    ``metrics.md``, ``metrics.json``, ``trajectories.npz`` and ``metadata.json``.

    ``metrics.json`` also compares the two readings of Case 2 with Case 1 on Fig. 4's
    symptoms: the tracking error (peak, steady RMS) and the input's oscillation at the
    start, the mean ``|u_k - u_(k-1)|`` over the first ``EARLY_WINDOW`` s (V per period).

    Args:
      out_dir: output folder (created).
      t_final, dt, dtype: as in ``SimConfig``; the paper's are 20 s and (our gap
        default) 1 ms.
      gains: controller constants (default Section IV's).
      log: sink of the result lines (default ``progress.echo``: stdout).
      progress: progress over the cases on stderr (``heli_jax.progress``; for a long
        horizon a line with the estimated time first).

    Everything is checked (every case's configuration with ``gains``) before the first
    file is written; ``out_dir`` is claimed for ``paper`` (``outputs.claim_output``).

    The steady-state RMS error is taken over the second half of the horizon (10-20 s
    for the paper's 20 s).

    Returns:
      The metrics dict written to ``metrics.json``.
    """
    t_steady = t_final / 2
    configs = {
        name: SimConfig(t_final=t_final, dt=dt, controller=ctrl, dtype=dtype)
        for name, (ctrl, _, _) in PAPER_CASES.items()
    }
    for cfg in configs.values():  # check every case before writing anything
        prepare_inputs(gains, cfg, None, None, None, None, SineReference())
    config = {"cases": configs, "gains": gains, "reference": SineReference(), "t_steady": t_steady}
    out = claim_output(out_dir, "paper", {"preset": "ideal", **config})
    write_metadata(out, config)

    t_loop = np.linspace(0.0, 4.0 * np.pi / 2.3 * 2, 4001)
    u_loop = 5.5 * np.sin(2.3 * t_loop)
    fig = plot_hysteresis_loop(
        u_loop,
        {
            r"$k_v$ = 0.345 (Fig. 2)": hysteresis_response(u_loop, HysteresisParams(k_v=0.345)),
            r"$k_v$ = 2 (Section IV)": hysteresis_response(u_loop, HysteresisParams()),
        },
        r"Backlash-like hysteresis, $u = 5.5 \sin(2.3 t)$, $k_l$ = 1, $p_d$ = 3.1635",
    )
    save_figure(fig, out / "fig2_hysteresis.png")
    log(f"wrote {out / 'fig2_hysteresis.png'}")

    trajs, rows = {}, {}
    announce_run("[paper]", gains, configs["case1"], runs=len(configs), enabled=progress)
    with Progress("[paper]", len(configs), "cases", enabled=progress, warmup=False) as bar:
        for name, (_, fig_name, title) in PAPER_CASES.items():
            start = time.perf_counter()
            traj = simulate(gains, configs[name])
            rows[name] = trajectory_metrics(traj, t_steady)
            trajs[name] = traj
            save_figure(plot_case(traj, gains.q, title), out / fig_name)
            log(
                f"{name}: {time.perf_counter() - start:.1f} s, status "
                f"{rows[name]['status_text']}, wrote {out / fig_name}"
            )
            bar.update(1, note=name)

    save_figure(
        plot_error_comparison(
            {
                "with hysteresis compensation (Case 1)": trajs["case1"],
                "without hysteresis compensation (Case 2)": trajs["case2"],
            },
            gains.q,
            "Tracking error with and without hysteresis compensation (Fig. 8)",
        ),
        out / "fig8_error_comparison.png",
    )
    _save_trajectories(out, trajs)
    base = np.asarray(rows["case1"]["rms_z1_steady"])
    ratios = {
        name: (np.asarray(rows[name]["rms_z1_steady"]) / base).tolist()
        for name in ("case2", "case2b", "case3")
    }
    symptoms = {name: _fig4_symptoms(trajs[name], trajs["case1"]) for name in ("case2", "case2b")}
    result = {
        "cases": rows,
        "rms_z1_steady_ratio_to_case1": ratios,
        "case2_readings_against_case1": symptoms,
    }
    table = metrics_markdown({f"{n} ({PAPER_CASES[n][0]})": m for n, m in rows.items()}, t_steady)
    ratio_lines = "".join(
        f"- RMS z1 over {t_steady:g}-{t_final:g} s, {name} / case1: pitch {r[0]:.3f}, "
        f"yaw {r[1]:.3f}\n"
        for name, r in ratios.items()
    )
    symptom_lines = "".join(
        f"- {name} ({PAPER_CASES[name][0]}) / case1: peak |z1| pitch {r['max_abs_z1'][0]:.3f}, "
        f"yaw {r['max_abs_z1'][1]:.3f}; mean |du| over 0-{EARLY_WINDOW:g} s pitch "
        f"{r['early_du'][0]:.3f}, yaw {r['early_du'][1]:.3f}\n"
        for name, r in symptoms.items()
    )
    _write_metrics(out, result, table + "\n" + ratio_lines + symptom_lines, log)
    return result


def _early_du(traj, window: float = EARLY_WINDOW) -> np.ndarray:
    """(2,) mean ``|u_k - u_(k-1)|`` over the commands applied in ``t < window`` (V)."""
    t, u = np.asarray(traj.t), np.asarray(traj.u)
    early = u[t < window - 1e-12]
    return np.abs(np.diff(early, axis=0)).mean(axis=0)


def _fig4_symptoms(traj, case1) -> dict:
    """Ratios to Case 1 of the peak |z1| and of the early input oscillation, per axis."""
    peak = np.abs(np.asarray(traj.z1)).max(axis=0) / np.abs(np.asarray(case1.z1)).max(axis=0)
    return {
        "max_abs_z1": peak.tolist(),
        "early_du": (_early_du(traj) / _early_du(case1)).tolist(),
        "early_du_volts": _early_du(traj).tolist(),
    }


def reproduce_hardware(
    out_dir: str | os.PathLike,
    *,
    t_final: float = 20.0,
    dtype: str = "float64",
    gains: Gains = Gains(),
    log: Callable[[str], None] = echo,
    progress: bool = True,
) -> dict:
    """Section V's Cases 1-2 under the ``"hardware"`` preset, beside the ideal-sensing runs.

    Each case runs twice: with ``preset("hardware")`` (500 Hz, 24 V, delay, encoders,
    filtered-derivative rates, noise, disturbance; see ``config.PRESETS``) and with
    ``preset("ideal")`` (Section IV's loop). Writes ``fig6_case1_hardware.png``,
    ``fig7_case2_hardware.png``, ``fig8_error_comparison_hardware.png`` (Case 1 against
    Case 2 on hardware), ``ideal_vs_hardware.png``, ``metrics.md``, ``metrics.json``,
    ``trajectories.npz`` and ``metadata.json`` into ``out_dir``. ``log``, ``progress``, the
    checks and the claim of ``out_dir`` are as in ``reproduce_paper``.

    Returns:
      The metrics dict written to ``metrics.json``: ``cases`` keyed
      ``"<case> <preset>"`` and the hardware / ideal ratios of the steady RMS error.
    """
    t_steady = t_final / 2
    configs = {
        (name, kind): preset(kind, t_final=t_final, controller=ctrl, dtype=dtype)
        for name, (ctrl, _, _) in HARDWARE_CASES.items()
        for kind in ("ideal", "hardware")
    }
    for cfg in configs.values():  # check every case before writing anything
        prepare_inputs(gains, cfg, None, None, None, None, SineReference())
    config = {
        "cases": {f"{n} {k}": c for (n, k), c in configs.items()},
        "presets": PRESETS,
        "gains": gains,
        "reference": SineReference(),
        "t_steady": t_steady,
    }
    out = claim_output(out_dir, "paper", {"preset": "hardware", **config})
    write_metadata(out, config, seed=0)
    trajs, rows = {}, {}
    longest = max(configs.values(), key=lambda c: c.n_steps * c.n_substeps)
    announce_run("[paper]", gains, longest, runs=len(configs), enabled=progress, noise_key=0)
    with Progress("[paper]", len(configs), "cases", enabled=progress, warmup=False) as bar:
        for (name, kind), cfg in configs.items():
            start = time.perf_counter()
            traj = simulate(gains, cfg, noise_key=0)
            key = f"{name} {kind}"
            rows[key] = trajectory_metrics(traj, t_steady)
            trajs[key] = traj
            elapsed = time.perf_counter() - start
            message = f"{key}: {elapsed:.1f} s, status {rows[key]['status_text']}"
            if kind == "hardware":
                fig_name, title = HARDWARE_CASES[name][1:]
                save_figure(plot_case(traj, gains.q, f"{title}, hardware preset"), out / fig_name)
                message += f", wrote {out / fig_name}"
            log(message)
            bar.update(1, note=key)

    save_figure(
        plot_error_comparison(
            {
                "with hysteresis compensation (Case 1)": trajs["case1 hardware"],
                "without hysteresis compensation (Case 2)": trajs["case2 hardware"],
            },
            gains.q,
            "Tracking error with and without hysteresis compensation, hardware preset (Fig. 8)",
        ),
        out / "fig8_error_comparison_hardware.png",
    )
    save_figure(
        plot_error_overlay(
            {f"Case 1, {kind}": trajs[f"case1 {kind}"] for kind in ("ideal", "hardware")},
            gains.q,
            "Case 1: ideal sensing (Section IV loop) against the hardware preset",
        ),
        out / "ideal_vs_hardware.png",
    )
    _save_trajectories(out, trajs)
    ratios = {
        name: (
            np.asarray(rows[f"{name} hardware"]["rms_z1_steady"])
            / np.asarray(rows[f"{name} ideal"]["rms_z1_steady"])
        ).tolist()
        for name in HARDWARE_CASES
    }
    result = {"cases": rows, "rms_z1_steady_ratio_hardware_to_ideal": ratios}
    table = metrics_markdown(
        {f"{k} ({HARDWARE_CASES[k.split()[0]][0]})": m for k, m in rows.items()}, t_steady
    )
    ratio_lines = "".join(
        f"- RMS z1 over {t_steady:g}-{t_final:g} s, {name} hardware / ideal: pitch {r[0]:.2f}, "
        f"yaw {r[1]:.2f}\n"
        for name, r in ratios.items()
    )
    _write_metrics(out, result, table + "\n" + ratio_lines, log)
    return result


def _write_metrics(out: Path, result: dict, markdown: str, log: Callable[[str], None]) -> None:
    """``metrics.json`` (``result``) and ``metrics.md`` (``markdown``), with a log line."""
    atomic_write_text(out / "metrics.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(out / "metrics.md", markdown)
    log(f"wrote {out / 'metrics.md'}, {out / 'metrics.json'}")


def _save_trajectories(out: Path, trajs: dict) -> None:
    """``trajectories.npz``: ``<case>_<field>`` for the main fields of every trajectory
    (spaces in a case name become underscores)."""
    save_npz(
        out / "trajectories.npz",
        **{
            f"{name.replace(' ', '_')}_{field}": getattr(tr, field)
            for name, tr in trajs.items()
            for field in ("t", "x", "x_d", "z1", "u", "u_act")
        },
    )
