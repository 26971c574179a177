"""Worst-case search against sampling: runs to the first violation of the output bound.

The paper's gains on the 24 V loop, +-20% plant and hysteresis uncertainty, initial angles
within half the bound (``hj.Uncertainty()``), a ``--t-final`` horizon. For each seed:

* the search, ``hj.worst_case(..., spec="bound", budget_runs=--budget,
  stop_at_violation=True)`` with its defaults unless ``--starts``, ``--sample``,
  ``--corners``, ``--learning-rate``, ``--patience`` say otherwise: forward-run equivalents
  to its first violation (a reverse pass counted as ``worst_case.REVERSE_COST`` forward
  runs);
* sampling: ``--draws`` uniform draws of the same box (the seed's own), simulated as one
  batch; the index of the first violating draw (runs to the first violation).

Writes ``results.json``, ``worst_case.md`` (median [min, max] over seeds and the success
counts) and ``worst_case.png`` (lowest robustness so far against runs, every seed) to
``--out``.

    python experiments/worst_case.py --out out/worst_case          # ~6 min on 2 cores
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json
import math

import jax
import numpy as np

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, check_out_dir, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.progress import note
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.specs import violates
from heli_jax.worst_case import scenario_box


def _first(values, runs):
    hits = [r for v, r in zip(values, runs, strict=True) if violates(v)]
    return hits[0] if hits else math.inf


def _spread(values) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) * 2 <= len(values):
        return f"not reached in {len(values) - len(finite)}/{len(values)} seeds"
    median = float(np.median(values))
    return f"{median:.4g} [{min(values):.4g}, {max(values):.4g}]"


@script("worst_case")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--t-final", type=float, default=2.0)
    parser.add_argument("--budget", type=int, default=600)
    parser.add_argument("--starts", type=int, default=None, help="default: the library's")
    parser.add_argument("--sample", type=int, default=None, help="default: the library's")
    parser.add_argument("--corners", type=float, default=None, help="default: the library's")
    parser.add_argument("--learning-rate", type=float, default=None, help="default: the library's")
    parser.add_argument("--patience", type=int, default=None, help="default: the library's")
    parser.add_argument("--draws", type=int, default=8192)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.draws < 1:
        raise ValueError(f"--draws={args.draws} must be positive")
    out = check_out_dir(args.out)
    cfg = hj.SimConfig(t_final=args.t_final, u_max=24.0)
    unc = hj.Uncertainty()
    q = np.asarray(hj.Gains().q)
    box = scenario_box(unc, cfg, q, (0.0, 0.0))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    options = {
        k: getattr(args, k)
        for k in ("starts", "sample", "corners", "learning_rate", "patience")
        if getattr(args, k) is not None
    }
    for seed in args.seeds:
        found = hj.worst_case(
            None, cfg, unc, budget_runs=args.budget, seed=seed, stop_at_violation=True, **options
        )
        search = [(h["runs"], h["best"]) for h in found.history]
        xi = jax.random.uniform(
            jax.random.key(10_000 + seed), (args.draws, len(box.names)), minval=-1.0, maxval=1.0
        )
        plants, hysts, x0s = jax.vmap(box.scenario)(xi)
        summary = hj.simulate_batch(hj.Gains(), cfg, plant=plants, hysteresis=hysts, x0=x0s)
        margins = np.min(1 - np.asarray(summary.max_abs_z1) / q, axis=1)
        rows.append(
            {
                "seed": seed,
                "search_runs_to_violation": _first([b for _, b in search], [r for r, _ in search]),
                "search_robustness": found.robustness,
                "search_runs": found.runs,
                "search_history": search,
                "sampling_runs_to_violation": _first(margins, range(1, args.draws + 1)),
                "sampling_violations": int(np.sum(violates(margins))),
                "sampling_lowest": float(margins.min()),
                "sampling_running_min": np.minimum.accumulate(margins).tolist(),
            }
        )
        note(
            f"[seed {seed}] search: {rows[-1]['search_runs_to_violation']} runs to a violation "
            f"(robustness {found.robustness:.3g}); sampling: {rows[-1]['sampling_violations']} "
            f"violations in {args.draws} draws",
            not args.quiet,
        )
    search = [r["search_runs_to_violation"] for r in rows]
    sampling = [r["sampling_runs_to_violation"] for r in rows]
    n = len(rows)
    text = "\n".join(
        [
            f"Paper's gains, 24 V, +-20% plant and hysteresis, {args.t_final:g} s, spec `bound`; "
            f"{n} seeds ({' '.join(map(str, args.seeds))}). Search: budget {args.budget} "
            f"forward-run equivalents, options {options or 'the defaults'}; sampling: "
            f"{args.draws} uniform draws a seed.",
            "",
            "| method | runs to the first violation, median [min, max] | seeds with a violation |",
            "|---|---|---|",
            f"| gradient search | {_spread(search)} | {sum(map(math.isfinite, search))}/{n} |",
            f"| uniform sampling | {_spread(sampling)} | {sum(map(math.isfinite, sampling))}/{n} |",
            "",
            f"Sampling found {sum(r['sampling_violations'] for r in rows)} violations in "
            f"{n * args.draws} draws in all.",
        ]
    )
    atomic_write_text(out / "worst_case.md", text + "\n")
    atomic_write_text(out / "results.json", json.dumps(rows) + "\n")
    _plot(rows, args, out / "worst_case.png")
    write_metadata(out, vars(args) | {"out": str(out)})
    note(text, not args.quiet)
    return 0


def _plot(rows, args, path) -> None:
    from heli_jax.plotting import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")
    for i, row in enumerate(rows):
        runs, best = zip(*row["search_history"], strict=True)
        ax.step(
            runs,
            best,
            where="post",
            color="C0",
            alpha=0.7,
            label="gradient search" if not i else None,
        )
        low = row["sampling_running_min"]
        ax.plot(
            np.arange(1, len(low) + 1),
            low,
            color="C1",
            alpha=0.5,
            label="uniform sampling" if not i else None,
        )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("forward-run equivalents")
    ax.set_ylabel("lowest bound margin so far")
    ax.set_title(f"Paper's gains, 24 V, +-20%, {args.t_final:g} s: {len(rows)} seeds each")
    ax.legend()
    save_figure(fig, path)


if __name__ == "__main__":
    raise SystemExit(main())
