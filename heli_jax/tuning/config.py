"""The tuning run's configuration: ``TuneConfig`` (every setting of a run, checked on
construction) with its validation helpers, and ``load_tune_config``, which reads one
from a ``tune`` TOML file (its sections, ``[simulation]`` with a preset and
``[hardware]``, every value type-checked before use).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path

import numpy as np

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
from heli_jax.gains_io import gains_from_dict
from heli_jax.hardware import Hardware
from heli_jax.objective import CostWeights
from heli_jax.rollout import prepare_inputs
from heli_jax.tuning.parametrisation import Parametrisation
from heli_jax.uncertainty import Uncertainty

_SCHEDULES = ("constant", "cosine")
_MODES = ("reverse", "forward", "smoothing", "blend")
_PATHWISE = ("reverse", "blend")  # modes that run reverse mode (checkpointed, truncatable)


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
      steps: strategy steps (iterations or generations).
      optimiser: the tuning strategy: a name in ``heli_jax.STRATEGIES`` (``"adam"``,
        ``"sgd"``, ``"lbfgs"``, ``"switch"``, ``"cmaes"``, ...), ``"package.module:attribute"``
        (a user's ``Strategy`` or a function of options returning one), or a ``Strategy``.
      strategy_options: the strategy's options (keyword arguments of its ``STRATEGIES``
        function, e.g. ``{"sigma": 0.3}`` for ``"cmaes"``), a dict or ``(name, value)`` pairs.
      budget_run_steps: stop once the simulated run-steps would pass this (None: no limit;
        ``heli_jax.tuning.Budget``).
      budget_wall_s: stop once the strategy's steps have taken this many seconds (None: no
        limit; validation excluded).
      learning_rate: peak step size in theta of ``"adam"`` and ``"sgd"`` (and Guided ES's
        mean) (for ``"log"``, 0.05 ~ 5% per step).
      schedule: ``"constant"`` or ``"cosine"`` (decay to 10% over ``steps``).
      clip_norm: global-norm clip of the aggregated gradient (None: none).
      grad_mode: ``"smoothing"`` (default: the gradient of the Gaussian-smoothed objective
        from antithetic pairs of forward runs, no derivative of the loop; see
        ``smoothing_sigma``), ``"reverse"`` (checkpointed scan) or ``"forward"`` (one JVP
        per parameter). Smoothing is the default because the default ``sim`` has the 24 V
        limit, where the paper's loop can fall into a period-2 oscillation between the
        limits and the exact gradient of a 20 s cost reaches 1e19 to 1e145 or inf
        (docs/tuning.md); ``"reverse"`` is the better estimator in the smooth loop without
        a voltage limit (``u_max=None``, ``tuning/configs/ideal.toml``). ``"blend"``: per
        scenario, the reverse-mode gradient at ``theta + sigma eps_j`` and the antithetic
        estimate of the same pair, mixed by their empirical variances (``blend_confidence``;
        ``estimators.blend_run_gradients``): the exact gradient where it is informative,
        the smoothing estimate where it is not.
      checkpoint_every: periods per checkpointed block in reverse (and blend) mode; None picks
        ~sqrt(n_steps); 0 disables checkpointing.
      truncate: truncated-backpropagation window (s), None for the full horizon (reverse
        and blend modes).
      per_run_clip: largest norm of one run's gradient, as a multiple of the median over
        the batch (scale-free; None: no clipping); with ``"smoothing"``, of one
        scenario's estimate.
      smoothing_sigma: standard deviation of the perturbation of theta in
        ``"smoothing"`` and ``"blend"`` modes (for ``"log"`` positivity, 0.1 ~ 10% per gain).
      blend_confidence: ``"blend"`` mode: the pathwise gradient's weight is shrunk when the
        two estimates' means differ by more than this many standard errors (a sign that
        the pathwise one is biased: Suh et al. 2022's robustness check), > 0.
      grad_group: runs differentiated together (vectorised); groups run one after the
        other, so the gradient's memory is that of ``grad_group`` runs whatever
        ``n_train``, and a small group keeps the backward pass in cache (measured:
        ``benchmarks/bench_gradient.py``).
      n_train: scenarios per iteration.
      fresh: draw new training scenarios each iteration (else one fixed sample).
      seed: training seed; validation_seed: the held-out scenarios' seed (must differ).
      direction_seed: seed of the tuner's own randomness, the perturbation directions of
        the ``"smoothing"`` and ``"blend"`` estimators and a strategy's samples (None:
        ``seed``), to repeat a run with other randomness on the same scenarios.
      n_validation: held-out scenarios; validate_every: iterations between validations.
    """

    sim: SimConfig = SimConfig(t_final=20.0, dt=1e-3, controller="proposed", u_max=24.0)
    uncertainty: Uncertainty = Uncertainty()
    initial: object = None
    parametrisation: Parametrisation | None = None
    weights: CostWeights = CostWeights()
    steps: int = 60
    optimiser: object = "adam"
    strategy_options: tuple = ()
    budget_run_steps: int | None = None
    budget_wall_s: float | None = None
    learning_rate: float = 0.05
    schedule: str = "constant"
    clip_norm: float | None = None
    grad_mode: str = "smoothing"
    checkpoint_every: int | None = None
    truncate: float | None = None
    per_run_clip: float | None = 10.0
    smoothing_sigma: float = 0.1
    blend_confidence: float = 2.0
    grad_group: int = 16
    n_train: int = 64
    fresh: bool = True
    seed: int = 0
    direction_seed: int | None = None
    n_validation: int = 256
    validation_seed: int = 1
    validate_every: int = 10

    def __post_init__(self):
        if not isinstance(self.sim, SimConfig):
            raise ValueError("sim must be a SimConfig")
        controller = self.sim.controller
        if self.initial is None:
            object.__setattr__(self, "initial", controller.defaults("a TuneConfig without initial"))
        if self.parametrisation is None:
            object.__setattr__(
                self,
                "parametrisation",
                Parametrisation(controller=controller, template=self.initial),
            )
        for name, kind in (
            ("uncertainty", Uncertainty),
            ("initial", controller.gains_type),
            ("parametrisation", Parametrisation),
            ("weights", CostWeights),
        ):
            if kind is not None and not isinstance(getattr(self, name), kind):
                raise ValueError(
                    f"{name} must be a {kind.__name__}"
                    + (f" (controller {controller.name!r})" if name == "initial" else "")
                )
        if self.parametrisation.controller is not controller:
            raise ValueError(
                f"parametrisation is for controller {self.parametrisation.controller.name!r}, "
                f"the simulation runs {controller.name!r}"
            )
        self._fill_rate_cutoff()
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
        if self.direction_seed is not None:
            check_int("direction_seed", self.direction_seed, _SEED_RULE, 0, _MAX_SEED)
        if self.seed == self.validation_seed:
            raise ValueError(
                f"validation_seed={self.validation_seed} equals seed: validation scenarios "
                "must be held out"
            )
        options = self.strategy_options
        if isinstance(options, dict):
            options = tuple(sorted(options.items()))
            object.__setattr__(self, "strategy_options", options)
        if not (
            isinstance(options, tuple)
            and all(isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in options)
        ):
            raise ValueError(
                f"strategy_options={show_value(options)} must be a dict of option values"
            )
        if self.budget_run_steps is not None:
            _positive_int("budget_run_steps", self.budget_run_steps)
        if self.budget_wall_s is not None:
            _positive_float("budget_wall_s", self.budget_wall_s)
        self.strategy()  # a known strategy with options it takes
        _choice("schedule", self.schedule, _SCHEDULES)
        _choice("grad_mode", self.grad_mode, _MODES)
        _positive_float("learning_rate", self.learning_rate)
        _positive_float("smoothing_sigma", self.smoothing_sigma)
        _positive_float("blend_confidence", self.blend_confidence)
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
        if self.grad_mode not in _PATHWISE and self.truncate is not None:
            raise ValueError(
                f"truncate applies to grad_mode 'reverse' and 'blend' only, not {self.grad_mode!r}"
            )
        prepare_inputs(self.initial, self.sim, None, None, None, None, None, record=False)
        self.parametrisation.init(self.initial)  # initial gains inside the constraints

    def _fill_rate_cutoff(self) -> None:
        """A tuned ``rate_cutoff`` of 0 ("the loop's") starts at the loop's cut-off."""
        if "rate_cutoff" not in getattr(self.parametrisation, "names", ()):
            return
        cutoff = self.sim.hardware.velocity_cutoff
        if cutoff is None:
            raise ValueError(
                "tunable gain 'rate_cutoff' has no effect: the loop measures its rates "
                "(hardware.velocity_cutoff is None); use the hardware preset or set it"
            )
        value = np.asarray(self.initial.rate_cutoff, float)  # a tuned field: it exists
        if np.any(value == 0):
            filled = np.where(value == 0, cutoff, value)
            object.__setattr__(self, "initial", self.initial._replace(rate_cutoff=filled))

    def strategy(self):
        """The ``Strategy`` of ``optimiser`` with ``strategy_options``
        (``strategies.make_strategy``).

        Raises:
          ValueError: an unknown strategy or option (named as the ``optimiser`` field).
        """
        from heli_jax.tuning.strategies import make_strategy

        try:
            return make_strategy(self.optimiser, dict(self.strategy_options))
        except ValueError as err:
            raise ValueError(f"optimiser: {err}") from None

    def budget(self):
        """The run's ``Budget``: ``steps``, ``budget_run_steps``, ``budget_wall_s``."""
        from heli_jax.tuning.budget import Budget

        return Budget(self.steps, self.budget_run_steps, self.budget_wall_s)

    def blocks(self) -> tuple[int | None, int | None]:
        """``(checkpoint_every, truncate_every)`` in periods for ``summary_rollout``; the
        automatic block is ~sqrt(n_steps) periods."""
        truncate = None if self.truncate is None else round(self.truncate / self.sim.dt)
        if self.grad_mode not in _PATHWISE or self.checkpoint_every == 0:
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
    "tunable": {"names", "positivity", "relative", "groups"},
    "cost": {f.name for f in dataclasses.fields(CostWeights)},
    "optimiser": None,  # steps, name, learning_rate, schedule, clip_norm, budgets, options
    "gradient": {
        "mode",
        "checkpoint_every",
        "truncate",
        "per_run_clip",
        "smoothing_sigma",
        "blend_confidence",
        "grad_group",
    },
    "scenarios": {
        "n_train",
        "fresh",
        "seed",
        "direction_seed",
        "n_validation",
        "validation_seed",
        "validate_every",
    },
}


_OPTIMISER_KEYS = (
    "steps",
    "name",
    "learning_rate",
    "schedule",
    "clip_norm",
    "budget_run_steps",
    "budget_wall_s",
)
"""``[optimiser]`` keys that are ``TuneConfig`` fields; the others are the strategy's
options."""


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
    ``[tunable]`` (``names``, ``positivity``, ``relative``, ``groups``), ``[cost]``
    (``CostWeights``),
    ``[optimiser]`` (``steps``, ``name`` (the strategy), ``learning_rate``, ``schedule``,
    ``clip_norm``, ``budget_run_steps``, ``budget_wall_s``, and any other key an option of
    the strategy, e.g. ``sigma`` of ``"cmaes"``),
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
    initial = gains_from_dict(doc.get("initial", {}), source="[initial]", controller=controller)
    return TuneConfig(
        sim=sim,
        uncertainty=Uncertainty(**doc.get("uncertainty", {})),
        initial=initial,
        parametrisation=Parametrisation(
            names=None if names is None else tuple(names),
            positivity=tunable.get("positivity", "log"),
            controller=controller,
            relative=tunable.get("relative", ()),
            groups=tunable.get("groups", ()),
            template=initial,
        ),
        weights=CostWeights(**cost),
        steps=opt.get("steps", base.steps),
        optimiser=opt.get("name", base.optimiser),
        strategy_options={k: v for k, v in opt.items() if k not in _OPTIMISER_KEYS},
        budget_run_steps=opt.get("budget_run_steps"),
        budget_wall_s=opt.get("budget_wall_s"),
        learning_rate=opt.get("learning_rate", base.learning_rate),
        schedule=opt.get("schedule", base.schedule),
        clip_norm=opt.get("clip_norm", base.clip_norm),
        grad_mode=grad.get("mode", base.grad_mode),
        checkpoint_every=grad.get("checkpoint_every", base.checkpoint_every),
        truncate=grad.get("truncate", base.truncate),
        per_run_clip=grad.get("per_run_clip", base.per_run_clip),
        smoothing_sigma=grad.get("smoothing_sigma", base.smoothing_sigma),
        blend_confidence=grad.get("blend_confidence", base.blend_confidence),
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
