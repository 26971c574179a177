"""Time of a fresh ``heli-jax tune`` process to its first step, with JAX's persistent
compilation cache cold and warm.

Each trial starts ``heli-jax tune --config CONFIG --out <tmp>`` in a new process and stops
it once ``history.csv`` appears (written after the first iteration: the step-0 validation
batch and the first gradient estimate, both compiled in that process). A cold trial uses a
new, empty ``HELI_JAX_CACHE`` folder; a warm trial one that a previous process of the same
command filled. The first warm trial's folder is the one the last cold trial filled. A
floor process (``FLOOR``) measures what no cache can remove: the import and step 0's own
computation. Prints a table and writes ``--json``:

    python benchmarks/bench_startup.py --trials 3 --json benchmarks/results_startup.json
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from heli_jax.outputs import atomic_write_text, provenance
from heli_jax.scripting import ArgumentParser, script

ROOT = Path(__file__).resolve().parents[1]
HELI_JAX_BIN = Path(sys.executable).parent / "heli-jax"


def first_step_seconds(config: Path, cache: Path, timeout: float) -> float:
    """Seconds from the start of a ``heli-jax tune`` process to its first ``history.csv``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tune"
        env = dict(os.environ, HELI_JAX_CACHE=str(cache))
        command = [str(HELI_JAX_BIN), "tune", "--config", str(config), "--out", str(out), "--quiet"]
        start = time.perf_counter()
        proc = subprocess.Popen(command, env=env, stderr=subprocess.PIPE, text=True)
        try:
            while not (out / "history.csv").exists():
                if proc.poll() is not None:
                    raise ValueError(
                        f"heli-jax tune exited {proc.returncode}: {proc.stderr.read()}"
                    )
                if time.perf_counter() - start > timeout:
                    raise ValueError(f"no first step within --timeout={timeout:g} s")
                time.sleep(0.05)
            return time.perf_counter() - start
        finally:
            proc.kill()
            proc.wait()


FLOOR = """
import time
t0 = time.perf_counter()
import heli_jax
from heli_jax.tuning.config import load_tune_config
from heli_jax.tuning.problem import Problem
t1 = time.perf_counter()
problem = Problem(load_tune_config({config!r})).at(0)
x = problem.x0
problem.validation(x), problem.value_and_grad(x)  # compiled (or loaded) here
t2 = time.perf_counter()
problem.validation(x), problem.value_and_grad(x)  # step 0's computation alone
t3 = time.perf_counter()
print(t1 - t0, t3 - t2)
"""
"""A process's floor: ``import heli_jax``, then step 0's two calls (the validation batch, the
first gradient estimate) timed the second time, when nothing is left to compile or load."""


def floor_seconds(config: Path, cache: Path) -> tuple[float, float]:
    """``(import, compute)`` seconds of the ``FLOOR`` process."""
    env = dict(os.environ, HELI_JAX_CACHE=str(cache))
    proc = subprocess.run(
        [sys.executable, "-c", FLOOR.format(config=str(config))],
        env=env,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise ValueError(f"the floor process exited {proc.returncode}: {proc.stderr}")
    import_s, compute_s = map(float, proc.stdout.split()[-2:])
    return import_s, compute_s


@script("bench_startup")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", type=Path, default=ROOT / "tuning" / "configs" / "hardware.toml"
    )
    parser.add_argument("--trials", type=int, default=3, help="cold and warm trials each")
    parser.add_argument("--timeout", type=float, default=600.0, help="per trial (s)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.trials < 1:
        raise ValueError(f"--trials={args.trials} must be at least 1")
    if not args.config.is_file():
        raise ValueError(f"--config={str(args.config)!r} is not a file")
    times = {"cold": [], "warm": []}
    with tempfile.TemporaryDirectory() as caches:
        for i in range(args.trials):
            cache = Path(caches) / f"cold{i}"
            times["cold"].append(first_step_seconds(args.config, cache, args.timeout))
            print(f"cold trial {i + 1}: {times['cold'][-1]:.1f} s", flush=True)
        for i in range(args.trials):  # the last cold trial's folder, now warm
            times["warm"].append(first_step_seconds(args.config, cache, args.timeout))
            print(f"warm trial {i + 1}: {times['warm'][-1]:.1f} s", flush=True)
        floors = [floor_seconds(args.config, cache) for _ in range(args.trials)]
    cold, warm = (statistics.median(times[k]) for k in ("cold", "warm"))
    floor_import = statistics.median(f[0] for f in floors)
    floor_compute = statistics.median(f[1] for f in floors)
    print("\n| cache | median to first step (s) | trials |\n|---|---|---|")
    print(f"| cold | {cold:.1f} | {args.trials} |\n| warm | {warm:.1f} | {args.trials} |")
    print(f"warm / cold = {warm / cold:.2f}")
    print(
        f"floor: import {floor_import:.1f} s + step 0's computation {floor_compute:.1f} s = "
        f"{(floor_import + floor_compute) / cold:.2f} of cold"
    )
    if args.json is not None:
        result = {
            "config": str(
                args.config.relative_to(ROOT) if args.config.is_relative_to(ROOT) else args.config
            ),
            "seconds": times,
            "median_cold_s": cold,
            "median_warm_s": warm,
            "ratio": warm / cold,
            "floor": {"import_s": floor_import, "compute_s": floor_compute, "trials": floors},
            "provenance": provenance(),
        }
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
