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
(resumable) to ``--out``; prints one line per target; exits 1 if a target is missed.

    python tuning/validate_hardware.py --out out/validate_hardware      # ~15 min, 2 cores
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import sys
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.lyapunov import GROWTH_LIMIT
from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
from heli_jax.rollout import output_bound
from heli_jax.tuning import Objective, load_tune_config
from heli_jax.tuning.report import validation_statistics

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
GRADIENT_RATIO = 1e3
"""A per-run gradient above this multiple of the median norm counts as exploded."""


def chaos(config, gains, seed: int, n: int, gradient: bool) -> dict:
    """``{"ftle": FTLE}`` of the first n scenarios of ``seed`` under ``config``'s loop (its
    controller's), and ``"grad_norm"``, the exact per-run gradient norms with respect to
    the config's tuned parameters (when ``gradient``)."""
    local = dataclasses.replace(
        config, initial=gains, grad_mode="reverse", truncate=None, per_run_clip=None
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "hardware.toml")
    parser.add_argument("--gains", type=Path, default=RESULTS / "hardware_gains.json")
    parser.add_argument("--lqr-config", type=Path, default=ROOT / "configs" / "hardware_lqr.toml")
    parser.add_argument("--lqr-gains", type=Path, default=RESULTS / "hardware_lqr_gains.json")
    parser.add_argument("--robust-gains", type=Path, default=RESULTS / "robust_gains.json")
    parser.add_argument("--runs", type=int, default=4096)
    parser.add_argument("--chaos-runs", type=int, default=512)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        config = load_tune_config(args.config)
        lqr_config = load_tune_config(args.lqr_config)
        if args.t_final is not None:
            config = dataclasses.replace(
                config, sim=dataclasses.replace(config.sim, t_final=args.t_final)
            )
            lqr_config = dataclasses.replace(
                lqr_config, sim=dataclasses.replace(lqr_config.sim, t_final=args.t_final)
            )
        for name in ("runs", "chaos_runs"):
            if not 1 <= getattr(args, name) <= 2**20:
                raise ValueError(
                    f"--{name.replace('_', '-')}={getattr(args, name)} must be in [1, 2**20]"
                )
        if args.chaos_runs > args.runs:
            raise ValueError(f"--chaos-runs={args.chaos_runs} exceeds --runs={args.runs}")
        used = {config.seed, config.validation_seed, lqr_config.seed, lqr_config.validation_seed}
        if args.seed in used:
            raise ValueError(
                f"--seed={args.seed} was used in tuning (seeds {sorted(used)}); validation "
                "needs fresh scenarios"
            )
        sets = {
            "paper": (config.initial, config),
            "robust": (hj.load_gains(args.robust_gains, "proposed"), config),
            "tuned": (hj.load_gains(args.gains, "proposed"), config),
            "lqr_default": (lqr_config.initial, lqr_config),
            "lqr_tuned": (hj.load_gains(args.lqr_gains, "lqr"), lqr_config),
        }
        spec = {
            "tune": config,
            "lqr_tune": lqr_config,
            "gains": {k: v[0] for k, v in sets.items()},
            "runs": args.runs,
            "chaos_runs": args.chaos_runs,
            "seed": args.seed,
        }
        claim_output(args.out, "validate_hardware", spec, resume=True)
        results, chaos_runs = {}, {}
        for name, (gains, own) in sets.items():  # each set in its own config's loop
            result = hj.monte_carlo(
                args.seed,
                args.runs,
                gains,
                own.sim,
                own.uncertainty,
                out_dir=args.out / name,
                resume=True,
                progress=not args.quiet,
            )
            # one cost for every set: hardware.toml's
            results[name] = validation_statistics(
                result.summary, output_bound(gains), config.sim, config.weights
            )
            if not args.quiet:
                print(f"[validate] {name}: chaos diagnostic", file=sys.stderr)
            chaos_runs[name] = chaos(own, gains, args.seed, args.chaos_runs, name.endswith("tuned"))
            results[name]["chaos"] = _fractions(chaos_runs[name])
    except (ValueError, OverflowError, OSError) as err:
        print(f"validate_hardware: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("validate_hardware: interrupted; run again to resume", file=sys.stderr)
        return 130
    mine, lqr = results["tuned"], results["lqr_tuned"]
    checks = {
        "zero violations (tuned proposed)": mine["violations"] == 0,
        "median time at the limit <= 5% (both axes)": all(
            f <= 0.05 for f in mine["median_sat_fraction"]
        ),
        "median RMS z1 <= the tuned LQR+I's (both axes)": all(
            a <= b for a, b in zip(mine["median_rms_z1"], lqr["median_rms_z1"], strict=True)
        ),
        f"CVaR_{config.weights.beta:g} <= the tuned LQR+I's": mine["cvar"] <= lqr["cvar"],
        "median RMS u < the tuned LQR+I's": mine["median_rms_u_both"] < lqr["median_rms_u_both"],
        "FTLE < 0 in >= 95% of the scenarios": mine["chaos"]["negative_exponent"] >= 0.95,
        "exact gradient finite and <= 1e3 x median in >= 95%": mine["chaos"]["gradient_usable"]
        >= 0.95,
    }
    cfg = config.sim
    atomic_write_text(args.out / "validation.md", _report(results, checks, args, cfg))
    atomic_write_text(
        args.out / "validation.json",
        json.dumps({"statistics": results, "checks": checks}, indent=2) + "\n",
    )
    _write_chaos(args.out, chaos_runs)
    write_metadata(args.out, spec, seed=args.seed)
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(checks.values()) else 1


LABELS = {
    "paper": "proposed, paper's gains",
    "robust": "proposed, robust gains (ideal-loop tuned)",
    "tuned": "proposed, hardware-tuned",
    "lqr_default": "LQR+I, Bryson weights",
    "lqr_tuned": "LQR+I, hardware-tuned",
}


def _write_chaos(out: Path, chaos_runs: dict) -> None:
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
    curves = {LABELS[k]: v["ftle"] for k, v in chaos_runs.items()}
    title = "Largest finite-time Lyapunov exponent, hardware preset"
    save_figure(plot_lyapunov(curves, GROWTH_LIMIT, 3, title), out / "lyapunov.png")


def _report(results, checks, args, cfg) -> str:
    def mrad(v):
        return " / ".join(f"{1e3 * x:.2f}" for x in v)

    def pct(v):
        return " / ".join(f"{100 * x:.1f}%" for x in v)

    rows = [
        ("violations", lambda r: str(r["violations"])),
        ("CVaR_0.9 of the per-run cost", lambda r: f"{r['cvar']:.4f}"),
        ("median per-run cost", lambda r: f"{r['median_cost']:.4f}"),
        ("median RMS z1, pitch / yaw (mrad)", lambda r: mrad(r["median_rms_z1"])),
        ("95% RMS z1, pitch / yaw (mrad)", lambda r: mrad(r["p95_rms_z1"])),
        ("median time at the limit, pitch / yaw", lambda r: pct(r["median_sat_fraction"])),
        ("median RMS u, both axes (V)", lambda r: f"{r['median_rms_u_both']:.2f}"),
        (
            "median mean abs du, pitch / yaw (V)",
            lambda r: " / ".join(f"{x:.3f}" for x in r["median_mean_abs_du"]),
        ),
        (
            "FTLE < 0 (share of scenarios)",
            lambda r: f"{100 * r['chaos']['negative_exponent']:.1f}%",
        ),
        ("median FTLE (1/s)", lambda r: f"{r['chaos']['median_exponent']:.3f}"),
        ("90% FTLE (1/s)", lambda r: f"{r['chaos']['p90_exponent']:.3f}"),
        ("median gradient horizon (s)", lambda r: f"{r['chaos']['median_horizon']:.3g}"),
        (
            "exact gradient usable (share)",
            lambda r: (
                f"{100 * r['chaos']['gradient_usable']:.1f}%"
                if "gradient_usable" in r["chaos"]
                else "-"
            ),
        ),
    ]
    names = list(results)
    lines = [
        "# Hardware-loop validation",
        "",
        f"{args.runs} fresh scenarios of the hardware preset (seed {args.seed}), "
        f"{cfg.t_final:g} s, u_max = {cfg.u_max} V, {cfg.dtype}; the chaos rows on the first "
        f"{args.chaos_runs}. Cost: `{args.config.name}`'s for every set.",
        "",
        "| | " + " | ".join(LABELS[n] for n in names) + " |",
        "|---|" + "---|" * len(names),
        *(f"| {label} | " + " | ".join(f(results[n]) for n in names) + " |" for label, f in rows),
        "",
        *(f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in checks.items()),
        "",
        "Regenerate: `python tuning/validate_hardware.py --out DIR`.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
