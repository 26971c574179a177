"""Robust gain tuning by gradient descent through the simulator (optax).

The tuner minimises ``objective.aggregate`` of the per-run costs ``objective.run_cost``
over a Monte Carlo batch of uncertain scenarios, with respect to a user-chosen subset
of the gains of ``sim.controller`` (``Parametrisation``; any ``Controller``). One iteration:

1. draw ``n_train`` scenarios (fresh ones each iteration, or one fixed sample);
2. per run, the cost J_i and its gradient g_i with respect to the parameters theta
   (reverse mode through a checkpointed scan, or forward mode), or, in ``"smoothing"``
   mode, per scenario an antithetic pair of runs at ``theta +- sigma eps_j`` and the
   estimate ``g_j = (J_j^+ - J_j^-) / (2 sigma) eps_j`` of the gradient of the
   Gaussian-smoothed cost (``smoothed_run_gradients``);
3. the aggregate's weights w_i = d aggregate / d J_i (1/n for the mean, 1/m on the m
   worst runs for CVaR, a softmax for the smooth maximum);
4. the gradient sum_i w_i clip(g_i), where ``clip`` rescales a run's gradient to at
   most ``per_run_clip`` times the batch's median run-gradient norm and drops a
   non-finite one (both counted);
5. an optax update (Adam by default, global-norm clipping, constant or cosine schedule).

Estimators (measured, see the README's "Tuning the gains"): where the 24 V limit is
active the paper's loop can fall into a period-2 oscillation between the limits; its
linearisation is unstable, and the exact gradient of a 20 s cost of such a run is
astronomically large (1e19 to 1e145 and inf were measured) while the cost itself stays
below 1. Truncated backpropagation over short windows (``truncate = 0.005`` s) *and*
per-run clipping together improve the held-out objective for ~20 steps, then its bias
(it sees the gains' effect within a window, not through the slow states) takes it
back up. The smoothing estimator needs no derivative of the loop, is unbiased for the
smoothed objective however rough the cost is, and costs two forward runs per scenario;
the robust study uses it. In the smooth regime (no saturation) the exact gradient
(``truncate = None``) is the better estimator.

Every iterate satisfies the theorem's condition (51) (``k_i > 0``, ``K2_i > 1/2``,
positive adaptation rates and leakages) by construction of the parametrisation.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from heli_jax.batch import summary_rollout
from heli_jax.config import (
    MAX_STEPS,
    PRESETS,
    SimConfig,
    check_bool,
    check_int,
    check_real,
    preset,
    show_value,
)
from heli_jax.controller import Gains
from heli_jax.controllers import resolve_controller
from heli_jax.gains_io import gains_from_dict, save_gains
from heli_jax.hardware import Hardware
from heli_jax.objective import CostWeights, aggregate, describe, run_cost
from heli_jax.outputs import (
    atomic_write_text,
    claim_folder,
    to_jsonable,
    write_metadata,
)
from heli_jax.plant import AERO
from heli_jax.reference import SineReference
from heli_jax.rollout import output_bound, prepare_inputs
from heli_jax.uncertainty import Uncertainty, sample_scenarios, scenario_noise_keys

__all__ = [
    "tunable",
    "DEFAULT_TUNABLE",
    "Parametrisation",
    "TuneConfig",
    "TuneResult",
    "load_tune_config",
    "Objective",
    "combine_run_gradients",
    "smoothed_run_gradients",
    "smoothing_directions",
    "tune",
    "tuning_report",
]

DEFAULT_TUNABLE = (
    "k",
    "K2",
    "Gamma_w",
    "Gamma_varpi",
    "Gamma_omega",
    "eta_w",
    "eta_varpi",
    "eta_omega",
)
"""The design constants of the paper's Section IV (k and K2 per axis): 10 parameters, the
default of the paper's controllers; another controller's default is every field it does
not fix (``tunable``)."""

POSITIVITY = ("log", "softplus")


def tunable(controller) -> tuple[str, ...]:
    """Gains fields of ``controller`` a tuner may change: all but its ``fixed`` ones (the
    output bound ``q`` by default: it is the specification)."""
    obj = resolve_controller(controller)
    return tuple(f for f in obj.gains_type._fields if f not in obj.fixed)


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """Unconstrained parameters theta for a subset of a controller's gains.

    ``gain = lower + exp(theta)`` (``"log"``) or ``lower + softplus(theta)``
    (``"softplus"``), with ``lower`` the controller's ``Controller.lower`` bound (1/2 for
    the paper's K2, theorem (51)) and 0 otherwise; a field in ``Controller.free`` (the
    paper's ``varpi_hat0``, the LQR's gain matrix ``K`` and ``u0``) is unconstrained
    (``gain = theta``). A per-axis field (k, K2) gets one parameter per axis, an array
    field (the LQR's ``K``) one per entry.

    Attributes:
      names: the tuned fields, in order; ``None``: ``DEFAULT_TUNABLE`` for the paper's
        controllers, every ``tunable`` field for another.
      positivity: ``"log"`` or ``"softplus"``.
      controller: whose gains (a ``Controller`` or its name; stored as the object).
    """

    names: tuple[str, ...] | None = None
    positivity: str = "log"
    controller: object = "proposed"

    def __post_init__(self):
        obj = resolve_controller(self.controller, "tunable.controller")
        object.__setattr__(self, "controller", obj)
        allowed = tunable(obj)
        if self.names is None:
            paper = obj.gains_type is Gains
            names = DEFAULT_TUNABLE if paper else allowed
        elif not isinstance(self.names, (list, tuple)) or not all(
            isinstance(n, str) for n in self.names
        ):
            raise ValueError(f"tunable names={self.names!r} must be a list of gain names")
        else:
            names = tuple(self.names)
        object.__setattr__(self, "names", names)
        if not names:
            raise ValueError("tunable is empty; name at least one gain")
        for name in names:
            if name in obj.fixed:
                raise ValueError(
                    f"tunable gain {name!r} is fixed for controller {obj.name!r} (the output "
                    "bound q is the specification, not a design gain)"
                )
            if name not in allowed:
                raise ValueError(
                    f"tunable gain {name!r} is unknown for controller {obj.name!r}; "
                    f"choose from {list(allowed)}"
                )
        if len(set(names)) != len(names):
            raise ValueError(f"tunable={list(names)} names a gain twice")
        if self.positivity not in POSITIVITY:
            raise ValueError(f"positivity={self.positivity!r} must be one of {POSITIVITY}")
        defaults = obj.default_gains()  # once: the LQR's default is a Riccati solve
        shapes = {n: (2,) if n in obj.per_axis else np.shape(getattr(defaults, n)) for n in names}
        object.__setattr__(self, "_shapes", shapes)  # derived, not a field (eq, hash, repr)

    def shape(self, name: str) -> tuple[int, ...]:
        """Shape of the parameter of tuned field ``name``: (2,) per axis, else the default's."""
        return self._shapes[name]

    def _forward(self, name, theta):
        if name in self.controller.free:
            return theta
        pos = jnp.exp(theta) if self.positivity == "log" else jax.nn.softplus(theta)
        return self.controller.lower.get(name, 0.0) + pos

    def init(self, gains) -> dict:
        """theta of ``gains`` (a dict name -> float64 array of ``shape(name)``).

        Raises:
          ValueError: a tuned gain at or below its lower bound (non-positive, or K2 <= 1/2).
        """
        theta = {}
        for name in self.names:
            value = np.broadcast_to(np.asarray(getattr(gains, name), float), self.shape(name))
            value = value.copy()
            if name in self.controller.free:
                theta[name] = jnp.asarray(value)
                continue
            lower = self.controller.lower.get(name, 0.0)
            excess = value - lower
            if not np.all(np.isfinite(value)) or np.any(excess <= 0):
                bound = "1/2 (theorem (51))" if name == "K2" and lower == 0.5 else f"{lower:g}"
                raise ValueError(
                    f"initial gain {name}={value.tolist()} must be finite and above {bound}"
                )
            inverse = (
                np.log(excess) if self.positivity == "log" else excess + np.log(-np.expm1(-excess))
            )
            theta[name] = jnp.asarray(inverse)
        return theta

    def gains(self, theta: dict, base):
        """``base`` with the tuned fields replaced by their values at ``theta``."""
        return base._replace(**{n: self._forward(n, theta[n]) for n in self.names})

    def flatten(self, theta: dict) -> np.ndarray:
        """theta as one flat float64 vector, in the order of ``labels()``."""
        return np.concatenate([np.ravel(np.asarray(theta[n], float)) for n in self.names])

    def unflatten(self, vector) -> dict:
        """The inverse of ``flatten``."""
        theta, i = {}, 0
        for name in self.names:
            shape = self.shape(name)
            size = math.prod(shape)
            chunk = np.asarray(vector[i : i + size], float)
            theta[name] = jnp.asarray(chunk.reshape(shape))
            i += size
        return theta

    def labels(self) -> list[str]:
        """One label per scalar parameter: ``k_pitch``, ``k_yaw``, ``Gamma_w``, ``K[0,3]``..."""
        out = []
        for name in self.names:
            shape = self.shape(name)
            if name in self.controller.per_axis:
                out += [f"{name}_pitch", f"{name}_yaw"]
            elif shape == ():
                out.append(name)
            else:
                out += [f"{name}[{','.join(map(str, i))}]" for i in np.ndindex(*shape)]
        return out


_OPTIMISERS = ("adam", "sgd")
_SCHEDULES = ("constant", "cosine")
_MODES = ("reverse", "forward", "smoothing")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything that defines a tuning run (the sections of a ``tune`` TOML file).

    Attributes:
      sim: the closed loop being tuned; its ``controller`` is the one whose gains are tuned.
      uncertainty: scenario distribution (training and validation).
      initial: starting gains of ``sim.controller`` (default: its default gains, the
        paper's for the paper's controller); untuned fields keep these values.
      parametrisation: tuned gains and their positivity transform (default:
        ``Parametrisation(controller=sim.controller)``); its controller must be
        ``sim.controller``.
      weights: per-run cost and aggregate.
      steps: optimiser iterations.
      optimiser: ``"adam"`` or ``"sgd"`` (momentum 0.9).
      learning_rate: peak step size in theta (for ``"log"``, 0.05 ~ 5% per step).
      schedule: ``"constant"`` or ``"cosine"`` (decay to 10% over ``steps``).
      clip_norm: global-norm clip of the aggregated gradient (None: none).
      grad_mode: ``"smoothing"`` (default: the gradient of the Gaussian-smoothed objective
        from antithetic pairs of forward runs, no derivative of the loop; see
        ``smoothing_sigma``), ``"reverse"`` (checkpointed scan) or ``"forward"`` (one JVP
        per parameter). Smoothing is the default because the default ``sim`` has the 24 V
        limit, where the paper's loop can fall into a period-2 oscillation between the
        limits and the exact gradient of a 20 s cost reaches 1e19 to 1e145 or inf
        (docs/tuning.md); ``"reverse"`` is the better estimator in the smooth loop without
        a voltage limit (``u_max=None``, ``tuning/configs/ideal.toml``).
      checkpoint_every: periods per checkpointed block in reverse mode; None picks
        ~sqrt(n_steps); 0 disables checkpointing.
      truncate: truncated-backpropagation window (s), None for the full horizon.
      per_run_clip: largest norm of one run's gradient, as a multiple of the median over
        the batch (scale-free; None: no clipping); with ``"smoothing"``, of one
        scenario's estimate.
      smoothing_sigma: standard deviation of the perturbation of theta in
        ``"smoothing"`` mode (for ``"log"`` positivity, 0.1 ~ 10% per gain).
      grad_group: runs differentiated together (vectorised); groups run one after the
        other, so the gradient's memory is that of ``grad_group`` runs whatever
        ``n_train``, and a small group keeps the backward pass in cache (measured:
        ``benchmarks/bench_gradient.py``).
      n_train: scenarios per iteration.
      fresh: draw new training scenarios each iteration (else one fixed sample).
      seed: training seed; validation_seed: the held-out scenarios' seed (must differ).
      n_validation: held-out scenarios; validate_every: iterations between validations.
    """

    sim: SimConfig = SimConfig(t_final=20.0, dt=1e-3, controller="proposed", u_max=24.0)
    uncertainty: Uncertainty = Uncertainty()
    initial: object = None
    parametrisation: Parametrisation | None = None
    weights: CostWeights = CostWeights()
    steps: int = 60
    optimiser: str = "adam"
    learning_rate: float = 0.05
    schedule: str = "constant"
    clip_norm: float | None = None
    grad_mode: str = "smoothing"
    checkpoint_every: int | None = None
    truncate: float | None = None
    per_run_clip: float | None = 10.0
    smoothing_sigma: float = 0.1
    grad_group: int = 16
    n_train: int = 64
    fresh: bool = True
    seed: int = 0
    n_validation: int = 256
    validation_seed: int = 1
    validate_every: int = 10

    def __post_init__(self):
        if not isinstance(self.sim, SimConfig):
            raise ValueError("sim must be a SimConfig")
        controller = self.sim.controller
        if self.initial is None:
            object.__setattr__(self, "initial", controller.default_gains())
        if self.parametrisation is None:
            object.__setattr__(self, "parametrisation", Parametrisation(controller=controller))
        for name, kind in (
            ("uncertainty", Uncertainty),
            ("initial", controller.gains_type),
            ("parametrisation", Parametrisation),
            ("weights", CostWeights),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(
                    f"{name} must be a {kind.__name__}"
                    + (f" (controller {controller.name!r})" if name == "initial" else "")
                )
        if self.parametrisation.controller is not controller:
            raise ValueError(
                f"parametrisation is for controller {self.parametrisation.controller.name!r}, "
                f"the simulation runs {controller.name!r}"
            )
        for name in ("steps", "n_train", "n_validation", "validate_every", "grad_group"):
            _positive_int(name, getattr(self, name))
        for name in ("n_train", "n_validation"):  # scenario indices are uint32
            value = getattr(self, name)
            check_int(name, value, f"must be at most {_MAX_SCENARIOS}", 1, _MAX_SCENARIOS)
        check_bool("fresh", self.fresh)
        if self.fresh and self.steps * self.n_train > _MAX_SCENARIOS:
            raise ValueError(
                f"steps={self.steps} x n_train={self.n_train} fresh scenarios exceed "
                f"{_MAX_SCENARIOS} (scenario indices are uint32); use fewer or fresh=false"
            )
        for name in ("seed", "validation_seed"):
            check_int(name, getattr(self, name), _SEED_RULE, 0, _MAX_SEED)
        if self.seed == self.validation_seed:
            raise ValueError(
                f"validation_seed={self.validation_seed} equals seed: validation scenarios "
                "must be held out"
            )
        _choice("optimiser", self.optimiser, _OPTIMISERS)
        _choice("schedule", self.schedule, _SCHEDULES)
        _choice("grad_mode", self.grad_mode, _MODES)
        _positive_float("learning_rate", self.learning_rate)
        _positive_float("smoothing_sigma", self.smoothing_sigma)
        for name in ("clip_norm", "per_run_clip", "truncate"):
            if getattr(self, name) is not None:
                _positive_float(name, getattr(self, name))
        if self.checkpoint_every is not None:
            rule = "must be None or an integer >= 0"
            check_int("checkpoint_every", self.checkpoint_every, rule, 0)
        if self.truncate is not None:
            ratio = self.truncate / self.sim.dt
            if (
                not ratio <= MAX_STEPS
                or round(ratio) < 1
                or abs(ratio - round(ratio)) > 1e-9 * ratio
            ):
                raise ValueError(
                    f"truncate={self.truncate!r} must be a positive multiple of dt={self.sim.dt}"
                )
        if self.grad_mode != "reverse" and self.truncate is not None:
            raise ValueError(
                f"truncate applies to grad_mode='reverse' only, not {self.grad_mode!r}"
            )
        prepare_inputs(self.initial, self.sim, None, None, None, None, None, record=False)
        self.parametrisation.init(self.initial)  # initial gains inside the constraints

    def blocks(self) -> tuple[int | None, int | None]:
        """``(checkpoint_every, truncate_every)`` in periods for ``summary_rollout``; the
        automatic block is ~sqrt(n_steps) periods."""
        truncate = None if self.truncate is None else round(self.truncate / self.sim.dt)
        if self.grad_mode != "reverse" or self.checkpoint_every == 0:
            return None, truncate
        return self.checkpoint_every or math.isqrt(self.sim.n_steps) + 1, truncate


_MAX_SCENARIOS = 2**32
"""Scenario indices are uint32 (``uncertainty.sample_scenarios``)."""
_MAX_SEED = 2**63 - 1
_SEED_RULE = "must be an integer in [0, 2**63) (a jax.random.key seed)"


def _positive_int(name, value):
    check_int(name, value, "must be a positive integer", 1)


def _positive_float(name, value):
    check_real(name, value, "must be a positive number", lambda v: v > 0)


def _choice(name, value, options):
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name}={show_value(value)} is unknown; choose one of {list(options)}")


_SECTIONS = {
    "simulation": {f.name for f in dataclasses.fields(SimConfig)} - {"hardware"} | {"preset"},
    "hardware": {f.name for f in dataclasses.fields(Hardware)},
    "uncertainty": {f.name for f in dataclasses.fields(Uncertainty)},
    "initial": None,  # the fields of the controller's gains
    "tunable": {"names", "positivity"},
    "cost": {f.name for f in dataclasses.fields(CostWeights)},
    "optimiser": {"steps", "name", "learning_rate", "schedule", "clip_norm"},
    "gradient": {
        "mode",
        "checkpoint_every",
        "truncate",
        "per_run_clip",
        "smoothing_sigma",
        "grad_group",
    },
    "scenarios": {"n_train", "fresh", "seed", "n_validation", "validation_seed", "validate_every"},
}


def load_tune_config(path: str | os.PathLike) -> TuneConfig:
    """Read a ``TuneConfig`` from TOML (see ``tuning/configs/robust.toml``).

    Sections ``[simulation]`` (``SimConfig`` fields but ``hardware``; ``controller`` a
    built-in name or ``"package.module:attribute"``; ``preset = "ideal"`` or
    ``"hardware"`` starts from that preset, ``config.PRESETS``, instead of ``TuneConfig``'s
    default ``sim``, and the other keys override its values; ``n_substeps`` without
    ``plant_dt`` replaces the preset's plant step, as on the command line), ``[hardware]``
    (``heli_jax.hardware.Hardware`` fields, overriding those of the preset or of the
    default loop; a (pitch, yaw) pair as a list), ``[uncertainty]`` (``Uncertainty``
    fields, float levels), ``[initial]`` (overrides of the controller's default gains),
    ``[tunable]`` (``names``, ``positivity``), ``[cost]`` (``CostWeights``),
    ``[optimiser]`` (``steps``, ``name``, ``learning_rate``, ``schedule``, ``clip_norm``),
    ``[gradient]`` (``mode``, ``checkpoint_every``, ``truncate``, ``per_run_clip``,
    ``smoothing_sigma``, ``grad_group``),
    ``[scenarios]`` (``n_train``, ``fresh``, ``seed``, ``n_validation``,
    ``validation_seed``, ``validate_every``). Omitted keys take ``TuneConfig``'s
    defaults; ``"none"`` stands for None. Every value is type-checked (a number where a
    number is expected, true/false for ``fresh`` and ``delay``, ...) before use.

    Raises:
      ValueError: a missing or malformed file, an unknown section or key (named), or
        a value ``TuneConfig`` refuses (naming the file and the field).
    """
    path = Path(path)
    where = f"config file {str(path)!r}"
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{where} is not valid TOML: {err}") from None
    for section, table in doc.items():
        if section not in _SECTIONS or not isinstance(table, dict):
            raise ValueError(f"{where}: unknown section [{section}]")
        for key in table:
            if _SECTIONS[section] is not None and key not in _SECTIONS[section]:
                hint = (
                    " (a [hardware] table)" if (section, key) == ("simulation", "hardware") else ""
                )
                raise ValueError(f"{where}: unknown key [{section}].{key}{hint}")
    doc = {s: {k: (None if v == "none" else v) for k, v in t.items()} for s, t in doc.items()}
    try:
        return _tune_config_from(doc, where)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def _tune_config_from(doc: dict, where: str) -> TuneConfig:
    """``load_tune_config``'s ``TuneConfig`` from the parsed, checked sections."""
    base = TuneConfig()
    sim = _sim_from(doc.get("simulation", {}), doc.get("hardware"), base.sim)
    controller = sim.controller
    opt = doc.get("optimiser", {})
    grad = doc.get("gradient", {})
    scen = doc.get("scenarios", {})
    tunable = doc.get("tunable", {})
    names = tunable.get("names")
    if names is not None and not (
        isinstance(names, list) and all(isinstance(n, str) for n in names)
    ):
        raise ValueError(f"tunable.names={show_value(names)} must be a list of gain names")
    cost = doc.get("cost", {})
    for key, value in cost.items():  # CostWeights' numbers: not a bool, not a string
        if key != "aggregate":
            check_real(f"weights.{key}", value, "must be a number")
    return TuneConfig(
        sim=sim,
        uncertainty=Uncertainty(**doc.get("uncertainty", {})),
        initial=gains_from_dict(doc.get("initial", {}), source="[initial]", controller=controller),
        parametrisation=Parametrisation(
            names=None if names is None else tuple(names),
            positivity=tunable.get("positivity", "log"),
            controller=controller,
        ),
        weights=CostWeights(**cost),
        steps=opt.get("steps", base.steps),
        optimiser=opt.get("name", base.optimiser),
        learning_rate=opt.get("learning_rate", base.learning_rate),
        schedule=opt.get("schedule", base.schedule),
        clip_norm=opt.get("clip_norm", base.clip_norm),
        grad_mode=grad.get("mode", base.grad_mode),
        checkpoint_every=grad.get("checkpoint_every", base.checkpoint_every),
        truncate=grad.get("truncate", base.truncate),
        per_run_clip=grad.get("per_run_clip", base.per_run_clip),
        smoothing_sigma=grad.get("smoothing_sigma", base.smoothing_sigma),
        grad_group=grad.get("grad_group", base.grad_group),
        **{k: scen.get(k, getattr(base, k)) for k in _SECTIONS["scenarios"]},
    )


def _sim_from(keys: dict, hardware: dict | None, default: SimConfig) -> SimConfig:
    """The ``SimConfig`` of ``[simulation]`` (with its ``preset``) and ``[hardware]``."""
    keys = dict(keys)
    name = keys.pop("preset", None)
    if name is not None and (not isinstance(name, str) or name not in PRESETS):
        raise ValueError(
            f"simulation.preset={show_value(name)} is unknown; choose one of {list(PRESETS)}"
        )
    start = default.hardware if name is None else PRESETS[name].get("hardware", Hardware())
    if hardware is not None:
        keys["hardware"] = dataclasses.replace(start, **_hardware_fields(hardware))
    if name is None:
        return dataclasses.replace(default, **keys)
    if "n_substeps" in keys and "plant_dt" not in keys:  # the plant step is then dt / n_substeps
        keys["plant_dt"] = None
    return preset(name, **keys)


def _hardware_fields(table: dict) -> dict:
    """``[hardware]`` values, type-checked (``Hardware`` checks their ranges); lists of a
    (pitch, yaw) pair as tuples."""
    out = {}
    for key, value in table.items():
        field = f"hardware.{key}"
        if key == "delay":
            value = check_bool(field, value)
        elif key == "encoder_counts":
            if value is not None:
                value = check_int(field, value, "must be None or a positive integer", 1)
        elif key in ("disturbance", "disturbance_amplitude"):
            pair = "must be a number or a [pitch, yaw] pair of numbers (N m)"
            if isinstance(value, list):
                if len(value) != 2:
                    raise ValueError(f"{field}={show_value(value)} {pair}")
                value = tuple(check_real(field, v, pair) for v in value)
            else:
                value = check_real(field, value, pair)
        elif value is not None or key != "velocity_cutoff":
            value = check_real(field, value, "must be a number")
        out[key] = value
    return out


def combine_run_gradients(costs, grads: dict, weights: CostWeights, per_run_clip):
    """The aggregate's gradient from per-run costs (n,) and gradients (leaves (n, ...)).

    ``sum_i w_i c_i g_i`` with ``w = d aggregate / d costs`` and ``c_i`` = 0 for a
    non-finite g_i, ``min(1, L / |g_i|)`` with ``L = per_run_clip * median_j |g_j|``
    (median over the finite ones), 1 without clipping.

    Returns:
      ``(gradient, info)``; ``info`` holds ``costs``, ``grad_norms`` (n,) before
      clipping, ``n_clipped`` and ``n_dropped``.
    """
    w = jax.grad(aggregate)(costs, weights)
    norms = jnp.sqrt(sum(jnp.sum(g.reshape(g.shape[0], -1) ** 2, axis=1) for g in grads.values()))
    finite = jnp.isfinite(norms)
    limit = jnp.inf
    if per_run_clip is not None:
        limit = per_run_clip * jnp.nanmedian(jnp.where(finite, norms, jnp.nan))
    clipped = finite & (norms > limit)
    scale = jnp.where(clipped, limit / jnp.where(clipped, norms, 1.0), jnp.where(finite, 1.0, 0.0))
    coef = w * scale
    total = {
        name: jnp.tensordot(coef, jnp.where(_column(finite, g.ndim), g, 0.0), axes=1)
        for name, g in grads.items()
    }
    info = {
        "costs": costs,
        "grad_norms": norms,
        "n_clipped": jnp.sum(clipped),
        "n_dropped": jnp.sum(~finite),
    }
    return total, info


def _column(mask, ndim: int):
    return mask.reshape((-1,) + (1,) * (ndim - 1))


def smoothing_directions(key, theta: dict, n: int) -> dict:
    """n standard normal directions in theta's space: leaves (n, ...) shaped as theta's."""
    names = sorted(theta)
    keys = jax.random.split(key, len(names))
    return {
        name: jax.random.normal(k, (n,) + jnp.shape(theta[name]), jnp.result_type(theta[name]))
        for name, k in zip(names, keys, strict=True)
    }


def smoothed_run_gradients(costs_plus, costs_minus, directions: dict, sigma: float):
    """Per-scenario gradient estimates of the Gaussian-smoothed cost, from antithetic pairs.

    For scenario j with direction ``eps_j ~ N(0, I)``, ``J_j^+- = J_j(theta +- sigma eps_j)``
    give ``g_j = (J_j^+ - J_j^-) / (2 sigma) eps_j``, an unbiased estimate of the gradient of
    the smoothed cost ``E_eps J_j(theta + sigma eps)`` (Nesterov & Spokoiny, 2017), which
    exists however rough J_j is; for a smooth J_j it is ``eps_j eps_j^T grad J_j + O(sigma^2)``.

    Args:
      costs_plus, costs_minus: (n,) costs at ``theta + sigma eps_j`` and ``theta - sigma eps_j``.
      directions: leaves (n, ...), the ``eps_j`` (``smoothing_directions``).
      sigma: perturbation size > 0 (theta units).

    Returns:
      ``(costs, grads)``: the pair means (n,), an O(sigma^2) estimate of the smoothed cost,
      and the estimates ``g_j`` (leaves shaped as ``directions``).
    """
    slope = (costs_plus - costs_minus) / (2.0 * sigma)
    grads = {name: _column(slope, e.ndim) * e for name, e in directions.items()}
    return (costs_plus + costs_minus) / 2.0, grads


class Objective:
    """The tuning objective on scenarios, as jitted functions of theta.

    ``value(theta, seed, indices)`` returns ``(aggregate, per-run costs, Summary)``;
    ``value_and_grad(theta, seed, indices, step)`` returns ``(aggregate, gradient, info)``
    with the estimator of the module docstring (``info``: per-run costs, per-run
    gradient norms before clipping, the number of dropped non-finite gradients); in
    ``"smoothing"`` mode the aggregate and costs are those of the antithetic pairs' means,
    and ``info["directions"]`` holds the directions, drawn from ``(seed, step)``.
    ``run_steps(n)`` counts the simulated run-steps of n runs (the compute unit of the
    tuner comparison);
    ``gradient_run_steps(n)`` those of one ``value_and_grad`` on n scenarios (2n runs
    in ``"smoothing"`` mode).
    """

    def __init__(self, config: TuneConfig, reference=None, model=None):
        self.config = config
        self.reference = SineReference() if reference is None else reference
        self.model = model
        cfg = config.sim
        self._x_d0 = np.asarray(self.reference(0.0)[0])
        base, _, model_p, _, _, ref_p = prepare_inputs(
            config.initial, cfg, None, model, None, None, self.reference, record=False
        )
        self._base, self._model, self._ref = base, model_p, ref_p
        self._q = output_bound(base)
        self._plant = model if cfg.plant_model is AERO else cfg.plant_model.params
        self._uncertainty = config.uncertainty.for_plant(cfg.plant_model)
        checkpoint_every, truncate_every = config.blocks()
        param, weights = config.parametrisation, config.weights

        def one_cost(theta, plant, hysteresis, x0, key, options):
            gains = param.gains(theta, self._base)
            gains = gains._replace(
                **{f: jnp.asarray(getattr(gains, f), cfg.dtype) for f in param.names}
            )
            summary = summary_rollout(
                cfg, gains, plant, self._model, hysteresis, x0, self._ref, key, **options
            )
            return run_cost(summary, self._q, cfg.u_max, cfg.t_final, weights), summary

        grad_options = {"checkpoint_every": checkpoint_every, "truncate_every": truncate_every}

        def value(theta, plant, hysteresis, x0, key):
            costs, summary = jax.vmap(one_cost, (None, 0, 0, 0, 0, None))(
                theta, plant, hysteresis, x0, key, {}
            )
            return aggregate(costs, weights), costs, summary

        def per_run(theta, plant, hysteresis, x0, key):
            def cost(th):
                return one_cost(th, plant, hysteresis, x0, key, grad_options)[0]

            if config.grad_mode == "reverse":
                return jax.value_and_grad(cost)(theta)
            jac, value = jax.jacfwd(lambda th: (cost(th),) * 2, has_aux=True)(theta)
            return value, jac

        def smoothed(theta, directions_key, plant, hysteresis, x0, key):
            n, sigma = x0.shape[0], config.smoothing_sigma
            eps = smoothing_directions(directions_key, theta, n)
            pairs = {
                k: jnp.concatenate([theta[k] + sigma * e, theta[k] - sigma * e])
                for k, e in eps.items()
            }
            twice = jax.tree.map(lambda a: jnp.concatenate([a, a]), (plant, hysteresis, x0, key))
            costs = jax.vmap(one_cost, (0, 0, 0, 0, 0, None))(pairs, *twice, {})[0]
            costs, grads = smoothed_run_gradients(costs[:n], costs[n:], eps, sigma)
            total, info = combine_run_gradients(costs, grads, weights, config.per_run_clip)
            return aggregate(costs, weights), total, info | {"directions": eps}

        def value_and_grad(theta, plant, hysteresis, x0, key):
            costs, grads = jax.lax.map(
                lambda run: per_run(theta, *run),
                (plant, hysteresis, x0, key),
                batch_size=min(config.grad_group, len(x0)),
            )
            total, info = combine_run_gradients(costs, grads, weights, config.per_run_clip)
            return aggregate(costs, weights), total, info

        self._value = jax.jit(value)
        self._value_and_grad = jax.jit(value_and_grad)
        self._smoothed = jax.jit(smoothed)

    def scenarios(self, seed: int, indices):
        """Prepared ``(plant, hysteresis, x0, noise keys)`` of scenarios ``indices`` of ``seed``
        (the keys are None without sensor noise); as ``monte_carlo`` draws them."""
        cfg = self.config
        scen = sample_scenarios(
            seed,
            indices,
            self._uncertainty,
            plant=self._plant,
            q=np.asarray(self._q),
            x_d0=self._x_d0,
            plant_model=cfg.sim.plant_model,
        )
        n = len(indices)
        _, plant, _, hyst, x0, _ = prepare_inputs(
            cfg.initial,
            cfg.sim,
            scen.plant,
            self.model,
            scen.hysteresis,
            scen.x0,
            self.reference,
            batch_shape=(n,),
        )
        keys = scenario_noise_keys(seed, indices) if cfg.sim.hardware.noisy else None
        return plant, hyst, x0, keys

    def value(self, theta, seed: int, indices):
        return self._value(theta, *self.scenarios(seed, indices))

    def value_and_grad(self, theta, seed: int, indices, step: int = 0):
        scenarios = self.scenarios(seed, indices)
        if self.config.grad_mode == "smoothing":
            key = jax.random.fold_in(jax.random.split(jax.random.key(seed))[1], step)
            return self._smoothed(theta, key, *scenarios)
        return self._value_and_grad(theta, *scenarios)

    def run_steps(self, n_runs: int) -> int:
        return n_runs * (self.config.sim.n_steps + 1)

    def gradient_run_steps(self, n_scenarios: int) -> int:
        pairs = 2 if self.config.grad_mode == "smoothing" else 1
        return self.run_steps(pairs * n_scenarios)


class TuneResult(NamedTuple):
    """What ``tune`` returns."""

    gains: object
    """The best gains by validation objective (the initial gains included)."""
    final_gains: object
    """The gains of the last iterate."""
    history: list
    """One dict per iteration (the rows of ``history.csv``)."""
    out_dir: Path | None


_HISTORY_FIELDS = (
    "step",
    "objective",
    "validation",
    "grad_norm",
    "n_clipped",
    "n_dropped",
    "run_steps",
    "wall_s",
)


def _optimiser(config: TuneConfig):
    lr = config.learning_rate
    if config.schedule == "cosine":
        lr = optax.cosine_decay_schedule(lr, config.steps, alpha=0.1)
    opt = optax.adam(lr) if config.optimiser == "adam" else optax.sgd(lr, momentum=0.9)
    if config.clip_norm is not None:
        opt = optax.chain(optax.clip_by_global_norm(config.clip_norm), opt)
    return opt


def tune(
    config: TuneConfig,
    out_dir: str | os.PathLike | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
    reference=None,
) -> TuneResult:
    """Tune the gains of ``config.sim``'s controller; see the module docstring.

    With ``out_dir``: writes ``tune.json`` (the configuration), ``history.csv`` (one row
    per iteration: objective (in ``"smoothing"`` mode, of the antithetic pairs' means),
    validation objective, gradient norm, clipped / dropped runs, cumulative simulated
    run-steps and wall time of the training iterations (validation excluded), gains),
    ``state.npz`` (theta, optimiser state, best-so-far: what ``resume`` continues from,
    with an integrity record, ``heli_jax.integrity``) after every iteration, the previous
    verified one kept as ``state.prev.npz`` (``resume`` falls back to it, naming the bad
    file), and at the end ``gains.json`` (best by validation, loadable with
    ``hj.load_gains``), ``final_gains.json`` and ``metadata.json``.

    Raises:
      ValueError: a bad configuration, or an ``out_dir`` holding another tuning run.
    """
    if not isinstance(config, TuneConfig):
        raise ValueError(f"config must be a TuneConfig, got {type(config).__name__}")
    out = None if out_dir is None else Path(out_dir)
    spec = to_jsonable(config)
    if out is not None:
        claim_folder(out, "tune.json", spec, resume, (out / "state.npz").exists(), "tuning run")
    objective = Objective(config, reference=reference)
    param = config.parametrisation
    opt = _optimiser(config)
    theta = param.init(config.initial)
    opt_state = opt.init(theta)
    best = {"validation": math.inf, "theta": theta, "step": -1}
    history: list[dict] = []
    start = 0
    state_file = None if out is None else out / "state.npz"
    if state_file is not None and resume and _has_state(state_file):
        theta, opt_state, best, history, start = _load_state(state_file, opt_state, param, spec)
    run_steps = history[-1]["run_steps"] if history else 0
    wall0 = history[-1]["wall_s"] if history else 0.0
    val_indices = np.arange(config.n_validation)
    clock = time.perf_counter() - wall0
    for step in range(start, config.steps + 1):
        row = {"step": step}
        if step % config.validate_every == 0 or step == config.steps:
            started = time.perf_counter()
            row["validation"] = float(
                objective.value(theta, config.validation_seed, val_indices)[0]
            )
            clock += time.perf_counter() - started  # wall_s counts training only
            if row["validation"] < best["validation"]:
                best = {"validation": row["validation"], "theta": theta, "step": step}
        if step < config.steps:
            first = step * config.n_train if config.fresh else 0
            value, grad, info = objective.value_and_grad(
                theta, config.seed, first + np.arange(config.n_train), step
            )
            run_steps += objective.gradient_run_steps(config.n_train)
            row |= {
                "objective": float(value),
                "grad_norm": float(np.linalg.norm(param.flatten(grad))),
                "n_clipped": int(info["n_clipped"]),
                "n_dropped": int(info["n_dropped"]),
            }
        # a row's gains are those its objective and validation were evaluated at
        row |= {"run_steps": run_steps, "wall_s": time.perf_counter() - clock}
        row |= dict(zip(param.labels(), _natural(theta, param, config.initial), strict=True))
        history.append(row)
        if step < config.steps:
            updates, opt_state = opt.update(grad, opt_state, theta)
            theta = optax.apply_updates(theta, updates)
        if out is not None:
            _save_state(state_file, theta, opt_state, best, history, step + 1, param, spec)
            _write_history(out / "history.csv", history, param)
        if progress:
            _print_progress(row, config.steps, start, history)
    best_gains = _as_numpy(param.gains(best["theta"], config.initial))
    final_gains = _as_numpy(param.gains(theta, config.initial))
    if out is not None:
        info = {"validation_objective": best["validation"], "step": best["step"], "tune": spec}
        controller = config.sim.controller
        save_gains(out / "gains.json", best_gains, info, controller=controller)
        save_gains(
            out / "final_gains.json",
            final_gains,
            {"step": config.steps, "tune": spec},
            controller=controller,
        )
        write_metadata(
            out, spec, seed=config.seed, extra={"validation_seed": config.validation_seed}
        )
    return TuneResult(best_gains, final_gains, history, out)


def _natural(theta: dict, param: Parametrisation, base) -> np.ndarray:
    """The tuned gains' values at theta, flat (one entry per label)."""
    gains = param.gains(theta, base)
    return np.concatenate([np.ravel(np.asarray(getattr(gains, n), float)) for n in param.names])


def _as_numpy(gains):
    return type(gains)(*(np.asarray(v, float) for v in gains))


def _save_state(
    path: Path, theta, opt_state, best, history, next_step: int, param, spec: dict
) -> None:
    """``state.npz`` of the tuning run ``spec`` before step ``next_step``, a checked file
    (``heli_jax.integrity``, index ``next_step``). The state it replaces, if it verifies,
    is first copied to ``state.prev.npz``: after a crash at any point both files are
    whole, and one of them is good."""
    from heli_jax.integrity import copy_checked, save_checked, study_id

    study = study_id(spec)
    copy_checked(path, path.with_name("state.prev.npz"), study=study, kind="tuning state")
    leaves = jax.tree.leaves(opt_state)
    arrays = {
        "theta": param.flatten(theta),
        "best_theta": param.flatten(best["theta"]),
        "best_validation": best["validation"],
        "best_step": best["step"],
        "next_step": next_step,
        "history": json.dumps(history),
        **{f"opt_{i}": leaf for i, leaf in enumerate(leaves)},
    }
    save_checked(path, arrays, study=study, index=next_step, kind="tuning state")


def _has_state(path: Path) -> bool:
    return path.exists() or path.with_name("state.prev.npz").exists()


def _read_state(path: Path, study: str, n_leaves: int):
    """The verified arrays of a state file, and its history (``IntegrityError`` if bad)."""
    from heli_jax.integrity import IntegrityError, read_checked

    checked = read_checked(path, study=study, kind="tuning state", owner="tuning run")
    data = checked.arrays
    try:
        history = json.loads(str(data["history"]))
        consistent = (
            int(data["next_step"]) == checked.index == len(history)
            and [row["step"] for row in history] == list(range(len(history)))
            and all(f"opt_{i}" in data for i in range(n_leaves))
        )
    except (KeyError, TypeError, ValueError):
        consistent = False
    if not consistent:
        raise IntegrityError(path, f"inconsistent contents (step {checked.index})")
    return data, history


def _load_state(path: Path, opt_state_template, param: Parametrisation, spec: dict):
    """The state to resume the tuning run ``spec`` from: ``path`` (``state.npz``) if it
    verifies, else ``state.prev.npz`` (one step older) if that does, naming on stderr
    what happened.

    Raises:
      ValueError: neither verifies (named, with the reasons).
    """
    from heli_jax.integrity import IntegrityError, study_id
    from heli_jax.progress import note

    study = study_id(spec)
    treedef = jax.tree.structure(opt_state_template)
    prev = path.with_name("state.prev.npz")
    try:
        data, history = _read_state(path, study, treedef.num_leaves)
    except IntegrityError as err:
        try:
            data, history = _read_state(prev, study, treedef.num_leaves)
        except IntegrityError as err_prev:
            raise ValueError(
                f"cannot resume from {str(path.parent)!r}: {err} and {err_prev}; delete "
                f"{path.name} and {prev.name} and start again without --resume "
                "(resume=False), or use a new folder"
            ) from None
        note(f"[tune] {path}: {err.reason}; resuming from {prev.name} (before step {len(history)})")
    leaves = [jnp.asarray(data[f"opt_{i}"]) for i in range(treedef.num_leaves)]
    best = {
        "validation": float(data["best_validation"]),
        "theta": param.unflatten(data["best_theta"]),
        "step": int(data["best_step"]),
    }
    theta = param.unflatten(data["theta"])
    next_step = int(data["next_step"])
    return theta, jax.tree.unflatten(treedef, leaves), best, history, next_step


def _write_history(path: Path, history: list[dict], param: Parametrisation) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=[*_HISTORY_FIELDS, *param.labels()], restval="")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(path, buffer.getvalue())


def _print_progress(row: dict, steps: int, start: int, history: list[dict]) -> None:
    """One progress update per iteration on stderr (``heli_jax.progress``): the objective,
    validation and clipped / dropped runs of ``row``; the first iteration of this call
    (``start``, which compiles) is left out of the rate."""
    from heli_jax.progress import shared

    # this call's first iteration ran before its bar is made: its training wall time
    first_s = row["wall_s"] - (history[start - 1]["wall_s"] if start else 0.0)
    new = row["step"] == start
    bar = shared(
        "[tune]", steps, "steps", new=new, initial=start, elapsed=first_s, stream=sys.stderr
    )
    parts = []
    if "objective" in row:
        parts.append(f"objective {row['objective']:.4g}")
    if "validation" in row:
        parts.append(f"validation {row['validation']:.4g}")
    if row.get("n_clipped"):
        parts.append(f"{row['n_clipped']} runs clipped")
    if row.get("n_dropped"):
        parts.append(f"{row['n_dropped']} non-finite dropped")
    final = row["step"] >= steps  # the last row: the final validation, no iteration
    bar.update(0 if final else 1, not final, ", ".join(parts))
    if final:
        bar.close()


def tuning_report(result: TuneResult, config: TuneConfig, out_dir, reference=None) -> dict:
    """Figures and ``tuning.md`` for a finished tuning run in ``out_dir``.

    ``history.png`` (objective against iteration and compute), ``gains.png`` (per-gain
    trajectories), ``bands_initial.png`` / ``bands_tuned.png`` (5/50/95% bands of z1 on the
    validation scenarios with the initial and the tuned gains).

    Returns:
      ``{"initial": validation objective at step 0, "best": ..., "best_step": ...}``.
    """
    from heli_jax.batch import simulate_batch
    from heli_jax.plotting import (
        plot_gain_trajectories,
        plot_quantile_bands,
        plot_tuning_history,
        save_figure,
    )

    out = Path(out_dir)
    param = config.parametrisation
    rows = [r for r in result.history if r.get("validation") not in (None, "")]
    best = min(rows, key=lambda r: r["validation"])
    save_figure(plot_tuning_history(result.history, "Tuning objective"), out / "history.png")
    save_figure(
        plot_gain_trajectories(result.history, param.labels(), "Tuned gains"), out / "gains.png"
    )
    objective = Objective(config, reference=reference)
    plant, hyst, x0, keys = objective.scenarios(
        config.validation_seed, np.arange(config.n_validation)
    )
    for name, gains in (("initial", config.initial), ("tuned", result.gains)):
        _, (t, z1, _) = simulate_batch(
            gains,
            config.sim,
            plant=plant,
            hysteresis=hyst,
            x0=x0,
            reference=reference,
            record_every=20,
            noise_key=keys,
        )
        save_figure(
            plot_quantile_bands(
                t,
                z1,
                np.asarray(output_bound(config.initial)),
                f"{name} gains, {config.n_validation} validation scenarios",
            ),
            out / f"bands_{name}.png",
        )
    lines = [
        "# Tuning run",
        "",
        f"Validation objective ({describe(config.weights)}, {config.n_validation} held-out "
        f"scenarios, seed {config.validation_seed}): {rows[0]['validation']:.4g} at step 0, "
        f"best {best['validation']:.4g} at step {best['step']}.",
        "",
        "| gain | initial | tuned |",
        "|---|---|---|",
    ]
    lines += [
        f"| {label} | {float(result.history[0][label]):.4g} | {float(best[label]):.4g} |"
        for label in param.labels()
    ]
    atomic_write_text(out / "tuning.md", "\n".join(lines) + "\n")
    return {"initial": rows[0]["validation"], "best": best["validation"], "best_step": best["step"]}
