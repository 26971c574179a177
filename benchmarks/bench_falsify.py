"""Wall time of a worst-case search in a fresh process, its compilation counted, with JAX's
persistent compilation cache cold and warm: problem (a) of ``experiments/falsification.py``
(the paper's gains, 24 V, +-20%, 2 s, spec ``bound``, budget 2000, ``stop_at_violation``,
the library's defaults otherwise).

Each trial is a new Python process that imports ``heli_jax`` and then times
``hj.worst_case(...)`` for one seed: the programs it uses are compiled (cold: an empty
``HELI_JAX_CACHE`` folder) or loaded (warm: the folder the cold trials filled) inside that
call, and only those; a seed whose first sample already holds a violation builds no
reverse pass. The import is timed apart. Prints a table and writes ``--json``:

    python benchmarks/bench_falsify.py --seeds 10 --json benchmarks/results_falsify.json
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
from pathlib import Path

from heli_jax.outputs import atomic_write_text, provenance
from heli_jax.scripting import ArgumentParser, script

TRIAL = """
import time
t0 = time.perf_counter()
import heli_jax as hj
from heli_jax import compilation_cache
compilation_cache.enable()
t1 = time.perf_counter()
found = hj.worst_case(None, hj.SimConfig(t_final=2.0, u_max=24.0), hj.Uncertainty(),
                      budget_runs=2000, seed={seed}, stop_at_violation=True)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1, found.runs, found.robustness)
"""


def trial(seed: int, cache: Path) -> dict:
    """One fresh process: ``import_s``, ``search_s`` (compilation counted), ``runs``."""
    env = dict(os.environ, HELI_JAX_CACHE=str(cache))
    proc = subprocess.run(
        [sys.executable, "-c", TRIAL.format(seed=seed)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    if proc.returncode != 0:
        raise ValueError(f"the trial of seed {seed} exited {proc.returncode}: {proc.stderr}")
    import_s, search_s, runs, robustness = map(float, proc.stdout.split())
    return {"seed": seed, "import_s": import_s, "search_s": search_s, "runs": runs,
            "robustness": robustness}  # fmt: skip


@script("bench_falsify")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1, one process each")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise ValueError(f"--seeds={args.seeds} must be at least 1")
    results = {"cold": [], "warm": []}
    with tempfile.TemporaryDirectory() as caches:
        shared = Path(caches) / "shared"
        for seed in range(args.seeds):  # each cold trial alone, then into the shared folder
            results["cold"].append(trial(seed, Path(caches) / f"cold{seed}"))
            trial(seed, shared)
            print(f"cold seed {seed}: {results['cold'][-1]['search_s']:.1f} s", flush=True)
        for seed in range(args.seeds):
            results["warm"].append(trial(seed, shared))
            print(f"warm seed {seed}: {results['warm'][-1]['search_s']:.1f} s", flush=True)
    summary = {
        kind: {
            "median_search_s": statistics.median(r["search_s"] for r in rows),
            "median_import_s": statistics.median(r["import_s"] for r in rows),
        }
        for kind, rows in results.items()
    }
    print("| cache | search with compilation, median [min, max] (s) | import, median (s) |")
    print("|---|---|---|")
    for kind, rows in results.items():
        s = [r["search_s"] for r in rows]
        print(f"| {kind} | {statistics.median(s):.2f} [{min(s):.2f}, {max(s):.2f}] | "
              f"{summary[kind]['median_import_s']:.2f} |")  # fmt: skip
    if args.json is not None:
        document = {"trials": results, "summary": summary, "provenance": provenance()}
        atomic_write_text(args.json, json.dumps(document, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
