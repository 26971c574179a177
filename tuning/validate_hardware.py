"""Held-out validation of the hardware-tuned gains: the proposed controller against the
tuned LQR+I, on fresh scenarios of the ``"hardware"`` preset, in one report.

Every gain set runs the same ``--runs`` scenarios of ``--seed`` (neither the training nor
the tuners' validation seed) under the loop, uncertainty and cost of ``--config``
(``tuning/configs/hardware.toml``; each set with its own controller): the paper's gains,
the ideal-loop robust gains (``tuning/results/robust_gains.json``), the hardware-tuned
proposed gains (``--gains``), the LQR+I with its default Bryson weights and the tuned
LQR+I (``--lqr-gains``). The targets:

* zero output-constraint violations with the tuned proposed gains;
* median time at the 24 V limit at most 5% of the run on each axis;
* median RMS z1 at most the tuned LQR+I's on each axis;
* CVaR_0.9 of the per-run cost at most the tuned LQR+I's;
* median RMS u (both axes together) below the tuned LQR+I's;
* out of the chaotic regime, on the first ``--chaos-runs`` of those scenarios: the
  largest finite-time Lyapunov exponent over the horizon (``heli_jax.lyapunov``) below 0
  in at least 95% of them, and the exact per-run gradient of the cost with respect to
  the tuned parameters (reverse mode over the whole horizon, no truncation, no clipping)
  finite and within 1e3 times the median norm in at least 95%.

Writes ``validation.md``, ``validation.json``, ``chaos.csv`` (per set and scenario: the
exponent, the horizon at which the exact gradient stops being informative, and, for the
tuned sets, the exact gradient's norm), ``lyapunov.png`` and one Monte Carlo study per set
(resumable) to ``--out``; prints one line per target; exits 1 if a target is missed (the
shared pipeline of ``tuning/validate.py``: ``heli_jax.tuning.validation.validate``).

    python tuning/validate_hardware.py --out out/validate_hardware      # ~15 min, 2 cores
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import dataclasses
import io
import shlex
import sys
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.lyapunov import GROWTH_LIMIT
from heli_jax.outputs import atomic_write_text
from heli_jax.pytrees import get
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import Objective, Parametrisation, load_tune_config
from heli_jax.tuning.validation import Check, GainSet, Report, axes, validate

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
GRADIENT_RATIO = 1e3
"""A per-run gradient above this multiple of the median norm counts as exploded."""


def with_groups_of(param: Parametrisation, gains) -> Parametrisation:
    """``param`` with every parameter group of its controller that ``gains`` holds at full
    size switched on (tuned gains of a config with ``[tunable] groups``, e.g. the
    showcase's), so that the gradient is with respect to all that was tuned."""
    groups = param.controller.groups or {}
    full = [g for g, (field, shape) in groups.items() if np.shape(get(gains, field)) == shape]
    extra = tuple(g for g in full if g not in param.groups)
    return dataclasses.replace(param, groups=param.groups + extra) if extra else param


def chaos(config, gains, seed: int, n: int, gradient: bool) -> dict:
    """``{"ftle": FTLE}`` of the first n scenarios of ``seed`` under ``config``'s loop (its
    controller's), and ``"grad_norm"``, the exact per-run gradient norms with respect to
    the config's tuned parameters (when ``gradient``)."""
    local = dataclasses.replace(
        config,
        initial=gains,
        parametrisation=with_groups_of(config.parametrisation, gains),
        grad_mode="reverse",
        truncate=None,
        per_run_clip=None,
    )
    objective = Objective(local)
    indices = np.arange(n)
    plant, hyst, x0, keys = objective.scenarios(seed, indices)
    out = {
        "ftle": hj.lyapunov_batch(
            gains, config.sim, plant=plant, hysteresis=hyst, x0=x0, noise_key=keys
        )
    }
    if gradient:
        theta = local.parametrisation.init(local.initial)  # rate_cutoff 0 filled in
        norms = []
        for start in range(0, n, 32):  # bounded memory: 32 scenarios a call
            info = objective.value_and_grad(theta, seed, indices[start : start + 32])[2]
            norms.append(np.asarray(info["grad_norms"]))
        out["grad_norm"] = np.concatenate(norms)
    return out


def _fractions(c: dict) -> dict:
    ftle = c["ftle"]
    ok = np.asarray(ftle.status) == 0
    exponent = np.asarray(ftle.exponent)[ok]
    result = {
        "n": int(len(ok)),
        "n_failed": int(np.sum(~ok)),
        "negative_exponent": float(np.mean(exponent < 0)) if ok.any() else 0.0,
        "median_exponent": float(np.median(exponent)) if ok.any() else np.nan,
        "p90_exponent": float(np.quantile(exponent, 0.9)) if ok.any() else np.nan,
        "median_horizon": float(np.median(np.asarray(ftle.horizon))),
    }
    if "grad_norm" in c:
        g = c["grad_norm"]
        finite = np.isfinite(g)
        median = np.median(g[finite]) if finite.any() else np.inf
        result["gradient_usable"] = float(np.mean(finite & (g <= GRADIENT_RATIO * median)))
        result["median_grad_norm"] = float(median)
        result["max_grad_norm"] = float(np.max(np.where(finite, g, np.inf)))
    return result


LABELS = {
    "paper": "proposed, paper's gains",
    "robust": "proposed, robust gains (ideal-loop tuned)",
    "tuned": "proposed, hardware-tuned",
    "lqr_default": "LQR+I, Bryson weights",
    "lqr_tuned": "LQR+I, hardware-tuned",
}
"""The sets' column headers and curve labels."""


def relabelled(label: str) -> dict:
    """``LABELS`` with the tuned sets called ``label`` (e.g. ``"showcase-tuned"``)."""
    return LABELS | {
        k: v.replace("hardware-tuned", label) for k, v in LABELS.items() if "tuned" in k
    }


@script("validate_hardware", resume_hint="run again to resume")
def main(argv) -> int:
    parser = ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    arg = parser.add_argument
    for flag, default, text in (
        ("--config", ROOT / "configs" / "hardware.toml",
         "the proposed controller's loop, uncertainty and cost (every set's cost)"),
        ("--gains", RESULTS / "hardware_gains.json",
         "the tuned proposed gains (default: the committed hardware-tuned ones)"),
        ("--lqr-config", ROOT / "configs" / "hardware_lqr.toml",
         "the LQR+I's loop (its default gains: the Bryson weights)"),
        ("--lqr-gains", RESULTS / "hardware_lqr_gains.json",
         "the tuned LQR+I gains (default: the committed hardware-tuned ones)"),
        ("--robust-gains", RESULTS / "robust_gains.json",
         "the ideal-loop robust gains (a reference row)"),
    ):  # fmt: skip
        arg(flag, type=Path, default=default, help=text)
    arg(
        "--label",
        default=None,
        help="what the tuned sets are, in the report's headers (default: hardware-tuned)",
    )
    arg("--runs", type=int, default=4096, help="fresh scenarios per set (default 4096)")
    arg(
        "--chaos-runs",
        type=int,
        default=512,
        help="the first scenarios of those for the chaos rows (default 512)",
    )
    arg("--seed", type=int, default=2026, help="the scenarios' seed (default 2026)")
    arg("--out", type=path_arg, required=True, help="output folder (resumable)")
    arg("--t-final", type=float, default=None, help="override the horizon (s)")
    arg("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args(argv)
    config = load_tune_config(args.config)
    lqr_config = load_tune_config(args.lqr_config)
    if args.t_final is not None:
        config, lqr_config = (
            dataclasses.replace(c, sim=dataclasses.replace(c.sim, t_final=args.t_final))
            for c in (config, lqr_config)
        )
    for name in ("runs", "chaos_runs"):
        if not 1 <= getattr(args, name) <= 2**20:
            raise ValueError(
                f"--{name.replace('_', '-')}={getattr(args, name)} must be in [1, 2**20]"
            )
    if args.chaos_runs > args.runs:
        raise ValueError(f"--chaos-runs={args.chaos_runs} exceeds --runs={args.runs}")
    gains = {
        "paper": (config.initial, config),
        "robust": (hj.load_gains(args.robust_gains, "proposed"), config),
        "tuned": (hj.load_gains(args.gains, "proposed"), config),
        "lqr_default": (lqr_config.initial, lqr_config),
        "lqr_tuned": (hj.load_gains(args.lqr_gains, "lqr"), lqr_config),
    }
    # each set in its own config's loop; one cost for every set: hardware.toml's
    labels = LABELS if args.label is None else relabelled(args.label)
    sets = [GainSet(name, labels[name], g, own) for name, (g, own) in gains.items()]
    chaos_runs = {}

    def diagnose(s: GainSet) -> dict:
        if not args.quiet:
            print(f"[validate] {s.name}: chaos diagnostic", file=sys.stderr)
        gradient = s.name.endswith("tuned")
        chaos_runs[s.name] = chaos(s.config, s.gains, args.seed, args.chaos_runs, gradient)
        return {"chaos": _fractions(chaos_runs[s.name])}

    return validate(
        sets,
        _checks(config.weights.beta),
        cost=config,
        seed=args.seed,
        runs=args.runs,
        out=args.out,
        command="validate_hardware",
        spec={
            "tune": config,
            "lqr_tune": lqr_config,
            "gains": {s.name: s.gains for s in sets},
            "runs": args.runs,
            "chaos_runs": args.chaos_runs,
            "seed": args.seed,
        },
        report=_report(args, argv, config.sim),
        progress=not args.quiet,
        per_set=diagnose,
        extra_files=lambda out: _write_chaos(out, chaos_runs, labels),
    )


def _checks(beta) -> list[Check]:
    return [
        Check("zero violations (tuned proposed)", lambda s: s["tuned"]["violations"] == 0),
        Check(
            "median time at the limit <= 5% (both axes)",
            lambda s: np.less_equal(s["tuned"]["median_sat_fraction"], 0.05).all(),
        ),
        Check(
            "median RMS z1 <= the tuned LQR+I's (both axes)",
            lambda s: np.less_equal(
                s["tuned"]["median_rms_z1"], s["lqr_tuned"]["median_rms_z1"]
            ).all(),
        ),
        Check(
            f"CVaR_{beta:g} <= the tuned LQR+I's",
            lambda s: s["tuned"]["cvar"] <= s["lqr_tuned"]["cvar"],
        ),
        Check(
            "median RMS u < the tuned LQR+I's",
            lambda s: s["tuned"]["median_rms_u_both"] < s["lqr_tuned"]["median_rms_u_both"],
        ),
        Check(
            "FTLE < 0 in >= 95% of the scenarios",
            lambda s: s["tuned"]["chaos"]["negative_exponent"] >= 0.95,
        ),
        Check(
            "exact gradient finite and <= 1e3 x median in >= 95%",
            lambda s: s["tuned"]["chaos"]["gradient_usable"] >= 0.95,
        ),
    ]


def _write_chaos(out: Path, chaos_runs: dict, labels: dict) -> None:
    from heli_jax.plotting import plot_lyapunov, save_figure

    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["set", "scenario", "exponent", "horizon", "status", "grad_norm"])
    for name, c in chaos_runs.items():
        ftle = c["ftle"]
        columns = (ftle.exponent, ftle.horizon, ftle.status)
        rows = zip(*(np.asarray(a) for a in columns), strict=True)
        for i, (exponent, horizon, status) in enumerate(rows):
            g = c["grad_norm"][i] if "grad_norm" in c else ""
            writer.writerow([name, i, exponent, horizon, status, g])
    atomic_write_text(out / "chaos.csv", buffer.getvalue())
    curves = {labels[k]: v["ftle"] for k, v in chaos_runs.items()}
    title = "Largest finite-time Lyapunov exponent, hardware preset"
    save_figure(plot_lyapunov(curves, GROWTH_LIMIT, 3, title), out / "lyapunov.png")


def _report(args, argv, cfg) -> Report:
    def mrad(r, key):
        return axes(r[key], ".2f", 1e3)

    rows = [
        ("violations", lambda r: str(r["violations"])),
        ("CVaR_0.9 of the per-run cost", lambda r: f"{r['cvar']:.4f}"),
        ("median per-run cost", lambda r: f"{r['median_cost']:.4f}"),
        ("median RMS z1, pitch / yaw (mrad)", lambda r: mrad(r, "median_rms_z1")),
        ("95% RMS z1, pitch / yaw (mrad)", lambda r: mrad(r, "p95_rms_z1")),
        ("median time at the limit, pitch / yaw", lambda r: axes(r["median_sat_fraction"], ".1%")),
        ("median RMS u, both axes (V)", lambda r: f"{r['median_rms_u_both']:.2f}"),
        ("median mean abs du, pitch / yaw (V)", lambda r: axes(r["median_mean_abs_du"], ".3f")),
        ("FTLE < 0 (share of scenarios)", lambda r: f"{r['chaos']['negative_exponent']:.1%}"),
        ("median FTLE (1/s)", lambda r: f"{r['chaos']['median_exponent']:.3f}"),
        ("90% FTLE (1/s)", lambda r: f"{r['chaos']['p90_exponent']:.3f}"),
        ("median gradient horizon (s)", lambda r: f"{r['chaos']['median_horizon']:.3g}"),
        (
            "exact gradient usable (share)",
            lambda r: (
                f"{r['chaos']['gradient_usable']:.1%}" if "gradient_usable" in r["chaos"] else "-"
            ),
        ),
    ]
    return Report(
        title="Hardware-loop validation",
        intro=[
            f"{args.runs} fresh scenarios of the hardware preset (seed {args.seed}), "
            f"{cfg.t_final:g} s, u_max = {cfg.u_max} V, {cfg.dtype}; the chaos rows on the first "
            f"{args.chaos_runs}. Cost: `{args.config.name}`'s for every set."
        ],
        rows=lambda results: [
            (label, *(cell(r) for r in results.values())) for label, cell in rows
        ],
        footer=[f"Regenerate: `{shlex.join(['python', 'tuning/validate_hardware.py', *argv])}`."],
    )


if __name__ == "__main__":
    raise SystemExit(main())
