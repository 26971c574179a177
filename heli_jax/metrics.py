"""Performance metrics of one trajectory and their Markdown / JSON tables."""

from __future__ import annotations

import math

import numpy as np

from heli_jax.rollout import STATUS, Trajectory

__all__ = ["trajectory_metrics", "metrics_markdown"]


def trajectory_metrics(traj: Trajectory, t_steady: float = 10.0) -> dict:
    """Headline numbers of a run, per axis [pitch, yaw].

    Args:
      traj: a single-run ``Trajectory``.
      t_steady: start (s) of the window over which the steady-state RMS error is taken
        (the paper's figures are judged over 10-20 s).

    Returns:
      dict with ``max_abs_z1`` (rad), ``rms_z1_steady`` (rad, over ``t >= t_steady``),
      ``max_abs_u`` and ``rms_u`` (V, whole horizon), ``status`` (int), ``status_text``
      and ``t_fail`` (s, ``None`` if the run never failed). Lists are [pitch, yaw].
    """
    t = np.asarray(traj.t)
    z1, u = np.asarray(traj.z1), np.asarray(traj.u)
    steady = t >= t_steady - 1e-12
    if not steady.any():
        raise ValueError(f"t_steady={t_steady} is beyond the horizon t_final={t[-1]}")
    t_fail = float(traj.t_fail)
    return {
        "max_abs_z1": np.abs(z1).max(axis=0).tolist(),
        "rms_z1_steady": np.sqrt(np.mean(z1[steady] ** 2, axis=0)).tolist(),
        "max_abs_u": np.abs(u).max(axis=0).tolist(),
        "rms_u": np.sqrt(np.mean(u**2, axis=0)).tolist(),
        "status": int(traj.status),
        "status_text": STATUS[int(traj.status)],
        "t_fail": None if math.isinf(t_fail) else t_fail,
    }


def metrics_markdown(rows: dict[str, dict], t_steady: float = 10.0) -> str:
    """Markdown table of ``trajectory_metrics`` results keyed by case name."""
    lines = [
        f"| case | max abs z11 (rad) | max abs z12 (rad) | RMS z11 {t_steady:g} s+ (rad) "
        f"| RMS z12 {t_steady:g} s+ (rad) | max abs u_p (V) | max abs u_y (V) "
        "| RMS u_p (V) | RMS u_y (V) | status |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in rows.items():
        cells = [*m["max_abs_z1"], *m["rms_z1_steady"]]
        volts = [*m["max_abs_u"], *m["rms_u"]]
        lines.append(
            f"| {name} | "
            + " | ".join(f"{v:.3e}" for v in cells)
            + " | "
            + " | ".join(f"{v:.2f}" for v in volts)
            + f" | {m['status_text']} |"
        )
    return "\n".join(lines) + "\n"
