"""Held-out validation of tuned gains against a baseline, on fresh Monte Carlo scenarios.

Both gain sets run the same ``--runs`` scenarios of ``--seed`` (a seed neither the
training nor the tuner's validation used) under the tuning configuration's loop,
uncertainty and cost. The baseline is the configuration's initial gains (the paper's for
robust.toml, the committed 12-gain robust gains for highdim.toml) unless ``--baseline``
names a gains file. The targets checked:

* zero output-constraint violations with the tuned gains;
* CVaR_beta of the per-run cost at most ``--cvar-ratio`` (default 0.5) x the baseline's;
* with ``--median-ratio R``: the median per-run cost at most R x the baseline's;
* median RMS tracking error (each axis) no worse than the baseline's (unless
  ``--no-tracking-target``);
* peak |u| within the voltage limit.

Writes ``validation.md`` and ``validation.json`` (and the two Monte Carlo studies) to
``--out``; prints one line per target; exits 1 if a target is missed.

    python tuning/validate.py --gains tuning/results/robust_gains.json --out out/validate
    python tuning/validate.py --config tuning/configs/highdim.toml \
        --gains tuning/results/highdim_gains.json --cvar-ratio 0.8 --median-ratio 1.0 \
        --no-tracking-target --out out/validate_highdim
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
from heli_jax.tuning import load_tune_config
from heli_jax.tuning.report import validation_statistics

ROOT = Path(__file__).resolve().parent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gains", type=Path, required=True, help="tuned gains (JSON)")
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "robust.toml")
    parser.add_argument("--runs", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--dtype", default=None, choices=["float64", "float32"])
    parser.add_argument("--baseline", type=Path, default=None, help="baseline gains (JSON)")
    parser.add_argument("--cvar-ratio", type=float, default=0.5)
    parser.add_argument("--median-ratio", type=float, default=None)
    parser.add_argument("--no-tracking-target", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        for name in ("cvar_ratio", "median_ratio"):
            value = getattr(args, name)
            if value is not None and not (0 < value < float("inf")):
                raise ValueError(f"--{name.replace('_', '-')}={value} must be a positive number")
        config = load_tune_config(args.config)
        tuned = hj.load_gains(args.gains, controller=config.sim.controller)
        baseline = (
            config.initial
            if args.baseline is None
            else hj.load_gains(args.baseline, controller=config.sim.controller)
        )
        if args.seed in (config.seed, config.validation_seed):
            raise ValueError(
                f"--seed={args.seed} was used in tuning (seed {config.seed}, validation seed "
                f"{config.validation_seed}); validation needs fresh scenarios"
            )
        cfg = (
            config.sim if args.dtype is None else dataclasses.replace(config.sim, dtype=args.dtype)
        )
        claim_output(
            args.out,
            "validate",
            {
                "tune": config,
                "gains": tuned,
                "baseline": baseline,
                "runs": args.runs,
                "seed": args.seed,
                "sim": cfg,
            },
            resume=True,
        )
        results = {}
        for name, gains in (("baseline", baseline), ("tuned", tuned)):
            result = hj.monte_carlo(
                args.seed,
                args.runs,
                gains,
                cfg,
                config.uncertainty,
                out_dir=args.out / name,
                resume=True,
                progress=not args.quiet,
            )
            results[name] = validation_statistics(
                result.summary, config.initial.q, cfg, config.weights
            )
    except (ValueError, OverflowError, OSError) as err:
        print(f"validate: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("validate: interrupted; run again to resume", file=sys.stderr)
        return 130
    base, mine = results["baseline"], results["tuned"]
    u_max = cfg.u_max if cfg.u_max is not None else np.inf
    beta, ratio = config.weights.beta, args.cvar_ratio
    checks = {
        "zero violations (tuned)": mine["violations"] == 0,
        f"CVaR_{beta:g} <= {ratio:g}x the baseline's": mine["cvar"] <= ratio * base["cvar"],
    }
    if args.median_ratio is not None:
        checks[f"median per-run cost <= {args.median_ratio:g}x the baseline's"] = (
            mine["median_cost"] <= args.median_ratio * base["median_cost"]
        )
    if not args.no_tracking_target:
        checks["median tracking no worse (both axes)"] = all(
            a <= b for a, b in zip(mine["median_rms_z1"], base["median_rms_z1"], strict=True)
        )
    checks["peak |u| within the limit"] = mine["peak_u"] <= u_max
    lines = _report(results, checks, args, config, cfg)
    atomic_write_text(args.out / "validation.md", "\n".join(lines) + "\n")
    atomic_write_text(
        args.out / "validation.json",
        json.dumps({"statistics": results, "checks": checks}, indent=2) + "\n",
    )
    write_metadata(
        args.out,
        {
            "tune": config,
            "gains_file": str(args.gains),
            "baseline_file": None if args.baseline is None else str(args.baseline),
            "runs": args.runs,
            "sim": cfg,
        },
        seed=args.seed,
    )
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(checks.values()) else 1


def _report(results, checks, args, config, cfg) -> list[str]:
    paper, mine = results["baseline"], results["tuned"]
    baseline = "the config's initial gains" if args.baseline is None else str(args.baseline)

    def mrad(v):
        return " / ".join(f"{1e3 * x:.2f}" for x in v)

    rows = [
        ("violations", str(paper["violations"]), str(mine["violations"])),
        (
            f"CVaR_{config.weights.beta:g} of the per-run cost",
            f"{paper['cvar']:.4f}",
            f"{mine['cvar']:.4f} ({mine['cvar'] / paper['cvar']:.2f}x)",
        ),
        ("mean per-run cost", f"{paper['mean_cost']:.4f}", f"{mine['mean_cost']:.4f}"),
        (
            "median per-run cost",
            f"{paper['median_cost']:.4f}",
            f"{mine['median_cost']:.4f} ({mine['median_cost'] / paper['median_cost']:.2f}x)",
        ),
        (
            "median RMS z1, pitch / yaw (mrad)",
            mrad(paper["median_rms_z1"]),
            mrad(mine["median_rms_z1"]),
        ),
        ("95% RMS z1, pitch / yaw (mrad)", mrad(paper["p95_rms_z1"]), mrad(mine["p95_rms_z1"])),
        ("peak abs u (V)", f"{paper['peak_u']:.2f}", f"{mine['peak_u']:.2f}"),
        (
            "median RMS u, pitch / yaw (V)",
            " / ".join(f"{x:.2f}" for x in paper["median_rms_u"]),
            " / ".join(f"{x:.2f}" for x in mine["median_rms_u"]),
        ),
        (
            "median time at the limit, pitch / yaw (s)",
            " / ".join(f"{x:.3f}" for x in paper["median_sat_time"]),
            " / ".join(f"{x:.3f}" for x in mine["median_sat_time"]),
        ),
        (
            "median mean abs du, pitch / yaw (V)",
            " / ".join(f"{x:.4f}" for x in paper["median_mean_abs_du"]),
            " / ".join(f"{x:.4f}" for x in mine["median_mean_abs_du"]),
        ),
    ]
    lines = [
        f"# Validation of {args.gains}",
        "",
        f"{args.runs} fresh scenarios (seed {args.seed}), {cfg.t_final:g} s, "
        f"u_max = {cfg.u_max} V, {cfg.dtype}.",
        "",
        f"Baseline: {baseline}.",
        "",
        "| | baseline | tuned gains |",
        "|---|---|---|",
        *(f"| {a} | {b} | {c} |" for a, b, c in rows),
        "",
        *(f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in checks.items()),
    ]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
