"""Held-out validation of tuned gains against the paper's, on fresh Monte Carlo scenarios.

Both gain sets run the same ``--runs`` scenarios of ``--seed`` (a seed neither the
training nor the tuner's validation used) under the tuning configuration's loop,
uncertainty and cost, and the targets of the robust study are checked:

* zero output-constraint violations with the tuned gains;
* CVaR_beta of the per-run cost at most half the paper's;
* median RMS tracking error (each axis) no worse than the paper's;
* peak |u| within the voltage limit.

Writes ``validation.md`` and ``validation.json`` (and the two Monte Carlo studies) to
``--out``; prints one line per target; exits 1 if a target is missed.

    python tuning/validate.py --gains tuning/results/robust_gains.json --out out/validate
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
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        config = load_tune_config(args.config)
        tuned = hj.load_gains(args.gains)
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
            {"tune": config, "gains": tuned, "runs": args.runs, "seed": args.seed, "sim": cfg},
            resume=True,
        )
        results = {}
        for name, gains in (("paper", config.initial), ("tuned", tuned)):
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
    paper, mine = results["paper"], results["tuned"]
    u_max = cfg.u_max if cfg.u_max is not None else np.inf
    checks = {
        "zero violations (tuned)": mine["violations"] == 0,
        f"CVaR_{config.weights.beta:g} <= half the paper's": mine["cvar"] <= 0.5 * paper["cvar"],
        "median tracking no worse (both axes)": all(
            a <= b for a, b in zip(mine["median_rms_z1"], paper["median_rms_z1"], strict=True)
        ),
        "peak |u| within the limit": mine["peak_u"] <= u_max,
    }
    lines = _report(results, checks, args, config, cfg)
    atomic_write_text(args.out / "validation.md", "\n".join(lines) + "\n")
    atomic_write_text(
        args.out / "validation.json",
        json.dumps({"statistics": results, "checks": checks}, indent=2) + "\n",
    )
    write_metadata(
        args.out,
        {"tune": config, "gains_file": str(args.gains), "runs": args.runs, "sim": cfg},
        seed=args.seed,
    )
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(checks.values()) else 1


def _report(results, checks, args, config, cfg) -> list[str]:
    paper, mine = results["paper"], results["tuned"]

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
        "| | paper's gains | tuned gains |",
        "|---|---|---|",
        *(f"| {a} | {b} | {c} |" for a, b, c in rows),
        "",
        *(f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in checks.items()),
    ]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
