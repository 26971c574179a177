"""Throughput, compile time and memory of batched Monte Carlo rollouts.

    python benchmarks/bench_montecarlo.py [--t-final 5] [--repeats 3] [--sizes 1,64,1024,4096]
        [--devices 1,2] [--dtypes float32,float64] [--controller proposed] [--mc-runs 100000]
        [--out benchmarks/results.json]

Every configuration runs in a fresh subprocess (so compile time and peak memory are
its own), with ``XLA_FLAGS=--xla_force_host_platform_device_count=D`` for D devices
(the CPU cores split into D JAX devices, the batch sharded over them). Reported per
configuration: compile time (first call minus the median steady call), the median and
min of ``--repeats`` further calls with *different gain values* (and whether they
recompiled), run-steps per second (runs x steps / median) and the peak resident memory
of the process. Also measured, in the same session:

* the same closed loop as a plain NumPy per-run loop (``tests/reference_numpy.py``,
  written from the paper without this library), one run, in run-steps per second;
* a ``monte_carlo`` study of ``--mc-runs`` runs (summary only) and its peak memory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker_batch(n: int, dtype: str, t_final: float, repeats: int, controller: str) -> dict:
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import heli_jax as hj
    from heli_jax.batch import _batch_rollout
    from heli_jax.rollout import prepare_inputs
    from heli_jax.uncertainty import Uncertainty, sample_scenarios

    cfg = hj.SimConfig(t_final=t_final, dtype=dtype, controller=controller)
    n_dev = jax.device_count()
    n_pad = -(-n // n_dev) * n_dev
    scen = sample_scenarios(0, np.arange(n_pad), Uncertainty(), dtype=dtype)
    mesh = Mesh(np.array(jax.devices()), ("runs",))
    sharded, rep = NamedSharding(mesh, PartitionSpec("runs")), NamedSharding(mesh, PartitionSpec())

    def call(gains):
        g, p, m, h, x0, ref = prepare_inputs(
            gains, cfg, scen.plant, None, scen.hysteresis, scen.x0, None, batch_shape=(n_pad,)
        )
        p, h, x0 = jax.device_put((p, h, x0), sharded)
        g, m, ref = jax.device_put((g, m, ref), rep)
        start = time.perf_counter()
        jax.block_until_ready(_batch_rollout(cfg, None, g, p, m, h, x0, ref))
        return time.perf_counter() - start

    first = call(hj.Gains())
    cache = _batch_rollout._cache_size()
    times = [call(hj.Gains(eta_w=0.2 + 0.01 * (i + 1))) for i in range(repeats)]
    median = statistics.median(times)
    return {
        "n": n,
        "n_padded": n_pad,
        "dtype": dtype,
        "devices": n_dev,
        "t_final": t_final,
        "steps": cfg.n_steps,
        "controller": controller,
        "first_call_s": first,
        "compile_s": first - median,
        "median_s": median,
        "min_s": min(times),
        "run_steps_per_s": n_pad * cfg.n_steps / median,
        "recompiled": _batch_rollout._cache_size() != cache,
        "peak_rss_mib": _peak_rss_mib(),
    }


def worker_numpy(t_final: float, repeats: int, controller: str) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    import reference_numpy

    import heli_jax as hj

    n_steps = round(t_final / 1e-3)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        reference_numpy.closed_loop(
            n_steps=n_steps, dt=1e-3, centres=hj.rbf_centres(), controller=controller
        )
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {"t_final": t_final, "median_s": median, "run_steps_per_s": n_steps / median}


def worker_mc(n_runs: int, t_final: float, dtype: str) -> dict:
    import jax

    import heli_jax as hj
    from heli_jax.montecarlo import monte_carlo

    start = time.perf_counter()
    r = monte_carlo(
        0,
        n_runs,
        hj.Gains(),
        hj.SimConfig(t_final=t_final, dtype=dtype),
        n_record=0,
        progress=False,
    )
    wall = time.perf_counter() - start
    return {
        "n_runs": n_runs,
        "t_final": t_final,
        "dtype": dtype,
        "devices": jax.device_count(),
        "wall_s": wall,
        "failed": int((r.summary.status != 0).sum()),
        "peak_rss_mib": _peak_rss_mib(),
    }


def _spawn(args: list[str], devices: int) -> dict:
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
    )
    out = subprocess.run(
        [sys.executable, __file__, "--worker", *args],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-final", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", default="1,64,1024,4096")
    parser.add_argument("--devices", default="1,2")
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--controller", default="proposed")
    parser.add_argument("--mc-runs", type=int, default=100_000)
    parser.add_argument("--mc-t-final", type=float, default=1.0)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--worker", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker is not None:
        kind, *rest = args.worker
        if kind == "batch":
            n, dtype, t_final, repeats, controller = rest
            res = worker_batch(int(n), dtype, float(t_final), int(repeats), controller)
        elif kind == "numpy":
            t_final, repeats, controller = rest
            res = worker_numpy(float(t_final), int(repeats), controller)
        else:
            n_runs, t_final, dtype = rest
            res = worker_mc(int(n_runs), float(t_final), dtype)
        print(json.dumps(res))
        return

    import jax

    print(
        f"machine: {platform.machine()} {platform.processor()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, jax {jax.__version__}"
    )
    print(
        f"controller {args.controller}, {args.t_final:g} s horizon at 1 kHz, "
        f"{args.repeats} timed calls per configuration"
    )
    rows = []
    print(
        "| dtype | devices | n | compile (s) | median call (s) | run-steps/s | recompiled "
        "| peak RSS (MiB) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for dtype in args.dtypes.split(","):
        for devices in map(int, args.devices.split(",")):
            for n in map(int, args.sizes.split(",")):
                r = _spawn(
                    ["batch", str(n), dtype, str(args.t_final), str(args.repeats), args.controller],
                    devices,
                )
                rows.append(r)
                print(
                    f"| {dtype} | {devices} | {n} | {r['compile_s']:.2f} | "
                    f"{r['median_s']:.3f} | {r['run_steps_per_s']:.3g} | {r['recompiled']} | "
                    f"{r['peak_rss_mib']:.0f} |",
                    flush=True,
                )
    numpy_res = _spawn(["numpy", "1.0", str(args.repeats), args.controller], 1)
    best = max(r["run_steps_per_s"] for r in rows)
    print(
        f"plain NumPy per-run loop: {numpy_res['run_steps_per_s']:.3g} run-steps/s; "
        f"best batched / NumPy = {best / numpy_res['run_steps_per_s']:.0f}x"
    )
    mc = None
    if args.mc_runs:
        devices = max(map(int, args.devices.split(",")))
        mc = _spawn(["mc", str(args.mc_runs), str(args.mc_t_final), "float32"], devices)
        print(
            f"monte_carlo {mc['n_runs']} runs x {mc['t_final']:g} s (float32, summary only, "
            f"{mc['devices']} devices): {mc['wall_s']:.1f} s, peak RSS "
            f"{mc['peak_rss_mib']:.0f} MiB"
        )
    if args.out:
        args.out.write_text(
            json.dumps({"batch": rows, "numpy": numpy_res, "monte_carlo": mc}, indent=2) + "\n"
        )


if __name__ == "__main__":
    main()
