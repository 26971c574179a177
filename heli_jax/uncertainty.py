"""Parametric uncertainty: distributions of the true plant, hysteresis and initial state.

Scenario ``i`` of seed ``s`` is drawn from ``jax.random.fold_in(jax.random.key(s), i)``
and, inside it, each parameter from its own key ``fold_in(key_i, crc32(name))``. A
scenario therefore depends only on ``(s, i)`` and on its own parameter's
distribution: never on chunk size, batch layout, device count, or on which other
parameters are uncertain.

A relative distribution multiplies the nominal value by ``1 + scale * xi`` with

* ``"uniform"``: ``xi ~ U(-1, 1)`` (so ``scale`` is the relative half-range),
* ``"normal"``: ``xi ~ N(0, 1)`` (``scale`` is the relative standard deviation),
* ``"truncnormal"``: ``xi ~ N(0, 1)`` truncated to ``[-bound, bound]``.

Draws are never resampled or clipped. A wide distribution can produce a scenario
outside the model's stated assumptions (``p_d <= k_v`` violates eq. (8)'s
condition; a normal draw can make an inertia or ``k_l`` non-positive): such a
scenario is simulated as drawn and marked ``in_assumptions = False``, and the
Monte Carlo report counts them.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp

from heli_jax.config import check_bool, check_real, show_value
from heli_jax.hysteresis import BACKLASH, HysteresisParams
from heli_jax.plant import AERO, UNCERTAIN_PLANT_FIELDS, PlantParams
from heli_jax.protocols import Actuator, Plant
from heli_jax.pytrees import map_named

__all__ = [
    "Dist",
    "Uncertainty",
    "UNCERTAIN_PLANT_FIELDS",
    "Scenarios",
    "in_assumptions",
    "sample_scenarios",
    "scenario_noise_keys",
]

KINDS = ("uniform", "normal", "truncnormal")

_HOW_TO_DECLARE = (
    " (a plant's uncertain parameters are its Plant(uncertain=...) leaf paths, e.g. "
    "'base.Jp'; Uncertainty(plant_fields=...) or Uncertainty.for_plant(plant) makes them "
    "known)"
)


class Dist(NamedTuple):
    """Relative distribution of one parameter around its nominal value."""

    scale: float = 0.2
    """Relative half-range (uniform) or relative standard deviation (normal kinds)."""
    kind: str = "uniform"
    """``"uniform"``, ``"normal"`` or ``"truncnormal"``."""
    bound: float = 2.0
    """Truncation of ``"truncnormal"`` in standard deviations."""


def _as_dists(name: str, spec, fields, kind: str) -> tuple[tuple[str, Dist], ...]:
    label = f"uncertainty.{name}"
    if isinstance(spec, Mapping):
        items = dict(spec)
    elif isinstance(spec, tuple):  # the normalised form Uncertainty stores: (field, Dist) pairs
        if not all(isinstance(pair, tuple) and len(pair) == 2 for pair in spec):
            raise ValueError(
                f"{label}={show_value(spec)} must be a level, a mapping or (field, Dist) pairs"
            )
        items = dict(spec)
    else:
        level = check_real(
            label,
            spec,
            "must be a non-negative relative level (a number) or a mapping field -> Dist | level",
            lambda v: v >= 0.0,
        )
        items = dict.fromkeys(fields, Dist(level, kind))
    for field in items:
        if not isinstance(field, str) or field not in fields:
            raise ValueError(
                f"{label}: unknown parameter {field!r}; choose from {list(fields)}"
                + (_HOW_TO_DECLARE if name == "plant" else "")
            )
    out = []
    for field, dist in sorted(items.items()):
        where = f"{label}.{field}"
        if not isinstance(dist, Dist):
            scale = check_real(where, dist, "must be a Dist or a non-negative scale (a number)")
            dist = Dist(scale, kind)
        check_real(f"{where}: scale", dist.scale, "must be a non-negative number", lambda v: v >= 0)
        if not isinstance(dist.kind, str) or dist.kind not in KINDS:
            raise ValueError(f"{where}: kind={show_value(dist.kind)} must be one of {KINDS}")
        check_real(f"{where}: bound", dist.bound, "must be a positive number", lambda v: v > 0)
        out.append((field, dist))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Specification of the scenario distribution (static, hashable).

    Attributes:
      plant: relative level applied to every field of ``UNCERTAIN_PLANT_FIELDS``
        with ``distribution``, or a mapping ``field -> Dist | scale``. Default +-20%.
        Stored normalised as a sorted tuple of ``(field, Dist)`` pairs, which is also
        accepted.
      hysteresis: the same for the actuator's parameters (the backlash's ``k_l``, ``p_d``,
        ``k_v``; a user actuator's ``Actuator.uncertain`` leaves). Default +-20%.
      hysteresis_per_channel: draw pitch and yaw actuators independently (default) or
        one set for both (the paper's Assumption 1).
      x0_fraction: initial angles uniform in ``x_d(0) +- x0_fraction * q`` (default
        half the bound); must be in [0, 1).
      x0_rate: initial rates uniform in ``+-x0_rate`` (rad/s), default 0.
      distribution: kind used for float levels.
      plant_fields: the plant parameters a float ``plant`` level applies to and a mapping
        may name; default ``None``: the AERO's ``UNCERTAIN_PLANT_FIELDS``. For a user
        plant, every sampler calls ``for_plant`` to spread a float level over that
        plant's ``Plant.uncertain`` leaves.
      hysteresis_fields: the same for the actuator: default ``None``, the backlash's
        ``k_l``, ``p_d``, ``k_v``.
    """

    plant: float | Mapping = 0.2
    hysteresis: float | Mapping = 0.2
    hysteresis_per_channel: bool = True
    x0_fraction: float = 0.5
    x0_rate: float = 0.0
    distribution: str = "uniform"
    plant_fields: tuple | None = None
    hysteresis_fields: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.distribution, str) or self.distribution not in KINDS:
            raise ValueError(
                f"uncertainty.distribution={show_value(self.distribution)} must be one of {KINDS}"
            )
        for name in ("plant", "hysteresis"):
            given = getattr(self, f"{name}_fields")
            if given is None:
                continue
            fields = given
            if isinstance(fields, str) or not isinstance(fields, tuple | list):
                fields = None
            if fields is None or not all(isinstance(f, str) for f in fields):
                raise ValueError(
                    f"uncertainty.{name}_fields={show_value(given)} must be None or a list of "
                    "parameter names (leaf paths)"
                )
            object.__setattr__(self, f"{name}_fields", tuple(fields))
        for name in ("plant", "hysteresis"):
            spec = getattr(self, name)
            fields = self._fields(name)
            object.__setattr__(self, name, _as_dists(name, spec, fields, self.distribution))
        per_channel = check_bool("uncertainty.hysteresis_per_channel", self.hysteresis_per_channel)
        object.__setattr__(self, "hysteresis_per_channel", per_channel)
        check_real(
            "uncertainty.x0_fraction",
            self.x0_fraction,
            "must be a number in [0, 1)",
            lambda v: 0.0 <= v < 1.0,
        )
        check_real(
            "uncertainty.x0_rate",
            self.x0_rate,
            "must be a non-negative number (rad/s)",
            lambda v: v >= 0.0,
        )

    def _fields(self, name: str) -> tuple[str, ...]:
        """The parameters the ``name`` part (``"plant"``, ``"hysteresis"``) is over."""
        given = getattr(self, f"{name}_fields")
        if given is not None:
            return given
        return UNCERTAIN_PLANT_FIELDS if name == "plant" else BACKLASH.uncertain

    def for_plant(self, plant_model: Plant, actuator: Actuator = BACKLASH) -> Uncertainty:
        """This specification for the parameters of ``plant_model`` and ``actuator``.

        Unchanged for the plant and actuator it was written for. A float level (one
        distribution over every parameter of ``plant_fields`` / ``hysteresis_fields``) is
        spread over ``plant_model.uncertain`` / ``actuator.uncertain``; a mapping must name
        uncertain leaves (paths) of their parameters. Every sampler (``sample_scenarios``,
        ``monte_carlo``, the worst-case box) calls it.

        Raises:
          ValueError: a mapping names a parameter that is not among the plant's (or the
            actuator's) ``uncertain`` leaves.
        """
        changes = {}
        for name, owner in (("plant", plant_model), ("hysteresis", actuator)):
            fields, target = self._fields(name), tuple(owner.uncertain)
            if fields == target:
                continue
            dists = dict(getattr(self, name))
            level = set(dists.values())
            if set(dists) == set(fields) and len(level) == 1:
                dists = dict.fromkeys(target, level.pop())
            for field in dists:
                if field not in target:
                    raise ValueError(
                        f"uncertainty.{name}: parameter {field!r} is not an uncertain "
                        f"parameter of {owner!r}; choose from {list(target)} (declare more in "
                        f"its {type(owner).__name__}(uncertain=...), by leaf path)"
                    )
            changes |= {name: dists, f"{name}_fields": target}
        return dataclasses.replace(self, **changes) if changes else self

    def scaled(self, factor: float) -> Uncertainty:
        """The same specification with every relative scale multiplied by ``factor``."""

        def scale(dists):
            return {f: d._replace(scale=d.scale * factor) for f, d in dists}

        return dataclasses.replace(self, plant=scale(self.plant), hysteresis=scale(self.hysteresis))

    def describe(self) -> dict:
        """Plain-JSON description (for ``metadata.json``)."""
        return {
            "plant": {f: d._asdict() for f, d in self.plant},
            "hysteresis": {f: d._asdict() for f, d in self.hysteresis},
            "hysteresis_per_channel": self.hysteresis_per_channel,
            "x0_fraction": self.x0_fraction,
            "x0_rate": self.x0_rate,
        }


class Scenarios(NamedTuple):
    """A batch of n scenarios: every leaf has a leading axis n."""

    index: jax.Array
    """(n,) scenario indices i (int)."""
    plant: PlantParams
    """True plant parameters (of the plant model's params pytree), each leaf (n,)."""
    hysteresis: HysteresisParams
    """True actuator parameters (the backlash's ``HysteresisParams``), each leaf (n, 2) (or
    (n,) without per-channel draws)."""
    x0: jax.Array
    """(n, 4) initial states."""
    in_assumptions: jax.Array
    """(n,) bool: the plant model's assumptions (the AERO's: positive inertias and mass),
    positive ``k_l``, and ``p_d > k_v`` on both channels."""


def in_assumptions(plant, hysteresis, plant_model: Plant = AERO, actuator: Actuator = BACKLASH):
    """Whether one scenario satisfies the model's stated assumptions (a scalar bool): the
    plant model's ``assumptions`` (the AERO's: positive inertias and mass) and the
    actuator's (the backlash's: ``k_l > 0``, ``p_d > 0`` and eq. (8)'s ``p_d > k_v`` on
    both channels)."""
    checks = [
        True if owner.assumptions is None else owner.assumptions(params)
        for owner, params in ((plant_model, plant), (actuator, hysteresis))
    ]
    return jnp.all(jnp.stack([jnp.all(c) for c in checks]))


def _draw(key, dist: Dist, shape, dtype):
    if dist.kind == "uniform":
        xi = jax.random.uniform(key, shape, dtype, -1.0, 1.0)
    elif dist.kind == "normal":
        xi = jax.random.normal(key, shape, dtype)
    else:
        xi = jax.random.truncated_normal(key, -dist.bound, dist.bound, shape, dtype)
    return 1.0 + dist.scale * xi


def _field_key(key, name: str):
    return jax.random.fold_in(key, zlib.crc32(name.encode()) & 0x7FFFFFFF)


def sample_scenario(
    key,
    uncertainty: Uncertainty,
    plant: PlantParams,
    hysteresis: HysteresisParams,
    q,
    x_d0,
    dtype=jnp.float64,
):
    """Draw one scenario (unbatched) from ``key``: ``(plant, hysteresis, x0)``."""
    plant_dists = dict(uncertainty.plant)
    plant_out = map_named(
        lambda f, value: (
            jnp.asarray(value, dtype)
            * _draw(_field_key(key, f"plant.{f}"), plant_dists[f], (), dtype)
            if f in plant_dists
            else jnp.asarray(value, dtype)
        ),
        plant,
    )
    shape = (2,) if uncertainty.hysteresis_per_channel else ()
    hyst_dists = dict(uncertainty.hysteresis)
    hyst_out = map_named(
        lambda f, value: (
            jnp.broadcast_to(jnp.asarray(value, dtype), shape)
            * (
                _draw(_field_key(key, f"hysteresis.{f}"), hyst_dists[f], shape, dtype)
                if f in hyst_dists
                else 1.0
            )
        ),
        hysteresis,
    )
    angles = jnp.asarray(x_d0, dtype) + uncertainty.x0_fraction * jnp.asarray(q, dtype) * (
        jax.random.uniform(_field_key(key, "x0.angles"), (2,), dtype, -1.0, 1.0)
    )
    rates = uncertainty.x0_rate * jax.random.uniform(
        _field_key(key, "x0.rates"), (2,), dtype, -1.0, 1.0
    )
    return plant_out, hyst_out, jnp.concatenate([angles, rates])


def scenario_noise_keys(seed: int, indices):
    """(n,) sensor-noise keys of scenarios ``indices`` of ``seed``: a key derived from each
    scenario's own key ``fold_in(key(seed), i)`` (not from its batch position)."""
    base = jax.random.key(seed)
    indices = jnp.asarray(indices, jnp.uint32)
    return jax.vmap(lambda i: _field_key(jax.random.fold_in(base, i), "sensor.noise"))(indices)


def sample_scenarios(
    seed: int,
    indices,
    uncertainty: Uncertainty,
    *,
    plant=None,
    hysteresis=None,
    q=(0.09, 0.03),
    x_d0=(0.0, 0.0),
    dtype="float64",
    plant_model: Plant = AERO,
    actuator: Actuator = BACKLASH,
) -> Scenarios:
    """Draw scenarios ``indices`` of ``seed`` (each from ``fold_in(key(seed), i)``).

    Args:
      seed: integer seed of the study.
      indices: (n,) integer scenario indices.
      uncertainty: the distribution; a float level applies to ``plant_model``'s and
        ``actuator``'s ``uncertain`` leaves (``Uncertainty.for_plant``).
      plant, hysteresis: nominal values the relative draws multiply (``plant_model.params``
        and ``actuator.params`` by default).
      q: (2,) output bound used for the initial-angle range (rad).
      x_d0: (2,) desired angles at t = 0 (rad).
      dtype: ``"float64"`` or ``"float32"``.
      plant_model, actuator: the plant and actuator whose parameters are drawn and whose
        assumptions ``in_assumptions`` checks.
    """
    plant = plant_model.params if plant is None else plant
    hysteresis = actuator.params if hysteresis is None else hysteresis
    uncertainty = uncertainty.for_plant(plant_model, actuator)
    indices = jnp.asarray(indices, jnp.uint32)
    base = jax.random.key(seed)
    dtype = jnp.dtype(dtype)

    def one(i):
        return sample_scenario(
            jax.random.fold_in(base, i), uncertainty, plant, hysteresis, q, x_d0, dtype
        )

    p, h, x0 = jax.vmap(one)(indices)
    return Scenarios(
        index=indices,
        plant=p,
        hysteresis=h,
        x0=x0,
        in_assumptions=jax.vmap(lambda p, h: in_assumptions(p, h, plant_model, actuator))(p, h),
    )
