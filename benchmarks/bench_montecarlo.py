"""Throughput, compile time and memory of batched Monte Carlo rollouts.

    python benchmarks/bench_montecarlo.py [--t-final 5] [--repeats 3] [--sizes 1,64,1024,4096]
        [--devices 1,2] [--dtypes float32,float64] [--controller proposed] [--mc-runs 100000]
        [--out benchmarks/results.json]
    python benchmarks/bench_montecarlo.py --default-only [--default-runs 2048]
        [--default-t-final 20] [--default-dtype float32] [--repeats 5]

Every configuration runs in a fresh subprocess (so compile time and peak memory are
its own), with ``XLA_FLAGS=--xla_force_host_platform_device_count=D`` for D devices
(the CPU cores split into D JAX devices, the batch sharded over them). Reported per
configuration: compile time (first call minus the median steady call), the median and
min of ``--repeats`` further calls with *different gain values* (and whether they
recompiled), run-steps per second (runs x steps / median) and the peak resident memory
of the process. Also measured, in the same session:

* the same closed loop as a plain NumPy per-run loop (``tests/reference_numpy.py``,
  written from the paper without this library), one run, in run-steps per second;
* a ``monte_carlo`` study of ``--mc-runs`` runs (summary only) and its peak memory;
* the *default process*: a fresh process with no XLA flag and no ``HELI_JAX_DEVICES``
  that calls ``hj.simulate_batch`` (``--default-runs`` runs of ``--default-t-final`` s,
  ``--default-dtype``, timed around the whole call: input preparation, padding, sharding)
  against the plain sharded rollout (the rows above: the compiled batch called directly on
  inputs placed beforehand, ``XLA_FLAGS`` forcing one device per core) at the same size,
  both also on one device (``HELI_JAX_DEVICES=1``, resp. the flag at 1), in run-steps per
  second and per core used (``--default-only`` runs just this comparison).
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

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

from heli_jax.scripting import ArgumentParser, path_arg, script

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


def worker_default(n: int, dtype: str, t_final: float, repeats: int, controller: str) -> dict:
    """``hj.simulate_batch`` in a process whose device count ``import heli_jax`` chose."""
    import jax
    import numpy as np

    import heli_jax as hj
    from heli_jax.batch import _batch_rollout
    from heli_jax.uncertainty import Uncertainty, sample_scenarios

    cfg = hj.SimConfig(t_final=t_final, dtype=dtype, controller=controller)
    scen = sample_scenarios(0, np.arange(n), Uncertainty(), dtype=dtype)

    def call(gains):
        start = time.perf_counter()
        jax.block_until_ready(
            hj.simulate_batch(gains, cfg, plant=scen.plant, hysteresis=scen.hysteresis, x0=scen.x0)
        )
        return time.perf_counter() - start

    first = call(hj.Gains())
    cache = _batch_rollout._cache_size()
    times = [call(hj.Gains(eta_w=0.2 + 0.01 * (i + 1))) for i in range(repeats)]
    median = statistics.median(times)
    return {
        "n": n,
        "dtype": dtype,
        "devices": jax.local_device_count(),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "device_setup": hj.devices.host_device_setup,
        "t_final": t_final,
        "steps": cfg.n_steps,
        "controller": controller,
        "first_call_s": first,
        "compile_s": first - median,
        "median_s": median,
        "min_s": min(times),
        "times_s": times,
        "run_steps_per_s": n * cfg.n_steps / median,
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


def _spawn(args: list[str], devices: int | None, heli_devices: int | None = None) -> dict:
    """Run a worker in a fresh process: ``devices`` JAX CPU devices forced by ``XLA_FLAGS``,
    or, with ``devices=None``, no device setting at all but ``HELI_JAX_DEVICES=heli_devices``
    if given (the count ``import heli_jax`` chooses)."""
    drop = ("XLA_FLAGS", "HELI_JAX_DEVICES", "JAX_NUM_CPU_DEVICES")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env["JAX_PLATFORMS"] = "cpu"
    if devices is not None:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    elif heli_devices is not None:
        env["HELI_JAX_DEVICES"] = str(heli_devices)
    out = subprocess.run(
        [sys.executable, __file__, "--worker", *args],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@script("bench_montecarlo")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-final", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", default="1,64,1024,4096")
    parser.add_argument("--devices", default="1,2")
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--controller", default="proposed")
    parser.add_argument("--mc-runs", type=int, default=100_000)
    parser.add_argument("--mc-t-final", type=float, default=1.0)
    parser.add_argument("--default-runs", type=int, default=2048, help="0: no default row")
    parser.add_argument("--default-t-final", type=float, default=20.0)
    parser.add_argument("--default-dtype", default="float32")
    parser.add_argument(
        "--default-rounds", type=int, default=1, help="fresh processes per row (median)"
    )
    parser.add_argument(
        "--default-only", action="store_true", help="only the default-process comparison"
    )
    parser.add_argument("--out", type=path_arg, default=None)
    parser.add_argument("--worker", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker is not None:
        kind, *rest = args.worker
        if kind == "batch":
            n, dtype, t_final, repeats, controller = rest
            res = worker_batch(int(n), dtype, float(t_final), int(repeats), controller)
        elif kind == "default":
            n, dtype, t_final, repeats, controller = rest
            res = worker_default(int(n), dtype, float(t_final), int(repeats), controller)
        elif kind == "numpy":
            t_final, repeats, controller = rest
            res = worker_numpy(float(t_final), int(repeats), controller)
        else:
            n_runs, t_final, dtype = rest
            res = worker_mc(int(n_runs), float(t_final), dtype)
        print(json.dumps(res))
        return 0

    import jax

    print(
        f"machine: {platform.machine()} {platform.processor()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, jax {jax.__version__}"
    )
    print(
        f"controller {args.controller}, {args.t_final:g} s horizon at 1 kHz, "
        f"{args.repeats} timed calls per configuration"
    )
    rows, numpy_res, mc = [], None, None
    if not args.default_only:
        rows, numpy_res, mc = _table(args)
    default = _default_comparison(args) if args.default_runs else None
    if args.out:
        results = {"batch": rows, "numpy": numpy_res, "monte_carlo": mc}
        args.out.write_text(json.dumps(results | {"default": default}, indent=2) + "\n")
    return 0


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def _default_comparison(args) -> dict:
    """The default process against the plain sharded rollout, both also on one device."""
    n, t_final, dtype = args.default_runs, args.default_t_final, args.default_dtype
    cores = _cores()
    work = [str(n), dtype, str(t_final), str(args.repeats), args.controller]
    setups = {  # name: (worker, XLA_FLAGS devices, HELI_JAX_DEVICES)
        "plain sharded rollout": ("batch", cores, None),
        "default process (simulate_batch, no flag)": ("default", None, None),
        "plain rollout, 1 device": ("batch", 1, None),
        "simulate_batch, HELI_JAX_DEVICES=1": ("default", None, 1),
    }
    runs = {name: [] for name in setups}
    for _ in range(args.default_rounds):  # alternate the rows (the machine's speed drifts)
        for name, (kind, devices, heli) in setups.items():
            runs[name].append(_spawn([kind, *work], devices, heli))
    print(
        f"\ndefault process: {n} runs x {t_final:g} s, {dtype}, {args.controller}; "
        f"{cores} cores available; {args.repeats} timed calls per process, "
        f"{args.default_rounds} process(es) per row (median of the medians)"
    )
    print(
        "| row | devices | compile (s) | median call (s) | run-steps/s | per core "
        "| fastest call (s) | run-steps/s, fastest | per core, fastest |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    rows = {}
    for name, results in runs.items():
        devices = results[0]["devices"]
        rate = statistics.median(r["run_steps_per_s"] for r in results)
        # The fastest call: the least disturbed by other work on a shared machine.
        best_s = min(r["min_s"] for r in results)
        best = max(r["run_steps_per_s"] * r["median_s"] / r["min_s"] for r in results)
        used = min(devices, cores)
        rows[name] = {
            "devices": devices,
            "cores_used": used,
            "run_steps_per_s": rate,
            "run_steps_per_s_per_core": rate / used,
            "fastest_call_s": best_s,
            "run_steps_per_s_fastest": best,
            "processes": results,
        }
        compile_s = statistics.median(r["compile_s"] for r in results)
        median_s = statistics.median(r["median_s"] for r in results)
        print(
            f"| {name} | {devices} | {compile_s:.2f} | {median_s:.3f} | {rate:.3g} | "
            f"{rate / used:.3g} | {best_s:.3f} | {best:.3g} | {best / used:.3g} |",
            flush=True,
        )
    ratios = {}
    for key, label in (("run_steps_per_s", "median"), ("run_steps_per_s_fastest", "fastest")):
        rate = {name: row[key] for name, row in rows.items()}
        default, plain = (
            rate["default process (simulate_batch, no flag)"],
            rate["plain sharded rollout"],
        )
        lib1, plain1 = rate["simulate_batch, HELI_JAX_DEVICES=1"], rate["plain rollout, 1 device"]
        ratios[label] = {
            "default / plain sharded": default / plain,
            "default / simulate_batch on 1 device": default / lib1,
            "plain sharded / plain on 1 device": plain / plain1,
            "simulate_batch / plain, 1 device": lib1 / plain1,
        }
    for name in ratios["median"]:
        print(
            f"{name}: {ratios['median'][name]:.2f}x (fastest calls: {ratios['fastest'][name]:.2f}x)"
        )
    met = ratios["median"]["default / plain sharded"] >= 2.0
    print(f"target default >= 2.0x plain sharded: {'met' if met else 'not met'}")
    return {
        "n": n,
        "t_final": t_final,
        "dtype": dtype,
        "cores": cores,
        "rows": rows,
        "ratios": ratios,
    }


def _table(args):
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
    return rows, numpy_res, mc


if __name__ == "__main__":
    raise SystemExit(main())
