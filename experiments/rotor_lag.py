"""The paper's controller and the LQR+I baseline against unmodelled first-order rotor dynamics.

    python experiments/rotor_lag.py --out out/rotor_lag [--runs 256] [--t-final 20] \
        [--u-max 24] [--taus 0,5,10,20,30,50] [--dtype float64] [--resume]

Both controllers are designed for the rigid body of eqs. (1)-(7), whose input is the
actuator (hysteresis) output ``u_act`` itself. On the true plant here, the rotors' effective
voltage ``v`` lags it with a first-order time constant ``tau``:

    v_dot = (u_act - v) / tau,     x_dot[:4] = plant_rhs(x[:4], v, PlantParams(...)),

a 6-state ``heli_jax.Plant`` (``ROTOR_LAG``, state ``[theta, phi, theta_dot, phi_dot, v_p,
v_y]``, ``v`` starting at 0 like the actuator output) whose parameters ``LagParams`` are the
fields of ``heli_jax.PlantParams`` followed by ``tau`` (s). ``tau = 0`` is the AERO model
itself (``heli_jax.AERO``, the exact limit), run with the same settings.

For each ``tau`` (``--taus``, in ms) and each controller, ``"proposed"`` with the paper's
gains (``heli_jax.Gains()``) and ``"lqr"`` (``heli_jax.default_gains("lqr")``), one
``heli_jax.monte_carlo`` study of ``--runs`` scenarios of seed ``--seed``: +-20% uniform on
every AERO parameter and on the hysteresis (``heli_jax.Uncertainty()``), initial angles
within half the bound. ``tau`` is not uncertain, and the scenario draws do not depend on it,
so every ``tau`` and both controllers see the same helicopters.

Integration: the control period is ``--dt`` (1 ms) and the plant is integrated by RK4 with
step ``--plant-dt`` (0.25 ms). RK4 on the lag is stable for ``tau > plant_dt / 2.79`` and
accurate (relative error of the decay below 1e-5 per step) for ``tau >= 4 plant_dt``, the
smallest non-zero ``tau`` accepted (1 ms at the default step).

Writes into ``--out``: ``rotor_lag.md``, ``rotor_lag.csv`` and ``rotor_lag.json`` (one row
per ``tau`` and controller), ``rotor_lag.png`` and ``metadata.json``, and one resumable
``monte_carlo`` folder per study under ``studies/tau_<ms>ms/<controller>/``.
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import dataclasses
import io
import json
import time

import jax.numpy as jnp
import numpy as np
from matplotlib.ticker import FormatStrFormatter

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.plant import (
    PLANT_RULES,
    UNCERTAIN_PLANT_FIELDS,
    aero_params,
    extend_params,
    plant_rhs,
)
from heli_jax.plotting import pyplot, save_figure
from heli_jax.report import study_statistics
from heli_jax.rollout import output_bound
from heli_jax.scripting import ArgumentParser, path_arg, script

CONTROLLERS = ("proposed", "lqr")
LABELS = {"proposed": "proposed (paper's gains)", "lqr": "LQR+I"}
MIN_TAU_STEPS = 4.0
"""Smallest non-zero tau, in plant steps (RK4 on the lag is accurate above it)."""

LagParams = extend_params(
    "LagParams",
    "The AERO's parameters (Table I) and the rotors' time constant ``tau`` (s), the same on "
    "both rotors.",
    tau=0.01,
)


def lag_rhs(x, u_act, p: LagParams, torque=None):
    """``[plant_rhs(x[:4], v), (u_act - v) / tau]`` for the state ``x = [..., v_p, v_y]``."""
    v = x[4:6]
    body = plant_rhs(x[:4], v, aero_params(p), torque)
    return jnp.concatenate([body, (u_act - v) / p.tau])


ROTOR_LAG = hj.Plant(
    "aero_rotor_lag",
    lag_rhs,
    params=LagParams(),
    n_states=6,
    shapes={},
    rules={**PLANT_RULES, "tau": (lambda v: v > 0, "must be positive (s); tau = 0 is hj.AERO")},
    uncertain=UNCERTAIN_PLANT_FIELDS,  # tau is the swept variable, not an uncertainty
    assumptions=lambda p: (p.Jp > 0) & (p.Jy > 0) & (p.Ma > 0),
    accepts_torque=True,
)
"""The AERO driven through first-order rotor dynamics (6 states)."""


def plant_for(tau: float) -> tuple[hj.Plant, object]:
    """The plant model and its nominal parameters for a time constant ``tau`` (s)."""
    if tau == 0.0:
        return hj.AERO, hj.PlantParams()
    return ROTOR_LAG, LagParams(tau=tau)


def _parse_taus(text: str) -> list[float]:
    try:
        taus = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--taus={text!r} must be comma-separated numbers (ms)") from None
    if not taus or any(not np.isfinite(t) or t < 0 for t in taus):
        raise ValueError(f"--taus={text!r} must be non-negative numbers (ms)")
    return sorted(set(taus))


def _tau_label(tau_ms: float) -> str:
    return f"tau_{tau_ms:g}ms".replace(".", "p")


def _row(tau_ms, name, stats) -> dict:
    rms_z1, rms_u = stats["rms_z1"], stats["rms_u"]
    none2 = [None, None]  # no run stayed inside its bound
    lo, hi = stats["p_fail_ci95"]
    return {
        "tau_ms": tau_ms,
        "controller": name,
        "n_runs": stats["n_runs"],
        "n_failed": stats["n_failed"],
        "n_violations": stats["n_violations"],
        "n_non_finite": stats["n_non_finite"],
        "p_fail": stats["p_fail"],
        "p_fail_ci95_low": lo,
        "p_fail_ci95_high": hi,
        "median_rms_z1_mrad": [1e3 * v for v in rms_z1[1]] if rms_z1 else none2,
        "p95_rms_z1_mrad": [1e3 * v for v in rms_z1[2]] if rms_z1 else none2,
        "median_rms_u_V": list(rms_u[1]) if rms_u else none2,
    }


def _markdown(rows, args) -> str:
    u = "no voltage limit" if args.u_max is None else f"{args.u_max:g} V limit"
    lines = [
        f"# Rotor lag: {args.runs} scenarios per study (seed {args.seed}, +-20% uniform), "
        f"{args.t_final:g} s of the sine trajectory, {u}, {args.dtype}",
        "",
        "Failed runs (output-constraint violations plus non-finite runs) with the 95% "
        "Clopper-Pearson interval of their fraction; RMS quantiles over the runs that "
        "stayed inside their bounds, [pitch, yaw] (- where none did).",
        "",
        "| tau (ms) | controller | violations | fraction [95% CI] | median RMS z1 (mrad) "
        "| 95% RMS z1 (mrad) | median RMS u (V) |",
        "|---|---|---|---|---|---|---|",
    ]

    def pair(values, fmt):
        return ", ".join("-" if v is None else format(v, fmt) for v in values)

    for r in rows:
        count = f"{r['n_failed']}" + (
            f" ({r['n_non_finite']} non-finite)" if r["n_non_finite"] else ""
        )
        lines.append(
            f"| {r['tau_ms']:g} | {r['controller']} | {count} | {r['p_fail']:.3f} "
            f"[{r['p_fail_ci95_low']:.3f}, {r['p_fail_ci95_high']:.3f}] "
            f"| {pair(r['median_rms_z1_mrad'], '.2f')} | {pair(r['p95_rms_z1_mrad'], '.2f')} "
            f"| {pair(r['median_rms_u_V'], '.2f')} |"
        )
    return "\n".join(lines) + "\n"


CSV_COLUMNS = (
    "tau_ms",
    "controller",
    "n_runs",
    "n_failed",
    "n_violations",
    "n_non_finite",
    "p_fail",
    "p_fail_ci95_low",
    "p_fail_ci95_high",
    "median_rms_z1_pitch_mrad",
    "median_rms_z1_yaw_mrad",
    "p95_rms_z1_pitch_mrad",
    "p95_rms_z1_yaw_mrad",
    "median_rms_u_pitch_V",
    "median_rms_u_yaw_V",
)


def _csv(rows) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for r in rows:
        flat = [r[c] for c in CSV_COLUMNS[:9]]
        for key in ("median_rms_z1_mrad", "p95_rms_z1_mrad", "median_rms_u_V"):
            flat += list(r[key])
        writer.writerow(
            ["" if v is None else format(v, ".6g") if isinstance(v, float) else v for v in flat]
        )
    return buffer.getvalue()


def plot_rotor_lag(rows, title: str):
    """Two panels against tau: failed-run fraction (95% interval) and median RMS z1."""
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 4.4), constrained_layout=True)
    notes = []
    for c, name in enumerate(CONTROLLERS):
        mine = [r for r in rows if r["controller"] == name]
        if not mine:
            continue
        tau = np.array([r["tau_ms"] for r in mine])
        p = np.array([r["p_fail"] for r in mine])
        lo = np.array([r["p_fail_ci95_low"] for r in mine])
        hi = np.array([r["p_fail_ci95_high"] for r in mine])
        axes[0].errorbar(
            tau, p, yerr=[p - lo, hi - p], fmt="o-", capsize=4, color=f"C{c}", label=LABELS[name]
        )
        med = np.array([r["median_rms_z1_mrad"] for r in mine], dtype=float)  # None -> nan
        for i, (axis, style) in enumerate((("pitch", "o-"), ("yaw", "s--"))):
            axes[1].plot(tau, med[:, i], style, color=f"C{c}", label=f"{LABELS[name]}, {axis}")
        lost = [f"{t:g}" for t, r in zip(tau, mine, strict=True) if r["n_failed"] == r["n_runs"]]
        if lost:
            notes.append(f"{LABELS[name]}: every run failed at tau = {', '.join(lost)} ms")
    axes[0].set_ylabel("fraction of runs that failed")
    axes[0].set_ylim(-0.03, 1.03)
    axes[0].set_title("output-constraint violations (95% Clopper-Pearson)")
    axes[1].set_ylabel("median RMS $z_1$ (mrad), runs inside the bound")
    axes[1].set_yscale("log")
    for axis in (axes[1].yaxis,):
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(FormatStrFormatter("%g"))
    if notes:
        axes[1].text(
            0.02, 0.98, "\n".join(notes), transform=axes[1].transAxes, va="top", fontsize=8
        )
    axes[1].set_title("tracking error")
    for ax in axes:
        ax.set_xlabel(r"rotor time constant $\tau$ (ms)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def _parser() -> ArgumentParser:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--runs", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument(
        "--u-max", default="24", help="voltage limit (V), or 'none' for no limit (Section IV)"
    )
    parser.add_argument("--taus", default="0,5,10,20,30,50", help="rotor time constants (ms)")
    parser.add_argument("--dt", type=float, default=1e-3, help="control period (s)")
    parser.add_argument("--plant-dt", type=float, default=2.5e-4, help="RK4 plant step (s)")
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    parser.add_argument("--resume", action="store_true")
    return parser


@script("rotor_lag", resume_hint="resume with --resume")
def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    taus_ms = _parse_taus(args.taus)
    args.u_max = None if args.u_max.lower() == "none" else float(args.u_max)
    if args.runs <= 0:
        raise ValueError(f"--runs={args.runs} must be positive")
    shortest = min((t for t in taus_ms if t > 0), default=None)
    if shortest is not None and 1e-3 * shortest < MIN_TAU_STEPS * args.plant_dt * (1 - 1e-9):
        raise ValueError(
            f"--taus: tau={shortest:g} ms is below {MIN_TAU_STEPS:g} plant steps "
            f"(--plant-dt={args.plant_dt:g} s); use a smaller --plant-dt, or tau = 0 "
            "for the AERO model itself"
        )
    base = hj.SimConfig(
        t_final=args.t_final,
        dt=args.dt,
        plant_dt=args.plant_dt,
        u_max=args.u_max,
        dtype=args.dtype,
    )

    uncertainty = hj.Uncertainty()
    gains = {"proposed": hj.Gains(), "lqr": hj.default_gains("lqr")}
    start = time.perf_counter()
    rows, timings = [], {}
    for tau_ms in taus_ms:
        model, nominal = plant_for(1e-3 * tau_ms)
        for name in CONTROLLERS:
            cfg = dataclasses.replace(base, controller=name, plant_model=model)
            folder = args.out / "studies" / _tau_label(tau_ms) / name
            print(f"[rotor lag] tau = {tau_ms:g} ms / {name}: {args.runs} runs", flush=True)
            t0 = time.perf_counter()
            result = hj.monte_carlo(
                args.seed,
                args.runs,
                gains[name],
                cfg,
                uncertainty,
                plant=nominal,
                out_dir=folder,
                resume=args.resume and (folder / "study.json").exists(),
                n_record=0,
                progress=False,
            )
            timings[f"{_tau_label(tau_ms)}/{name}"] = time.perf_counter() - t0
            stats = study_statistics(
                result.summary,
                np.asarray(output_bound(gains[name])),
                cfg.u_max,
                cfg.t_final,
                result.scenarios.in_assumptions,
            )
            rows.append(_row(tau_ms, name, stats))
    wall = time.perf_counter() - start

    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rotor_lag.md", _markdown(rows, args))
    atomic_write_text(args.out / "rotor_lag.csv", _csv(rows))
    atomic_write_text(args.out / "rotor_lag.json", json.dumps(rows, indent=2) + "\n")
    u = "no voltage limit" if args.u_max is None else f"{args.u_max:g} V"
    save_figure(
        plot_rotor_lag(
            rows,
            f"Unmodelled rotor lag: the same {args.runs} scenarios per tau (seed {args.seed}), "
            f"{args.t_final:g} s, {u}",
        ),
        args.out / "rotor_lag.png",
    )
    write_metadata(
        args.out,
        {
            "runs": args.runs,
            "t_final": args.t_final,
            "u_max": args.u_max,
            "taus_ms": taus_ms,
            "dt": args.dt,
            "plant_dt": args.plant_dt,
            "dtype": args.dtype,
            "uncertainty": uncertainty.describe(),
            "gains": gains,
            "plant": "experiments/rotor_lag.py:ROTOR_LAG (tau > 0), heli_jax.AERO (tau = 0)",
        },
        seed=args.seed,
        extra={"wall_s": wall, "study_wall_s": timings},
    )
    print(f"wrote {args.out / 'rotor_lag.md'} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
