"""Difference between the float32 fast path and the float64 reference over Case 1.

    python experiments/float32_accuracy.py --out out/float32 [--mc-runs 512]

Writes ``float32_accuracy.json`` (and ``metadata.json``) and prints a summary: the
largest absolute difference of z1, x and u over the paper's 20 s Case 1, the
same relative to the float64 signal's peak, and each precision's status. With
``--mc-runs N`` it also runs the same N Monte Carlo scenarios (default uncertainty,
20 s) in both precisions, without and with the 24 V limit, and reports how many runs
change status and the relative difference of their RMS errors.
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json

import numpy as np

import heli_jax as hj
from heli_jax.controllers import PAPER_CONTROLLERS
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.scripting import ArgumentParser, path_arg, script


def compare(controller: str = "proposed", t_final: float = 20.0) -> dict:
    runs = {
        dtype: hj.simulate(
            hj.Gains(), hj.SimConfig(t_final=t_final, controller=controller, dtype=dtype)
        )
        for dtype in ("float64", "float32")
    }
    ref, fast = runs["float64"], runs["float32"]
    result = {
        "controller": controller,
        "t_final": t_final,
        "status": {d: int(r.status) for d, r in runs.items()},
    }
    for field in ("z1", "x", "u"):
        a = np.asarray(getattr(ref, field))
        b = np.asarray(getattr(fast, field), dtype=np.float64)
        diff = np.abs(a - b).max(axis=0)
        result[f"max_abs_diff_{field}"] = diff.tolist()
        result[f"max_abs_diff_{field}_relative_to_peak"] = (diff / np.abs(a).max(axis=0)).tolist()
    return result


def compare_monte_carlo(n_runs: int, u_max, t_final: float) -> dict:
    runs = {
        dtype: hj.monte_carlo(
            0,
            n_runs,
            hj.Gains(),
            hj.SimConfig(t_final=t_final, u_max=u_max, dtype=dtype),
            progress=False,
        )
        for dtype in ("float64", "float32")
    }
    a, b = runs["float64"].summary, runs["float32"].summary
    both_ok = (np.asarray(a.status) == 0) & (np.asarray(b.status) == 0)
    rel = np.abs(np.asarray(b.rms_z1, float) - np.asarray(a.rms_z1)) / np.asarray(a.rms_z1)
    rel = rel[both_ok]
    return {
        "n_runs": n_runs,
        "u_max": u_max,
        "t_final": t_final,
        "failures": {d: int((np.asarray(r.summary.status) != 0).sum()) for d, r in runs.items()},
        "status_disagreements": int((np.asarray(a.status) != np.asarray(b.status)).sum()),
        "rms_z1_rel_diff_median": np.median(rel, axis=0).tolist(),
        "rms_z1_rel_diff_p95": np.quantile(rel, 0.95, axis=0).tolist(),
        "rms_z1_rel_diff_max": rel.max(axis=0).tolist(),
    }


@script("float32_accuracy")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument("--mc-runs", type=int, default=0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    write_metadata(args.out, {"experiment": "float32_accuracy", "t_final": args.t_final})
    results = [compare(c, args.t_final) for c in PAPER_CONTROLLERS]
    mc = [
        compare_monte_carlo(args.mc_runs, u_max, args.t_final)
        for u_max in (None, 24.0)
        if args.mc_runs
    ]
    atomic_write_text(
        args.out / "float32_accuracy.json",
        json.dumps({"cases": results, "monte_carlo": mc}, indent=2) + "\n",
    )

    def fmt(values):
        return "[" + ", ".join(f"{v:.2e}" for v in values) + "]"

    for r in results:
        print(
            f"{r['controller']}: status {r['status']}, max|dz1| = {fmt(r['max_abs_diff_z1'])} rad"
            f" (relative to peak |z1| {fmt(r['max_abs_diff_z1_relative_to_peak'])}),"
            f" max|du| = {fmt(r['max_abs_diff_u'])} V"
        )
    for r in mc:
        print(
            f"monte carlo, {r['n_runs']} runs, u_max {r['u_max']}: failures {r['failures']}, "
            f"status disagreements {r['status_disagreements']}, RMS z1 relative difference "
            f"median {fmt(r['rms_z1_rel_diff_median'])}, 95% {fmt(r['rms_z1_rel_diff_p95'])}, "
            f"max {fmt(r['rms_z1_rel_diff_max'])}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
