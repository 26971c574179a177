"""Finite-time Lyapunov exponents and gradient horizons of gains sets on uncertain scenarios.

    python experiments/lyapunov.py --out out/lyapunov [--n 32] [--gains name=path ...] \
        [--preset hardware|ideal] [--u-max 24|none] [--t-final 20] [--seed 0]

For each gains set, the paper's gains (``paper``: ``heli_jax.Gains()``), the tuned
``tuning/results/robust_gains.json`` (``robust``) and every ``--gains name=path`` (a gains
file; its controller is the one the file names), ``heli_jax.lyapunov_batch`` on the same
``--n`` scenarios of seed ``--seed``, drawn as ``Objective.scenarios`` draws them: the
default ``heli_jax.Uncertainty()`` (+-20% uniform on every AERO and hysteresis parameter,
initial angles within half the output bound), Section IV's sine reference, and, with
sensor noise, scenario i's own noise key. Settings: the ``--preset`` (``hardware`` by
default: 500 Hz, 24 V, delay, encoders, filtered rates, noise, disturbance), with
``--u-max`` (V, or ``none``) and ``--t-final`` (s) overriding it.

Per scenario: the largest FTLE ``exponent`` (1/s), the plant-state part's ``plant_exponent``,
the ``horizon`` (s) after which a window's amplification exceeds ``--growth-limit`` and the
largest amplification of any window (log10; see ``heli_jax.lyapunov``). Runs that failed
(status != 0) are listed but left out of the statistics.

Writes into ``--out``: ``lyapunov.csv`` (one row per gains set and scenario), ``lyapunov.md``
(per gains set: the fraction of runs with a negative exponent, the median and 90th
percentile of the exponent, the median plant exponent, the fraction of runs with a finite
horizon, the median horizon and largest amplification), ``lyapunov.png`` (the exponents'
empirical distribution per gains set, and the cumulative log-growth of a few scenarios
with the growth limit) and ``metadata.json``.
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import io
import time
from pathlib import Path

import jax
import numpy as np

import heli_jax as hj
from heli_jax.gains_io import file_controller
from heli_jax.lyapunov import GROWTH_LIMIT, RECORD_EVERY
from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
from heli_jax.plotting import plot_lyapunov, save_figure
from heli_jax.rollout import output_bound
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.uncertainty import sample_scenarios, scenario_noise_keys

ROBUST_GAINS = Path(__file__).resolve().parents[1] / "tuning" / "results" / "robust_gains.json"
CSV_COLUMNS = (
    "gains",
    "scenario",
    "status",
    "exponent_per_s",
    "plant_exponent_per_s",
    "horizon_s",
    "log_growth_final",
    "max_log10_growth",
    "in_assumptions",
)


def _parse_gains(specs: list[str]) -> dict:
    """``{name: (controller, gains, source)}``: the two defaults, then every ``name=path``."""
    sets = {
        "paper": ("proposed", hj.Gains(), "heli_jax.Gains()"),
        "robust": ("proposed", hj.load_gains(ROBUST_GAINS), str(ROBUST_GAINS)),
    }
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--gains {spec!r} must be name=path")
        if name in sets:
            raise ValueError(f"--gains {spec!r}: the name {name!r} is already used")
        sets[name] = (file_controller(path), hj.load_gains(path), path)
    return sets


def _config(args, controller: str) -> hj.SimConfig:
    overrides = {"t_final": args.t_final, "controller": controller}
    if args.u_max is not None:
        overrides["u_max"] = None if args.u_max.lower() == "none" else float(args.u_max)
    return hj.preset(args.preset, **overrides)


def _scenarios(seed: int, n: int, gains, cfg: hj.SimConfig):
    """``(plant, hysteresis, x0, noise keys, in_assumptions)`` of scenarios 0..n-1 of
    ``seed``, drawn as ``Objective.scenarios`` draws them (Section IV's sine reference)."""
    indices = np.arange(n)
    scen = sample_scenarios(
        seed,
        indices,
        hj.Uncertainty().for_plant(cfg.plant_model),
        plant=cfg.plant_model.params,
        q=np.asarray(output_bound(gains)),
        x_d0=np.asarray(hj.SineReference()(0.0)[0]),
        plant_model=cfg.plant_model,
    )
    keys = scenario_noise_keys(seed, indices) if cfg.hardware.noisy else None
    return scen.plant, scen.hysteresis, scen.x0, keys, np.asarray(scen.in_assumptions)


def _statistics(result) -> dict:
    """Statistics over the runs that never failed (``status == 0``)."""
    status = np.asarray(result.status)
    ok = status == 0
    exponent = np.asarray(result.exponent)[ok]
    horizon = np.asarray(result.horizon)[ok]
    plant = np.asarray(result.plant_exponent)[ok]
    growth = np.asarray(result.max_log_growth)[ok]
    stats = {"n_runs": int(status.size), "n_failed": int((~ok).sum())}
    if not ok.any():
        return stats
    return stats | {
        "fraction_negative": float(np.mean(exponent < 0)),
        "median_exponent": float(np.median(exponent)),
        "p90_exponent": float(np.percentile(exponent, 90)),
        "median_plant_exponent": float(np.median(plant)),
        "fraction_finite_horizon": float(np.mean(np.isfinite(horizon))),
        "median_horizon": float(np.median(horizon)),
        "median_max_log10_growth": float(np.median(growth) / np.log(10.0)),
    }


def _csv(results: dict, assumptions: dict) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for name, r in results.items():
        for i in range(len(np.asarray(r.status))):
            writer.writerow(
                [
                    name,
                    i,
                    int(r.status[i]),
                    format(float(r.exponent[i]), ".6g"),
                    format(float(r.plant_exponent[i]), ".6g"),
                    format(float(r.horizon[i]), ".6g"),
                    format(float(r.log_growth[i, -1]), ".6g"),
                    format(float(r.max_log_growth[i]) / np.log(10.0), ".6g"),
                    bool(assumptions[name][i]),
                ]
            )
    return buffer.getvalue()


def _markdown(stats: dict, walls: dict, args, cfgs: dict) -> str:
    cfg = next(iter(cfgs.values()))
    u = "no voltage limit" if cfg.u_max is None else f"{cfg.u_max:g} V limit"
    lines = [
        f"# Finite-time Lyapunov exponents: {args.n} scenarios (seed {args.seed}, "
        f"heli_jax.Uncertainty()), preset {args.preset!r}, {u}, {args.t_final:g} s of the "
        "sine reference",
        "",
        "Largest FTLE of the closed loop's carry (1/s; heli_jax.lyapunov), the horizon "
        f"at which some window's amplification first exceeds {args.growth_limit:g} (s; inf "
        "if never) and the largest amplification of any window (log10: the order of "
        "magnitude an exact gradient can reach). Statistics over the runs that never failed; "
        "wall: the set's batch, compilation included (a set with the settings of an earlier "
        "one reuses its program).",
        "",
        "| gains | runs | failed | exponent < 0 | median exponent | 90% exponent "
        "| median plant exponent | finite horizon | median horizon (s) "
        "| median largest growth (log10) | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        if "median_exponent" not in s:
            lines.append(
                f"| {name} | {s['n_runs']} | {s['n_failed']} | - | - | - | - | - | - | - "
                f"| {walls[name]:.1f} |"
            )
            continue
        lines.append(
            f"| {name} | {s['n_runs']} | {s['n_failed']} | {s['fraction_negative']:.2f} "
            f"| {s['median_exponent']:.3g} | {s['p90_exponent']:.3g} "
            f"| {s['median_plant_exponent']:.3g} | {s['fraction_finite_horizon']:.2f} "
            f"| {s['median_horizon']:.3g} | {s['median_max_log10_growth']:.3g} "
            f"| {walls[name]:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _parser() -> ArgumentParser:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--n", type=int, default=32, help="scenarios per gains set (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (>= 0)")
    parser.add_argument(
        "--gains", action="append", default=[], metavar="NAME=PATH", help="another gains file"
    )
    parser.add_argument("--preset", default="hardware", choices=sorted(hj.PRESETS))
    parser.add_argument(
        "--u-max", default=None, help="voltage limit (V) or 'none'; default: the preset's"
    )
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument(
        "--record-every", type=int, default=RECORD_EVERY, help="periods between records (>= 1)"
    )
    parser.add_argument(
        "--growth-limit",
        type=float,
        default=GROWTH_LIMIT,
        help="amplification of the horizon (> 1)",
    )
    parser.add_argument("--tangent-seed", type=int, default=0, help="initial tangent (>= 0)")
    parser.add_argument(
        "--curves", type=int, default=3, help="scenarios plotted per gains set (>= 0)"
    )
    return parser


@script("lyapunov")
def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    for flag, value, ok in (
        ("--n", args.n, args.n >= 1),
        ("--seed", args.seed, args.seed >= 0),
        ("--record-every", args.record_every, args.record_every >= 1),
        ("--growth-limit", args.growth_limit, 1 < args.growth_limit < np.inf),
        ("--tangent-seed", args.tangent_seed, args.tangent_seed >= 0),
        ("--curves", args.curves, args.curves >= 0),
    ):
        if not ok:
            raise ValueError(f"{flag}={value!r} is out of range (see --help)")
    if args.u_max is not None and args.u_max.lower() != "none":
        try:
            float(args.u_max)
        except ValueError:
            raise ValueError(f"--u-max={args.u_max!r} must be a number (V) or 'none'") from None
    sets = _parse_gains(args.gains)
    cfgs = {name: _config(args, controller) for name, (controller, _, _) in sets.items()}
    config = {
        "n": args.n,
        "preset": args.preset,
        "sim_configs": cfgs,
        "gains": {name: {"source": src, "gains": g} for name, (_, g, src) in sets.items()},
        "uncertainty": hj.Uncertainty().describe(),
        "record_every": args.record_every,
        "growth_limit": args.growth_limit,
        "tangent_seed": args.tangent_seed,
    }
    claim_output(args.out, "lyapunov", config, what="lyapunov experiment")

    results, assumptions, stats, walls = {}, {}, {}, {}
    start = time.perf_counter()
    for name, (_, gains, _) in sets.items():
        cfg = cfgs[name]
        plant, hysteresis, x0, keys, assumptions[name] = _scenarios(args.seed, args.n, gains, cfg)
        print(f"[lyapunov] {name}: {args.n} scenarios of {cfg.t_final:g} s", flush=True)
        t0 = time.perf_counter()
        try:
            result = hj.lyapunov_batch(
                gains,
                cfg,
                plant=plant,
                hysteresis=hysteresis,
                x0=x0,
                noise_key=keys,
                tangent_seed=args.tangent_seed,
                record_every=args.record_every,
                growth_limit=args.growth_limit,
            )
        except ValueError as err:
            raise ValueError(f"{name}: {err}") from err
        results[name] = jax.tree.map(np.asarray, result)
        walls[name] = time.perf_counter() - t0
        stats[name] = _statistics(results[name])
        print(f"[lyapunov] {name}: {walls[name]:.1f} s", flush=True)
    wall = time.perf_counter() - start

    atomic_write_text(args.out / "lyapunov.csv", _csv(results, assumptions))
    atomic_write_text(args.out / "lyapunov.md", _markdown(stats, walls, args, cfgs))
    title = f"FTLE, {args.n} scenarios (seed {args.seed}), preset {args.preset}, {args.t_final:g} s"
    save_figure(
        plot_lyapunov(results, args.growth_limit, args.curves, title), args.out / "lyapunov.png"
    )
    write_metadata(
        args.out,
        config,
        seed=args.seed,
        extra={"wall_s": wall, "set_wall_s": walls, "statistics": stats},
    )
    print(f"wrote {args.out / 'lyapunov.md'} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
