"""Sensitivity of the paper's Cases 1-2 to the defaults chosen for the paper's gaps.

    python experiments/gap_sensitivity.py --out out/gaps

For each gap (``b1``, ``omega_hat0``, ``rbf_width``) and each tried value, with the
other gains at their defaults, runs the 20 s Section IV simulation of Case 1
(proposed) and Case 2 (no hysteresis compensation) and writes ``gap_sensitivity.md``
and ``.json``: steady RMS z1 (10-20 s), peak |z1|, peak |u| and the Case 2 / Case 1
ratio of the steady RMS error.
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json

import numpy as np

import heli_jax as hj
from heli_jax.metrics import trajectory_metrics
from heli_jax.outputs import atomic_write_text, write_metadata
from heli_jax.scripting import ArgumentParser, path_arg, script

SWEEPS = {
    "b1": (0.01, 0.1, 1.0),
    "omega_hat0": (1.0 / 3.1635, 1.0, 3.0),
    "rbf_width": (0.5, 1.0, 2.0, 4.0),
}


@script("gap_sensitivity")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    write_metadata(args.out, {"experiment": "gap_sensitivity", "sweeps": SWEEPS})
    rows = []
    lines = [
        "| gap | value | case 1 RMS z1 (rad) | case 2 RMS z1 (rad) | case 2 / case 1 "
        "| case 1 max abs z1 (rad) | case 1 max abs u (V) |",
        "|---|---|---|---|---|---|---|",
    ]
    for field, values in SWEEPS.items():
        for value in values:
            gains = hj.Gains()._replace(**{field: value})
            m1, m2 = (
                trajectory_metrics(hj.simulate(gains, hj.SimConfig(controller=c)))
                for c in ("proposed", "no_hysteresis_comp")
            )
            ratio = (np.asarray(m2["rms_z1_steady"]) / np.asarray(m1["rms_z1_steady"])).tolist()
            rows.append(
                {"gap": field, "value": value, "case1": m1, "case2": m2, "ratio_case2_case1": ratio}
            )

            def pair(v, f):
                return ", ".join(format(x, f) for x in v)

            lines.append(
                f"| {field} | {value:.4g} | {pair(m1['rms_z1_steady'], '.3e')} "
                f"| {pair(m2['rms_z1_steady'], '.3e')} | {pair(ratio, '.3f')} "
                f"| {pair(m1['max_abs_z1'], '.3e')} | {pair(m1['max_abs_u'], '.1f')} |"
            )
            print(lines[-1], flush=True)
    atomic_write_text(args.out / "gap_sensitivity.json", json.dumps(rows, indent=2) + "\n")
    atomic_write_text(args.out / "gap_sensitivity.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
