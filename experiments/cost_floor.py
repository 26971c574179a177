"""The floor of a tuning problem's CVaR: what no controller can beat, found by optimising
the input itself.

    python experiments/cost_floor.py --out out/cost_floor \
        [--config tuning/configs/highdim.toml] [--gains name=path ...] [--runs 4096] \
        [--seed 2026] [--horizon 1.0] [--steps 2000] [--lr 0.5] [--chunk 128] \
        [--cvar-ratio 0.8]

Every controller's per-run cost J_i (``heli_jax.objective.run_cost``) is at least the
part of its tracking and peak-error terms that the first ``--horizon`` seconds make
(every term of J is non-negative and these are sums and a maximum over a subset of its
samples). Over those seconds the best any controller can do is the best *input*: a
clairvoyant open-loop voltage sequence u_k in [-u_max, u_max]^2 that knows the true
plant, hysteresis and initial state. For each run i of the baseline's CVaR tail S (its
worst ``ceil((1 - beta) n)`` runs) this script minimises that partial cost over the
input, by projected Adam on the exact gradient through the simulator (``--steps``
steps of ``--lr`` volts, every period's input a parameter), from the baseline's own
input (a step across the output bound is undone), and keeps the best input that keeps the
output constraint (so floor_i <= the baseline's partial cost; 0 where none is found). A
controller that violates the constraint pays ``violation`` (10), above these floors. Then,
for every controller C,

    CVaR_beta(J_C) >= CVaR_beta(floor) >= mean over S of floor_i,

the bound reported: a CVaR target below it is out of reach of any controller, gains and
structure alike (up to the optimiser: a better input than the one found would lower it).

The scenarios are those ``tuning/validate.py`` draws (``--seed``, the configuration's
uncertainty and loop), the baseline the configuration's initial gains (the committed
12-gain robust gains for highdim.toml); each ``--gains name=path`` is costed beside it.
Writes into ``--out``: one Monte Carlo study per gains set, ``floor/chunk_*.npz`` as the
optimisation goes (a rerun resumes), ``floor.json``, ``floor.md``, ``floor.png`` and
``metadata.json``; the report says whether a CVaR of ``--cvar-ratio`` x the baseline's is
out of reach.
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

import heli_jax as hj
from heli_jax.objective import run_cost, tail_size
from heli_jax.outputs import atomic_write_text, claim_output, save_npz, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.protocols import DEFAULT_BOUND
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.tuning import load_tune_config

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "tuning" / "configs" / "highdim.toml"
DEFAULT_GAINS = ("highdim=" + str(ROOT / "tuning" / "results" / "highdim_gains.json"),)


class InputSequence(NamedTuple):
    """The open-loop input: ``u`` (n_periods, 2) V, applied one row a period."""

    u: jax.Array = np.zeros((1, 2))
    q: jax.Array = np.asarray(DEFAULT_BOUND)


def _open_loop_law(x_meas, ref, k, gains, model, dt):
    i = jnp.minimum(k.astype(jnp.int32), gains.u.shape[0] - 1)
    return gains.u[i], k + 1


OPEN_LOOP = hj.Controller(
    "open_loop",
    lambda gains, dtype: jnp.zeros((), dtype),
    _open_loop_law,
    default_gains=InputSequence,
)


def partial_cost(z1, q, weights, n_samples_full: int):
    """The tracking and peak-error terms of ``run_cost`` that the samples ``z1`` (K, 2)
    (rad) make, for a run of ``n_samples_full`` samples in all: a lower bound on its J."""
    tracking = weights.tracking * jnp.sum(z1**2, axis=-2) / n_samples_full / q**2
    near = jnp.maximum(jnp.max(jnp.abs(z1), axis=-2) / q - weights.bound_margin, 0.0)
    peak = weights.bound * (near / (1.0 - weights.bound_margin)) ** 2
    return jnp.sum(tracking + peak, axis=-1), jnp.sum(peak, axis=-1)


def tail_set(costs, beta: float) -> np.ndarray:
    """Indices of the ``ceil((1 - beta) n)`` largest costs (the CVaR_beta tail)."""
    return np.argsort(np.asarray(costs), kind="stable")[-tail_size(len(costs), beta) :]


def _parse_gains(specs, controller) -> dict:
    sets = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--gains {spec!r} must be name=path")
        if name in sets or name == "baseline":
            raise ValueError(f"--gains {spec!r}: the name {name!r} is already used")
        sets[name] = hj.load_gains(path, controller=controller)
    return sets


def _args_json(args) -> dict:
    """The command line's arguments, paths as strings."""
    return {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}


def _check_args(args) -> None:
    for name in ("runs", "steps", "chunk"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}={getattr(args, name)} must be a positive integer")
    for name in ("horizon", "lr", "cvar_ratio"):
        if not (0 < getattr(args, name) < math.inf):
            raise ValueError(f"--{name}={getattr(args, name)} must be a positive number")


def optimise_inputs(u0, cfg, scen, q, weights, n_samples_full, steps, lr):
    """Projected Adam on the open-loop input of each run, from ``u0`` (m, K, 2) V.

    A step that takes a run across the output bound is undone for that run: it returns to
    its best input so far, its gradient is left out of the moments, and its steps are
    halved from then on (the frozen state of a failed run has no useful gradient).

    Args:
      u0: initial inputs, one (K, 2) sequence per run; K periods make the horizon.
      cfg: the loop (``SimConfig``, its ``u_max`` the box), horizon K periods.
      scen: ``(plant, hysteresis, x0)`` of the m runs, leading axis m.
      q: (2,) output bound (rad).
      weights: ``CostWeights``.
      n_samples_full: samples of the full-horizon run the partial cost is a part of.
      steps: Adam steps.
      lr: Adam's step (V).

    Returns:
      ``(best (m,), best_peak (m,), history (steps + 1,))``: each run's lowest partial cost
      among the inputs that kept the output constraint, its peak-error part, and the mean
      over the runs of that best at each step.
    """
    cfg_ol = dataclasses.replace(cfg, controller=OPEN_LOOP)
    u_max = cfg.u_max
    q = jnp.asarray(q)

    def one(u, plant, hysteresis, x0):
        traj = hj.simulate(InputSequence(u, q), cfg_ol, plant=plant, hysteresis=hysteresis, x0=x0)
        cost, peak = partial_cost(traj.z1, q, weights, n_samples_full)
        return cost, (cost, peak, traj.status)

    def total(u):
        cost, aux = jax.vmap(one)(u, *scen)
        return jnp.sum(cost), aux

    value_and_grad = jax.jit(jax.value_and_grad(total, has_aux=True))
    opt = optax.adam(lr)

    @jax.jit
    def update(carry, cost, peak, status, grad):
        u, u_best, best, best_peak, scale, state = carry
        ok = (status == 0)[:, None, None]
        better = (status == 0) & (cost < best)
        best, best_peak = jnp.where(better, cost, best), jnp.where(better, peak, best_peak)
        u_best = jnp.where(better[:, None, None], u, u_best)
        scale = jnp.where(ok, scale, 0.5 * scale)
        step, state = opt.update(jnp.where(ok, grad, 0.0), state)
        u = jnp.clip(jnp.where(ok, u, u_best) + scale * step, -u_max, u_max)
        return u, u_best, best, best_peak, scale, state

    m = u0.shape[0]
    inf = jnp.full(m, jnp.inf, jnp.result_type(u0))  # not weak-typed: update compiles once
    carry = (u0, u0, inf, inf, jnp.ones((m, 1, 1)), opt.init(u0))
    history = []
    for _ in range(steps + 1):
        (_, (cost, peak, status)), grad = value_and_grad(carry[0])
        carry = update(carry, cost, peak, status, grad)
        history.append(float(jnp.mean(carry[2])))
    return np.asarray(carry[2]), np.asarray(carry[3]), np.asarray(history)


def baseline_inputs(gains, cfg, scen):
    """The baseline's applied input (m, K, 2) and partial run over ``cfg``'s horizon."""

    def one(plant, hysteresis, x0):
        traj = hj.simulate(gains, cfg, plant=plant, hysteresis=hysteresis, x0=x0)
        return traj.u[:-1], traj.z1, traj.status

    return jax.jit(jax.vmap(one))(*scen)


@script("cost_floor", resume_hint="run again to resume")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--gains", nargs="*", default=list(DEFAULT_GAINS))
    parser.add_argument("--runs", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--horizon", type=float, default=1.0, help="seconds (default 1.0)")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--lr", type=float, default=0.5, help="Adam step (V, default 0.5)")
    parser.add_argument("--chunk", type=int, default=128, help="tail runs per optimisation")
    parser.add_argument(
        "--cvar-ratio", type=float, default=0.8, help="target CVaR ratio the report checks"
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    _check_args(args)
    config = load_tune_config(args.config)
    cfg = config.sim
    if cfg.u_max is None:
        raise ValueError(f"--config {args.config}: the loop has no voltage limit (u_max)")
    if args.horizon > cfg.t_final:
        raise ValueError(f"--horizon={args.horizon} exceeds the loop's t_final={cfg.t_final}")
    sets = {"baseline": config.initial} | _parse_gains(args.gains, cfg.controller)
    spec = {k: v for k, v in _args_json(args).items() if k not in ("out", "quiet", "cvar_ratio")}
    claim_output(args.out, "cost_floor", {"args": spec, "gains": sets}, resume=True)
    return _run(args, config, sets)


def _run(args, config, sets) -> int:
    cfg, weights = config.sim, config.weights
    q = np.asarray(config.initial.q)
    costs, studies = {}, {}
    for name, gains in sets.items():
        studies[name] = hj.monte_carlo(
            args.seed,
            args.runs,
            gains,
            cfg,
            config.uncertainty,
            out_dir=args.out / name,
            resume=True,
            progress=not args.quiet,
        )
        costs[name] = np.asarray(
            run_cost(studies[name].summary, q, cfg.u_max, cfg.t_final, weights)
        )
    tail = tail_set(costs["baseline"], weights.beta)
    scen = studies["baseline"].scenarios
    cfg_h = dataclasses.replace(cfg, t_final=args.horizon)
    n_full = cfg.n_steps + 1
    floor, floor_peak, base_partial, base_peak = (np.empty(len(tail)) for _ in range(4))
    started = time.perf_counter()
    for c, lo in enumerate(range(0, len(tail), args.chunk)):
        idx = tail[lo : lo + args.chunk]
        path = args.out / "floor" / f"chunk_{c:04d}.npz"
        part = dict(np.load(path)) if path.exists() else {}
        if not np.array_equal(part.get("index"), idx):
            one = (
                jax.tree.map(lambda a, idx=idx: jnp.asarray(a)[idx], scen.plant),
                jax.tree.map(lambda a, idx=idx: jnp.asarray(a)[idx], scen.hysteresis),
                jnp.asarray(scen.x0)[idx],
            )
            u0, z1, status = baseline_inputs(sets["baseline"], cfg_h, one)
            cost0, peak0 = partial_cost(z1, jnp.asarray(q), weights, n_full)
            best, best_peak, history = optimise_inputs(
                u0, cfg_h, one, q, weights, n_full, args.steps, args.lr
            )
            part = {
                "index": idx,
                # a run without a feasible input found has no floor: 0, the safe bound
                "floor": np.nan_to_num(
                    np.minimum(best, np.where(status == 0, cost0, np.inf)), posinf=0.0
                ),
                "floor_peak": best_peak,
                "baseline_partial": np.asarray(cost0),
                "baseline_peak": np.asarray(peak0),
                "history": history,
            }
            save_npz(path, **part)
        sl = slice(lo, lo + len(idx))
        floor[sl], floor_peak[sl] = part["floor"], part["floor_peak"]
        base_partial[sl], base_peak[sl] = part["baseline_partial"], part["baseline_peak"]
        if not args.quiet:
            print(
                f"floor: {lo + len(idx)}/{len(tail)} tail runs, "
                f"{time.perf_counter() - started:.0f} s",
                file=sys.stderr,
            )
    result = _summarise(costs, tail, floor, floor_peak, base_partial, base_peak, weights, args)
    atomic_write_text(args.out / "floor.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(args.out / "floor.md", _report(result, args, config) + "\n")
    _figure(args.out / "floor.png", costs, tail, floor, result, weights.beta)
    write_metadata(args.out, {"args": _args_json(args), "tune": config}, seed=args.seed)
    if not args.quiet:
        print(
            f"CVaR_{weights.beta:g} floor {result['floor_bound']:.4f} = "
            f"{result['floor_ratio']:.3f}x the baseline's {result['cvar']['baseline']:.4f}"
        )
    return 0


def _summarise(costs, tail, floor, floor_peak, base_partial, base_peak, weights, args) -> dict:
    cvar = {name: float(np.mean(np.sort(c)[-len(tail) :])) for name, c in costs.items()}
    bound = float(np.mean(floor))
    return {
        "n_runs": int(len(costs["baseline"])),
        "n_tail": int(len(tail)),
        "beta": weights.beta,
        "horizon_s": args.horizon,
        "cvar": cvar,
        "cvar_ratio": {name: v / cvar["baseline"] for name, v in cvar.items()},
        "floor_bound": bound,
        "floor_ratio": bound / cvar["baseline"],
        "target_ratio": args.cvar_ratio,
        "target_reachable": bool(bound <= args.cvar_ratio * cvar["baseline"]),
        "tail_baseline_partial": float(np.mean(base_partial)),
        "tail_baseline_peak": float(np.mean(base_peak)),
        "tail_floor_peak": float(np.mean(floor_peak)),
        "tail_floor_reduction": float(np.mean(base_partial - floor)),
    }


def _report(r, args, config) -> str:
    beta = r["beta"]
    lines = [
        f"# CVaR_{beta:g} floor of `{args.config.name}`",
        "",
        f"{r['n_runs']} scenarios of seed {args.seed}; the baseline's tail: its {r['n_tail']} "
        f"worst runs. Clairvoyant open-loop input over the first {r['horizon_s']:g} s, "
        f"{args.steps} projected Adam steps of {args.lr:g} V from the baseline's input.",
        "",
        f"| | CVaR_{beta:g} of the per-run cost | x the baseline's |",
        "|---|---|---|",
    ]
    for name, v in r["cvar"].items():
        lines.append(f"| {name} | {v:.4f} | {r['cvar_ratio'][name]:.3f} |")
    lines += [
        f"| **floor (any controller)** | **{r['floor_bound']:.4f}** | **{r['floor_ratio']:.3f}** |",
        "",
        f"On the tail runs, the baseline's first {r['horizon_s']:g} s make "
        f"{r['tail_baseline_partial']:.4f} of its per-run cost on average (the peak-error "
        f"term {r['tail_baseline_peak']:.4f}); the best input found lowers that by "
        f"{r['tail_floor_reduction']:.4f} (its peak-error term {r['tail_floor_peak']:.4f}).",
        "",
        f"A CVaR_{beta:g} of {r['target_ratio']:g}x the baseline's is "
        + (
            "not excluded by the floor."
            if r["target_reachable"]
            else "below the floor: a controller reaches it only by beating, over the tail, the "
            f"best clairvoyant input found ({r['floor_ratio']:.3f}x)."
        ),
    ]
    return "\n".join(lines)


def _figure(path, costs, tail, floor, result, beta):
    from heli_jax.plotting import pyplot

    plt = pyplot()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    order = np.argsort(costs["baseline"][tail])
    rank = np.arange(len(tail))
    for name, c in costs.items():
        ax0.plot(rank, c[tail][order], ".", ms=3, label=f"{name}: J_i")
    ax0.plot(rank, floor[order], ".", ms=3, color="k", label="floor_i (best input)")
    ax0.set(
        xlabel="baseline's tail runs, by its cost",
        ylabel="per-run cost",
        yscale="log",
        title="tail",
    )
    ax0.legend(fontsize=8)
    names = [*result["cvar"], "floor"]
    values = [*result["cvar"].values(), result["floor_bound"]]
    ax1.bar(names, values, color=["C0", "C1", "C2", "C3"][: len(names) - 1] + ["k"])
    ratio = result["target_ratio"]
    ax1.axhline(
        ratio * result["cvar"]["baseline"],
        color="r",
        ls="--",
        label=f"target: {ratio:g} x baseline",
    )
    ax1.set(ylabel=f"CVaR_{beta:g}", title="CVaR: the floor is the best clairvoyant input found")
    ax1.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
