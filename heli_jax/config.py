"""Static simulation settings and the validation of user inputs.

``SimConfig`` is hashable and is passed to ``jax.jit`` as a static argument:
changing it recompiles, changing any parameter *value* does not. Validation of
parameter pytrees happens in Python before anything is traced; value checks are
skipped for traced leaves (under an outer ``jax.jit`` or ``jax.grad``), shape
checks always run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import numpy as np

from heli_jax.checks import check_bool, check_int, check_real, numeric_leaf, show_value
from heli_jax.hardware import AERO_ENCODER_COUNTS, Hardware
from heli_jax.hysteresis import BACKLASH, resolve_actuator
from heli_jax.plant import AERO, resolve_plant
from heli_jax.protocols import Actuator, Controller, Plant
from heli_jax.pytrees import named_leaves

__all__ = [
    "SimConfig",
    "DTYPES",
    "PRESETS",
    "MAX_STEPS",
    "MAX_RECORD_BYTES",
    "preset",
    "check_pytree",
    "check_real",
    "check_int",
    "check_bool",
]

DTYPES = ("float64", "float32")

MAX_STEPS = 10**8
"""Most control periods of one run (``SimConfig.n_steps``), and most RK4 plant steps
(``n_steps * n_substeps``). One core runs the paper's loop at about 1.5e5 periods/s
(float64: a 20 s run of 2*10^4 periods in 0.13 s, docs/speed.md), so 10^8 periods is
about 11 min of compute for a single run, and a batch or a study multiplies it; a longer
horizon is refused by ``SimConfig`` before anything is compiled."""

MAX_RECORD_BYTES = 4 * 2**30
"""Largest trajectory ``simulate`` records (4 GiB): it keeps every sample, T = n_steps + 1
samples of 14 + n_states numbers (18 for the AERO: 144 bytes a period in float64, so
about 8 h of simulated time at 1 kHz). A longer horizon is refused before anything is
traced; ``simulate_batch`` (per-run statistics accumulated in the scan, memory independent
of the horizon) runs it."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of one closed-loop simulation.

    Attributes:
      t_final: horizon (s), a positive multiple of ``dt``.
      dt: control period (s) = zero-order-hold period of the command.
      controller: a ``heli_jax.Controller``, or the name of one: a built-in of
        ``heli_jax.CONTROLLERS`` (``"proposed"`` (Case 1), ``"no_hysteresis_comp"`` and
        ``"no_compensation"`` (Case 2's two readings), ``"adaptive"`` (Case 3), the
        baselines ``"lqr"``, ``"pd"``, ``"smc"``) or ``"package.module:attribute"``. Stored
        as the object.
      plant_model: the true plant's model, a ``heli_jax.Plant`` or the name of one
        (``"aero"``, the default ``heli_jax.AERO``, or ``"package.module:attribute"``);
        stored as the object. Its parameters are the ``plant=`` argument of ``simulate``.
      actuator: the actuators between command and plant, a ``heli_jax.Actuator`` or the
        name of one (``"backlash"``, the default ``heli_jax.BACKLASH``: the paper's
        hysteresis (8), or ``"package.module:attribute"``); stored as the object. Its
        parameters are the ``hysteresis=`` argument of ``simulate``.
      u_max: symmetric voltage limit (V) applied to the command before the
        actuator hysteresis, or ``None`` for none (the paper's Section IV);
        Section V's hardware limit is 24 V.
      dtype: ``"float64"`` (reference) or ``"float32"`` (fast path).
      n_substeps: RK4 steps of the plant per control period (>= 1).
      plant_dt: plant integration step (s), or ``None`` for ``dt / n_substeps``; when
        given, ``dt`` must be a whole multiple of it and ``n_substeps`` is set to
        ``dt / plant_dt`` (leave ``n_substeps`` at 1 or give the same number).
      hardware: sensing and actuation effects (``heli_jax.hardware.Hardware``), all off
        by default.
    """

    t_final: float = 20.0
    dt: float = 1e-3
    controller: Controller | str = "proposed"
    u_max: float | None = None
    dtype: str = "float64"
    n_substeps: int = 1
    plant_dt: float | None = None
    hardware: Hardware = Hardware()
    plant_model: Plant | str = AERO
    actuator: Actuator | str = BACKLASH

    def __post_init__(self):
        from heli_jax.controllers import resolve_controller

        dt = check_real("dt", self.dt, "must be a finite positive number (s)", lambda v: v > 0)
        t_final = check_real(
            "t_final", self.t_final, "must be a finite positive number (s)", lambda v: v > 0
        )
        ratio = t_final / dt
        _require(
            ratio <= MAX_STEPS + 0.5,
            "t_final",
            self.t_final,
            f"is {ratio:.3g} control periods of dt={self.dt}; at most MAX_STEPS={MAX_STEPS:.0e} "
            "per run (heli_jax.config.MAX_STEPS: about 11 min of compute for one run)",
        )
        _require(
            round(ratio) >= 1 and abs(ratio - round(ratio)) <= 1e-9 * ratio,
            "t_final",
            self.t_final,
            f"must be a positive multiple of dt={self.dt}",
        )
        object.__setattr__(self, "controller", resolve_controller(self.controller))
        object.__setattr__(self, "plant_model", resolve_plant(self.plant_model))
        object.__setattr__(self, "actuator", resolve_actuator(self.actuator))
        if self.u_max is not None:
            check_real(
                "u_max", self.u_max, "must be None or a positive number (V)", lambda v: v > 0
            )
        _require(
            isinstance(self.dtype, str) and self.dtype in DTYPES,
            "dtype",
            self.dtype,
            f"must be one of {DTYPES}",
        )
        n_substeps = check_int(
            "n_substeps",
            self.n_substeps,
            f"must be a positive integer, at most MAX_STEPS={MAX_STEPS:.0e}",
            1,
            MAX_STEPS,
        )
        object.__setattr__(self, "n_substeps", n_substeps)
        _require(
            isinstance(self.hardware, Hardware),
            "hardware",
            self.hardware,
            "must be a heli_jax.hardware.Hardware",
        )
        _require(
            not self.hardware.disturbed or self.plant_model.accepts_torque,
            "hardware.disturbance",
            self.hardware.disturbance,
            f"needs a plant that takes a disturbance torque; {self.plant_model!r} does not "
            "(Plant.accepts_torque)",
        )
        if self.plant_dt is not None:
            plant_dt = check_real(
                "plant_dt", self.plant_dt, "must be None or a positive number (s)", lambda v: v > 0
            )
            ratio = dt / plant_dt
            _require(
                ratio <= MAX_STEPS + 0.5
                and round(ratio) >= 1
                and abs(ratio - round(ratio)) <= 1e-9 * ratio,
                "plant_dt",
                self.plant_dt,
                f"must divide the control period dt={self.dt} a whole number of times",
            )
            _require(
                self.n_substeps in (1, round(ratio)),
                "n_substeps",
                self.n_substeps,
                f"contradicts plant_dt={self.plant_dt} (dt / plant_dt = {round(ratio)})",
            )
            object.__setattr__(self, "n_substeps", round(ratio))
        plant_steps = self.n_steps * self.n_substeps
        _require(
            plant_steps <= MAX_STEPS,
            "n_substeps",
            self.n_substeps,
            f"makes {plant_steps:.3g} RK4 plant steps over t_final={self.t_final}; at most "
            f"MAX_STEPS={MAX_STEPS:.0e} per run (heli_jax.config.MAX_STEPS)",
        )

    @property
    def n_steps(self) -> int:
        """Number of control periods in the horizon."""
        return round(self.t_final / self.dt)


HARDWARE = Hardware(
    delay=True,
    encoder_counts=AERO_ENCODER_COUNTS,
    velocity_cutoff=50.0,
    angle_noise=5e-4,
    disturbance=(0.005, 0.002),
)
"""Effects of the ``"hardware"`` preset (see ``PRESETS``)."""

PRESETS = {
    "ideal": {},
    "hardware": {"dt": 2e-3, "plant_dt": 5e-4, "u_max": 24.0, "hardware": HARDWARE},
}
"""Named settings of ``SimConfig``:

* ``"ideal"``: the paper's Section IV: 1 kHz, exact state, no voltage limit.
* ``"hardware"``: a Quanser AERO on a 500 Hz digital controller (Section V): 24 V limit,
  plant integrated at 2 kHz, one sample of computation delay, 2048-count encoders, rates
  from a 50 Hz filtered derivative of the encoder angles, 0.5 mrad (1/6 count) of angle
  noise (vibration of the body), a constant input torque of 5 mN m in pitch (7% of the
  gravity torque, an unmodelled imbalance) and 2 mN m in yaw (cable drag).
"""


def preset(name: str, **overrides) -> SimConfig:
    """``SimConfig`` of a named preset (``PRESETS``), with any field overridden.

    ``preset("hardware", controller="lqr", t_final=5.0)``. Raises ``ValueError`` for an
    unknown name (and for invalid overrides, as ``SimConfig`` does).
    """
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is unknown; choose one of {list(PRESETS)}")
    return SimConfig(**(PRESETS[name] | overrides))


def _require(ok: bool, field: str, value, message: str) -> None:
    if not ok:
        raise ValueError(f"{field}={show_value(value)} {message}")


def _is_traced(leaf) -> bool:
    return isinstance(leaf, jax.core.Tracer)


def check_pytree(
    name: str,
    tree,
    shapes: Mapping[str, tuple[tuple[int, ...], ...]],
    rules: Mapping[str, tuple[Callable, str]] = {},
    batch_shape: tuple[int, ...] = (),
    dtype=None,
) -> None:
    """Check the leaves of a parameter pytree; raise ``ValueError`` naming the first bad one.

    The tree is any pytree (a NamedTuple, nested ones, a dict...; ``heli_jax.pytrees``),
    its leaves named by path (``"Jp"``, ``"base.Jp"``). Each leaf must be numeric
    (``numeric_leaf``: a number, an array or a nested list of real numbers; not a bool, a
    string, None...), have an allowed shape, be finite
    (in ``dtype`` when given: 1e39 is not a float32) and satisfy its rule.

    Args:
      name: name of the argument, used in messages (``"gains"``, ``"plant"``...).
      tree: the pytree.
      shapes: leaf path -> allowed shapes (without the batch axes); a field not listed must
        be a scalar, or, with ``shapes=None``, may have any shape (after the batch axes).
      rules: leaf path -> ``(predicate on a NumPy array, message)``; run on concrete
        (non-traced) leaves only, after the finiteness check.
      batch_shape: leading batch axes every field must carry.
      dtype: the precision the values will be cast to (``None``: float64).
    """
    limit = np.finfo(np.float64 if dtype is None else np.dtype(dtype)).max
    for field, leaf in named_leaves(tree):
        label = f"{name}.{field}" if field else name
        leaf = numeric_leaf(label, leaf)
        shape = tuple(np.shape(leaf))
        if shapes is None:
            if shape[: len(batch_shape)] != batch_shape:
                raise ValueError(f"{label} has shape {shape}; expected leading axes {batch_shape}")
        else:
            allowed = [batch_shape + s for s in shapes.get(field, ((),))]
            if shape not in allowed:
                raise ValueError(f"{label} has shape {shape}; expected one of {allowed}")
        if _is_traced(leaf):
            continue
        value = np.asarray(leaf, dtype=float)
        finite = np.isfinite(value) & (np.abs(value) <= limit)
        if not np.all(finite):
            precision = "" if dtype is None else f" in {np.dtype(dtype).name}"
            raise ValueError(f"{_show(label, value, finite)} must be finite{precision}")
        if field in rules:
            predicate, message = rules[field]
            ok = predicate(value)
            if not np.all(ok):
                raise ValueError(f"{_show(label, value, ok)} {message}")


def _show(label: str, value: np.ndarray, ok: np.ndarray) -> str:
    """``label=value``, or for a large array the first offending entry and the count."""
    if value.size <= 8:
        return f"{label}={value.item() if value.ndim == 0 else value.tolist()}"
    bad = np.argwhere(~np.broadcast_to(ok, value.shape))
    first = tuple(int(i) for i in bad[0])
    return f"{label}[{', '.join(map(str, first))}]={value[first]} ({len(bad)} entries)"
