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
``--out``; prints one line per target; exits 1 if a target is missed (the pipeline:
``heli_jax.tuning.validation.validate``).

    python tuning/validate.py --gains tuning/results/robust_gains.json --out out/validate
    python tuning/validate.py --config tuning/configs/highdim.toml \
        --gains tuning/results/highdim_gains.json --cvar-ratio 0.8 --median-ratio 1.0 \
        --no-tracking-target --out out/validate_highdim
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import dataclasses
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import load_tune_config
from heli_jax.tuning.validation import Check, GainSet, Report, axes, validate

ROOT = Path(__file__).resolve().parent


@script("validate", resume_hint="run again to resume")
def main(argv) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gains", type=Path, required=True, help="tuned gains (JSON)")
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "robust.toml")
    parser.add_argument("--runs", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--dtype", default=None, choices=["float64", "float32"])
    parser.add_argument("--baseline", type=Path, default=None, help="baseline gains (JSON)")
    parser.add_argument("--cvar-ratio", type=float, default=0.5)
    parser.add_argument("--median-ratio", type=float, default=None)
    parser.add_argument("--no-tracking-target", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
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
    cfg = config.sim if args.dtype is None else dataclasses.replace(config.sim, dtype=args.dtype)
    own = dataclasses.replace(config, sim=cfg)
    q = config.initial.q  # the configuration's output bound for both sets
    sets = [
        GainSet("baseline", "baseline", baseline, own, q),
        GainSet("tuned", "tuned gains", tuned, own, q),
    ]
    return validate(
        sets,
        _checks(args, config, cfg),
        cost=own,
        seed=args.seed,
        runs=args.runs,
        out=args.out,
        command="validate",
        spec={
            "tune": config,
            "gains": tuned,
            "baseline": baseline,
            "runs": args.runs,
            "seed": args.seed,
            "sim": cfg,
        },
        metadata={
            "tune": config,
            "gains_file": str(args.gains),
            "baseline_file": None if args.baseline is None else str(args.baseline),
            "runs": args.runs,
            "sim": cfg,
        },
        report=_report(args, cfg, config.weights.beta),
        progress=not args.quiet,
    )


def _checks(args, config, cfg) -> list[Check]:
    u_max = cfg.u_max if cfg.u_max is not None else np.inf
    beta, ratio, median = config.weights.beta, args.cvar_ratio, args.median_ratio
    checks = [
        Check("zero violations (tuned)", lambda s: s["tuned"]["violations"] == 0),
        Check(
            f"CVaR_{beta:g} <= {ratio:g}x the baseline's",
            lambda s: s["tuned"]["cvar"] <= ratio * s["baseline"]["cvar"],
        ),
    ]
    if median is not None:
        checks.append(
            Check(
                f"median per-run cost <= {median:g}x the baseline's",
                lambda s: s["tuned"]["median_cost"] <= median * s["baseline"]["median_cost"],
            )
        )
    if not args.no_tracking_target:
        checks.append(
            Check(
                "median tracking no worse (both axes)",
                lambda s: np.less_equal(
                    s["tuned"]["median_rms_z1"], s["baseline"]["median_rms_z1"]
                ).all(),
            )
        )
    checks.append(Check("peak |u| within the limit", lambda s: s["tuned"]["peak_u"] <= u_max))
    return checks


def _report(args, cfg, beta) -> Report:
    baseline = "the config's initial gains" if args.baseline is None else str(args.baseline)

    def rows(results):
        base, mine = results["baseline"], results["tuned"]

        def both(key, spec=".2f", scale=1.0):
            return axes(base[key], spec, scale), axes(mine[key], spec, scale)

        def scalars(key, spec=".4f", ratio=False):
            note = f" ({mine[key] / base[key]:.2f}x)" if ratio else ""
            return f"{base[key]:{spec}}", f"{mine[key]:{spec}}{note}"

        return [
            ("violations", str(base["violations"]), str(mine["violations"])),
            (f"CVaR_{beta:g} of the per-run cost", *scalars("cvar", ratio=True)),
            ("mean per-run cost", *scalars("mean_cost")),
            ("median per-run cost", *scalars("median_cost", ratio=True)),
            ("median RMS z1, pitch / yaw (mrad)", *both("median_rms_z1", ".2f", 1e3)),
            ("95% RMS z1, pitch / yaw (mrad)", *both("p95_rms_z1", ".2f", 1e3)),
            ("peak abs u (V)", *scalars("peak_u", ".2f")),
            ("median RMS u, pitch / yaw (V)", *both("median_rms_u")),
            ("median time at the limit, pitch / yaw (s)", *both("median_sat_time", ".3f")),
            ("median mean abs du, pitch / yaw (V)", *both("median_mean_abs_du", ".4f")),
        ]

    return Report(
        title=f"Validation of {args.gains}",
        intro=[
            f"{args.runs} fresh scenarios (seed {args.seed}), {cfg.t_final:g} s, "
            f"u_max = {cfg.u_max} V, {cfg.dtype}.",
            f"Baseline: {baseline}.",
        ],
        rows=rows,
    )


if __name__ == "__main__":
    raise SystemExit(main())
