"""Worst-case search: the scenario inside the uncertainty box with the lowest robustness of
a specification (``heli_jax.specs``), found by gradient descent through the simulator
instead of sampling.

The box (``scenario_box``): every uncertain plant and hysteresis parameter and the initial
state, as coordinates xi_j in ``[-w_j, w_j]`` (w = 1 for a uniform distribution, its
``bound`` for a truncated normal) with ``p_j = nominal_j (1 + scale_j xi_j)``, the initial
angles ``x_d(0) + x0_fraction q xi`` and rates ``x0_rate xi``: the support that
``sample_scenarios`` draws from. ``worst_case`` draws a first sample of the box (one batch),
starts a population of searches at its lowest-robustness points (a point outside the model's
assumptions, ``uncertainty.in_assumptions``, counts as +inf) and moves them all at once
by projected Adam steps along the gradient of the robustness with respect to xi (one
reverse pass per start and step, through the checkpointed scan), keeping the lowest
robustness seen. Its cost is counted in forward-run equivalents: a forward run 1, a
reverse pass ``REVERSE_COST``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.config import SimConfig, check_int, check_real
from heli_jax.hysteresis import HysteresisParams
from heli_jax.specs import Spec, resolve_spec
from heli_jax.uncertainty import Scenarios, Uncertainty, in_assumptions, scenario_noise_keys
from heli_jax.user_code import user_call

REVERSE_COST = 7.0
"""Forward-run equivalents of one reverse pass (value and gradient of one run): measured,
7.05x a forward run (median of 3, 256 runs of 20 s, checkpointed;
``benchmarks/results_gradient.json``)."""


class Box(NamedTuple):
    """The uncertainty box as coordinates (``scenario_box``)."""

    names: tuple
    """(d,) coordinate names: ``plant.Jp``, ``hysteresis.k_l[1]``, ``x0.theta``, ..."""
    half_width: np.ndarray
    """(d,) w_j: xi_j ranges over [-w_j, w_j]."""
    scenario: object
    """``xi (d,) -> (plant, hysteresis, x0)``, traceable."""


def scenario_box(uncertainty: Uncertainty, cfg: SimConfig, q, x_d0) -> Box:
    """The box of ``uncertainty`` around ``cfg.plant_model``'s nominal parameters and
    Section IV's hysteresis (as ``sample_scenarios`` draws).

    Raises:
      ValueError: a normal (unbounded) distribution, or a box of zero width.
    """
    plant_model, dtype = cfg.plant_model, jnp.dtype(cfg.dtype)
    uncertainty = uncertainty.for_plant(plant_model)
    plant, hyst = plant_model.params, HysteresisParams()
    coords = []  # (name, width, where)
    for label, dists in (("plant", uncertainty.plant), ("hysteresis", uncertainty.hysteresis)):
        for field, dist in dists:
            if dist.scale == 0:
                continue
            if dist.kind == "normal":
                raise ValueError(
                    f"uncertainty.{label}.{field}: a normal distribution has no box; use "
                    "'uniform' or 'truncnormal' for a worst-case search"
                )
            width = 1.0 if dist.kind == "uniform" else dist.bound
            channels = [None]
            if label == "hysteresis" and uncertainty.hysteresis_per_channel:
                channels = [0, 1]
            for c in channels:
                name = f"{label}.{field}" + ("" if c is None else f"[{c}]")
                coords.append((name, width, (label, field, dist.scale, c)))
    for i, axis in enumerate(("theta", "phi")):
        if uncertainty.x0_fraction > 0:
            coords.append((f"x0.{axis}", 1.0, ("angle", i, uncertainty.x0_fraction, None)))
    for i, axis in enumerate(("theta_dot", "phi_dot")):
        if uncertainty.x0_rate > 0:
            coords.append((f"x0.{axis}", 1.0, ("rate", i, uncertainty.x0_rate, None)))
    if not coords:
        raise ValueError("the uncertainty box has zero width: nothing to search")
    where = [c[2] for c in coords]
    q, x_d0 = jnp.asarray(q, dtype), jnp.asarray(x_d0, dtype)

    def scenario(xi):
        factors = {}
        angles, rates = x_d0, jnp.zeros(2, dtype)
        for j, (kind, field, scale, channel) in enumerate(where):
            if kind in ("plant", "hysteresis"):
                factors.setdefault((kind, field), []).append((channel, 1.0 + scale * xi[j]))
            elif kind == "angle":
                angles = angles.at[field].add(scale * q[field] * xi[j])
            else:
                rates = rates.at[field].set(scale * xi[j])

        def factor(kind, field, shape):
            parts = factors.get((kind, field))
            if parts is None:
                return jnp.ones(shape, dtype)
            if parts[0][0] is None:
                return jnp.broadcast_to(parts[0][1], shape)
            return jnp.stack([v for _, v in sorted(parts, key=lambda p: p[0])])

        plant_out = type(plant)(
            *(
                jnp.asarray(v, dtype) * factor("plant", f, ())
                for f, v in zip(plant._fields, plant, strict=True)
            )
        )
        shape = (2,) if uncertainty.hysteresis_per_channel else ()
        hyst_out = HysteresisParams(
            *(
                jnp.broadcast_to(jnp.asarray(v, dtype), shape) * factor("hysteresis", f, shape)
                for f, v in zip(HysteresisParams._fields, hyst, strict=True)
            )
        )
        return plant_out, hyst_out, jnp.concatenate([angles, rates])

    return Box(tuple(c[0] for c in coords), np.array([c[1] for c in coords]), scenario)


class WorstCase(NamedTuple):
    """What ``worst_case`` returns."""

    scenario: Scenarios
    """The worst scenario found, one run (unbatched ``plant``, ``hysteresis``, ``x0``):
    ``hj.simulate(gains, cfg, plant=..., hysteresis=..., x0=...)`` replays it."""
    robustness: float
    """The spec's robustness of the replayed scenario (``simulate_batch``)."""
    xi: np.ndarray
    """(d,) its coordinates in the box."""
    names: tuple
    """(d,) the coordinates' names."""
    runs: float
    """Forward-run equivalents spent (a reverse pass counted as ``REVERSE_COST``)."""
    history: list
    """One dict per phase step: ``step``, ``runs`` (cumulative), ``best`` robustness so far."""
    tightest: list
    """The coordinates on a face of the box at the worst case (``|xi_j| >= 0.99 w_j``)."""


def checked_search(cfg, uncertainty, spec):
    """``(cfg, uncertainty, spec)`` of a search over the box (``worst_case``,
    ``sensitivity.sensitivity``): the defaults filled (``SimConfig(u_max=24.0)``,
    ``Uncertainty()``), the types checked, the spec resolved.

    Raises:
      ValueError: naming the argument.
    """
    cfg = SimConfig(u_max=24.0) if cfg is None else cfg
    uncertainty = Uncertainty() if uncertainty is None else uncertainty
    if not isinstance(cfg, SimConfig):
        raise ValueError(f"cfg must be a SimConfig, got {type(cfg).__name__}")
    if not isinstance(uncertainty, Uncertainty):
        raise ValueError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
    return cfg, uncertainty, resolve_spec(spec)


def prepared_box(gains, cfg: SimConfig, uncertainty: Uncertainty, reference, model):
    """``(reference, gains, model, reference arrays, q, box)`` of a search over the box:
    the inputs prepared (``rollout.prepare_inputs``, checked), the output bound and the
    ``scenario_box``."""
    from heli_jax.reference import SineReference
    from heli_jax.rollout import output_bound, prepare_inputs

    reference = SineReference() if reference is None else reference
    gains_p, _, model_p, _, _, ref_p = prepare_inputs(
        gains, cfg, None, model, None, None, reference, record=False
    )
    q = output_bound(gains_p)
    box = scenario_box(uncertainty, cfg, q, np.asarray(reference(0.0)[0]))
    return reference, gains_p, model_p, ref_p, q, box


def worst_case(
    gains=None,
    cfg: SimConfig | None = None,
    uncertainty: Uncertainty | None = None,
    spec="bound",
    *,
    budget_runs: int = 2048,
    starts: int = 8,
    sample: int | None = None,
    learning_rate: float = 0.1,
    seed: int = 0,
    stop_at_violation: bool = False,
    reference=None,
    model=None,
    dry_run: bool = False,
) -> WorstCase | None:
    """The scenario of ``uncertainty``'s box with the lowest robustness of ``spec`` for
    ``gains`` in the loop ``cfg`` (module docstring).

    Args:
      gains: the controller's gains (default: its defaults).
      cfg: the loop (default ``SimConfig(u_max=24.0)``).
      uncertainty: the box (default ``Uncertainty()``: +-20% plant and hysteresis, initial
        angles within half the bound).
      spec: a ``Spec``, a name in ``SPECS`` or ``"package.module:attribute"``.
      budget_runs: forward-run equivalents to spend in all.
      starts: searches run at once (one batch).
      sample: the first sample of the box (default ``budget_runs // 4``, at least
        ``starts``); the searches start at its ``starts`` lowest points.
      learning_rate: Adam's step in box coordinates (xi of a uniform parameter is in
        [-1, 1]).
      seed: the sample's and the sensor noise's seed.
      stop_at_violation: stop once a robustness below 0 is found.
      dry_run: make every check of the arguments and return None, simulating nothing (a
        command checks before it writes).

    Raises:
      ValueError: a bad argument (named), a budget below the sample and one step, an
        unknown spec, a box of zero width.
    """
    import optax

    from heli_jax.batch import simulate_batch, summary_rollout

    cfg, uncertainty, spec = checked_search(cfg, uncertainty, spec)
    check_int("budget_runs", budget_runs, "must be a positive integer", 1)
    check_int("starts", starts, "must be a positive integer", 1)
    check_int("seed", seed, "must be a non-negative integer", 0)
    check_real("learning_rate", learning_rate, "must be a positive number", lambda v: v > 0)
    sample = max(starts, budget_runs // 4) if sample is None else sample
    check_int("sample", sample, f"must be an integer >= starts={starts}", starts)
    step_cost = starts * REVERSE_COST
    if budget_runs < sample + step_cost:
        raise ValueError(
            f"budget_runs={budget_runs} is below the first sample ({sample} runs) and one "
            f"step of {starts} searches ({step_cost:g} forward-run equivalents)"
        )
    reference, gains_p, model_p, ref_p, q, box = prepared_box(
        gains, cfg, uncertainty, reference, model
    )
    if dry_run:
        return None
    width = jnp.asarray(box.half_width, cfg.dtype)
    blocks = math.isqrt(cfg.n_steps) + 1

    def robustness(xi, key):
        """The spec's robustness of the scenario xi; +inf outside the model's assumptions
        (``uncertainty.in_assumptions``: as in a Monte Carlo study, such a point is no
        plant of the model and is not a worst case)."""
        plant, hyst, x0 = box.scenario(xi)
        summary = summary_rollout(
            cfg, gains_p, plant, model_p, hyst, x0, ref_p, key, checkpoint_every=blocks
        )
        valid = in_assumptions(plant, hyst, cfg.plant_model)
        value = user_call(spec, "robustness", spec, summary, q, cfg)
        return jnp.where(valid, value, jnp.inf)

    noisy = cfg.hardware.noisy
    axes = (0, 0 if noisy else None)
    forward = jax.jit(jax.vmap(robustness, axes))
    gradient = jax.jit(jax.vmap(jax.value_and_grad(robustness), axes))

    def keys(n):
        return scenario_noise_keys(seed, np.arange(n)) if noisy else None

    key = jax.random.key(seed)
    xi0 = jax.random.uniform(key, (sample, len(box.names)), cfg.dtype, -1.0, 1.0) * width
    r0 = np.asarray(forward(xi0, keys(sample)))
    runs = float(sample)
    finite = np.where(np.isfinite(r0), r0, np.inf)
    i = int(np.argmin(finite))
    best_r, best_xi = float(finite[i]), np.asarray(xi0[i])
    history = [{"step": 0, "runs": runs, "best": best_r}]
    xi = xi0[np.argsort(finite)[:starts]]
    opt = optax.adam(learning_rate)
    state = opt.init(xi)
    start_keys = keys(starts)
    step = 0
    while runs + step_cost <= budget_runs and not (stop_at_violation and best_r < 0):
        r, g = gradient(xi, start_keys)
        runs += step_cost
        step += 1
        r = np.where(np.isfinite(np.asarray(r)), np.asarray(r), np.inf)
        j = int(np.argmin(r))
        if r[j] < best_r:
            best_r, best_xi = float(r[j]), np.asarray(xi[j])
        history.append({"step": step, "runs": runs, "best": best_r})
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        updates, state = opt.update(g, state, xi)
        xi = jnp.clip(optax.apply_updates(xi, updates), -width, width)
    plant, hyst, x0 = box.scenario(jnp.asarray(best_xi, cfg.dtype))
    one = jax.tree.map(lambda a: a[None], (plant, hyst, x0))
    replay = simulate_batch(
        gains_p,
        cfg,
        plant=one[0],
        hysteresis=one[1],
        x0=one[2],
        reference=reference,
        model=model,
        noise_key=keys(1),
    )
    summary = jax.tree.map(lambda a: a[0], replay)
    replayed = float(user_call(spec, "robustness", spec, summary, q, cfg))
    scenario = Scenarios(index=-1, plant=plant, hysteresis=hyst, x0=x0, in_assumptions=True)
    tight = [
        n for n, v, w in zip(box.names, best_xi, box.half_width, strict=True) if abs(v) >= 0.99 * w
    ]
    return WorstCase(scenario, replayed, best_xi, box.names, runs, history, tight)


SCENARIO_FORMAT = "heli_jax.scenario/1"
"""The ``format`` of a scenario file (``save_scenario``)."""


def save_scenario(path, found: WorstCase, cfg: SimConfig, spec: str, info=None) -> None:
    """Write ``found``'s scenario as a replayable JSON file (atomically): its true plant,
    hysteresis and initial state, with the robustness, the plant model that reads it, the
    box coordinates and ``info`` (a JSON-able dict, e.g. the gains file) beside them.

    ``load_scenario(path)`` reads it back; ``hj.simulate(gains, cfg, plant=s.plant,
    hysteresis=s.hysteresis, x0=s.x0)`` replays it."""
    import json

    from heli_jax.controllers import spec_of
    from heli_jax.outputs import atomic_write_text, to_jsonable

    s = found.scenario
    doc = {
        "format": SCENARIO_FORMAT,
        "plant_model": spec_of(cfg.plant_model),
        "plant": {k: np.asarray(v).tolist() for k, v in s.plant._asdict().items()},
        "hysteresis": {k: np.asarray(v).tolist() for k, v in s.hysteresis._asdict().items()},
        "x0": np.asarray(s.x0).tolist(),
        "spec": spec,
        "robustness": found.robustness,
        "box": dict(zip(found.names, np.asarray(found.xi).tolist(), strict=True)),
        "tightest": list(found.tightest),
        "info": to_jsonable(info or {}),
    }
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def load_scenario(path) -> Scenarios:
    """The scenario of a file of ``save_scenario`` (``heli-jax falsify``'s
    ``worst_scenario.json``), one run: ``plant`` (the params type of the plant model the file
    names), ``hysteresis``, ``x0`` (4,), ready for ``hj.simulate``.

    Raises:
      ValueError: naming the path, for a file that is missing, not JSON, or not a scenario.
    """
    import json
    from pathlib import Path

    from heli_jax.plant import resolve_plant

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{str(path)!r} is not a readable scenario file: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != SCENARIO_FORMAT:
        raise ValueError(f"{str(path)!r} is not a scenario file (format {SCENARIO_FORMAT!r})")
    try:
        params = type(resolve_plant(doc["plant_model"]).params)
        plant = params(**{k: np.asarray(v, float) for k, v in doc["plant"].items()})
        hysteresis = HysteresisParams(
            **{k: np.asarray(v, float) for k, v in doc["hysteresis"].items()}
        )
        x0 = np.asarray(doc["x0"], float)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{str(path)!r}: a scenario field is missing or wrong ({err})") from None
    return Scenarios(index=-1, plant=plant, hysteresis=hysteresis, x0=x0, in_assumptions=True)


__all__ = [
    "REVERSE_COST",
    "SCENARIO_FORMAT",
    "Box",
    "Spec",
    "WorstCase",
    "load_scenario",
    "save_scenario",
    "scenario_box",
    "worst_case",
]
