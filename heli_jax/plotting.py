"""Figures in the layout of the paper (matplotlib, non-interactive backend)."""

from __future__ import annotations

import io
import os

import numpy as np

from heli_jax.rollout import Trajectory

__all__ = [
    "plot_hysteresis_loop",
    "plot_case",
    "plot_error_comparison",
    "plot_error_overlay",
    "plot_quantile_bands",
    "plot_histograms",
    "plot_failure_vs_level",
    "plot_controller_comparison",
    "plot_tuning_history",
    "plot_gain_trajectories",
    "plot_tuner_comparison",
    "plot_lyapunov",
    "plot_sensitivity",
    "plot_worst_case",
    "pyplot",
    "save_figure",
]

_AXES = (("pitch", r"\theta", "11"), ("yaw", r"\phi", "12"))


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend, imported at the first
    figure rather than with ``heli_jax`` (it is about half a second of a process's
    start, and most commands draw nothing before their results exist)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike) -> None:
    """Save and close a figure (150 dpi, in the format its suffix names, PNG by default),
    atomically like every other output (``outputs.atomic_write_bytes``): a process killed
    while the figure is written leaves the previous file or none, never a torn one."""
    from heli_jax.outputs import atomic_write_bytes

    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format=suffix, dpi=150, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def plot_hysteresis_loop(u, loops: dict, title: str):
    """Fig. 2: actuator output Phi(u) against the command u.

    Args:
      u: (T,) command (V).
      loops: label -> (T,) actuator output Phi(u) (V).
      title: figure title.
    """
    fig, ax = pyplot().subplots(figsize=(5.5, 4.5))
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
    fig, axes = pyplot().subplots(3, 2, figsize=(10, 8.5), constrained_layout=True)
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
    fig, axes = pyplot().subplots(2, 2, figsize=(12, 6), sharex=True, constrained_layout=True)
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


def plot_error_overlay(trajs: dict[str, Trajectory], q, title: str):
    """Tracking errors of several runs overlaid, one panel per axis, with the bounds +-q;
    the runs may have different sample times (e.g. ideal and hardware control rates)."""
    q = np.asarray(q)
    fig, axes = pyplot().subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    for i, (name, _, idx) in enumerate(_AXES):
        ax = axes[i]
        for j, (label, traj) in enumerate(trajs.items()):
            ax.plot(
                np.asarray(traj.t), np.asarray(traj.z1)[:, i], lw=0.9, color=f"C{j}", label=label
            )
        ax.set_ylabel(rf"$z_{{{idx}}}$ (rad)")
        ax.set_title(f"{name} error (bound $\\pm${float(q[i]):g} rad off scale)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    return fig


def plot_quantile_bands(t, z1_record, q, title: str, quantiles=(0.05, 0.5, 0.95)):
    """5/50/95% bands of z11 and z12 over time across runs, with the bounds +-q.

    Args:
      t: (T',) times (s).
      z1_record: (n, T', 2) tracking errors of n runs (rad).
      q: (2,) output bounds (rad).
    """
    t, z1, q = np.asarray(t), np.asarray(z1_record), np.asarray(q)
    lo, mid, hi = np.quantile(z1, quantiles, axis=0)
    fig, axes = pyplot().subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for i, (name, _, idx) in enumerate(_AXES):
        ax = axes[i]
        ax.fill_between(
            t,
            lo[:, i],
            hi[:, i],
            alpha=0.35,
            color=f"C{i}",
            label=f"{quantiles[0]:.0%}-{quantiles[-1]:.0%} of {len(z1)} runs",
        )
        ax.plot(t, mid[:, i], color=f"C{i}", lw=1.2, label="median")
        for sign in (1, -1):
            ax.axhline(sign * q[i], color="r", ls=":", lw=1.0)
        ax.set_ylim(-1.1 * q[i], 1.1 * q[i])
        ax.set_ylabel(rf"$z_{{{idx}}}$ (rad)")
        ax.set_title(rf"{name} error, bound $\pm${q[i]:g} rad (dotted)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    return fig


def plot_histograms(summary, q, u_max, t_final: float, title: str):
    """Histograms over the runs that stayed ok: RMS z1 / q, peak |u| and, with a voltage
    limit, the fraction of the horizon spent at the limit; one colour per axis."""
    ok = np.asarray(summary.status) == 0
    panels = [
        ("RMS z1 / q", np.asarray(summary.rms_z1)[ok] / np.asarray(q)),
        ("peak |u| (V)", np.asarray(summary.max_abs_u)[ok]),
    ]
    if u_max is not None:
        panels.append(
            ("fraction of time at the voltage limit", np.asarray(summary.sat_time)[ok] / t_final)
        )
    fig, axes = pyplot().subplots(
        1, len(panels), figsize=(5.5 * len(panels), 4), constrained_layout=True
    )
    for ax, (label, values) in zip(axes, panels, strict=True):
        for i, (name, _, _) in enumerate(_AXES):
            ax.hist(values[:, i], bins=50, alpha=0.6, color=f"C{i}", label=name)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    if u_max is not None:
        axes[1].axvline(u_max, color="r", ls=":", label=f"limit {u_max:g} V")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.suptitle(f"{title} ({ok.sum()} of {len(ok)} runs inside their bounds)")
    return fig


def plot_failure_vs_level(levels, p_fail, ci, title: str):
    """Failure probability with 95% Clopper-Pearson intervals against the uncertainty level.

    Args:
      levels: (L,) relative uncertainty levels.
      p_fail: (L,) observed failure fractions.
      ci: (L, 2) interval bounds.
    """
    levels, p_fail, ci = np.asarray(levels), np.asarray(p_fail), np.asarray(ci)
    fig, ax = pyplot().subplots(figsize=(6.5, 4.2), constrained_layout=True)
    ax.errorbar(
        100 * levels,
        p_fail,
        yerr=[p_fail - ci[:, 0], ci[:, 1] - p_fail],
        fmt="o-",
        capsize=4,
        label="observed, 95% Clopper-Pearson interval",
    )
    ax.set_xlabel("uncertainty level (+- % on plant and hysteresis parameters)")
    ax.set_ylabel("P(output-constraint violation)")
    ax.set_ylim(-0.02, max(0.1, float(ci[:, 1].max()) * 1.1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return fig


def plot_controller_comparison(summaries: dict, q, title: str):
    """Box plots of RMS z1 / q per axis and of the RMS input per controller, on the same
    scenarios (runs that stayed inside their bounds; the failure counts in the title)."""
    names = list(summaries)
    fig, axes = pyplot().subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    for i, (axis_name, _, _) in enumerate(_AXES):
        data = []
        for n in names:
            s = summaries[n]
            ok = np.asarray(s.status) == 0
            data.append(np.asarray(s.rms_z1)[ok, i] / np.asarray(q)[i])
        axes[i].boxplot(data, whis=(5, 95), showfliers=False)
        axes[i].set_xticks(range(1, len(names) + 1), names, rotation=15)
        axes[i].set_ylabel(f"RMS z1 / q ({axis_name})")
        axes[i].set_title(f"{axis_name} tracking (whiskers 5-95%)")
    rms_u = []
    for n in names:
        s = summaries[n]
        ok = np.asarray(s.status) == 0
        rms_u.append(np.sqrt(np.mean(np.asarray(s.rms_u)[ok] ** 2, axis=1)))
    axes[2].boxplot(rms_u, whis=(5, 95), showfliers=False)
    axes[2].set_xticks(range(1, len(names) + 1), names, rotation=15)
    axes[2].set_ylabel("RMS u over both motors (V)")
    fails = ", ".join(
        f"{n}: {int((np.asarray(s.status) != 0).sum())}" for n, s in summaries.items()
    )
    axes[2].set_title(f"failed runs: {fails}", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def _series(history: list[dict], key: str):
    rows = [r for r in history if r.get(key) not in (None, "")]
    return rows, np.array([float(r[key]) for r in rows])


def plot_tuning_history(history: list[dict], title: str):
    """Training and validation objective against the iteration and against compute.

    Args:
      history: rows of a tuning run (``step``, ``objective``, ``validation``, ``run_steps``).
    """
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for key, label, style in (
        ("objective", "training batch", "-"),
        ("validation", "held-out validation", "o-"),
    ):
        rows, values = _series(history, key)
        axes[0].plot([r["step"] for r in rows], values, style, label=label)
        axes[1].plot([float(r["run_steps"]) for r in rows], values, style, label=label)
    axes[0].set_xlabel("iteration")
    axes[1].set_xlabel("simulated run-steps (training)")
    axes[1].set_xscale("symlog", linthresh=1e6)
    for ax in axes:
        ax.set_ylabel("objective")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def plot_gain_trajectories(history: list[dict], labels: list[str], title: str):
    """Each tuned gain over the iterations, relative to its initial value (log scale)."""
    fig, ax = pyplot().subplots(figsize=(8, 4.5), constrained_layout=True)
    steps = [r["step"] for r in history]
    for i, label in enumerate(labels):
        values = np.array([float(r[label]) for r in history])
        ax.plot(
            steps, values / values[0], label=label, color=f"C{i % 10}", ls="-" if i < 10 else "--"
        )
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("gain / initial gain")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title)
    return fig


def plot_tuner_comparison(curves: dict, title: str):
    """Best-so-far objective of several tuners against simulated run-steps and wall time.

    Args:
      curves: name -> ``(run_steps (m,), wall_s (m,), best_objective (m,))``.
    """
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for name, (steps, wall, best) in curves.items():
        axes[0].plot(steps, best, label=name)
        axes[1].plot(wall, best, label=name)
    axes[0].set_xlabel("simulated run-steps")
    axes[1].set_xlabel("wall time (s)")
    for ax in axes:
        ax.set_ylabel("best objective so far")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def plot_lyapunov(results: dict, growth_limit: float, n_curves: int, title: str):
    """Empirical CDF of the exponents per gains set, and the log-growth of a few runs."""
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 4.4), constrained_layout=True)
    decade = np.log(10.0)
    for c, (name, r) in enumerate(results.items()):
        ok = np.asarray(r.status) == 0
        exponent = np.sort(np.asarray(r.exponent)[ok])
        if exponent.size:
            frac = np.arange(1, exponent.size + 1) / exponent.size
            axes[0].step(exponent, frac, where="post", color=f"C{c}", label=name)
        t = np.asarray(r.t)
        for i in range(min(n_curves, len(ok))):
            axes[1].plot(
                t,
                np.asarray(r.log_growth[i]) / decade,
                color=f"C{c}",
                lw=1,
                alpha=0.8,
                label=name if i == 0 else None,
            )
            horizon = float(r.horizon[i])
            if np.isfinite(horizon):
                k = min(np.searchsorted(t, horizon), t.size - 1)
                axes[1].plot(horizon, r.log_growth[i, k] / decade, "o", color=f"C{c}", ms=4)
    axes[0].axvline(0.0, color="k", lw=0.8)
    axes[0].set_xlabel("largest FTLE (1/s)")
    axes[0].set_ylabel("fraction of runs (status ok)")
    axes[0].set_title("exponents")
    axes[1].axhline(np.log10(growth_limit), color="k", ls="--", lw=0.8, label="growth limit")
    axes[1].set_xlabel("t (s)")
    axes[1].set_ylabel("cumulative log10 growth of the tangent")
    axes[1].set_title(f"first {n_curves} scenarios (dots: horizon)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def plot_worst_case(worst: Trajectory, nominal: Trajectory, q, history: list[dict], title: str):
    """``heli-jax falsify``'s figure: (a, b) the tracking errors z11, z12 of the worst
    scenario found beside the nominal one, with +-q; (c) the lowest robustness found so far
    against the forward-run equivalents spent (``worst_case``'s history), 0 marked.

    Args:
      worst, nominal: single-run trajectories.
      q: (2,) output bounds (rad).
      history: ``WorstCase.history``.
      title: figure title.
    """
    q = np.asarray(q)
    fig, axes = pyplot().subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    for i, (name, _, idx) in enumerate(_AXES):
        ax = axes[i]
        ax.plot(np.asarray(nominal.t), np.asarray(nominal.z1)[:, i], lw=1.0, label="nominal")
        ax.plot(np.asarray(worst.t), np.asarray(worst.z1)[:, i], lw=1.0, label="worst found")
        for sign in (1, -1):
            ax.axhline(sign * q[i], color="r", ls=":", lw=1.0)
        ax.set_title(rf"({'ab'[i]}) $z_{{{idx}}}$ ({name}), bound $\pm${q[i]:g} rad")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("rad")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    ax.step([h["runs"] for h in history], [h["best"] for h in history], where="post")
    ax.axhline(0.0, color="r", ls=":", lw=1.0)
    ax.set_title("(c) lowest robustness found")
    ax.set_xlabel("forward-run equivalents")
    ax.set_ylabel("robustness (< 0: violated)")
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def plot_sensitivity(names, sobol, dgsm, title: str):
    """``heli-jax sensitivity``'s tornado chart: (a) the Sobol total and first-order indices
    of each coordinate with their bootstrap intervals, largest total first; (b) the DGSM
    indices nu_j = E[(dr/dxi_j)^2] (log scale) in the same order.

    Args:
      names: (d,) coordinate names.
      sobol: ``sensitivity.SobolIndices``; dgsm: ``sensitivity.DGSM``.
      title: figure title.
    """
    order = np.argsort(-np.asarray(sobol.ST))
    labels = [names[j] for j in order]
    y = np.arange(len(order))
    fig, axes = pyplot().subplots(
        1, 2, figsize=(11, 0.32 * len(order) + 1.8), sharey=True, constrained_layout=True
    )
    ax = axes[0]
    ax.barh(y - 0.2, sobol.ST[order], 0.4, xerr=sobol.ST_conf[order], label="total $S_T$")
    ax.barh(y + 0.2, sobol.S1[order], 0.4, xerr=sobol.S1_conf[order], label="first order $S_1$")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlabel("Sobol index (share of the robustness's variance)")
    ax.set_title("(a) Sobol indices, 95% bootstrap intervals")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    ax = axes[1]
    nu = np.maximum(np.asarray(dgsm.nu)[order], np.finfo(float).tiny)
    ax.barh(y, nu, 0.6, color="C2")
    ax.set_xscale("log")
    ax.set_xlabel(r"DGSM $\nu_j = E[(\partial r / \partial \xi_j)^2]$")
    ax.set_title("(b) derivative-based indices (exact gradients)")
    ax.grid(alpha=0.3, axis="x")
    fig.suptitle(title)
    return fig
