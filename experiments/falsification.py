"""The gradient worst-case search beside PSY-TaLiRo on the same closed loop and box.

For each problem, seed and method, the robustness of the output bound is minimised over
the box of ``heli_jax.worst_case.scenario_box`` (the uncertain plant and hysteresis
parameters and the initial angles, each coordinate in ``[-w_j, w_j]``):

* ``gradient``: ``hj.worst_case(..., budget_runs=--budget-runs, starts=--starts,
  sample=--sample, corners=--corners, learning_rate=--learning-rate, patience=--patience,
  stop_at_violation=...)``, its cost in
  forward-run equivalents (a reverse pass counted as ``worst_case.REVERSE_COST``);
* ``psy_uniform`` and ``psy_annealing``: PSY-TaLiRo (``staliro``) with its
  ``UniformRandom`` and ``DualAnnealing`` (scipy) optimisers, ``--budget-runs``
  evaluations each. One evaluation is one forward simulation (a jitted run of the same
  loop, compiled once per problem) recorded at every control period, and the robustness
  is PSY-TaLiRo's own STL monitor (RTAMT, discrete time) of

      always ((abs(zp) < 1.0) and (abs(zy) < 1.0)),  zp = z1_pitch / q_p, zy = z1_yaw / q_y

  on the recorded z1 signals normalised by the spec's bound: ``min_t min_i (1 -
  |z1_i| / q_i)``, the robustness of ``hj.SPECS["bound"]``, in the same units. Every
  evaluation also computes ``hj.SPECS["bound"]`` from the run's summary; the records count
  the evaluations whose signs disagree.

Problems (``--problems``, ``c`` for both of its rows):

* ``a``: the paper's gains (``hj.Gains()``), 24 V, +-20% plant and hysteresis
  (``hj.Uncertainty()``), spec ``bound``;
* ``b``: the robust gains (``tuning/results/robust_gains.json``), 24 V, +-20%;
  ``--draws`` uniform draws of its box (``simulate_batch``) give the lowest robustness
  that sampling reaches;
* ``c-lqr``, ``c-proposed``: the LQR+I (default gains) and the hardware-tuned proposed
  controller (``tuning/results/hardware_gains.json``) on ``hj.preset("hardware")``, spec
  ``bound`` with q halved (the box of initial angles stays that of the full q). The
  sensor noise of a run is that of scenario 0 of the seed for every PSY-TaLiRo
  evaluation, the key the search's replay uses.

Wall times: each (problem, method) first makes one timed warm-up call that compiles its
programs (the search: a search of one step; PSY-TaLiRo: one run); ``wall + compile`` adds
it to every seed, as if each seed ran in a fresh process. Run with ``HELI_JAX_CACHE=off``
so that compiling is not a load from the persistent cache.

Each of the search's worst scenarios is also replayed as one PSY-TaLiRo evaluation
(``stl_replay`` in its record). ``--problem-seeds`` and ``--problem-budgets`` set a
problem's seed count and budget apart from ``--seeds`` and ``--budget-runs``.

Writes to ``--out``: ``runs/<problem>_<method>_<seed>.json`` as each finishes (a started
folder continues with ``--resume``: the records there are kept, the missing ones run),
``compile/``, ``draws_b.json``, ``results.json`` (every record and the summary),
``table.md`` (median [min, max] over seeds, success counts, the issue's three checks),
``falsification.png`` (lowest robustness so far against runs, per problem) and
``metadata.json``. The runs of docs/worst_case.md (19 and 3.5 min on 2 cores):

    HELI_JAX_CACHE=off python experiments/falsification.py --out out/falsification \
        --problems a,b --seeds 10 --problem-seeds b=3 --budget-runs 600 \
        --problem-budgets a=2000 --draws 100000
    HELI_JAX_CACHE=off python experiments/falsification.py --out out/falsification_c \
        --problems c --seeds 2 --budget-runs 600 --full-budget --draws 0
"""

from __future__ import annotations

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import json
import math
import time
from pathlib import Path

import numpy as np

import heli_jax as hj
from heli_jax.outputs import atomic_write_text, check_out_dir, to_jsonable, write_metadata
from heli_jax.plotting import save_figure
from heli_jax.progress import note
from heli_jax.scripting import ArgumentParser, path_arg, script
from heli_jax.specs import violates
from heli_jax.worst_case import temperature_arg

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("gradient", "psy_uniform", "psy_annealing")
LABELS = {
    "gradient": "gradient search",
    "psy_uniform": "PSY-TaLiRo uniform random",
    "psy_annealing": "PSY-TaLiRo dual annealing",
}
PROBLEMS = ("a", "b", "c-lqr", "c-proposed")
FORMULA = "always((abs(zp) < 1.0) and (abs(zy) < 1.0))"
"""The bound spec in RTAMT's STL, on z1 normalised by the spec's bound."""
MASKED = 1e6
"""PSY-TaLiRo's cost of a point outside the model's assumptions (the search's +inf; no
point of the +-20% box is one)."""
SEARCH_OPTIONS = (
    "starts",
    "sample",
    "corners",
    "learning_rate",
    "patience",
    "temperature",
    "smoothing_pairs",
    "smoothing_sigma",
)
"""The options of the search (``hj.worst_case``'s keywords) that the command line sets."""
RESULT_KEYS = ("t_final", *SEARCH_OPTIONS, "full_budget", "first_seed")
"""The options that shape every record (with each problem's budget, kept in its records): a
folder of other values is refused."""


def _half_bound(summary, q, cfg):
    return hj.specs.bound_robustness(summary, 0.5 * q, cfg)


HALF_BOUND = hj.Spec("bound_q_half", _half_bound, "always |z1_i| < q_i / 2")
"""``hj.SPECS["bound"]`` with the bound q halved (problem c)."""


class Problem:
    """One loop, box and spec: ``gains``, ``cfg``, ``uncertainty``, ``spec`` (a ``Spec``)
    and ``q_factor`` (the spec's bound is ``q_factor * q``)."""

    def __init__(self, name, title, gains, cfg, spec, q_factor):
        self.name, self.title, self.gains, self.cfg = name, title, gains, cfg
        self.uncertainty, self.spec, self.q_factor = hj.Uncertainty(), spec, q_factor


def make_problem(name: str, t_final: float) -> Problem:
    """The problem ``name`` of ``PROBLEMS`` over a ``t_final`` horizon."""
    results = ROOT / "tuning" / "results"
    if name == "a":
        cfg = hj.SimConfig(t_final=t_final, u_max=24.0)
        return Problem(name, "paper's gains, 24 V", hj.Gains(), cfg, hj.SPECS["bound"], 1.0)
    if name == "b":
        gains = hj.load_gains(results / "robust_gains.json")
        cfg = hj.SimConfig(t_final=t_final, u_max=24.0)
        return Problem(name, "robust gains, 24 V", gains, cfg, hj.SPECS["bound"], 1.0)
    if name == "c-lqr":
        cfg = hj.preset("hardware", controller="lqr", t_final=t_final)
        return Problem(name, "LQR+I, hardware, q/2", None, cfg, HALF_BOUND, 0.5)
    if name == "c-proposed":
        gains = hj.load_gains(results / "hardware_gains.json")
        cfg = hj.preset("hardware", controller="proposed", t_final=t_final)
        return Problem(name, "hardware-tuned, hardware, q/2", gains, cfg, HALF_BOUND, 0.5)
    raise ValueError(f"problem {name!r} is unknown; choose from {', '.join(PROBLEMS)} or c")


def problem_names(text: str) -> list[str]:
    """``--problems a,b,c`` as problem names (``c`` is both of its rows)."""
    names = []
    for part in (p.strip() for p in text.split(",")):
        for name in ("c-lqr", "c-proposed") if part == "c" else (part,):
            if name not in PROBLEMS:
                raise ValueError(f"--problems: {part!r} is unknown; choose from a, b, c")
            if name not in names:
                names.append(name)
    return names


class Peer:
    """The project's simulator as a PSY-TaLiRo model, and the bound spec as its RTAMT
    specification.

    ``run(xi)`` is one forward simulation (jitted once, reused): ``(z1 / (q_factor q)
    (T, 2), t (T,), robustness of the problem's Spec, status, in_assumptions)``.
    """

    def __init__(self, problem: Problem, seed: int = 0):
        import jax
        import jax.numpy as jnp

        from heli_jax.batch import summary_rollout
        from heli_jax.uncertainty import in_assumptions
        from heli_jax.worst_case import prepared_box

        cfg, spec = problem.cfg, problem.spec
        _, inputs, box = prepared_box(problem.gains, cfg, problem.uncertainty, None, None)
        self.box, self.inputs = box, inputs
        self.q = np.asarray(inputs.q) * problem.q_factor
        scale = jnp.asarray(self.q, cfg.dtype)

        def one(xi, key, inputs):
            plant, hyst, x0 = box.scenario(xi)
            summary, (t, z1, _) = summary_rollout(
                cfg,
                inputs.gains,
                plant,
                inputs.model,
                hyst,
                x0,
                inputs.reference,
                key,
                record_every=1,
            )
            valid = in_assumptions(plant, hyst, cfg.plant_model, cfg.actuator)
            return z1 / scale, t, spec(summary, inputs.q, cfg), summary.status, valid

        self._one = jax.jit(one)
        self._noisy, self._dtype = cfg.hardware.noisy, cfg.dtype
        self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """Use the sensor noise of scenario 0 of ``seed`` (the search's replay's)."""
        from heli_jax.uncertainty import scenario_noise_keys

        self._key = scenario_noise_keys(seed, np.arange(1))[0] if self._noisy else None

    def run(self, xi):
        import jax.numpy as jnp

        out = self._one(jnp.asarray(xi, self._dtype), self._key, self.inputs)
        z, t, r, status, valid = (np.asarray(a) for a in out)
        return z, t, float(r), int(status), bool(valid)

    def bounds(self) -> dict:
        """PSY-TaLiRo's static inputs: each box coordinate in ``[-w_j, w_j]``."""
        widths = zip(self.box.names, self.box.half_width, strict=True)
        return {n: (-float(w), float(w)) for n, w in widths}

    def model(self):
        """The PSY-TaLiRo model: its trace is ``(zp, zy, status, in_assumptions)`` at every
        control period, its extra the robustness of ``hj.SPECS`` of the same run."""
        import staliro
        from staliro.models import Trace

        names = self.box.names

        @staliro.model
        def simulated(inputs):
            z, t, r, status, valid = self.run([inputs.static[n] for n in names])
            trace = Trace(times=t.tolist(), states=_states(z, status, valid))
            return staliro.Result(trace, r)

        return simulated


def _states(z, status, valid) -> list:
    """A trace's states: ``(zp, zy, status, in_assumptions)`` at every sample."""
    flags = np.broadcast_to([float(status), float(valid)], (len(z), 2))
    return np.column_stack([z, flags]).tolist()


def bound_specification():
    """The bound spec through PSY-TaLiRo's RTAMT specification (``FORMULA`` on the columns
    zp, zy of the trace); as in the search, a run that failed (status 1 or 2 in column 3:
    it left the bound, or went non-finite, and was frozen) counts as at most 0 (``hj.Spec``)
    and a point outside the model's assumptions (0 in column 4) as ``MASKED``."""
    import staliro
    from staliro.specifications import rtamt

    monitor = rtamt.parse_discrete(FORMULA, {"zp": 0, "zy": 1})

    class Bound(staliro.Specification):
        def evaluate(self, trace):
            value = float(monitor.evaluate(trace).value)
            first = next(iter(trace.states))
            if first[2] != 0:
                value = min(value, 0.0)
            return staliro.Result(MASKED if first[3] == 0 else value, None)

    return Bound()


def stl_robustness(z, t, status=0, valid=True) -> float:
    """RTAMT's robustness (through PSY-TaLiRo) of a recorded, normalised run."""
    from staliro.models import Trace

    trace = Trace(times=np.asarray(t).tolist(), states=_states(z, status, valid))
    return bound_specification().evaluate(trace).value


def _running(values) -> list:
    """``[[runs, lowest so far]]`` at every new lowest, and the last run."""
    history, low = [], math.inf
    for i, v in enumerate(values, 1):
        if v < low or i == len(values):
            low = min(low, v)
            history.append([i, low])
    return history


def _first_violation(history):
    return next((runs for runs, best in history if violates(best)), None)


def search_options(args) -> dict:
    """``hj.worst_case``'s search keywords from the parsed arguments."""
    return {k: getattr(args, k) for k in SEARCH_OPTIONS}


def run_gradient(problem: Problem, seed: int, budget: int, args) -> dict:
    t0 = time.perf_counter()
    found = hj.worst_case(
        problem.gains,
        problem.cfg,
        problem.uncertainty,
        spec=problem.spec,
        budget_runs=budget,
        **search_options(args),
        seed=seed,
        stop_at_violation=not args.full_budget,
    )
    wall = time.perf_counter() - t0
    history = [[h["runs"], h["best"]] for h in found.history]
    return {
        "runs_used": found.runs,
        "runs_to_violation": _first_violation(history),
        "lowest": history[-1][1],
        "replayed": found.robustness,
        "simulated": simulated_margin(problem, found, seed),
        "dtype": problem.cfg.dtype,
        "wall_s": wall,
        "history": history,
        "xi": np.asarray(found.xi).tolist(),
    }


def simulated_margin(problem: Problem, found, seed: int) -> float:
    """The robustness of ``found``'s worst scenario replayed by ``hj.simulate`` (in the
    loop's dtype, float64; the sensor noise of scenario 0 of ``seed``, the search's): the
    margin ``min_t,i 1 - |z1_i(t)| / (q_factor q_i)`` of its trajectory, at most 0 for a
    flagged run (``hj.Spec``)."""
    from heli_jax.uncertainty import scenario_noise_keys
    from heli_jax.worst_case import prepared_box

    cfg, s = problem.cfg, found.scenario
    key = scenario_noise_keys(seed, np.arange(1))[0] if cfg.hardware.noisy else None
    traj = hj.simulate(
        problem.gains, cfg, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0, noise_key=key
    )
    q = problem.q_factor * np.asarray(
        prepared_box(problem.gains, cfg, problem.uncertainty, None, None)[1].q
    )
    margin = float(np.min(1.0 - np.max(np.abs(np.asarray(traj.z1)), axis=0) / q))
    return min(margin, 0.0) if int(traj.status) != 0 else margin


def run_peer(peer: Peer, method: str, seed: int, budget: int, args) -> dict:
    import staliro
    from staliro.optimizers import DualAnnealing, UniformRandom

    stop = None if args.full_budget else 0.0
    optimizer = UniformRandom(min_cost=stop) if method == "psy_uniform" else DualAnnealing(stop)
    options = staliro.TestOptions(
        runs=1, iterations=budget, seed=seed + 1, static_inputs=peer.bounds()
    )
    t0 = time.perf_counter()
    (run,) = staliro.staliro(peer.model(), bound_specification(), optimizer, options)
    wall = time.perf_counter() - t0
    evals = run.evaluations[:budget]
    costs = [float(e.cost) for e in evals]
    own = [e.extra.model for e in evals]
    disagree = sum(violates(c) != violates(r) for c, r in zip(costs, own, strict=True))
    history = _running(costs)
    worst = int(np.argmin(costs))
    return {
        "runs_used": len(evals),
        "runs_to_violation": _first_violation(history),
        "lowest": history[-1][1],
        "replayed": costs[worst],
        "wall_s": wall,
        "history": history,
        "xi": np.asarray(evals[worst].inputs.sample.values).tolist(),
        "sign_disagreements": int(disagree),
        "max_abs_difference": float(np.max(np.abs(np.subtract(costs, own)))),
    }


def fresh_compile() -> None:
    """Drop the programs compiled in this process (JAX's caches and the search's), so that
    the next warm-up compiles what it runs."""
    import importlib

    import jax

    jax.clear_caches()
    importlib.import_module("heli_jax.worst_case")._PROGRAMS.clear()


def stl_replays(problem: Problem, out: Path, seeds: range) -> None:
    """Add to each of the search's records of ``problem`` in ``out`` that lacks it
    ``stl_replay``: its worst scenario replayed as one PSY-TaLiRo evaluation (RTAMT's
    robustness, the noise of scenario 0 of its seed)."""
    peer = None
    for s in seeds:
        path = out / "runs" / f"{problem.name}_gradient_{s}.json"
        rec = _read(path)
        if rec is None or "stl_replay" in rec:
            continue
        peer = Peer(problem, s) if peer is None else peer
        peer.set_seed(s)
        z, t, _, status, valid = peer.run(rec["xi"])
        _write(path, rec | {"stl_replay": stl_robustness(z, t, status, valid)})


def warm_up(problem: Problem, method: str, args):
    """``(seconds, peer)`` of a first call that compiles the method's programs for
    ``problem`` (after ``fresh_compile``); ``peer`` the ``Peer`` it compiled (None for the
    search)."""
    from heli_jax.worst_case import REVERSE_COST

    fresh_compile()
    peer = None
    t0 = time.perf_counter()
    if method == "gradient":
        hj.worst_case(
            problem.gains,
            problem.cfg,
            problem.uncertainty,
            spec=problem.spec,
            budget_runs=args.sample + math.ceil(args.starts * REVERSE_COST),
            **search_options(args),
            seed=10**6,
        )
    else:
        peer = Peer(problem, 0)
        z, t, _, status, _ = peer.run(np.zeros(len(peer.box.names)))
        stl_robustness(z, t, status)
    return time.perf_counter() - t0, peer


def sample_draws(problem: Problem, draws: int, chunk: int = 4096) -> dict:
    """``draws`` uniform draws of the box (seed 10_000), simulated as batches: their
    lowest robustness and the runs to the first violation."""
    import jax

    from heli_jax.worst_case import prepared_box

    reference, inputs, box = prepared_box(
        problem.gains, problem.cfg, problem.uncertainty, None, None
    )
    spec = problem.spec
    t0 = time.perf_counter()
    values = []
    key = jax.random.key(10_000)
    for start in range(0, draws, chunk):
        n = min(chunk, draws - start)
        xi = jax.random.uniform(
            jax.random.fold_in(key, start), (n, len(box.names)), minval=-1.0, maxval=1.0
        ) * np.asarray(box.half_width)
        plants, hysts, x0s = jax.vmap(box.scenario)(xi)
        summary = hj.simulate_batch(
            problem.gains, problem.cfg, plant=plants, hysteresis=hysts, x0=x0s
        )
        r = jax.vmap(lambda s: spec(s, inputs.q, problem.cfg))(summary)
        values.extend(np.asarray(r).tolist())
    values = np.asarray(values)
    hits = np.flatnonzero(violates(values))
    return {
        "draws": draws,
        "lowest": float(values.min()),
        "violations": int(hits.size),
        "runs_to_violation": int(hits[0]) + 1 if hits.size else None,
        "wall_s": time.perf_counter() - t0,
    }


def _spread(values, fmt="{:.4g}") -> str:
    return f"{fmt.format(np.median(values))} [{fmt.format(min(values))}, {fmt.format(max(values))}]"


def _runs_spread(rows) -> str:
    budget = rows[0]["budget"]
    runs = [math.inf if r["runs_to_violation"] is None else r["runs_to_violation"] for r in rows]
    misses = sum(not math.isfinite(v) for v in runs)
    if misses * 2 >= len(runs):
        return f"not within {budget} in {misses}/{len(runs)} seeds"
    median = float(np.median(runs))
    top = "none" if misses else f"{max(runs):.4g}"
    return f"{median:.4g} [{min(runs):.4g}, {top}]"


def summarise(records, draws, compile_s, args) -> tuple[dict, str]:
    """The summary (per problem and method) and ``table.md``'s text."""
    summary, lines = {}, []
    header = (
        "| problem | budget | method | seeds with a violation | runs to the first violation, "
        "median [min, max] | lowest robustness at the end, median [min, max] | wall per seed (s) | "
        "wall + compile (s) |"
    )
    lines += [header, "|---|---|---|---|---|---|---|---|"]
    problems = [p for p in PROBLEMS if any(r["problem"] == p for r in records)]
    for p in problems:
        for m in METHODS:
            rows = sorted(
                (r for r in records if r["problem"] == p and r["method"] == m),
                key=lambda r: r["seed"],
            )
            if not rows:
                continue
            runs = [r["runs_to_violation"] for r in rows]
            hits = sum(v is not None for v in runs)
            finite = [math.inf if v is None else v for v in runs]
            lowest = [r["replayed"] for r in rows]
            wall = [r["wall_s"] for r in rows]
            c = compile_s.get(f"{p}_{m}", 0.0)
            summary[f"{p}/{m}"] = {
                "seeds": [r["seed"] for r in rows],
                "budget": rows[0]["budget"],
                "violations": hits,
                "runs_to_violation_median": float(np.median(finite)),
                "lowest_median": float(np.median(lowest)),
                "wall_median_s": float(np.median(wall)),
                "compile_s": c,
                "wall_with_compile_median_s": float(np.median(wall)) + c,
            }
            lines.append(
                f"| {p} | {rows[0]['budget']} | {LABELS[m]} | {hits}/{len(rows)} | "
                f"{_runs_spread(rows)} | "
                f"{_spread(lowest, '{:.3g}')} | {_spread(wall, '{:.3g}')} | "
                f"{_spread([w + c for w in wall], '{:.3g}')} |"
            )
    lines += ["", *_checks(records, summary, draws)]
    return summary, "\n".join(lines)


def _checks(records, summary, draws) -> list[str]:
    """The issue's acceptance checks, as far as the records go."""
    out = ["Checks:", ""]
    grad, uni, ann = (summary.get(f"a/{m}") for m in METHODS)
    if grad and uni and ann:
        better = min((uni, ann), key=lambda s: s["runs_to_violation_median"])
        name = "uniform random" if better is uni else "dual annealing"
        g, b = grad["runs_to_violation_median"], better["runs_to_violation_median"]
        if math.isfinite(b):
            ratio = f"{g:.4g} / {b:.4g} = {g / b:.3g}"
            verdict = "met" if g / b <= 0.1 else "not met"
        else:  # the peer's median is beyond its budget: the ratio is below g / budget
            ratio = f"{g:.4g} / (more than {better['budget']}) < {g / better['budget']:.3g}"
            verdict = "met" if g / better["budget"] <= 0.1 else "undecided at this budget"
            verdict = "not met" if not math.isfinite(g) else verdict
        gw, bw = grad["wall_with_compile_median_s"], better["wall_with_compile_median_s"]
        out.append(
            f"- (a) runs to the first violation, median, gradient / PSY-TaLiRo's better "
            f"({name}): {ratio} (target <= 0.1: {verdict}); wall + compile per seed, median: "
            f"{gw:.3g} s / {bw:.3g} s = {gw / bw:.3g} (target <= 0.1: "
            f"{'met' if gw / bw <= 0.1 else 'not met'}); without compiling: "
            f"{grad['wall_median_s']:.3g} s / {better['wall_median_s']:.3g} s = "
            f"{grad['wall_median_s'] / better['wall_median_s']:.3g}"
        )
    simulated = [r for r in records if r["method"] == "gradient" and "simulated" in r]
    for p in sorted({r["problem"] for r in simulated}):
        rows = [r for r in simulated if r["problem"] == p]
        both = sum(violates(r["simulated"]) and violates(r["replayed"]) for r in rows)
        diff = max(abs(r["simulated"] - r["replayed"]) for r in rows)
        out.append(
            f"- ({p}) the search's worst scenarios replayed by hj.simulate ({rows[0]['dtype']}): "
            f"{both}/{len(rows)} violate there and in the search's replay; largest "
            f"difference of the two robustnesses {diff:.2g}"
        )
    rows_b = [r for r in records if r["problem"] == "b" and r["method"] == "gradient"]
    if rows_b:
        violated = sum(violates(r["replayed"]) for r in rows_b)
        text = f"- (b) gradient search: {violated}/{len(rows_b)} seeds with a replayed violation"
        if draws is not None:
            low = draws["lowest"]
            ok = sum(violates(r["replayed"]) or r["replayed"] <= low for r in rows_b)
            frac = max(r["runs_used"] for r in rows_b) / draws["draws"]
            text += (
                f"; lowest of {draws['draws']} uniform draws {low:.4g}; {ok}/{len(rows_b)} "
                f"seeds violate or reach it, with at most {frac:.3g} of the draws' runs "
                f"(target <= 1/20)"
            )
        out.append(text)
    c_rows = []
    for p in ("c-lqr", "c-proposed"):
        for g in (r for r in records if r["problem"] == p and r["method"] == "gradient"):
            peers = [
                r
                for r in records
                if r["problem"] == p and r["seed"] == g["seed"] and r["method"] != "gradient"
            ]
            if peers:
                best = min(r["replayed"] for r in peers)
                c_rows.append((p, g["seed"], g["replayed"], best))
    if c_rows:
        held = sum(g <= b or (violates(g) and violates(b)) for _, _, g, b in c_rows)
        detail = ", ".join(f"{p} seed {s}: {g:.3g} vs {b:.3g}" for p, s, g, b in c_rows)
        out.append(
            f"- (c) gradient's lowest <= PSY-TaLiRo's better at equal budget on {held}/"
            f"{len(c_rows)} rows ({detail})"
        )
    replays = [(r["replayed"], r["stl_replay"]) for r in records if "stl_replay" in r]
    if replays:
        same = sum(violates(a) == violates(b) for a, b in replays)
        diff = max(abs(a - b) for a, b in replays)
        out.append(
            f"- the search's worst scenarios replayed as PSY-TaLiRo evaluations (RTAMT): "
            f"{same}/{len(replays)} of the same sign as the search's replay, largest "
            f"difference {diff:.2g}"
        )
    disagree = sum(r.get("sign_disagreements", 0) for r in records)
    evals = sum(r["runs_used"] for r in records if r["method"] != "gradient")
    diff = max((r.get("max_abs_difference", 0.0) for r in records), default=0.0)
    out.append(
        f"- RTAMT against hj.SPECS on every PSY-TaLiRo evaluation: {disagree} sign "
        f"disagreements in {evals}; largest difference {diff:.2g}"
    )
    return out


def _plot(records, problems, titles, path) -> None:
    from heli_jax.plotting import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(
        1, len(problems), figsize=(4.2 * len(problems), 3.8), layout="constrained", squeeze=False
    )
    for ax, p in zip(axes[0], problems, strict=True):
        for k, m in enumerate(METHODS):
            rows = [r for r in records if r["problem"] == p and r["method"] == m]
            for i, r in enumerate(rows):
                runs, best = zip(*r["history"], strict=True)
                ax.step(
                    runs,
                    best,
                    where="post",
                    color=f"C{k}",
                    alpha=0.6,
                    label=f"{LABELS[m]} ({len(rows)})" if not i else None,
                )
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=0.1)
        ax.set_xlabel("forward-run equivalents")
        ax.set_title(f"({p}) {titles[p]}", fontsize=10)
    axes[0][0].set_ylabel("lowest robustness so far")
    axes[0][0].legend(fontsize=7)
    save_figure(fig, path)


def _per_problem(problems, default: int, text: str, option: str) -> dict:
    """``{problem: count}``: ``default``, overridden by ``text`` (``b=3,c=2``)."""
    counts = dict.fromkeys(problems, default)
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, _, count = part.partition("=")
        for p in problem_names(name):
            if p in counts:
                counts[p] = int(count)
    bad = {p: c for p, c in counts.items() if c < 1}
    if bad:
        raise ValueError(f"{option}: {bad} must be positive")
    return counts


def _read(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def _write(path: Path, doc) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(doc), indent=1) + "\n")


@script("falsification", resume_hint="run again with --resume to continue")
def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=path_arg, required=True)
    parser.add_argument("--problems", default="a,b,c", help="a, b, c (c-lqr, c-proposed)")
    parser.add_argument("--seeds", type=int, default=10, help="N seeds per problem")
    parser.add_argument(
        "--first-seed", type=int, default=0, help="the first seed (seeds F .. F+N-1)"
    )
    parser.add_argument(
        "--problem-seeds", default="", help="per-problem seed counts: b=3,c=2 (c: both rows)"
    )
    parser.add_argument("--t-final", type=float, default=2.0)
    parser.add_argument("--budget-runs", type=int, default=600)
    parser.add_argument(
        "--problem-budgets", default="", help="per-problem budgets: a=2000 (c: both rows)"
    )
    parser.add_argument("--starts", type=int, default=4)
    parser.add_argument("--sample", type=int, default=32)
    parser.add_argument("--learning-rate", type=float, default=1.0)
    parser.add_argument("--patience", type=int, default=2)
    parser.add_argument("--corners", type=float, default=0.5)
    parser.add_argument(
        "--temperature", type=temperature_arg, default=None, help="0: exact gradient"
    )
    parser.add_argument("--smoothing-pairs", type=int, default=0)
    parser.add_argument("--smoothing-sigma", type=float, default=0.1)
    parser.add_argument(
        "--full-budget", action="store_true", help="spend the whole budget after a violation"
    )
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--draws", type=int, default=100_000, help="uniform draws of b's box")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    problems = problem_names(args.problems)
    methods = [m.strip() for m in args.methods.split(",")]
    if not set(methods) <= set(METHODS) or not methods:
        raise ValueError(f"--methods must name some of {', '.join(METHODS)}")
    if args.draws < 0:
        raise ValueError(f"--draws={args.draws} must be non-negative")
    if args.first_seed < 0:
        raise ValueError(f"--first-seed={args.first_seed} must be non-negative")
    counts = _per_problem(problems, args.seeds, args.problem_seeds, "--problem-seeds")
    seeds = {p: range(args.first_seed, args.first_seed + n) for p, n in counts.items()}
    budgets = _per_problem(problems, args.budget_runs, args.problem_budgets, "--problem-budgets")
    made = {p: make_problem(p, args.t_final) for p in problems}
    for p in problems if "gradient" in methods else ():
        hj.worst_case(
            made[p].gains,
            made[p].cfg,
            spec=made[p].spec,
            budget_runs=budgets[p],
            **search_options(args),
            dry_run=True,
        )
    out = check_out_dir(args.out)
    options = {k: getattr(args, k) for k in RESULT_KEYS}
    study = _read(out / "study.json")
    if study is not None and study != options:
        raise ValueError(f"--out {str(out)!r} holds a comparison of other options: {study}")
    if study is not None and not args.resume:
        raise ValueError(f"--out {str(out)!r} is started; add --resume to continue it")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "compile").mkdir(exist_ok=True)
    _write(out / "study.json", options)
    for p in problems:
        problem = made[p]
        for m in methods:
            done = [_read(out / "runs" / f"{p}_{m}_{s}.json") for s in seeds[p]]
            other = [d["seed"] for d in done if d is not None and d["budget"] != budgets[p]]
            if other:
                raise ValueError(
                    f"--out {str(out)!r}: problem {p}, {m}, seeds {other} ran with another budget"
                )
            todo = [s for s, d in zip(seeds[p], done, strict=True) if d is None]
            if not todo:
                continue
            compile_s, peer = warm_up(problem, m, args)
            compile_file = out / "compile" / f"{p}_{m}.json"
            if not compile_file.exists():
                _write(compile_file, {"compile_s": compile_s})
            for s in todo:
                if m == "gradient":
                    rec = run_gradient(problem, s, budgets[p], args)
                else:
                    peer.set_seed(s)
                    rec = run_peer(peer, m, s, budgets[p], args)
                rec = {"problem": p, "method": m, "seed": s, "budget": budgets[p]} | rec
                _write(out / "runs" / f"{p}_{m}_{s}.json", rec)
                note(
                    f"[{p} {m} seed {s}] runs to violation {rec['runs_to_violation']}, lowest "
                    f"{rec['replayed']:.4g}, {rec['wall_s']:.1f} s",
                    not args.quiet,
                )
    for p in problems if "gradient" in methods else ():
        stl_replays(made[p], out, seeds[p])
    draws = None
    if "b" in problems and args.draws > 0:
        draws = _read(out / "draws_b.json")
        if draws is None or draws["draws"] != args.draws:
            draws = sample_draws(made["b"], args.draws)
            _write(out / "draws_b.json", draws)
    records = [json.loads(f.read_text()) for f in sorted((out / "runs").glob("*.json"))]
    records = [r for r in records if r["problem"] in problems and r["method"] in methods]
    compile_s = {f.stem: _read(f)["compile_s"] for f in (out / "compile").glob("*.json")}
    summary, table = summarise(records, draws, compile_s, args)
    head = (
        f"Spec bound (c: q halved), +-20% plant and hysteresis, initial angles within q/2, "
        f"{args.t_final:g} s; the budget in forward-run equivalents per seed and method"
        f"{', all spent' if args.full_budget else ', stopping at a violation'}. "
        f"Search: {args.starts} starts from a sample of {args.sample} ({args.corners:g} of it at "
        f"vertices), Adam {args.learning_rate:g}, restart after {args.patience} steps without "
        f"progress, surrogate temperature {args.temperature or 0:g} (0: exact). Seeds: "
        + ", ".join(f"{p} {len(seeds[p])} ({seeds[p][0]}-{seeds[p][-1]})" for p in problems)
        + "."
    )
    atomic_write_text(out / "table.md", head + "\n\n" + table + "\n")
    _write(
        out / "results.json",
        {"options": options, "summary": summary, "draws_b": draws, "records": records},
    )
    _plot(
        records,
        [p for p in problems if any(r["problem"] == p for r in records)],
        {p: made[p].title for p in problems},
        out / "falsification.png",
    )
    versions = {}
    for package in ("psy-taliro", "rtamt"):
        try:
            import importlib.metadata

            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    from heli_jax.compilation_cache import cache_folder

    write_metadata(
        out,
        vars(args) | {"out": str(out)},
        extra={"peer_versions": versions, "compilation_cache": str(cache_folder())},
    )
    note(head + "\n\n" + table, not args.quiet)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
