"""Aggregate statistics of a Monte Carlo study and its Markdown report.

Every aggregate is taken over finite values only, so no run can turn a statistic
into NaN; failed runs are counted, not averaged.
"""

from __future__ import annotations

import numpy as np

from heli_jax.batch import Summary

__all__ = ["clopper_pearson", "study_statistics", "report_markdown", "SUMMARY_COLUMNS"]

QUANTILES = (0.05, 0.5, 0.95)


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval of a probability from k of n.

    Returns ``(lower, upper)``; ``lower = 0`` for ``k = 0`` and ``upper = 1`` for
    ``k = n``. (The one-sided 95% upper bound for k = 0 is ``clopper_pearson(0, n, 0.90)``.)
    """
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n > 0, got k={k}, n={n}")
    from scipy.stats import beta  # here: scipy.stats is ~1 s of a process's start

    a = 1.0 - confidence
    lower = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    upper = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lower, upper


def _quantiles(values: np.ndarray) -> list:
    finite = values[np.all(np.isfinite(values.reshape(len(values), -1)), axis=1)]
    if len(finite) == 0:
        return [[float("nan")] * values.shape[-1]] * len(QUANTILES)
    return np.quantile(finite, QUANTILES, axis=0).tolist()


def study_statistics(
    summary: Summary, q, u_max: float | None, t_final: float, in_assumptions=None
) -> dict:
    """Headline numbers of a study.

    Returns a dict with the run count, violation and non-finite counts, the
    violation probability with its 95% Clopper-Pearson interval and one-sided 95%
    upper bound, and 5/50/95% quantiles (over the runs that stayed ok) of RMS z1,
    RMS z1 / q, peak |z1| / q, peak |u|, RMS u and the fraction of time in saturation.
    """
    status = np.asarray(summary.status)
    n = len(status)
    ok = status == 0
    failed = int((~ok).sum())
    q = np.asarray(q, float)

    def ok_quantiles(values):
        return _quantiles(np.asarray(values, float)[ok]) if ok.any() else None

    return {
        "n_runs": n,
        "n_outside_assumptions": 0
        if in_assumptions is None
        else int((~np.asarray(in_assumptions, bool)).sum()),
        "n_failed": failed,
        "n_violations": int((status == 1).sum()),
        "n_non_finite": int((status == 2).sum()),
        "p_fail": failed / n,
        "p_fail_ci95": list(clopper_pearson(failed, n, 0.95)),
        "p_fail_upper95_one_sided": clopper_pearson(failed, n, 0.90)[1],
        "quantile_levels": list(QUANTILES),
        "rms_z1": ok_quantiles(summary.rms_z1),
        "rms_z1_over_q": ok_quantiles(np.asarray(summary.rms_z1) / q),
        "max_abs_z1_over_q": ok_quantiles(np.asarray(summary.max_abs_z1) / q),
        "max_abs_u": ok_quantiles(summary.max_abs_u),
        "rms_u": ok_quantiles(summary.rms_u),
        "sat_fraction": ok_quantiles(np.asarray(summary.sat_time) / t_final),
        "u_max": u_max,
    }


def report_markdown(stats: dict, title: str) -> str:
    """Markdown report of ``study_statistics``."""
    lo, hi = stats["p_fail_ci95"]
    lines = [
        f"# {title}",
        "",
        f"- runs: {stats['n_runs']}; output-constraint violations: {stats['n_violations']}; "
        f"non-finite: {stats['n_non_finite']}; scenarios outside the model's assumptions "
        f"(p_d <= k_v or non-positive inertia, mass, k_l; simulated as drawn): "
        f"{stats['n_outside_assumptions']}",
        f"- failure probability: {stats['p_fail']:.4g} (95% Clopper-Pearson interval "
        f"[{lo:.3g}, {hi:.3g}]; one-sided 95% upper bound {stats['p_fail_upper95_one_sided']:.3g})",
        "",
        "Quantiles over the runs that stayed inside their bounds, [pitch, yaw]:",
        "",
        "| quantity | 5% | 50% | 95% |",
        "|---|---|---|---|",
    ]
    rows = (
        ("RMS z1 (rad)", "rms_z1", ".3e"),
        ("RMS z1 / q", "rms_z1_over_q", ".3f"),
        ("peak abs z1 / q", "max_abs_z1_over_q", ".3f"),
        ("peak abs u (V)", "max_abs_u", ".1f"),
        ("RMS u (V)", "rms_u", ".2f"),
        ("time at the voltage limit (fraction of the horizon)", "sat_fraction", ".3f"),
    )
    for label, key, fmt in rows:
        if stats[key] is None:
            continue
        cells = [", ".join(format(v, fmt) for v in row) for row in stats[key]]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if stats["u_max"] is None:
        lines.append("")
        lines.append("No voltage limit (the time at the limit is 0 by construction).")
    return "\n".join(lines) + "\n"


def uncertain_lines(uncertainty) -> str:
    """What a study's draws perturb, as markdown lines: each uncertain plant and hysteresis
    parameter with its distribution, and the initial-state range (``Uncertainty``, after
    ``for_plant``: a user plant's own parameters included)."""

    def spread(d) -> str:
        if d.kind == "uniform":
            return f"uniform +-{d.scale:.0%}"
        bound = f", truncated at {d.bound:g} sigma" if d.kind == "truncnormal" else ""
        return f"{d.kind} sigma {d.scale:.0%}{bound}"

    def listing(pairs) -> str:
        return ", ".join(f"`{f}` ({spread(d)})" for f, d in pairs) or "none"

    return "\n".join(
        [
            "Uncertain parameters, relative to the nominal:",
            "",
            f"- plant: {listing(uncertainty.plant)}",
            f"- hysteresis: {listing(uncertainty.hysteresis)}"
            + (" (each channel drawn on its own)" if uncertainty.hysteresis_per_channel else ""),
            f"- initial angles: x_d(0) +- {uncertainty.x0_fraction:g} q; initial rates: +-"
            f"{uncertainty.x0_rate:g} rad/s",
        ]
    )


SUMMARY_COLUMNS = (
    "The `summary.csv` of each study has one row per run (`_pitch`, `_yaw`: one column per "
    "axis); its columns and their units:",
    "",
    "- `index`: scenario index; `in_assumptions`: 1 if the draw satisfies the model's "
    "assumptions, else 0",
    "- `plant.*`: the drawn plant, SI units (`Jp`, `Jy` kg m^2; `Ma` kg; `Dp`, `Dy` "
    "N m s/rad; `ln` m; `Kpp`, `Kpy`, `Kyp`, `Kyy` N m/V; `g` m/s^2)",
    "- `hysteresis.*`: `k_l` (1/V), `p_d` and `k_v` (V/V)",
    "- `x0_theta`, `x0_phi` (rad), `x0_theta_dot`, `x0_phi_dot` (rad/s): initial state",
    "- `rms_z1`, `max_abs_z1` (rad): RMS and peak tracking error over the whole horizon; "
    "`max_abs_z1_settled` (rad): the peak over its second half",
    "- `rms_u`, `max_abs_u` (V): RMS and peak applied command",
    "- `sat_time` (s): time the applied command spent at the voltage limit (the table "
    "above divides it by the horizon)",
    "- `mean_abs_du` (V per control period): mean change of the command (chattering)",
    "- `status`: 0 ok, 1 the error reached its bound q, 2 non-finite state; `t_fail` (s): "
    "failure time, inf for runs that never failed",
)
"""Lines describing ``summary.csv`` with units (the end of a robustness study's
``report.md``)."""
