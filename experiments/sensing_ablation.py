"""Where the hardware-tuned controllers' typical run differs: the sensing effects removed one
at a time.

The tuned proposed gains (``tuning/results/hardware_gains.json``) and the tuned LQR+I
(``tuning/results/hardware_lqr_gains.json``) run the same ``--runs`` fresh scenarios of
``--seed`` under the loop and uncertainty of ``tuning/configs/hardware.toml`` (each set in
its own config's loop), first as tuned and then with the hardware effects removed
cumulatively:

* ``hardware``: the preset as it is (delay, 2048-count encoders, filtered-derivative rates,
  0.5 mrad of angle noise, input torques);
* ``no noise``: ``angle_noise = 0``;
* ``no noise, no quantisation``: also ``encoder_counts = None``;
* ``... no delay``: also ``delay = False`` (the rates still from the filtered derivative,
  each set's own ``rate_cutoff``).

The gains stay the hardware-tuned ones throughout (nothing is retuned). Per set and
variant: the median RMS z1 per axis, the median RMS u (both axes), the median mean
``|du|`` per sample and the CVaR_0.9 and median of hardware.toml's per-run cost. If the
gap in the typical run closes as the noise goes, it is the noise path; if it stays, it is
the law and its gains. Writes ``ablation.md``, ``ablation.json``, one resumable Monte Carlo
study per set and variant, and ``metadata.json`` to ``--out``.

    python experiments/sensing_ablation.py --out out/sensing_ablation   # ~10 min, 2 cores
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import dataclasses
import json
from pathlib import Path

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
from heli_jax.rollout import output_bound
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import load_tune_config
from heli_jax.tuning.report import validation_statistics

ROOT = Path(__file__).resolve().parents[1]
TUNING = ROOT / "tuning"
VARIANTS = {
    "hardware": {},
    "no noise": {"angle_noise": 0.0},
    "no noise, no quantisation": {"angle_noise": 0.0, "encoder_counts": None},
    "no noise, no quantisation, no delay": {
        "angle_noise": 0.0,
        "encoder_counts": None,
        "delay": False,
    },
}
"""Variant -> the ``Hardware`` fields replaced (cumulative)."""


def with_hardware(config, **changes):
    """``config`` (a ``TuneConfig``) with its loop's ``Hardware`` fields replaced."""
    hardware = dataclasses.replace(config.sim.hardware, **changes)
    return dataclasses.replace(config, sim=dataclasses.replace(config.sim, hardware=hardware))


@script("sensing_ablation", resume_hint="run again to resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--runs", type=int, default=512)
    parser.add_argument("--seed", type=int, default=2027)
    parser.add_argument("--config", type=Path, default=TUNING / "configs" / "hardware.toml")
    parser.add_argument("--gains", type=Path, default=TUNING / "results" / "hardware_gains.json")
    parser.add_argument("--lqr-config", type=Path, default=TUNING / "configs" / "hardware_lqr.toml")
    parser.add_argument(
        "--lqr-gains", type=Path, default=TUNING / "results" / "hardware_lqr_gains.json"
    )
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if not 1 <= args.runs <= 2**20:
        raise ValueError(f"--runs={args.runs} must be in [1, 2**20]")
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be non-negative")
    configs = {
        "proposed": load_tune_config(args.config),
        "lqr": load_tune_config(args.lqr_config),
    }
    if args.t_final is not None:
        configs = {
            k: dataclasses.replace(c, sim=dataclasses.replace(c.sim, t_final=args.t_final))
            for k, c in configs.items()
        }
    used = {s for c in configs.values() for s in (c.seed, c.validation_seed)}
    if args.seed in used:
        raise ValueError(f"--seed={args.seed} was used in tuning (seeds {sorted(used)})")
    gains = {
        "proposed": hj.load_gains(args.gains, "proposed"),
        "lqr": hj.load_gains(args.lqr_gains, "lqr"),
    }
    spec = {
        "configs": configs,
        "gains": gains,
        "variants": VARIANTS,
        "runs": args.runs,
        "seed": args.seed,
    }
    claim_output(args.out, "sensing_ablation", spec, resume=True)
    cost = configs["proposed"]  # one cost for both sets: hardware.toml's
    results = {}
    for name, config in configs.items():
        for i, (variant, changes) in enumerate(VARIANTS.items()):
            loop = with_hardware(config, **changes)
            study = hj.monte_carlo(
                args.seed,
                args.runs,
                gains[name],
                loop.sim,
                loop.uncertainty,
                out_dir=args.out / f"{name}_{i}",
                resume=True,
                progress=not args.quiet,
            )
            results[name, variant] = validation_statistics(
                study.summary, output_bound(gains[name]), cost.sim, cost.weights
            )
    atomic_write_text(args.out / "ablation.md", _report(results, args))
    table = [{"set": n, "variant": v, **s} for (n, v), s in results.items()]
    atomic_write_text(args.out / "ablation.json", json.dumps(table, indent=2) + "\n")
    write_metadata(args.out, spec, seed=args.seed)
    return 0


LABELS = {"proposed": "proposed, hardware-tuned", "lqr": "LQR+I, hardware-tuned"}


def _report(results: dict, args) -> str:
    lines = [
        "# The hardware-tuned controllers with the sensing effects removed",
        "",
        f"{args.runs} fresh scenarios (seed {args.seed}) of the hardware loop; the effects "
        "are removed cumulatively, the gains stay the hardware-tuned ones. Cost: "
        "hardware.toml's for both sets.",
        "",
        "| loop | controller | median RMS z1, pitch / yaw (mrad) | median RMS u (V) "
        "| median mean abs du, pitch / yaw (V) | median cost | CVaR_0.9 | violations |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        for name in LABELS:
            s = results[name, variant]
            z1 = " / ".join(f"{1e3 * x:.2f}" for x in s["median_rms_z1"])
            du = " / ".join(f"{x:.3f}" for x in s["median_mean_abs_du"])
            lines.append(
                f"| {variant} | {LABELS[name]} | {z1} | {s['median_rms_u_both']:.2f} | {du} "
                f"| {s['median_cost']:.4f} | {s['cvar']:.4f} | {s['violations']} |"
            )
    lines += ["", "Regenerate: `python experiments/sensing_ablation.py --out DIR`."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
