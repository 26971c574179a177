"""The paper's three controllers and the LQR, PD and SMC baselines on the same Monte Carlo
scenarios, with ideal sensing and with the hardware preset (README "Baselines and comparison").

    python experiments/compare_controllers.py --out out/compare [--runs 256] [--t-final 20]

Every controller runs its default gains (``heli_jax.default_gains``) on the same ``--runs``
scenarios of seed ``--seed`` (default uncertainty: +-20% uniform on every plant and
hysteresis parameter, initial angles within half the bound), on the paper's sine trajectory,
under two settings:

* ``ideal``: the Section IV loop (1 kHz, exact state) with the 24 V limit of Section V;
* ``hardware``: ``heli_jax.preset("hardware")`` (500 Hz, 24 V, one-sample delay, 2048-count
  encoders, rates from a 50 Hz filtered derivative, angle noise, disturbance torque).

Writes ``comparison.md`` (table), ``comparison.json``, ``compare_ideal.png``,
``compare_hardware.png`` and ``metadata.json`` into ``--out``, and one resumable
``monte_carlo`` folder per study under ``studies/``.
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json

import heli_jax as hj
from heli_jax.controllers import CONTROLLERS
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.plotting import plot_controller_comparison, save_figure
from heli_jax.report import study_statistics
from heli_jax.scripting import ArgumentParser, path_arg, script

SETTINGS = {
    "ideal": "ideal sensing, 1 kHz, 24 V",
    "hardware": "hardware preset",
}


def _cell(stats, key, level, fmt):
    values = stats[key][level] if stats[key] else ["-", "-"]
    return ", ".join(format(v, fmt) if isinstance(v, float) else v for v in values)


def _mrad(stats, level):
    """A quantile row of RMS z1 in mrad."""
    if not stats["rms_z1"]:
        return "-, -"
    return ", ".join(f"{1e3 * v:.2f}" for v in stats["rms_z1"][level])


@script("compare_controllers", resume_hint="resume with --resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--runs", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)

    uncertainty = hj.Uncertainty()
    rows, summaries = [], {kind: {} for kind in SETTINGS}
    for kind in SETTINGS:
        for name in CONTROLLERS:
            overrides = {"u_max": 24.0} if kind == "ideal" else {}
            cfg = hj.preset(
                kind, controller=name, t_final=args.t_final, dtype=args.dtype, **overrides
            )
            gains = hj.default_gains(name)
            folder = args.out / "studies" / kind / name
            print(f"[compare] {kind} / {name}: {args.runs} runs", flush=True)
            result = hj.monte_carlo(
                args.seed,
                args.runs,
                gains,
                cfg,
                uncertainty,
                out_dir=folder,
                resume=args.resume and (folder / "study.json").exists(),
                n_record=0,
                progress=False,
            )
            stats = study_statistics(
                result.summary, gains.q, cfg.u_max, cfg.t_final, result.scenarios.in_assumptions
            )
            summaries[kind][name] = result.summary
            rows.append({"setting": kind, "controller": name, **stats})

    for kind, title in SETTINGS.items():
        save_figure(
            plot_controller_comparison(
                summaries[kind],
                hj.Gains().q,
                f"{title}: same {args.runs} scenarios, seed {args.seed}, default gains",
            ),
            args.out / f"compare_{kind}.png",
        )
    lines = [
        f"# Controllers on the same {args.runs} scenarios (seed {args.seed}, +-20% uniform, "
        f"{args.t_final:g} s of the sine trajectory, {args.dtype})",
        "",
        "Quantiles over the runs that stayed inside their bounds, [pitch, yaw]; "
        "P(violation) with its 95% Clopper-Pearson interval.",
        "",
        "| setting | controller | violations | P(violation) [95%] | median RMS z1 (mrad) "
        "| 95% RMS z1 (mrad) | median peak abs u (V) | median RMS u (V) "
        "| median time in saturation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["p_fail_ci95"]
        mrad = {level: _mrad(r, level) for level in (1, 2)}
        lines.append(
            f"| {r['setting']} | {r['controller']} | {r['n_failed']} | "
            f"{r['p_fail']:.3f} [{lo:.3f}, {hi:.3f}] | {mrad[1]} | {mrad[2]} "
            f"| {_cell(r, 'max_abs_u', 1, '.1f')} | {_cell(r, 'rms_u', 1, '.2f')} "
            f"| {_cell(r, 'sat_fraction', 1, '.3f')} |"
        )
    atomic_write_text(args.out / "comparison.md", "\n".join(lines) + "\n")
    atomic_write_text(args.out / "comparison.json", json.dumps(rows, indent=2) + "\n")
    write_metadata(
        args.out,
        {
            "runs": args.runs,
            "t_final": args.t_final,
            "dtype": args.dtype,
            "uncertainty": uncertainty.describe(),
            "presets": hj.PRESETS,
            "gains": {name: hj.default_gains(name) for name in CONTROLLERS},
        },
        seed=args.seed,
    )
    print(f"wrote {args.out / 'comparison.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
