"""Difference between the float32 fast path and the float64 reference over Case 1.

    python experiments/float32_accuracy.py --out out/float32

Writes ``float32_accuracy.json`` (and ``metadata.json``) and prints a summary: the
largest absolute difference of z1, x and u over the paper's 20 s Case 1, the
same relative to the float64 signal's peak, and each precision's status.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, write_metadata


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--t-final", type=float, default=20.0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    write_metadata(args.out, {"experiment": "float32_accuracy", "t_final": args.t_final})
    results = [compare(c, args.t_final) for c in hj.CONTROLLERS]
    atomic_write_text(args.out / "float32_accuracy.json", json.dumps(results, indent=2) + "\n")

    def fmt(values):
        return "[" + ", ".join(f"{v:.2e}" for v in values) + "]"

    for r in results:
        print(
            f"{r['controller']}: status {r['status']}, max|dz1| = {fmt(r['max_abs_diff_z1'])} rad"
            f" (relative to peak |z1| {fmt(r['max_abs_diff_z1_relative_to_peak'])}),"
            f" max|du| = {fmt(r['max_abs_diff_u'])} V"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
