"""Which gradient estimator tunes the saturated loop? Short tuning runs, same seeds, compared.

Every estimator starts from the paper's gains on the robust problem of
``tuning/configs/robust_truncated.toml`` (20 s, 24 V, default uncertainty, the 10 default
gains, Adam from 0.05) and runs the same
number of Adam steps on the same fresh training scenarios; the held-out validation
objective (CVaR_0.9 of the per-run cost) is measured before and after. Written to
``--out``: ``estimators.csv`` (one row per estimator and validation point),
``estimators.md`` (the table in the README) and ``estimators.png``.

    python tuning/gradient_estimators.py --out out/estimators            # ~27 min, 2 cores
    python tuning/gradient_estimators.py --out out/est --only "smoothing sigma 0.1, no clipping"
    python tuning/gradient_estimators.py --out out/est --steps 4 --n-train 8 --t-final 2
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import dataclasses
import io
import sys
import time
from pathlib import Path

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import load_tune_config, tune

ROOT = Path(__file__).resolve().parent
_REVERSE = {"grad_mode": "reverse"}
_SMOOTHING = {"grad_mode": "smoothing", "truncate": None}
ESTIMATORS = {
    "full BPTT, no clipping": _REVERSE | {"truncate": None, "per_run_clip": None},
    "full BPTT, per-run clip 10x median": _REVERSE | {"truncate": None, "per_run_clip": 10.0},
    "truncated 0.1 s, per-run clip": _REVERSE | {"truncate": 0.1, "per_run_clip": 10.0},
    "truncated 20 ms, per-run clip": _REVERSE | {"truncate": 0.02, "per_run_clip": 10.0},
    "truncated 5 ms, per-run clip": _REVERSE | {"truncate": 0.005, "per_run_clip": 10.0},
    "truncated 5 ms, no clipping": _REVERSE | {"truncate": 0.005, "per_run_clip": None},
    "smoothing sigma 0.1, per-scenario clip": _SMOOTHING
    | {"smoothing_sigma": 0.1, "per_run_clip": 10.0},
    "smoothing sigma 0.1, no clipping": _SMOOTHING | {"smoothing_sigma": 0.1, "per_run_clip": None},
    "smoothing sigma 0.3, per-scenario clip": _SMOOTHING
    | {"smoothing_sigma": 0.3, "per_run_clip": 10.0},
}


@script("gradient_estimators")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "robust_truncated.toml")
    parser.add_argument(
        "--only", default=None, help="estimator names separated by ';' (default: all)"
    )
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--n-train", type=int, default=32)
    parser.add_argument("--n-validation", type=int, default=256)
    parser.add_argument("--t-final", type=float, default=None, help="override the horizon (s)")
    args = parser.parse_args(argv)
    base = load_tune_config(args.config)
    sim = base.sim if args.t_final is None else dataclasses.replace(base.sim, t_final=args.t_final)
    base = dataclasses.replace(
        base,
        sim=sim,
        steps=args.steps,
        n_train=args.n_train,
        n_validation=args.n_validation,
        validate_every=max(1, args.steps // 3),
    )
    names = list(ESTIMATORS) if args.only is None else [n.strip() for n in args.only.split(";")]
    for name in names:
        if name not in ESTIMATORS:
            raise ValueError(f"unknown estimator {name!r}")
    rows = []
    for name in names:
        options = ESTIMATORS[name]
        config = dataclasses.replace(base, **options)
        start = time.perf_counter()
        result = tune(config, progress=False)
        wall = time.perf_counter() - start
        for row in result.history:
            if "validation" in row:
                rows.append(
                    {
                        "estimator": name,
                        "step": row["step"],
                        "validation": row["validation"],
                        "dropped": sum(r.get("n_dropped", 0) for r in result.history),
                        "wall_s": wall,
                    }
                )
        print(
            f"[estimators] {name}: validation {rows[-1]['validation']:.4g} ({wall:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(args.out / "estimators.csv", buffer.getvalue())
    atomic_write_text(args.out / "estimators.md", _table(rows, base.steps, names))
    save_figure(_figure(rows, names), args.out / "estimators.png")
    chosen = {n: ESTIMATORS[n] for n in names}
    write_metadata(args.out, {"tune": base, "estimators": chosen}, seed=base.seed)
    return 0


def _table(rows, steps, names) -> str:
    lines = [
        f"| estimator | validation CVaR_0.9, start | after {steps} steps | change | "
        "non-finite run gradients dropped |",
        "|---|---|---|---|---|",
    ]
    for name in names:
        mine = [r for r in rows if r["estimator"] == name]
        first, last = mine[0]["validation"], mine[-1]["validation"]
        lines.append(
            f"| {name} | {first:.4f} | {last:.4f} | {100 * (last / first - 1):+.0f}% | "
            f"{mine[-1]['dropped']} |"
        )
    return "\n".join(lines) + "\n"


def _figure(rows, names):
    from heli_jax.plotting import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name in names:
        mine = [r for r in rows if r["estimator"] == name]
        ax.plot([r["step"] for r in mine], [r["validation"] for r in mine], marker="o", label=name)
    ax.set_yscale("log")  # the diverging estimators reach 1e2-1e3
    ax.set_xlabel("Adam step")
    ax.set_ylabel("held-out CVaR$_{0.9}$ of the per-run cost")
    ax.set_title("Gradient estimators on the saturated (24 V) loop")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    hj.SimConfig()  # x64 on before any array is made
    raise SystemExit(main())
