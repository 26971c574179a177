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
by projected Adam steps along the gradient of the robustness with respect to xi (or of
its smooth surrogate, ``temperature``; one reverse pass per start and step, through the
checkpointed scan), keeping the lowest exact robustness seen. A start whose own lowest
has not fallen by ``RESTART_TOLERANCE`` in ``patience`` steps is stuck in its basin: it
restarts, with a fresh Adam state, from the next-lowest point of the first sample not yet
used. Its cost is counted in forward-run
equivalents: a forward run 1, a reverse pass ``REVERSE_COST``.

The robustness programs (``box_programs``, shared with ``heli_jax.sensitivity``) are
compiled once per static configuration in a process. With an output folder the first
sample is a chunked job (``heli_jax.chunked``) and the search's state is written after
every step (``state.npz``, a checked file), so that a killed search resumes
(``resume=True``) and ends as an uninterrupted one, bitwise.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.chunked import ChunkedJob, run_chunked
from heli_jax.config import SimConfig, check_int, check_real
from heli_jax.outputs import claim_folder, to_jsonable
from heli_jax.pytrees import map_named, named_leaves, replace
from heli_jax.specs import Spec, resolve_spec, violates
from heli_jax.tuning.recent import Recent
from heli_jax.uncertainty import Scenarios, Uncertainty, in_assumptions, scenario_noise_keys
from heli_jax.user_code import user_call

REVERSE_COST = 7.0
"""Forward-run equivalents of one reverse pass (value and gradient of one run): measured,
7.05x a forward run (median of 3, 256 runs of 20 s, checkpointed;
``benchmarks/results_gradient.json``)."""


def temperature_arg(text: str) -> float | None:
    """A command line's ``--temperature``: a number >= 0, 0 for the exact robustness's
    gradient (``worst_case``'s None)."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a number >= 0 (0: exact), got {text!r}")
    return value or None


RESTART_TOLERANCE = 1e-3
"""The fall of a start's own lowest robustness (a fraction of the bound for ``bound``) that
counts as progress; ``patience`` steps without it restart the start."""


class Box(NamedTuple):
    """The uncertainty box as coordinates (``scenario_box``)."""

    names: tuple
    """(d,) coordinate names: ``plant.Jp``, ``hysteresis.k_l[1]``, ``x0.theta``, ..."""
    half_width: np.ndarray
    """(d,) w_j: xi_j ranges over [-w_j, w_j]."""
    scenario: object
    """``xi (d,) -> (plant, hysteresis, x0)``, traceable."""


def scenario_box(uncertainty: Uncertainty, cfg: SimConfig, q, x_d0) -> Box:
    """The box of ``uncertainty`` around ``cfg.plant_model``'s and ``cfg.actuator``'s
    nominal parameters (as ``sample_scenarios`` draws).

    Raises:
      ValueError: a normal (unbounded) distribution, or a box of zero width.
    """
    plant_model, dtype = cfg.plant_model, jnp.dtype(cfg.dtype)
    uncertainty = uncertainty.for_plant(plant_model, cfg.actuator)
    plant, hyst = plant_model.params, cfg.actuator.params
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

        plant_out = map_named(lambda f, v: jnp.asarray(v, dtype) * factor("plant", f, ()), plant)
        shape = (2,) if uncertainty.hysteresis_per_channel else ()
        hyst_out = map_named(
            lambda f, v: (
                jnp.broadcast_to(jnp.asarray(v, dtype), shape) * factor("hysteresis", f, shape)
            ),
            hyst,
        )
        return plant_out, hyst_out, jnp.concatenate([angles, rates])

    return Box(tuple(c[0] for c in coords), np.array([c[1] for c in coords]), scenario)


class WorstCase(NamedTuple):
    """What ``worst_case`` returns."""

    scenario: Scenarios
    """The worst scenario found, one run (unbatched ``plant``, ``hysteresis``, ``x0``):
    ``hj.simulate(gains, cfg, plant=..., hysteresis=..., x0=...)`` replays it."""
    robustness: float
    """The spec's robustness of the worst scenario, run again from its box coordinates by
    the first sample's program (the sensor noise of scenario 0 of ``seed``); ``hj.simulate``
    of ``scenario`` agrees with it to rounding in a smooth loop; in a saturated, chaotic one
    the two part after some hundred periods, and agree on a violation crossed early
    (``docs/worst_case.md``)."""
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


class BoxInputs(NamedTuple):
    """The prepared constants of a search over the box (``prepared_box``): arguments of
    its compiled programs (``box_programs``), so that one program serves every gains."""

    gains: object
    """The controller's gains (``rollout.prepare_inputs``)."""
    model: object
    """The controller's nominal model."""
    reference: object
    """The desired trajectory, as arrays."""
    q: jax.Array
    """(2,) the output bound of ``gains`` (rad)."""
    x_d0: jax.Array
    """(2,) the desired angles at t = 0 (rad): the centre of the initial-angle box."""


def prepared_box(gains, cfg: SimConfig, uncertainty: Uncertainty, reference, model):
    """``(reference, inputs, box)`` of a search over the box: the reference (default
    ``SineReference()``), the prepared ``BoxInputs`` (``rollout.prepare_inputs``,
    checked) and the ``scenario_box``."""
    from heli_jax.reference import SineReference, initial_angles
    from heli_jax.rollout import output_bound, prepare_inputs

    reference = SineReference() if reference is None else reference
    gains_p, _, model_p, _, _, ref_p = prepare_inputs(
        gains, cfg, None, model, None, None, reference, record=False
    )
    q = output_bound(gains_p)
    x_d0 = jnp.asarray(initial_angles(reference), cfg.dtype)
    box = scenario_box(uncertainty, cfg, q, x_d0)
    return reference, BoxInputs(gains_p, model_p, ref_p, jnp.asarray(q, cfg.dtype), x_d0), box


class BoxPrograms(NamedTuple):
    """The compiled programs of a search over the box (``box_programs``)."""

    robustness: Callable
    """``(xi (d,), noise key | None, BoxInputs) -> (robustness, in_assumptions)``, one run,
    traceable (for ``fingerprint.program_fingerprint``)."""
    forward: Callable
    """``robustness`` over a batch, jitted: ``(xi (n, d), keys (n,) | None, inputs) ->
    (values (n,), in_assumptions (n,))``."""
    gradient: Callable
    """Its value and gradient with respect to xi, jitted: ``((values (n,), in_assumptions
    (n,)), gradients (n, d))``, one reverse pass per run through the checkpointed scan (the
    gradient of the smooth surrogate with a ``temperature``, the values exact)."""
    scenario: Callable
    """``(xi (d,), inputs) -> (plant, hysteresis, x0)`` of the box, jitted (the replay)."""


_PROGRAMS = Recent(8)
"""Programs of the most recent static specs (``box_programs``)."""


def box_programs(
    cfg: SimConfig, uncertainty: Uncertainty, spec: Spec, masked: bool, temperature=None
):
    """The ``BoxPrograms`` of the spec's robustness over the box of ``uncertainty`` in the
    loop ``cfg``, built once per ``(cfg, uncertainty, spec, masked)`` in a process: a second
    search (``worst_case``, ``sensitivity``) of the same static configuration reuses the
    programs already compiled (the gains, model and reference are their arguments).

    Args:
      masked: a scenario outside the model's assumptions (``uncertainty.in_assumptions``)
        has robustness +inf (``worst_case``: as in a Monte Carlo study, such a point is no
        plant of the model and is not a worst case); unmasked, its robustness as simulated
        (``sensitivity``, which counts them).
      temperature: the gradient is that of the smooth surrogate of the spec (its
        robustness of ``batch.summary_rollout``'s smooth peaks at this temperature, a
        fraction of q), its values the exact robustness; None: the exact one's gradient.
    """
    key = (cfg, uncertainty, spec, bool(masked), temperature)
    return _PROGRAMS.get(
        key, lambda: _build_programs(cfg, uncertainty, spec, bool(masked), temperature)
    )


def _build_programs(cfg: SimConfig, uncertainty, spec: Spec, masked: bool, temperature):
    from heli_jax.batch import summary_rollout

    blocks = math.isqrt(cfg.n_steps) + 1

    def run(xi, key, inputs: BoxInputs, soft_max=None):
        """``(summaries, valid)``: the run's ``Summary`` (with ``soft_max``, the pair of the
        exact and the smooth one) and whether the scenario is in the model's assumptions."""
        plant, hyst, x0 = scenario_box(uncertainty, cfg, inputs.q, inputs.x_d0).scenario(xi)
        summaries = summary_rollout(
            cfg,
            inputs.gains,
            plant,
            inputs.model,
            hyst,
            x0,
            inputs.reference,
            key,
            checkpoint_every=blocks,
            soft_max=soft_max,
        )
        return summaries, in_assumptions(plant, hyst, cfg.plant_model, cfg.actuator)

    def score(summary, valid, inputs: BoxInputs):
        value = user_call(spec, "robustness", spec, summary, inputs.q, cfg)
        return jnp.where(valid, value, jnp.inf) if masked else value

    def robustness(xi, key, inputs: BoxInputs):
        summary, valid = run(xi, key, inputs)
        return score(summary, valid, inputs), valid

    def surrogate(xi, key, inputs: BoxInputs):
        (summary, smooth), valid = run(xi, key, inputs, temperature)
        return score(smooth, valid, inputs), (score(summary, valid, inputs), valid)

    def smooth_gradient(xi, key, inputs: BoxInputs):
        g, exact = jax.grad(surrogate, has_aux=True)(xi, key, inputs)
        return exact, g

    axes = (0, 0 if cfg.hardware.noisy else None, None)

    def scenario(xi, inputs: BoxInputs):
        return scenario_box(uncertainty, cfg, inputs.q, inputs.x_d0).scenario(xi)

    forward = jax.jit(jax.vmap(robustness, axes))
    if temperature is None:
        gradient = jax.jit(jax.vmap(jax.value_and_grad(robustness, has_aux=True), axes))
    else:
        gradient = jax.jit(jax.vmap(smooth_gradient, axes))
    return BoxPrograms(robustness, forward, gradient, jax.jit(scenario))


def _adam():
    import optax

    return optax.scale_by_adam()


@jax.jit
def _adam_init(xi):
    """One Adam state per start (``optax.scale_by_adam``), for xi (starts, d)."""
    return jax.vmap(_adam().init)(xi)


@jax.jit
def _adam_step(g, state, xi, width, learning_rate):
    """A projected Adam step of every start (``optax.adam``'s update, descending): a
    non-finite gradient entry counts as 0; the result clipped to the box ``[-width,
    width]``. Returns ``(xi, state)``. One program for every search of these shapes."""
    g = jnp.where(jnp.isfinite(g), g, 0.0)
    direction, state = jax.vmap(_adam().update)(g, state, xi)
    return jnp.clip(xi - learning_rate * direction, -width, width), state


def box_job(programs: BoxPrograms, cfg, uncertainty, spec, reference, inputs, box, options):
    """The spec (JSON-able) of a job over the box in its folder (``search.json``,
    ``study.json``; ``outputs.claim_folder``): the loop, gains, model, reference, box and
    spec, the job's ``options`` (a dict: sizes, seeds), and, under ``"program"``,
    ``fingerprint.program_fingerprint`` of ``programs.robustness`` on one scenario: the
    code (the user's controller, plant and spec traced through it) in the job's
    identity."""
    from heli_jax.fingerprint import program_fingerprint

    key = scenario_noise_keys(0, np.arange(1))[0] if cfg.hardware.noisy else None
    xi = jax.ShapeDtypeStruct((len(box.names),), jnp.dtype(cfg.dtype))
    job = {
        "program": program_fingerprint(programs.robustness, xi, key, inputs),
        "spec": spec.name,
        "sim_config": cfg,
        "gains": inputs.gains,
        "model": inputs.model,
        "reference": reference,
        "uncertainty": uncertainty.for_plant(cfg.plant_model, cfg.actuator).describe(),
    }
    return to_jsonable(job | options)


def chunk_layout(n: int, chunk: int) -> tuple[int, list[int]]:
    """``(batch, sizes)``: the rows of one compiled batch, ``chunk`` or all ``n`` rows
    rounded up to 16 when fewer, and the rows of each of the chunks that cover the n
    (the last one short, padded to ``batch`` when run: ``run_rows``)."""
    batch = min(chunk, -(-n // 16) * 16)
    return batch, [min(batch, n - start) for start in range(0, n, batch)]


def run_rows(program, x, start: int, batch: int, seed: int, cfg: SimConfig, inputs: BoxInputs):
    """``program`` (a ``BoxPrograms`` field) on the rows ``start .. start + batch - 1`` of
    the points ``x`` (n, d), padded with the last row; the noise key of row i is the one
    of scenario i of ``seed``. Returns its outputs as NumPy arrays, the padding left out."""
    rows = np.asarray(x[start : start + batch])
    pad = np.concatenate([rows, np.repeat(rows[-1:], batch - len(rows), 0)])
    keys = scenario_noise_keys(seed, start + np.arange(batch)) if cfg.hardware.noisy else None
    out = program(jnp.asarray(pad, cfg.dtype), keys, inputs)
    return jax.tree.map(lambda a: np.asarray(a)[: len(rows)], out)


_SEARCH = ChunkedJob("[falsify]", "search.json", "worst-case search", "runs")
"""A search's first sample as a chunked job (``heli_jax.chunked``): ``search.json``,
``chunks/``; beside them the search's state, ``state.npz`` (``_save_search``)."""

_STATE_KIND = "search state"


class _Population(NamedTuple):
    """The searches' own state beside Adam's: per start its lowest robustness ``own``
    (starts,) and the steps since it last fell (``stale``, (starts,)); the first sample's
    points not yet used, lowest first (``queue`` (m, d), their robustness ``queue_r``
    (m,)), and how many of them restarts have taken (``taken``)."""

    own: np.ndarray
    stale: np.ndarray
    queue: np.ndarray
    queue_r: np.ndarray
    taken: int


def _state_arrays(xi, adam, pop: _Population, best_r: float, best_xi, history: list) -> dict:
    """A search's state as the flat arrays of ``state.npz``: the population xi
    (starts, d), each start's Adam state (its leaves, ``adam_<i>``, a leading axis of
    starts), the ``_Population`` fields, the best robustness and point so far, and the
    history (``history_runs``, ``history_best``: one entry per step done, the sample's
    first)."""
    arrays = {
        "xi": np.asarray(xi),
        "own": np.asarray(pop.own, float),
        "stale": np.asarray(pop.stale, np.int64),
        "queue": np.asarray(pop.queue),
        "queue_r": np.asarray(pop.queue_r, float),
        "taken": np.int64(pop.taken),
        "best_r": np.float64(best_r),
        "best_xi": np.asarray(best_xi),
        "history_runs": np.array([h["runs"] for h in history], float),
        "history_best": np.array([h["best"] for h in history], float),
    }
    return arrays | {f"adam_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(adam))}


def _restart(xi, adam, pop: _Population, r, patience: int, init):
    """After a step whose robustness per start is ``r`` (starts,): each start's own
    lowest and stale count, and the starts stale for ``patience`` steps moved to the next
    points of the queue with a fresh Adam state (a row of ``init`` of the starts' points,
    ``(starts, d) -> state``). Returns ``(xi, adam, pop)``."""
    own, stale = pop.own.copy(), pop.stale.copy()
    fell = r < own - RESTART_TOLERANCE
    stale = np.where(fell, 0, stale + 1)
    own = np.minimum(own, r)
    if patience <= 0:
        return xi, adam, pop._replace(own=own, stale=stale)
    xi, taken = np.array(xi), pop.taken
    moved = np.zeros(len(own), bool)
    for j in np.flatnonzero(stale >= patience):
        if taken >= len(pop.queue):
            break
        xi[j], own[j], stale[j], moved[j] = pop.queue[taken], pop.queue_r[taken], 0, True
        taken += 1
    if moved.any():
        fresh = init(jnp.asarray(xi))

        def reset(a, f):
            a = np.array(a)
            a[moved] = np.asarray(f)[moved]
            return a

        adam = jax.tree.map(reset, adam, fresh)
    return jnp.asarray(xi), adam, _Population(own, stale, pop.queue, pop.queue_r, taken)


def informative(g) -> np.ndarray:
    """(starts,) whether each start's gradient (starts, d) is informative: finite, with a
    norm of at most ``lyapunov.GROWTH_LIMIT``. The robustness is a fraction of the bound and
    the box's coordinates are of order 1, so a smooth loop's gradient is of order 1 (0.1-30
    measured in the loop without a voltage limit, ``docs/worst_case.md``); a larger one
    measures how the chaotic, saturated loop amplifies a perturbation, not a slope."""
    from heli_jax.lyapunov import GROWTH_LIMIT

    g = np.asarray(g, float)
    norms = np.sqrt(np.sum(np.where(np.isfinite(g), g, np.inf) ** 2, axis=1))
    return norms <= GROWTH_LIMIT


def _smoothed_gradients(programs, xi, g, chaotic, pairs, sigma, key, batch, cfg, inputs):
    """``g`` (starts, d) with the rows of the ``chaotic`` starts replaced by the gradient of
    the Gaussian-smoothed robustness (``tuning.estimators.smoothed_run_gradients``: the mean
    over ``pairs`` antithetic pairs ``xi +- sigma eps``, eps ~ N(0, I) drawn from ``key``,
    ``(seed, step)``), their runs in batches of the first sample's forward program; a pair
    with a value that is not finite (outside the model's assumptions) is left out."""
    from heli_jax.tuning.estimators import smoothed_run_gradients

    rows = np.flatnonzero(chaotic)
    seed, step = key
    k = jax.random.fold_in(jax.random.key(seed), step)
    eps = np.asarray(jax.random.normal(k, (len(rows), pairs, xi.shape[1]), cfg.dtype))
    points = np.concatenate([xi[rows, None] + sigma * eps, xi[rows, None] - sigma * eps])
    points = points.reshape(-1, xi.shape[1])
    values = np.concatenate(
        [run_rows(programs.forward, points, i, batch, seed, cfg, inputs)[0]
         for i in range(0, len(points), batch)]
    ).reshape(2, len(rows), pairs)  # fmt: skip
    plus, minus = (v.reshape(-1) for v in values)
    _, grads = smoothed_run_gradients(plus, minus, {"xi": eps.reshape(len(plus), -1)}, sigma)
    grads = np.where(np.isfinite(plus - minus)[:, None], np.asarray(grads["xi"]), np.nan)
    grads = grads.reshape(len(rows), pairs, -1)
    out = g.copy()
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a row without a finite pair
        out[rows] = np.nan_to_num(np.nanmean(grads, axis=1), nan=0.0)
    return out


def _save_search(path: Path, arrays: dict, job: dict, step: int) -> None:
    """``state.npz`` of the search ``job`` after ``step`` (a checked file,
    ``heli_jax.integrity``, index ``step``); the state it replaces, if it verifies, is
    first copied to ``state.prev.npz``: after a crash at any point one of them is good."""
    from heli_jax.integrity import copy_checked, save_checked, study_id

    study = study_id(job)
    copy_checked(path, path.with_name("state.prev.npz"), study=study, kind=_STATE_KIND)
    save_checked(path, arrays, study=study, index=step, kind=_STATE_KIND)


def _read_search(path: Path, study: str, template: dict) -> dict:
    """The verified arrays of a state file, consistent with ``template`` (a fresh state's
    arrays: the same names, dtypes and, but for the history, shapes)."""
    from heli_jax.integrity import IntegrityError, read_checked

    checked = read_checked(path, study=study, kind=_STATE_KIND, owner="search")
    data = checked.arrays
    history = ("history_runs", "history_best")
    consistent = set(data) == set(template) and all(
        data[k].dtype == template[k].dtype and (k in history or data[k].shape == template[k].shape)
        for k in template
    )
    consistent = consistent and all(data[k].shape == (checked.index + 1,) for k in history)
    if not consistent:
        raise IntegrityError(path, f"inconsistent contents (step {checked.index})")
    return data


def _load_search(path: Path, job: dict, template: dict) -> dict | None:
    """The state to resume the search ``job`` from: ``state.npz`` if it verifies, else
    ``state.prev.npz`` (one step older) if that does, naming on stderr what happened;
    None when neither exists.

    Raises:
      ValueError: neither verifies (named, with the reasons).
    """
    from heli_jax.integrity import read_or_previous, study_id
    from heli_jax.progress import note

    prev = path.with_name("state.prev.npz")
    if not (path.exists() or prev.exists()):
        return None
    study = study_id(job)
    data, err = read_or_previous(path, lambda p: _read_search(p, study, template))
    if err is not None:
        step = len(data["history_runs"]) - 1
        note(f"{_SEARCH.label} {path}: {err.reason}; resuming from {prev.name} (step {step})")
    return data


def first_sample(seed: int, n: int, corners: float, half_width) -> jax.Array:
    """The first sample of a search, (n, d) box coordinates: ``round(corners * n)`` vertices
    of the box (each coordinate at -w_j or +w_j, with equal odds), then uniform points of
    the box, from ``seed``.

    The vertices are there because a worst case of a box of parameters tends to sit on its
    faces (the tightest parameters of a found worst case, ``WorstCase.tightest``): measured on
    the paper's gains at 24 V, +-20%, 2 s, 10% of 1024 vertices violate the bound and none
    of 1024 uniform points does (``docs/worst_case.md``). Breach's corner sampling is the
    same idea.
    """
    return _first_sample_program(seed, jnp.asarray(half_width), n, int(round(corners * n)))


@jax.jit(static_argnums=(2, 3))
def _first_sample_program(seed, width, n: int, n_corners: int):
    key = jax.random.key(seed)
    uniform = jax.random.uniform(key, (n - n_corners, width.shape[0]), width.dtype, -1.0, 1.0)
    signs = jax.random.rademacher(jax.random.fold_in(key, 1), (n_corners, width.shape[0]))
    return jnp.concatenate([signs.astype(width.dtype), uniform]) * width


def _first_sample(programs, cfg, inputs, xi0, starts, seed, chunk, init, job, out):
    """The state (``_state_arrays``) of a search after its first sample ``xi0`` (n, d):
    its robustness evaluated in chunks (``heli_jax.chunked``: with ``out``, each chunk
    written to, or verified and read from, ``out/chunks``), the ``starts`` lowest points
    as the population, Adam's state ``init(population)``; written as ``state.npz``
    (step 0) with ``out``."""
    batch, sizes = chunk_layout(len(xi0), chunk)

    def compute(c):
        values, _ = run_rows(programs.forward, xi0, c * batch, batch, seed, cfg, inputs)
        return {"robustness": values}

    parts = run_chunked(_SEARCH, job, out, sizes, compute, resume=True, progress=False).parts
    r0 = np.concatenate([p["robustness"] for p in parts])
    finite = np.where(np.isfinite(r0), r0, np.inf)
    i = int(np.argmin(finite))
    order = np.argsort(finite, kind="stable")
    xi = xi0[order[:starts]]
    pop = _Population(
        own=finite[order[:starts]],
        stale=np.zeros(starts, np.int64),
        queue=np.asarray(xi0[order[starts:]]),
        queue_r=finite[order[starts:]],
        taken=0,
    )
    history = [{"runs": float(len(xi0)), "best": float(finite[i])}]
    saved = _state_arrays(xi, init(xi), pop, finite[i], xi0[i], history)
    if out is not None:
        _save_search(out / "state.npz", saved, job, 0)
    return saved


def worst_case(
    gains=None,
    cfg: SimConfig | None = None,
    uncertainty: Uncertainty | None = None,
    spec="bound",
    *,
    budget_runs: int = 2048,
    starts: int = 4,
    sample: int | None = None,
    corners: float = 0.5,
    learning_rate: float = 1.0,
    patience: int = 2,
    temperature: float | None = None,
    smoothing_pairs: int = 0,
    smoothing_sigma: float = 0.1,
    seed: int = 0,
    stop_at_violation: bool = False,
    chunk: int = 512,
    reference=None,
    model=None,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    dry_run: bool = False,
) -> WorstCase | None:
    """The scenario of ``uncertainty``'s box with the lowest robustness of ``spec`` for
    ``gains`` in the loop ``cfg`` (module docstring).

    The defaults (4 starts, a sample of 32, half of it vertices, Adam 1, restart after 2
    steps) were chosen on seeds 100-109 of the paper's gains and the robust gains at 24 V,
    +-20%, 2 s, and are reported on other seeds (``docs/worst_case.md``).

    Args:
      gains: the controller's gains (default: its defaults).
      cfg: the loop (default ``SimConfig(u_max=24.0)``).
      uncertainty: the box (default ``Uncertainty()``: +-20% plant and hysteresis, initial
        angles within half the bound).
      spec: a ``Spec``, a name in ``SPECS`` or ``"package.module:attribute"``.
      budget_runs: forward-run equivalents to spend in all.

      starts: searches run at once (one batch).
      sample: the first sample of the box (default ``8 * starts``, at most
        ``budget_runs // 4`` and at least ``starts``); the searches start at its
        ``starts`` lowest points.
      corners: the fraction of the first sample drawn at the box's vertices (every
        coordinate at one of its bounds, ``first_sample``); the rest is uniform.
      learning_rate: Adam's step in box coordinates (xi of a uniform parameter is in
        [-1, 1]): the default, 1, moves a start about a half-width per step, towards the
        faces where worst cases sit.
      patience: steps without progress (its own lowest falling by ``RESTART_TOLERANCE``)
        after which a start restarts from the next-lowest unused point of the first
        sample, with a fresh Adam state; 0 never restarts.
      temperature: the gradient steps follow the smooth surrogate of the spec, its
        robustness with each peak |z1_i| a log-sum-exp over the horizon at temperature
        ``temperature * q_i`` (``batch.summary_rollout``'s ``soft_max``: every sample
        within a few temperatures of the peak pulls, not the peak's alone); the verdict,
        the history and the best point are the exact robustness's. None (the default):
        the exact robustness's (sub)gradient, which did as well or better on seeds 100-109
        of problems (a) and (b) at every temperature tried (``docs/worst_case.md``).
      smoothing_pairs: where a start's gradient is not informative (``informative``: not
        finite, or above ``lyapunov.GROWTH_LIMIT``, the chaotic saturated loop's), its step
        follows the smoothing estimator instead: this many antithetic pairs of forward runs
        at ``xi +- smoothing_sigma eps`` (2 runs each, counted in ``runs``); 0 never.
      smoothing_sigma: the pairs' perturbation, in box coordinates.
      seed: the sample's and the sensor noise's seed.
      stop_at_violation: stop once a robustness below 0 is found.
      chunk: runs of the first sample per compiled batch at most (the last padded), and
        per chunk file.
      out_dir: if given, the search's folder: ``search.json`` (its spec, with the program
        fingerprint), ``chunks/chunk_NNNNN.npz`` (the first sample, a checked file per
        chunk as it finishes, ``heli_jax.chunked``) and ``state.npz`` (the population,
        Adam's state, the best so far and the history, a checked file written after
        every step; the previous one kept as ``state.prev.npz``).
      resume: continue the search held by ``out_dir``: from its last verified state, else
        its verified chunks; a resumed search ends as an uninterrupted one, bitwise.
      dry_run: make every check of the arguments and return None, simulating nothing (a
        command checks before it writes).

    Raises:
      ValueError: a bad argument (named), a budget below the sample and one step, an
        unknown spec, a box of zero width, an ``out_dir`` holding another search (or this
        one, without ``resume``).
    """
    cfg, uncertainty, spec = checked_search(cfg, uncertainty, spec)
    check_int("budget_runs", budget_runs, "must be a positive integer", 1)
    check_int("starts", starts, "must be a positive integer", 1)
    check_int("seed", seed, "must be a non-negative integer", 0)
    check_int("chunk", chunk, "must be a positive integer", 1)
    check_real("learning_rate", learning_rate, "must be a positive number", lambda v: v > 0)
    check_int("patience", patience, "must be a non-negative integer", 0)
    if temperature is not None:
        check_real("temperature", temperature, "must be a positive number or None", lambda v: v > 0)
        temperature = float(temperature)
    check_real("corners", corners, "must be a number in [0, 1]", lambda v: 0 <= v <= 1)
    check_int("smoothing_pairs", smoothing_pairs, "must be a non-negative integer", 0)
    check_real("smoothing_sigma", smoothing_sigma, "must be a positive number", lambda v: v > 0)
    sample = max(starts, min(8 * starts, budget_runs // 4)) if sample is None else sample
    check_int("sample", sample, f"must be an integer >= starts={starts}", starts)
    step_cost = starts * REVERSE_COST
    if budget_runs < sample + step_cost:
        raise ValueError(
            f"budget_runs={budget_runs} is below the first sample ({sample} runs) and one "
            f"step of {starts} searches ({step_cost:g} forward-run equivalents)"
        )
    reference, inputs, box = prepared_box(gains, cfg, uncertainty, reference, model)
    if dry_run:
        return None
    d = len(box.names)
    programs = box_programs(cfg, uncertainty, spec, masked=True, temperature=temperature)
    out = None if out_dir is None else Path(out_dir)
    job = {}
    if out is not None:
        search = {"budget_runs": budget_runs, "starts": starts, "sample": sample, "seed": seed}
        search |= {"learning_rate": learning_rate, "stop_at_violation": stop_at_violation}
        search |= {"patience": patience, "corners": corners, "temperature": temperature}
        search |= {"smoothing_pairs": smoothing_pairs, "smoothing_sigma": smoothing_sigma}
        job = box_job(
            programs, cfg, uncertainty, spec, reference, inputs, box, search | {"chunk": chunk}
        )
        started = any((out / "chunks").glob("chunk_*.npz")) or (out / "state.npz").exists()
        claim_folder(out, _SEARCH.spec_name, job, resume, started, _SEARCH.what)
    width = jnp.asarray(box.half_width, cfg.dtype)
    xi = jnp.zeros((starts, d), cfg.dtype)
    fresh = _adam_init(xi)  # one Adam per start: a restart resets its row
    rest = sample - starts
    pop = _Population(
        np.zeros(starts), np.zeros(starts, np.int64), np.zeros((rest, d)), np.zeros(rest), 0
    )
    template = _state_arrays(xi, fresh, pop, 0.0, xi[0], [{"runs": 0.0, "best": 0.0}])
    treedef = jax.tree.structure(fresh)
    state_file = None if out is None else out / "state.npz"
    saved = _load_search(state_file, job, template) if out is not None and resume else None
    if saved is None:
        xi0 = np.asarray(first_sample(seed, sample, corners, width))  # host: no gathers
        saved = _first_sample(programs, cfg, inputs, xi0, starts, seed, chunk, _adam_init, job, out)
    xi = jnp.asarray(saved["xi"])
    adam = [jnp.asarray(saved[f"adam_{i}"]) for i in range(treedef.num_leaves)]
    state = jax.tree.unflatten(treedef, adam)
    pop = _Population(
        *(saved[k] for k in ("own", "stale", "queue", "queue_r")), int(saved["taken"])
    )
    best_r, best_xi = float(saved["best_r"]), np.asarray(saved["best_xi"])
    history = [
        {"step": k, "runs": float(r), "best": float(b)}
        for k, (r, b) in enumerate(zip(saved["history_runs"], saved["history_best"], strict=True))
    ]
    runs, step = history[-1]["runs"], len(history) - 1
    start_keys = scenario_noise_keys(seed, np.arange(starts)) if cfg.hardware.noisy else None
    batch = chunk_layout(sample, chunk)[0]  # the first sample's forward program
    while runs + step_cost <= budget_runs and not (stop_at_violation and violates(best_r)):
        (r, _), g = programs.gradient(xi, start_keys, inputs)
        runs += step_cost
        step += 1
        r = np.where(np.isfinite(np.asarray(r)), np.asarray(r), np.inf)
        j = int(np.argmin(r))
        if r[j] < best_r:
            best_r, best_xi = float(r[j]), np.asarray(xi[j])
        chaotic = ~informative(g)
        cost = 2 * smoothing_pairs * int(chaotic.sum())
        if cost and runs + cost <= budget_runs:
            g = _smoothed_gradients(
                programs, np.asarray(xi), np.asarray(g), chaotic, smoothing_pairs,
                smoothing_sigma, (seed, step), batch, cfg, inputs,
            )  # fmt: skip
            runs += cost
        history.append({"step": step, "runs": runs, "best": best_r})
        xi, state = _adam_step(g, state, xi, width, learning_rate)
        xi, state, pop = _restart(xi, state, pop, r, patience, _adam_init)
        if out is not None:
            current = _state_arrays(xi, state, pop, best_r, best_xi, history)
            _save_search(state_file, current, job, step)
    plant, hyst, x0 = programs.scenario(jnp.asarray(best_xi, cfg.dtype), inputs)
    values, _ = run_rows(programs.forward, best_xi[None], 0, batch, seed, cfg, inputs)
    replayed = float(values[0])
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
        "actuator": spec_of(cfg.actuator),
        "plant": {k: np.asarray(v).tolist() for k, v in named_leaves(s.plant)},
        "hysteresis": {k: np.asarray(v).tolist() for k, v in named_leaves(s.hysteresis)},
        "x0": np.asarray(s.x0).tolist(),
        "spec": spec,
        "robustness": found.robustness,
        "box": dict(zip(found.names, np.asarray(found.xi).tolist(), strict=True)),
        "tightest": list(found.tightest),
        "info": to_jsonable(info or {}),
    }
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def _floats(values: dict) -> dict:
    return {k: np.asarray(v, float) for k, v in values.items()}


def load_scenario(path, cfg: SimConfig | None = None) -> Scenarios:
    """The scenario of a file of ``save_scenario`` (``heli-jax falsify``'s
    ``worst_scenario.json``), one run: ``plant`` and ``hysteresis`` (the params of the plant
    model and the actuator the file names; leaves by path), ``x0`` (4,), ready for
    ``hj.simulate``.

    Args:
      cfg: the loop that will replay it (``heli-jax simulate --scenario``): the file's plant
        model and actuator must be this loop's.

    Raises:
      ValueError: naming the path, for a file that is missing, not JSON, or not a scenario,
        or a scenario of another plant model or actuator than ``cfg``'s.
    """
    import json
    from pathlib import Path

    from heli_jax.hysteresis import resolve_actuator
    from heli_jax.plant import resolve_plant

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{str(path)!r} is not a readable scenario file: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != SCENARIO_FORMAT:
        raise ValueError(f"{str(path)!r} is not a scenario file (format {SCENARIO_FORMAT!r})")
    try:
        plant = replace(resolve_plant(doc["plant_model"]).params, _floats(doc["plant"]))
        actuator = resolve_actuator(doc.get("actuator", "backlash"))
        hysteresis = replace(actuator.params, _floats(doc["hysteresis"]))
        x0 = np.asarray(doc["x0"], float)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(f"{str(path)!r}: a scenario field is missing or wrong ({err})") from None
    if cfg is not None:
        from heli_jax.controllers import spec_of

        for what, theirs, ours in (
            ("plant model", doc["plant_model"], spec_of(cfg.plant_model)),
            ("actuator", doc.get("actuator", "backlash"), spec_of(cfg.actuator)),
        ):
            if theirs != ours:
                raise ValueError(
                    f"{str(path)!r} is a scenario of the {what} {theirs!r}; this loop's is {ours!r}"
                )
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
