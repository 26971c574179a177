"""Figures in the layout of the paper (matplotlib, non-interactive backend)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from heli_jax.rollout import Trajectory  # noqa: E402

__all__ = ["plot_hysteresis_loop", "plot_case", "plot_error_comparison", "save_figure"]

_AXES = (("pitch", r"\theta", "11"), ("yaw", r"\phi", "12"))


def save_figure(fig, path: str | os.PathLike) -> None:
    """Save and close a figure (PNG, 150 dpi)."""
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)


def plot_hysteresis_loop(u, loops: dict, title: str):
    """Fig. 2: actuator output Phi(u) against the command u.

    Args:
      u: (T,) command (V).
      loops: label -> (T,) actuator output Phi(u) (V).
      title: figure title.
    """
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for label, u_act in loops.items():
        ax.plot(np.asarray(u), np.asarray(u_act), lw=1.2, label=label)
    ax.legend(fontsize=8)
    ax.set_xlabel("u (V)")
    ax.set_ylabel(r"$\Phi(u)$ (V)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig


def plot_case(traj: Trajectory, q, title: str):
    """Figs. 3, 4, 9: tracking of x11 and x12, errors z11 and z12 with +-q, inputs u.

    Args:
      traj: single-run trajectory.
      q: (2,) output bounds (rad).
      title: figure title.
    """
    t, x, x_d = np.asarray(traj.t), np.asarray(traj.x), np.asarray(traj.x_d)
    z1, u, q = np.asarray(traj.z1), np.asarray(traj.u), np.asarray(q)
    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5), constrained_layout=True)
    for i, (name, sym, idx) in enumerate(_AXES):
        ax = axes[0, i]
        ax.fill_between(
            t, x_d[:, i] - q[i], x_d[:, i] + q[i], color="0.85", label=rf"$x_d \pm q_{i + 1}$"
        )
        ax.plot(t, x_d[:, i], "k--", lw=1.0, label=rf"${sym}_d$")
        ax.plot(t, x[:, i], lw=1.2, label=rf"$x_{{{idx}}}$")
        ax.set_title(f"({'ab'[i]}) tracking of $x_{{{idx}}}$ ({name})")
        ax.set_ylabel("rad")
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[1, i]
        ax.plot(t, z1[:, i], lw=1.0, color=f"C{i}", label=rf"$z_{{{idx}}}$")
        for sign in (1, -1):
            ax.axhline(sign * q[i], color="r", ls=":", lw=1.0)
        peak = np.abs(z1[:, i]).max()
        show_bound = peak > 0.3 * q[i]
        ylim = 1.15 * (max(peak, q[i]) if show_bound else max(peak, 1e-3 * q[i]))
        ax.set_ylim(-ylim, ylim)
        where = "dotted" if show_bound else "off scale"
        ax.set_title(rf"(c{i + 1}) error $z_{{{idx}}}$ (bound $\pm${q[i]:g} rad, {where})")
        ax.set_ylabel("rad")
    gs = axes[2, 0].get_gridspec()
    for ax in axes[2]:
        ax.remove()
    ax = fig.add_subplot(gs[2, :])
    ax.plot(t, u[:, 0], lw=1.0, label="$u_p$ (pitch)")
    ax.plot(t, u[:, 1], lw=1.0, label="$u_y$ (yaw)")
    ax.set_title("(d) control input u")
    ax.set_ylabel("V")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper right", fontsize=8)
    for ax in axes[:2].ravel():
        ax.grid(alpha=0.3)
        ax.set_xlabel("t (s)")
    fig.suptitle(title)
    return fig


def plot_error_comparison(trajs: dict[str, Trajectory], q, title: str):
    """Fig. 8: tracking errors of several cases overlaid (left) and their
    differences from the first case (right), one row per axis."""
    names = list(trajs)
    base = np.asarray(trajs[names[0]].z1)
    fig, axes = plt.subplots(2, 2, figsize=(12, 6), sharex=True, constrained_layout=True)
    for i, (name, _, idx) in enumerate(_AXES):
        left, right = axes[i]
        for j, label in enumerate(names):
            traj = trajs[label]
            t, z1 = np.asarray(traj.t), np.asarray(traj.z1)[:, i]
            left.plot(t, z1, lw=1.0, color=f"C{j}", label=label)
            if j:
                right.plot(t, z1 - base[:, i], lw=1.0, color=f"C{j}", label=f"{label} - {names[0]}")
        left.set_ylabel(rf"$z_{{{idx}}}$ (rad)")
        left.set_title(f"{name} error (bound $\\pm${float(np.asarray(q)[i]):g} rad off scale)")
        right.set_ylabel(rf"$\Delta z_{{{idx}}}$ (rad)")
        right.set_title(f"{name} error difference")
        for ax in (left, right):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title)
    return fig
