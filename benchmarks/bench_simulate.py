"""Wall time of one closed-loop run (``heli_jax.simulate``), compile excluded.

    python benchmarks/bench_simulate.py [--repeats 7] [--t-final 20]

Prints, per controller and dtype: compile+first-run time, the median and min of
``--repeats`` further runs, and run-steps per second (steps / median time).
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import platform
import statistics
import time

import jax
import numpy as np

import heli_jax as hj
from heli_jax.scripting import ArgumentParser, script


def bench(cfg: hj.SimConfig, repeats: int) -> dict:
    gains = hj.default_gains(cfg.controller)
    start = time.perf_counter()
    jax.block_until_ready(hj.simulate(gains, cfg))
    first = time.perf_counter() - start
    times = []
    for i in range(repeats):
        # new values, same compiled program
        g = type(gains)(*(np.asarray(v, float) * (1 + 1e-9 * i) for v in gains))
        start = time.perf_counter()
        jax.block_until_ready(hj.simulate(g, cfg))
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {
        "first": first,
        "median": median,
        "min": min(times),
        "steps_per_s": cfg.n_steps / median,
    }


@script("bench_simulate")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--t-final", type=float, default=20.0)
    args = parser.parse_args(argv)
    print(
        f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} "
        f"{jax.default_backend()} device(s), jax {jax.__version__}"
    )
    print(
        "| controller | dtype | compile + first run (s) | median run (s) | min run (s) | steps/s |"
    )
    print("|---|---|---|---|---|---|")
    for controller in hj.CONTROLLERS:
        for dtype in ("float64", "float32"):
            cfg = hj.SimConfig(t_final=args.t_final, controller=controller, dtype=dtype)
            r = bench(cfg, args.repeats)
            print(
                f"| {controller} | {dtype} | {r['first']:.2f} | {r['median']:.3f} "
                f"| {r['min']:.3f} | {r['steps_per_s']:.3g} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
