"""Simulate the user PID controller on the user Coulomb-friction plant, then a small Monte Carlo.

    python examples/run_user_models.py [--out DIR]

Prints the headline metrics of a 20 s run on the nominal plant and the outcome of 64
uncertain scenarios (+-20% plant, friction and hysteresis) over 5 s. With ``--out`` it also
writes ``DIR/trajectory.npz``, ``DIR/metrics.json`` and the Monte Carlo study in
``DIR/montecarlo``.
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # import examples.* as a package

import heli_jax as hj  # noqa: E402
from examples.coulomb_plant import COULOMB  # noqa: E402
from examples.pid_controller import PID, PIDGains  # noqa: E402
from heli_jax.metrics import trajectory_metrics  # noqa: E402
from heli_jax.scripting import ArgumentParser, path_arg, script  # noqa: E402


@script("run_user_models")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, default=None, help="output folder (optional)")
    args = parser.parse_args(argv)

    gains = PIDGains()
    cfg = hj.SimConfig(controller=PID, plant_model=COULOMB, t_final=20.0)
    traj = hj.simulate(gains, cfg)
    metrics = trajectory_metrics(traj, t_steady=10.0)
    print(f"PID on {COULOMB.name}, {cfg.t_final:g} s: {metrics['status_text']}")
    print(f"  max |z1|            = {np.round(metrics['max_abs_z1'], 5).tolist()} rad")
    print(f"  RMS z1 (10 s on)    = {np.round(metrics['rms_z1_steady'], 6).tolist()} rad")
    print(f"  max |u|             = {np.round(metrics['max_abs_u'], 2).tolist()} V")

    mc_cfg = hj.SimConfig(controller=PID, plant_model=COULOMB, t_final=5.0)
    mc_out = None if args.out is None else args.out / "montecarlo"
    result = hj.monte_carlo(0, 64, gains, mc_cfg, out_dir=mc_out, resume=True, progress=False)
    s = result.summary
    ok = np.asarray(s.status) == 0
    rms = np.asarray(s.rms_z1)[ok]
    print(f"Monte Carlo, {len(ok)} scenarios of {mc_cfg.t_final:g} s: {int((~ok).sum())} failed")
    if ok.any():
        print(f"  RMS z1 median       = {np.median(rms, axis=0).round(6).tolist()} rad")
        print(f"  RMS z1 worst        = {rms.max(axis=0).round(6).tolist()} rad")

    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        np.savez(args.out / "trajectory.npz", **traj.arrays())
        (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
