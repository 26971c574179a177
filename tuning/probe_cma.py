"""A gradient-free probe of the robust problem: are its targets reachable at all?

CMA-ES (the ``cma`` package, ``pip install 'heli-jax[tune]'``) minimises, on one fixed
sample of ``--runs`` training scenarios (the config's ``seed``), the validation targets
of ``tuning/validate.py`` written as one function of the gains:

    f = A(J) / A(J | initial gains)
        + penalty * sum_i relu(median rms z1_i / median rms z1_i | initial gains - 1)

(the config's per-run cost J and aggregate A, CVaR_0.9 for the robust study, without its
``mean_weight``; the median of each axis's RMS tracking error no worse than with the
initial gains), over the config's tuned gains plus ``--extra``
(default ``rbf_width`` and ``gamma``) in the config's parametrisation, from the initial
gains with step size ``--sigma``. Forward evaluations only; no gradient is involved.

Writes to ``--out``: ``gains.json`` (the best candidate, ``hj.load_gains``; check it
with ``python tuning/validate.py --gains DIR/gains.json``), ``history.csv`` (one row per
generation: f, CVaR ratio and median ratios of the best so far, run-steps, wall time),
``state.pkl`` (CMA-ES state after each generation: ``--resume`` continues from it) and
``metadata.json``.

    python tuning/probe_cma.py --out out/probe        # ~2 min on 2 cores (20 x 10 x 64 runs)
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import csv
import dataclasses
import io
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from heli_jax.gains_io import save_gains
from heli_jax.objective import aggregate
from heli_jax.outputs import atomic_write_bytes, atomic_write_text, write_metadata
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import Objective, Parametrisation, load_tune_config

ROOT = Path(__file__).resolve().parent
FIELDS = (
    "generation",
    "f",
    "cvar_ratio",
    "median_ratio_pitch",
    "median_ratio_yaw",
    "run_steps",
    "wall_s",
)


def probe_objective(objective: Objective, param, seed: int, indices, penalty: float):
    """``f(theta_flat) -> (f, cvar ratio, (2,) median ratios)`` relative to the initial gains
    (non-finite f is returned as 1e6)."""
    weights = objective.config.weights

    def stats(theta):
        _, costs, summary = objective.value(theta, seed, indices)
        cvar = float(aggregate(costs, dataclasses.replace(weights, mean_weight=0.0)))
        return cvar, np.median(np.asarray(summary.rms_z1), axis=0)

    cvar0, median0 = stats(param.init(objective.config.initial))

    def f(theta_flat):
        cvar, median = stats(param.unflatten(theta_flat))
        ratio, med = cvar / cvar0, median / median0
        value = ratio + penalty * float(np.sum(np.maximum(med - 1.0, 0.0)))
        return (value if np.isfinite(value) else 1e6), ratio, med

    return f


@script("probe_cma", resume_hint="resume with --resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "robust.toml")
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--runs", type=int, default=64, help="training scenarios")
    parser.add_argument("--t-final", type=float, default=None, help="horizon (s) for quick checks")
    parser.add_argument("--generations", type=int, default=20)
    parser.add_argument("--popsize", type=int, default=10)
    parser.add_argument("--sigma", type=float, default=0.3, help="CMA-ES step in theta")
    parser.add_argument("--penalty", type=float, default=10.0)
    parser.add_argument(
        "--extra", default="rbf_width,gamma", help="gains tuned besides the config's"
    )
    parser.add_argument("--rng-seed", type=int, default=1)
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    try:
        import cma
    except ImportError:
        raise ValueError("CMA-ES needs 'cma': pip install 'heli-jax[tune]'") from None
    config = load_tune_config(args.config)
    extra = tuple(n for n in args.extra.split(",") if n)
    names = config.parametrisation.names + tuple(
        n for n in extra if n not in config.parametrisation.names
    )
    param = Parametrisation(names=names, positivity=config.parametrisation.positivity)
    for name, value in (("runs", args.runs), ("generations", args.generations)):
        if value < 1:
            raise ValueError(f"--{name}={value} must be at least 1")
    if not (args.sigma > 0 and args.penalty >= 0 and args.popsize >= 2):
        raise ValueError("--sigma must be > 0, --penalty >= 0 and --popsize >= 2")
    sim = config.sim
    if args.t_final is not None:
        sim = dataclasses.replace(sim, t_final=args.t_final)
    config = dataclasses.replace(config, sim=sim, parametrisation=param, n_train=args.runs)
    objective = Objective(config)
    indices = np.arange(args.runs)
    f = probe_objective(objective, param, config.seed, indices, args.penalty)
    state_path = args.out / "state.pkl"
    if args.resume and state_path.exists():
        es, history, best = pickle.loads(state_path.read_bytes())
    else:
        x0 = param.flatten(param.init(config.initial))
        es = cma.CMAEvolutionStrategy(
            x0, args.sigma, {"seed": args.rng_seed, "verbose": -9, "popsize": args.popsize}
        )
        history, best = [], (np.inf, None, None, None)
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    write_metadata(args.out, {"tune": config, "probe": options}, seed=config.seed)
    while len(history) < args.generations:
        start = time.perf_counter()
        candidates = es.ask()
        results = [f(x) for x in candidates]
        es.tell(candidates, [r[0] for r in results])
        for x, r in zip(candidates, results, strict=True):
            if r[0] < best[0]:
                best = (r[0], np.array(x), r[1], r[2])
        history.append(
            {
                "generation": len(history) + 1,
                "f": best[0],
                "cvar_ratio": best[2],
                "median_ratio_pitch": best[3][0],
                "median_ratio_yaw": best[3][1],
                "run_steps": (len(history) + 1) * len(candidates) * objective.run_steps(args.runs),
                "wall_s": (history[-1]["wall_s"] if history else 0.0) + time.perf_counter() - start,
            }
        )
        atomic_write_bytes(state_path, pickle.dumps((es, history, best)))
        _write(args.out, history, param, best, config)
        print(
            f"[probe] generation {len(history)}/{args.generations}: f {best[0]:.4f}, CVaR "
            f"{best[2]:.3f}x, median {best[3][0]:.3f}x / {best[3][1]:.3f}x, "
            f"{history[-1]['wall_s']:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    print(f"best gains: {args.out / 'gains.json'}")
    return 0


def _write(out: Path, history, param, best, config) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=FIELDS)
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(out / "history.csv", buffer.getvalue())
    gains = param.gains(param.unflatten(best[1]), config.initial)
    gains = gains._replace(**{n: np.asarray(getattr(gains, n)) for n in gains._fields})
    save_gains(
        out / "gains.json",
        gains,
        info={"probe": "tuning/probe_cma.py", "f": best[0], "training_cvar_ratio": best[2]},
    )


if __name__ == "__main__":
    raise SystemExit(main())
