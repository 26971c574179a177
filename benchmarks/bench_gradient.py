"""Cost of the tuning gradient: time against the forward objective, and peak memory.

    python benchmarks/bench_gradient.py [--runs 256] [--t-final 20] [--repeats 3]
        [--modes forward-value,reverse,reverse-truncated,forward-mode,smoothing]
        [--grad-group 16]
        [--checkpoint-every B] [--out benchmarks/results_gradient.json]

Each mode runs in a fresh subprocess (its compile time and peak resident memory are its
own) on the same ``--runs`` scenarios of the robust problem (``tuning/configs/robust.toml``:
proposed controller, 24 V, float64; the 10 default tuned parameters), the gradient taken
``--grad-group`` runs at a time (``TuneConfig.grad_group``), in checkpointed blocks of
``--checkpoint-every`` periods (``TuneConfig.checkpoint_every``; default ~sqrt(T)):

* ``forward-value``: ``Objective.value``, the objective alone (the reference time);
* ``reverse``: ``Objective.value_and_grad``, reverse mode through the checkpointed scan
  (blocks of ~sqrt(T) periods), full horizon;
* ``reverse-truncated``: the same with the 5 ms truncation of ``robust_truncated.toml``;
* ``forward-mode``: ``jax.jacfwd`` (one tangent per parameter), no stored trajectory;
* ``smoothing``: the Gaussian-smoothing estimate (``grad_mode = "smoothing"``): two
  forward runs per scenario, no derivative of the loop.

Reported: compile time (first call minus the median), median and min of ``--repeats``
calls at different parameter values, their ratio to the ``forward-value`` process's median
and to the forward objective timed again in the same process right after (the machine's
speed drifts over minutes: the second ratio is the steadier one), and the process's peak
RSS (MiB) before that second forward timing.
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import argparse
import dataclasses
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from heli_jax.scripting import ArgumentParser, path_arg, script

ROOT = Path(__file__).resolve().parents[1]
MODES = {
    "forward-value": {},
    "reverse": {"grad_mode": "reverse", "truncate": None},
    "reverse-truncated": {"grad_mode": "reverse", "truncate": 0.005},
    "forward-mode": {"grad_mode": "forward", "truncate": None},
    "smoothing": {"grad_mode": "smoothing", "truncate": None},
}


def robust_problem(runs: int, t_final: float, **overrides):
    """The benchmarks' ``TuneConfig``: ``tuning/configs/robust.toml`` on ``runs`` scenarios of
    ``t_final`` s, the 10 default tuned parameters, ``overrides`` (``TuneConfig`` fields)."""
    from heli_jax.tuning import Parametrisation, load_tune_config

    config = load_tune_config(ROOT / "tuning" / "configs" / "robust.toml")
    return dataclasses.replace(
        config,
        sim=dataclasses.replace(config.sim, t_final=t_final),
        n_train=runs,
        parametrisation=Parametrisation(),
        **overrides,
    )


def worker(
    mode: str, runs: int, t_final: float, repeats: int, grad_group: int, checkpoint_every
) -> dict:
    import jax
    import numpy as np

    from heli_jax.tuning import Objective

    config = robust_problem(
        runs, t_final, grad_group=grad_group, checkpoint_every=checkpoint_every, **MODES[mode]
    )
    objective = Objective(config)
    theta0 = config.parametrisation.init(config.initial)
    indices = np.arange(runs)
    call = objective.value if mode == "forward-value" else objective.value_and_grad

    def timed(fn, shift):
        theta = {k: v + shift for k, v in theta0.items()}
        start = time.perf_counter()
        jax.block_until_ready(fn(theta, config.seed, indices))
        return time.perf_counter() - start

    first = timed(call, 0.0)
    times = [timed(call, 0.01 * (i + 1)) for i in range(repeats)]
    median = statistics.median(times)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    same = {}
    if mode != "forward-value":  # the forward objective again, for a ratio within one process
        timed(objective.value, 0.0)
        forward = statistics.median(
            [timed(objective.value, 0.01 * (i + 1)) for i in range(repeats)]
        )
        same = {"forward_median_s": forward, "ratio_same_process": median / forward}
    return {
        "mode": mode,
        "runs": runs,
        "t_final": t_final,
        "blocks": list(config.blocks()),
        "grad_group": grad_group,
        "compile_s": first - median,
        "median_s": median,
        "min_s": min(times),
        "times_s": times,
        "peak_rss_mib": peak,
        **same,
    }


@script("bench_gradient")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=256)
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--grad-group", type=int, default=16, help="runs per vectorised group")
    parser.add_argument(
        "--checkpoint-every", type=int, default=None, help="periods per checkpointed block"
    )
    parser.add_argument(
        "--out", type=path_arg, default=ROOT / "benchmarks" / "results_gradient.json"
    )
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        print(
            json.dumps(
                worker(
                    args.worker,
                    args.runs,
                    args.t_final,
                    args.repeats,
                    args.grad_group,
                    args.checkpoint_every,
                )
            )
        )
        return 0
    results = []
    for mode in args.modes.split(","):
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        cmd = [
            sys.executable,
            __file__,
            "--worker",
            mode,
            "--runs",
            str(args.runs),
            "--t-final",
            str(args.t_final),
            "--repeats",
            str(args.repeats),
            "--grad-group",
            str(args.grad_group),
        ]
        if args.checkpoint_every is not None:
            cmd += ["--checkpoint-every", str(args.checkpoint_every)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True)
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    base = next((r for r in results if r["mode"] == "forward-value"), None)
    for r in results:
        r["ratio_to_forward"] = None if base is None else r["median_s"] / base["median_s"]
    doc = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "python": sys.version.split()[0],
        },
        "command": " ".join(sys.argv),
        "results": results,
    }
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    header = ("mode", "median s", "x forward", "x fwd same", "compile s", "peak MiB")
    print(f"{header[0]:20s}" + "".join(f" {h:>10s}" for h in header[1:]))
    for r in results:
        ratio = r["ratio_to_forward"]
        same = r.get("ratio_same_process", 1.0 if r["mode"] == "forward-value" else None)
        print(
            f"{r['mode']:20s} {r['median_s']:10.2f} {ratio or float('nan'):10.2f} "
            f"{same or float('nan'):10.2f} {r['compile_s']:10.1f} {r['peak_rss_mib']:10.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
