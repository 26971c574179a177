"""Monte Carlo studies: scenarios in chunks, sharded over devices, written as they finish.

A study is ``(seed, n_runs, gains, cfg, uncertainty, model, reference)``. Scenario i is
drawn from ``fold_in(key(seed), i)`` (see ``uncertainty.py``), in float64 whatever the
study's dtype, so it is the same helicopter in every study of that seed, and its result
does not depend on the chunk size, on the batch layout or on the number of devices.

Chunks run one after another; inside a chunk the runs are split over all local JAX
devices with ``jax.sharding`` (on a CPU, ``import heli_jax`` makes one device per core,
see ``heli_jax.devices``). With several processes (``jax.distributed``), process p runs
the chunks c with ``c % process_count == p`` into a shared ``out_dir``, and the process
that finds every chunk written assembles the results. With an output folder, each
finished chunk is written atomically to ``chunks/chunk_NNNNN.npz``; ``resume=True``
skips the chunks already there that verify, so an interrupted study loses at most one
chunk.

``monte_carlo`` is three steps: ``plan_study`` checks every argument and resolves them
into a ``StudyPlan`` (before anything is written); ``heli_jax.chunked.run_chunked`` claims
the folder and, for each chunk, loads its verified file or computes it with
``run_chunk(plan, c)`` (no IO) and writes it; the chunks are then assembled into a
``MonteCarloResult`` and the study's outputs written.
"""

from __future__ import annotations

import collections
import functools
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from heli_jax import batch as batch_module  # the program itself, for its fingerprint
from heli_jax.batch import Summary, _batch_rollout, padded_size
from heli_jax.chunked import ChunkedJob, run_chunked
from heli_jax.config import SimConfig, check_int, check_pytree
from heli_jax.fingerprint import program_fingerprint
from heli_jax.hysteresis import HysteresisParams
from heli_jax.outputs import atomic_write_text, save_npz, to_jsonable, write_metadata
from heli_jax.plant import PLANT_RULES, PlantParams, nominal_plant
from heli_jax.pytrees import map_named, named_leaves
from heli_jax.reference import SineReference, initial_angles
from heli_jax.rollout import output_bound, prepare_inputs
from heli_jax.uncertainty import Scenarios, Uncertainty, sample_scenarios, scenario_noise_keys

__all__ = ["MonteCarloResult", "monte_carlo", "load_study"]

RECORD_EVERY = 20
"""Decimation of the recorded z1 trajectories (every 20 periods = 50 Hz at 1 kHz)."""

N_RECORD = 256
"""Default count of runs whose decimated trajectory a study keeps (``n_record``)."""

MAX_CHUNK = 2**20
"""The largest ``chunk_size``: its batch is simulated, and held, at once."""

_STUDY = ChunkedJob("[monte carlo]", "study.json", "study", "runs")
"""A study as a chunked job (``heli_jax.chunked``): ``study.json``, ``chunks/``."""


class MonteCarloResult(NamedTuple):
    """Result of ``monte_carlo``; all arrays are NumPy, leading axis n_runs."""

    summary: Summary
    """Per-run statistics (``heli_jax.batch.Summary``)."""
    scenarios: Scenarios
    """The scenarios that were simulated."""
    t_record: np.ndarray
    """(T',) times of the recorded trajectories (s)."""
    z1_record: np.ndarray
    """(n_record, T', 2) tracking errors of the first ``n_record`` runs (rad)."""
    out_dir: Path | None
    """Where the study was written, if anywhere."""
    complete: bool = True
    """False on a process of a multi-process study whose other chunks are not written yet
    (the result then holds this process's chunks only)."""


def _study_spec(
    seed, n_runs, gains, cfg, uncertainty, model, plant, reference, chunk_size, n_record, program
):
    return to_jsonable(
        {
            "plant": plant,
            "program": program,
            "seed": seed,
            "n_runs": n_runs,
            "chunk_size": chunk_size,
            "n_record": n_record,
            "record_every": RECORD_EVERY,
            "sim_config": cfg,
            "gains": gains,
            "uncertainty": uncertainty.describe(),
            "model": model,
            "reference": reference,
        }
    )


def _check_args(seed, n_runs, chunk_size, n_record, gains, cfg, devices=None):
    """Check the arguments of ``monte_carlo``; returns the devices to shard over."""
    max_runs = 2**32  # scenario indices are uint32 (uncertainty.sample_scenarios)
    rule = "must be an integer in [0, 2**63) (a jax.random.key seed)"
    check_int("seed", seed, rule, 0, 2**63 - 1)
    check_int("n_runs", n_runs, f"must be a positive integer, at most {max_runs}", 1, max_runs)
    if chunk_size is not None:
        rule = (
            f"must be None or a positive integer, at most {MAX_CHUNK} (a chunk's runs are "
            "in memory at once; use more chunks)"
        )
        check_int("chunk_size", chunk_size, rule, 1, MAX_CHUNK)
    check_int("n_record", n_record, "must be a non-negative integer", 0)
    given = devices
    if devices is None:
        devices = jax.local_devices()
    elif isinstance(devices, jax.Device):
        devices = [devices]
    try:
        devices = list(devices)
    except TypeError:
        devices = []
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ValueError(f"devices={given!r} must be None or a non-empty list of JAX devices")
    if not isinstance(cfg, SimConfig):
        raise ValueError(f"cfg must be a SimConfig, got {type(cfg).__name__}")
    cfg.controller.check_gains(gains)
    return devices


class StudyPlan(NamedTuple):
    """A checked study, ready to run (``plan_study``): its arguments resolved and the
    quantities every chunk shares."""

    seed: int
    n_runs: int
    gains: object
    """The controller's constants (checked against ``cfg.controller``)."""
    cfg: SimConfig
    uncertainty: Uncertainty
    """The scenario distribution, for ``cfg.plant_model`` and ``cfg.actuator``
    (``Uncertainty.for_plant``)."""
    model: PlantParams
    """The controller's nominal model."""
    plant: object
    """The nominal true-plant parameters the relative draws multiply."""
    reference: object
    """The desired trajectory shared by all runs."""
    n_record: int
    """Runs (the first ones) whose z1 trajectories are recorded."""
    devices: tuple
    """The JAX devices the runs are sharded over."""
    chunk: int
    """Runs per chunk."""
    batch: int
    """Runs of the compiled batch: ``chunk`` padded to whole SIMD groups per device."""
    n_chunks: int
    q: np.ndarray
    """(2,) output bound of ``gains`` (rad), for the initial-angle range."""
    x_d0: np.ndarray
    """(2,) desired angles at t = 0 (rad)."""
    spec: dict
    """The study's spec (``study.json``; its hash identifies the chunk files)."""
    draw: Callable
    """``draw(indices, q=, x_d0=)``: the scenarios of ``indices``, jitted, in float64."""
    sharded: NamedSharding | None
    """Splits the leading (runs) axis over ``devices``; ``None`` on the process's one
    default device, where a batch stays uncommitted as ``simulate_batch`` leaves it (one
    compiled program serves both: a committed one-device layout would compile it again)."""
    replicated: NamedSharding | None
    """The same array on every device; ``None`` where ``sharded`` is."""

    def runs(self, c: int) -> int:
        """Runs of chunk ``c`` (the last one may be short), padding left out."""
        return min(self.chunk, self.n_runs - c * self.chunk)


def plan_study(
    seed,
    n_runs,
    gains,
    cfg,
    uncertainty,
    chunk_size,
    *,
    model,
    plant,
    reference,
    out_dir,
    n_record,
    devices,
) -> StudyPlan:
    """The ``StudyPlan`` of ``monte_carlo``'s arguments (see there), after every check:
    arguments, devices, nominal model and plant, and gains, configuration, reference and
    initial-state range on one drawn scenario; nothing is written.

    Raises:
      ValueError: a bad argument, or no ``out_dir`` for a multi-process study.
    """
    devices = _check_args(seed, n_runs, chunk_size, n_record, gains, cfg, devices)
    uncertainty = Uncertainty() if uncertainty is None else uncertainty
    if not isinstance(uncertainty, Uncertainty):
        raise ValueError(f"uncertainty must be an Uncertainty, got {type(uncertainty).__name__}")
    uncertainty = uncertainty.for_plant(cfg.plant_model, cfg.actuator)
    model = PlantParams() if model is None else model
    # The nominal model and plant get the value rules (the draws only shape and finiteness
    # checks, see rollout.prepare_inputs): check them before drawing from them.
    if not isinstance(model, PlantParams):
        raise ValueError(f"model must be a PlantParams, got {type(model).__name__}")
    check_pytree("model", model, {}, PLANT_RULES)
    if plant is None:
        plant = nominal_plant(cfg.plant_model, model)
    nominal = type(cfg.plant_model.params)
    if not isinstance(plant, nominal):
        raise ValueError(f"plant must be a {nominal.__name__}, got {type(plant).__name__}")
    check_pytree("plant", plant, cfg.plant_model.shapes, cfg.plant_model.rules)
    reference = SineReference() if reference is None else reference
    # The default chunk does not depend on the device count (it is part of the study's
    # spec), so a study started on one machine resumes on another.
    chunk = min(n_runs, 1024 if chunk_size is None else int(chunk_size))  # at most the study
    batch = padded_size(chunk, len(devices))  # the chunk padded to whole SIMD groups
    # Validate everything (gains, model, reference, initial-state range) before any work.
    q = np.asarray(output_bound(gains))
    x_d0 = initial_angles(reference)
    probe = sample_scenarios(
        seed,
        np.arange(1),
        uncertainty,
        plant=plant,
        q=q,
        x_d0=x_d0,
        plant_model=cfg.plant_model,
        actuator=cfg.actuator,
    )
    probe_inputs = prepare_inputs(
        gains, cfg, probe.plant, model, probe.hysteresis, probe.x0, reference, batch_shape=(1,)
    )
    keys = scenario_noise_keys(seed, np.arange(1)) if cfg.hardware.noisy else None
    program = program_fingerprint(
        functools.partial(batch_module._batch_rollout, cfg, RECORD_EVERY), *probe_inputs, keys
    )
    spec = _study_spec(
        seed, n_runs, gains, cfg, uncertainty, model, plant, reference, chunk, n_record, program
    )
    if out_dir is None and jax.process_count() > 1:
        raise ValueError("out_dir is required for a multi-process study (a shared folder)")
    mesh = Mesh(np.array(devices), ("runs",))
    default = tuple(devices) == tuple(jax.local_devices()[:1])
    # Scenarios are always drawn in float64 (and rounded to cfg.dtype for the simulation),
    # so scenario i is the same helicopter in a float32 and in a float64 study.
    draw = functools.partial(
        _draw,
        np.uint64(seed),
        plant,
        uncertainty=uncertainty,
        plant_model=cfg.plant_model,
        actuator=cfg.actuator,
    )
    return StudyPlan(
        seed=seed,
        n_runs=n_runs,
        gains=gains,
        cfg=cfg,
        uncertainty=uncertainty,
        model=model,
        plant=plant,
        reference=reference,
        n_record=n_record,
        devices=tuple(devices),
        chunk=chunk,
        batch=batch,
        n_chunks=-(-n_runs // chunk),
        q=q,
        x_d0=x_d0,
        spec=spec,
        draw=draw,
        sharded=None if default else NamedSharding(mesh, PartitionSpec("runs")),
        replicated=None if default else NamedSharding(mesh, PartitionSpec()),
    )


@functools.partial(jax.jit, static_argnames=("uncertainty", "plant_model", "actuator"))
def _draw(seed, plant, indices, *, q, x_d0, uncertainty, plant_model, actuator):
    """``sample_scenarios``, compiled once per distribution, plant and actuator (the seed,
    nominal plant, bound and indices traced): a second study of one configuration draws
    with the program of the first."""
    return sample_scenarios(
        seed,
        indices,
        uncertainty,
        plant=plant,
        q=q,
        x_d0=x_d0,
        plant_model=plant_model,
        actuator=actuator,
    )


def run_chunk(plan: StudyPlan, c: int) -> dict:
    """Chunk ``c`` of the study ``plan``, computed (no IO): its scenarios drawn, simulated
    sharded over ``plan.devices`` as one padded batch of ``plan.batch`` runs, and returned
    without the padding as the flat NumPy arrays of ``_flatten`` (leading axis
    ``plan.runs(c)``; ``z1_record`` only for the runs below ``plan.n_record``)."""
    n_valid = plan.runs(c)
    start = c * plan.chunk
    indices = start + np.minimum(np.arange(plan.batch), n_valid - 1)  # pad with the last
    scen = plan.draw(indices, q=plan.q, x_d0=plan.x_d0)
    g, p, m, h, x0, ref = prepare_inputs(
        plan.gains,
        plan.cfg,
        scen.plant,
        plan.model,
        scen.hysteresis,
        scen.x0,
        plan.reference,
        batch_shape=(plan.batch,),
    )
    keys = scenario_noise_keys(plan.seed, indices) if plan.cfg.hardware.noisy else None
    if plan.sharded is not None:
        g, m, ref = jax.device_put((g, m, ref), plan.replicated)
        p, h, x0, keys = jax.device_put((p, h, x0, keys), plan.sharded)
    summary, (t_rec, z1_rec, _) = _batch_rollout(plan.cfg, RECORD_EVERY, g, p, m, h, x0, ref, keys)
    keep = max(0, min(n_valid, plan.n_record - start))
    return _to_numpy(scen, summary, n_valid, t_rec, z1_rec[:keep])


def monte_carlo(
    seed: int,
    n_runs: int,
    gains,
    cfg: SimConfig,
    uncertainty: Uncertainty | None = None,
    chunk_size: int | None = None,
    *,
    model: PlantParams | None = None,
    plant=None,
    reference=None,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    n_record: int = N_RECORD,
    progress: bool = True,
    devices=None,
) -> MonteCarloResult:
    """Run ``n_runs`` uncertain scenarios of the closed loop and summarise each.

    Args:
      seed: study seed (non-negative int).
      n_runs: number of scenarios.
      gains: controller constants shared by all runs (``Gains``, or the baseline's gains
        for ``cfg.controller`` in ``"lqr"``, ``"pd"``, ``"smc"``).
      cfg: static settings (horizon, controller, saturation, dtype, hardware effects...).
        Sensor noise of scenario i is seeded by ``uncertainty.scenario_noise_keys(seed, [i])``,
        a key of its own scenario key, so it too is independent of the chunking.
      uncertainty: scenario distribution, ``Uncertainty()`` (+-20%) by default.
      chunk_size: runs per chunk, at most ``MAX_CHUNK`` (default 1024 whatever the device
        count, so that a study resumes on any number of devices; with many cores, a
        larger chunk keeps every device's share large; never more than ``n_runs``). The
        compiled
        batch is the chunk padded to ``batch.padded_size`` (whole groups of 16 runs per
        device, which makes results bitwise independent of the chunk size and of the
        device count); padding runs are dropped.
      model: the controller's nominal model, Table I by default.
      plant: the nominal true-plant parameters (of ``cfg.plant_model``) the relative
        draws multiply; default ``model`` for the AERO plant (the controller's model is
        right on average), ``cfg.plant_model.params`` for another plant.
      reference: desired trajectory shared by all runs, ``SineReference()`` by default.
      out_dir: if given, write ``study.json``, one ``chunks/chunk_NNNNN.npz`` per finished
        chunk and, at the end, ``summary.csv``, ``results.npz``, ``metadata.json``.
      resume: continue a study in ``out_dir``, skipping its finished chunks; each chunk
        file is verified first (``heli_jax.integrity``: its study, index and checksum), and
        a bad one is named on stderr and recomputed.
      n_record: keep the decimated z1 trajectories of the first ``n_record`` runs
        (for quantile bands).
      progress: print one progress line per chunk on stderr.
      devices: JAX devices to shard over (default all local devices).

    Returns:
      ``MonteCarloResult``.

    Raises:
      ValueError: bad arguments, or an ``out_dir`` that holds another study.
    """
    plan = plan_study(
        seed=seed,
        n_runs=n_runs,
        gains=gains,
        cfg=cfg,
        uncertainty=uncertainty,
        chunk_size=chunk_size,
        model=model,
        plant=plant,
        reference=reference,
        out_dir=out_dir,
        n_record=n_record,
        devices=devices,
    )
    out = None if out_dir is None else Path(out_dir)
    sizes = [plan.runs(c) for c in range(plan.n_chunks)]
    run = functools.partial(run_chunk, plan)
    chunks = run_chunked(_STUDY, plan.spec, out, sizes, run, resume=resume, progress=progress)
    result = _assemble(chunks.parts, out, (plan.plant, plan.cfg.actuator.params))
    if not chunks.complete:  # another process of a multi-process study will assemble it
        return result._replace(complete=False)
    if out is not None:
        write_study_outputs(result, plan.spec)
    return result


def _flatten(scenarios: Scenarios, summary: Summary, t_record, z1_record) -> dict:
    """A study (or a chunk of one) as a flat dict of NumPy arrays: the layout of the chunk
    files and of ``results.npz``."""
    flat = {
        "index": scenarios.index,
        "x0": scenarios.x0,
        "in_assumptions": scenarios.in_assumptions,
        "t_record": t_record,
        "z1_record": z1_record,
    }
    for name, tree in (
        ("plant", scenarios.plant),
        ("hysteresis", scenarios.hysteresis),
        ("summary", summary),
    ):
        flat |= {f"{name}.{f}": v for f, v in named_leaves(tree)}
    return {k: np.asarray(v) for k, v in flat.items()}


def _unflatten(flat, out: Path | None, templates=(None, None)) -> MonteCarloResult:
    """Inverse of ``_flatten``. The plant and actuator draws have the structures of
    ``templates`` (the plant model's and the actuator's params); by default
    ``PlantParams`` / ``HysteresisParams`` when they have its fields, else a NamedTuple
    (``PlantDraws`` / ``ActuatorDraws``) of the fields found, or for nested params a dict
    of the leaf paths found (``"base.Jp"``) to their draws."""

    def draws(name, template, default, kind):
        fields = tuple(k.split(".", 1)[1] for k in flat if k.startswith(f"{name}."))
        if template is None and set(fields) == set(type(default)._fields):
            template = default
        if template is None and all(f.isidentifier() for f in fields):
            template = collections.namedtuple(kind, fields)(*fields)
        if template is None:
            return {f: flat[f"{name}.{f}"] for f in fields}
        return map_named(lambda f, _: flat[f"{name}.{f}"], template)

    scenarios = Scenarios(
        index=flat["index"],
        plant=draws("plant", templates[0], PlantParams(), "PlantDraws"),
        hysteresis=draws("hysteresis", templates[1], HysteresisParams(), "ActuatorDraws"),
        x0=flat["x0"],
        in_assumptions=flat["in_assumptions"],
    )
    summary = Summary(*(flat[f"summary.{f}"] for f in Summary._fields))
    return MonteCarloResult(summary, scenarios, flat["t_record"], flat["z1_record"], out)


def _to_numpy(scen: Scenarios, summary: Summary, n_valid: int, t_rec, z1_rec) -> dict:
    """One chunk's flat arrays, without its padding runs."""
    valid = jax.tree.map(lambda a: np.asarray(a)[:n_valid], (scen, summary))
    return _flatten(*valid, t_rec, z1_rec)


def _assemble(parts: list[dict], out: Path | None, templates=(None, None)) -> MonteCarloResult:
    flat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "t_record"}
    return _unflatten(flat | {"t_record": parts[0]["t_record"]}, out, templates)  # shared t


def write_study_outputs(result: MonteCarloResult, spec: dict) -> None:
    """``summary.csv`` (one row per run), ``results.npz``, ``metadata.json``."""
    out = result.out_dir
    columns, data = ["index"], [result.scenarios.index[:, None]]
    for name, tree in (
        ("plant", result.scenarios.plant),
        ("hysteresis", result.scenarios.hysteresis),
    ):
        for field, value in named_leaves(tree):
            value = value.reshape(len(value), -1)
            suffixes = [""] if value.shape[1] == 1 else ["_pitch", "_yaw"]
            columns += [f"{name}.{field}{s}" for s in suffixes]
            data.append(value)
    columns += [f"x0_{i}" for i in ("theta", "phi", "theta_dot", "phi_dot")]
    data.append(result.scenarios.x0)
    columns.append("in_assumptions")
    data.append(result.scenarios.in_assumptions.astype(np.int64))
    for field, value in zip(Summary._fields, result.summary, strict=True):
        value = value.reshape(len(value), -1)
        columns += [field] if value.shape[1] == 1 else [f"{field}_pitch", f"{field}_yaw"]
        data.append(value)
    formats = []
    for d in data:
        width = d.reshape(len(d), -1).shape[1]
        fmt = (
            "{:d}"
            if np.issubdtype(d.dtype, np.integer)
            else ("{:.9g}" if d.dtype == np.float32 else "{:.17g}")
        )
        formats += [fmt] * width
    table = np.concatenate([d.reshape(len(d), -1).astype(object) for d in data], axis=1)
    lines = [",".join(columns)]
    for row in table:
        lines.append(",".join(f.format(v) for f, v in zip(formats, row, strict=True)))
    atomic_write_text(out / "summary.csv", "\n".join(lines) + "\n")
    save_npz(
        out / "results.npz",
        **_flatten(result.scenarios, result.summary, result.t_record, result.z1_record),
    )
    write_metadata(
        out,
        spec,
        seed=spec["seed"],
        extra={"dtype": spec["sim_config"]["dtype"], "device_count": jax.local_device_count()},
    )


def load_study(out_dir: str | os.PathLike) -> MonteCarloResult:
    """Load a finished study's ``results.npz`` (written by ``monte_carlo``)."""
    path = Path(out_dir) / "results.npz"
    if not path.exists():
        raise ValueError(f"out_dir={str(out_dir)!r} holds no results.npz")
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(
            f"{str(path)!r} cannot be read (truncated or corrupt: {type(err).__name__}: "
            f"{err}); rerun the study with --resume to rebuild it"
        ) from None
    try:
        return _unflatten(arrays, Path(out_dir))
    except (KeyError, ValueError, TypeError) as err:
        raise ValueError(f"{str(path)!r} is not a study's results ({err})") from None
