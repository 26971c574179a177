"""Where the reverse pass's time goes: XLA:CPU kernel launches per period, by kind.

    python benchmarks/profile_gradient.py [--runs 16] [--t-final 0.5]
        [--out benchmarks/results_gradient_profile.json]

On ``--runs`` scenarios of the robust problem (``tuning/configs/robust.toml``, the 10
default tuned parameters, as ``bench_gradient.py``; with the default 16 runs, one group of
``TuneConfig.grad_group``), each of the forward objective and the reverse-mode gradient
(``grad_mode = "reverse"``, checkpointed, full horizon) runs once under
``jax.profiler.trace`` in a fresh process with XLA:CPU's per-kernel trace events on
(``--xla_cpu_enable_xprof_traceme``). Reported per simulated period: the kernels launched
(fusions, copies, dots, ...; not the loops and conditionals that contain them) and the time
inside them, in total and by kind (the operation a fusion is named after: ``pad`` is the
transpose of a slice, ``concatenate`` that of a stack or the stack itself, ``copy`` a
loop-carried buffer copy, ...). Tracing slows every launch, so the times are for
comparing kinds, not for quoting; the counts are the thing to read (they vary by under 1%
between runs).
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import argparse
import collections
import gzip
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from heli_jax.scripting import ArgumentParser, path_arg, script

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("pad", "concatenate", "copy", "reduce", "dynamic", "select", "dot", "exponential")
"""Kinds reported separately (first match in a kernel's name); the rest is "other"."""
CONTAINERS = ("$", "while", "cond", "ThunkExecutor")
"""Trace events that contain kernels (Python frames, loops, conditionals, the executor)."""


def worker(mode: str, runs: int, t_final: float) -> dict:
    import jax
    import numpy as np
    from bench_gradient import robust_problem

    from heli_jax.tuning import Objective

    config = robust_problem(runs, t_final, grad_mode="reverse", truncate=None)
    objective = Objective(config)
    theta = config.parametrisation.init(config.initial)
    scenarios = objective.scenarios(config.seed, np.arange(runs))
    # the compiled functions on prepared scenarios: the scenario draw's own kernels stay
    # out of the trace
    fn = objective._value if mode == "forward" else objective._value_and_grad
    jax.block_until_ready(fn(theta, *scenarios))  # compile outside the trace
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(fn(theta, *scenarios))
        (path,) = Path(tmp).rglob("*.trace.json.gz")
        events = json.load(gzip.open(path))["traceEvents"]
    count, time_us = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(CONTAINERS):
            continue
        kind = next((k for k in KINDS if k in name), "other")
        count[kind] += 1
        time_us[kind] += e.get("dur", 0.0)
    periods = config.sim.n_steps + 1
    return {
        "mode": mode,
        "runs": runs,
        "t_final": t_final,
        "periods": periods,
        "launches_per_period": sum(count.values()) / periods,
        "traced_us_per_period": sum(time_us.values()) / periods,
        "by_kind": {
            k: {
                "launches_per_period": count[k] / periods,
                "traced_us_per_period": time_us[k] / periods,
            }
            for k in (*KINDS, "other")
        },
    }


@script("profile_gradient")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--t-final", type=float, default=0.5)
    parser.add_argument(
        "--out", type=path_arg, default=ROOT / "benchmarks" / "results_gradient_profile.json"
    )
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.runs, args.t_final)))
        return 0
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true").strip()
    results = []
    for mode in ("forward", "reverse"):
        cmd = [sys.executable, __file__, "--worker", mode, "--runs", str(args.runs)]
        cmd += ["--t-final", str(args.t_final)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
    doc = {
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0]},
        "command": " ".join(sys.argv),
        "results": results,
    }
    args.out.write_text(json.dumps(doc, indent=2) + "\n")

    def cells(entries):
        return "".join(
            f" {e['launches_per_period']:10.1f} {e['traced_us_per_period']:11.1f}" for e in entries
        )

    print(
        f"{'kind':12s}"
        + "".join(f" {r['mode'] + ' n':>10s} {r['mode'] + ' us':>11s}" for r in results)
    )
    for kind in (*KINDS, "other"):
        print(f"{kind:12s}" + cells(r["by_kind"][kind] for r in results))
    print(f"{'total':12s}" + cells(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
