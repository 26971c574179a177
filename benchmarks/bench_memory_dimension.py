"""Memory of one tuning gradient step against the number of tuned parameters n.

    python benchmarks/bench_memory_dimension.py [--rungs 12 60 251 763] [--modes reverse blend]
        [--t-final 20] [--n-train 16] [--out benchmarks/results_memory_dimension.json]

The problems of the dimension ladder (``tuning/ladder.py``: robust.toml's saturated loop,
the 12 robust constants and the parameter groups on top), ``--n-train`` scenarios over
``--t-final`` s, the gradient of ``Objective.value_and_grad`` in each mode (``reverse``:
reverse mode through the checkpointed scan; ``blend``: its pathwise part at the perturbed
pairs and the antithetic forward runs). Each (n, mode) runs in a fresh subprocess and
reports:

* XLA's own account of the compiled step (``jax.stages.Compiled.memory_analysis``): the
  temporary buffers, arguments and outputs (bytes), exact and free of the machine's noise;
* the process's peak resident memory (MiB) after the compilation and three steps, and the
  same process's RSS before the first step (the interpreter, JAX and the scenarios).

The ratio of each at every n to n = 12 is the figure of merit (target: within 2x at
n ~ 700).
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import argparse
import dataclasses
import json
import platform
import resource
import subprocess
import sys
from pathlib import Path

from heli_jax.scripting import ArgumentParser, path_arg, script

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tuning"))


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(n: int, mode: str, t_final: float, n_train: int) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from ladder import RUNGS

    import heli_jax as hj
    from heli_jax.tuning import Objective, Parametrisation, load_tune_config

    base = load_tune_config(ROOT / "tuning" / "configs" / "robust.toml")
    param = Parametrisation(names=base.parametrisation.names, groups=RUNGS[n])
    config = dataclasses.replace(
        base,
        sim=dataclasses.replace(base.sim, t_final=t_final),
        parametrisation=param,
        n_train=n_train,
        fresh=False,
        grad_mode=mode,
        initial=hj.load_gains(ROOT / "tuning" / "results" / "robust_gains.json"),
    )
    objective = Objective(config)
    indices = np.arange(n_train)
    theta = param.init(config.initial)
    before = _rss_mib()
    step = jax.jit(lambda th: objective.value_and_grad(th, config.seed, indices))
    analysis = step.lower(theta).compile().memory_analysis()
    for i in range(3):
        moved = jax.tree.map(lambda a, i=i: a + 1e-3 * (i + 1), theta)
        jax.block_until_ready(step(moved))
    return {
        "n": param.size,
        "mode": mode,
        "xla_temp_bytes": int(analysis.temp_size_in_bytes),
        "xla_argument_bytes": int(analysis.argument_size_in_bytes),
        "xla_output_bytes": int(analysis.output_size_in_bytes),
        "rss_before_mib": before,
        "peak_rss_mib": _rss_mib(),
    }


@script("bench_memory_dimension")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rungs", type=int, nargs="+", default=[12, 60, 251, 763])
    parser.add_argument("--modes", nargs="+", default=["reverse", "blend"])
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument("--n-train", type=int, default=16)
    parser.add_argument(
        "--out", type=path_arg, default=ROOT / "benchmarks" / "results_memory_dimension.json"
    )
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1], args.t_final, args.n_train)))
        return 0
    rows = []
    for mode in args.modes:
        for n in args.rungs:
            cmd = [sys.executable, __file__, "--child", str(n), mode]
            cmd += ["--t-final", str(args.t_final), "--n-train", str(args.n_train)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            rows.append(row)
            print(
                f"{mode:8s} n={row['n']:4d}  XLA temp {row['xla_temp_bytes'] / 2**20:8.1f} MiB  "
                f"peak RSS {row['peak_rss_mib']:7.1f} MiB (before {row['rss_before_mib']:.0f})",
                flush=True,
            )
    for mode in args.modes:
        mine = [r for r in rows if r["mode"] == mode]
        first = mine[0]
        for r in mine:
            r["xla_temp_ratio"] = r["xla_temp_bytes"] / first["xla_temp_bytes"]
            r["peak_rss_ratio"] = r["peak_rss_mib"] / first["peak_rss_mib"]
    doc = {
        "command": " ".join(
            ["python", "benchmarks/bench_memory_dimension.py", *(argv or sys.argv[1:])]
        ),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "t_final": args.t_final,
        "n_train": args.n_train,
        "rows": rows,
    }
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
