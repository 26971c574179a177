"""The extension points of the closed loop: ``Controller``, ``Plant`` and ``Actuator``
(and ``reference.Reference``).

Each is a frozen object of pure functions, like optax's ``GradientTransformation``: the
rollout (``rollout.closed_loop``) calls them and never asks which controller, plant,
actuator or reference it runs. The paper's controller (``controller.adaptive_nn``), the
baselines (``baselines.py``), the Quanser AERO model (``plant.AERO``) and the backlash-like
hysteresis (``hysteresis.BACKLASH``) are instances; a user's is an instance of the user's
own (``examples/``).

Both hash and compare by identity: ``SimConfig`` is a static argument of ``jax.jit``, so a
new object, even with the same name and functions, always compiles its own loop and never
reuses one compiled for another.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable, Mapping
from typing import Any

from heli_jax.checks import numeric_leaf
from heli_jax.pytrees import named_leaves, paths

__all__ = ["Controller", "Plant", "Actuator", "DEFAULT_BOUND", "load_object"]

DEFAULT_BOUND = (0.09, 0.03)
"""Output bound q (rad) [pitch, yaw] of Section IV: used when the gains have no ``q``."""


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """A digital controller of the 2-DOF helicopter, sampled once per control period.

    Required:
      name: label used in reports, file names and gains files.
      init: ``init(gains, dtype) -> state``: the controller's state at t = 0 (any pytree
        of arrays of ``dtype``; ``()`` for a static law).
      law: ``law(x_meas, ref, state, gains, model, dt) -> (u, state_next)``:

        * ``x_meas`` (4,) the measured ``[theta, phi, theta_dot, phi_dot]`` (rad, rad/s);
        * ``ref = (x_d, x_d_dot, x_d_ddot)``, each (2,) [pitch, yaw] (rad, rad/s, rad/s^2);
        * ``state`` the controller's state at t_k, ``gains`` its gains (a NamedTuple,
          every leaf possibly traced), ``model`` its nominal ``PlantParams``, ``dt`` the
          control period (s);
        * ``u`` (2,) commanded voltages [V_p, V_y] before saturation; ``state_next`` the
          state at t_k+1.

        It may return a third element, a dict of signals: ``"z2"`` (2,) recorded as
        ``Trajectory.z2`` (default ``x_meas[2:] - x_d_dot``) and ``"checked"``, a tuple of
        arrays whose finiteness is checked every period (default ``u`` and the leaves of
        ``state_next``).

    Optional:
      default_gains: ``() -> gains``, the documented defaults (often the NamedTuple type).
        Without it the controller runs on the gains it is given (``simulate``,
        ``simulate_batch``, ``monte_carlo``, ``jax.grad``); what needs defaults (gains
        files, ``--gain``, a tuner's parametrisation) says so in one line.
      shapes: gains field -> allowed shapes, a field not listed must be a scalar;
        ``((), (2,))`` marks a per-axis field (a scalar is broadcast to both axes).
        ``None`` (default): any shape.
      rules: gains field -> ``(predicate on a NumPy array, message)``; checked on concrete
        gains before anything is traced (``config.check_pytree``).
      shared: ``shared(ref, gains) -> pytree``: inputs of a period that every run of a
        batch shares (computed once per period for the batch, e.g. the RBF reference
        distances); when set, ``law`` receives it as a seventh argument.
      records: ``records(state) -> {name: scalar}``: signals of the controller's state
        recorded every period in ``Trajectory.records`` (the paper's controller:
        ``W_hat_norm``, ``varpi_hat``, ``omega_hat``); default none.
      lower: tuner lower bounds other than 0, field -> bound (the paper's ``K2 > 1/2``).
      free: fields the tuner leaves without a sign constraint.
      fixed: fields the tuner never changes (the output bound ``q`` is the specification).
      groups: named parameter groups a tuner can switch on (``Parametrisation.groups``):
        group name -> ``(field, shape)``, the gains field tuned at that shape (the paper's
        controller: per-node RBF centres and widths, ``W_hat(0)``, gain schedules). The
        field's ``shapes`` must allow it; its constraint is the field's (``free`` or
        positive above ``lower``).

    The output bound the rollout enforces, ``|z1_i| < q_i``, is ``gains.q`` when the gains
    have a ``q`` field and ``DEFAULT_BOUND`` otherwise. Where the loop estimates the rates
    (``Hardware.velocity_cutoff`` set), a gains field ``rate_cutoff`` (Hz, scalar or per
    axis) that is positive sets the filter's cut-off instead (0: the loop's); it is traced
    like any gain, so a tuner can tune it (``heli_jax.hardware``).
    """

    name: str
    init: Callable
    law: Callable
    default_gains: Callable | None = None
    shapes: Mapping | None = None
    rules: Mapping = dataclasses.field(default_factory=dict)
    shared: Callable | None = None
    records: Callable | None = None
    lower: Mapping = dataclasses.field(default_factory=dict)
    free: tuple = ()
    fixed: tuple = ("q",)
    groups: Mapping = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Controller name={self.name!r} must be a non-empty string")
        for group, spec in dict(self.groups).items():
            ok = isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[0], str)
            if not ok or not all(isinstance(n, int) and n >= 1 for n in tuple(spec[1])):
                raise ValueError(
                    f"Controller {self.name!r}: group {group!r}={spec!r} must be "
                    "(field name, shape)"
                )
        for field in ("init", "law"):
            if not callable(getattr(self, field)):
                raise ValueError(f"Controller {self.name!r}: {field} must be callable")
        for field in ("default_gains", "shared", "records"):
            value = getattr(self, field)
            if value is not None and not callable(value):
                raise ValueError(f"Controller {self.name!r}: {field} must be callable or None")

    @functools.cached_property
    def per_axis(self) -> tuple[str, ...]:
        """The per-axis gains fields (``shapes`` ``((), (2,))``), broadcast to (2,)."""
        return tuple(f for f, allowed in (self.shapes or {}).items() if allowed == ((), (2,)))

    def defaults(self, needed_by: str = "this"):
        """The documented default gains, ``default_gains()``.

        Raises:
          ValueError: the controller has none (saying what ``needed_by`` them and how to
            give gains instead), or its ``default_gains`` raised (``user_code``).
        """
        if self.default_gains is None:
            raise ValueError(
                f"controller {self.name!r} has no default_gains, which {needed_by} needs: give "
                "its gains (gains= in Python, initial= in a TuneConfig), or give the "
                "Controller a default_gains"
            )
        from heli_jax.user_code import user_call

        return user_call(self, "default_gains", self.default_gains)

    @functools.cached_property
    def gains_type(self) -> type | None:
        """The type of this controller's gains (that of ``default_gains()``); None without
        defaults (any pytree is then accepted, the loop checks its use)."""
        return None if self.default_gains is None else type(self.defaults())

    @functools.cached_property
    def gain_paths(self) -> tuple[str, ...]:
        """The leaf paths of ``default_gains()`` (``heli_jax.pytrees``)."""
        return paths(self.defaults())

    def check_gains(self, gains) -> None:
        """Raise ``ValueError`` unless ``gains`` is of this controller's gains type."""
        if self.gains_type is not None and not isinstance(gains, self.gains_type):
            raise ValueError(
                f"gains must be a {self.gains_type.__name__} for controller {self.name!r}, "
                f"got {type(gains).__name__}"
            )

    def __repr__(self) -> str:
        return f"Controller({self.name!r})"


@dataclasses.dataclass(frozen=True, eq=False)
class Plant:
    """The true plant a closed loop integrates (by RK4, ``integrator.rk4``).

    Required:
      name: label used in reports.
      rhs: ``rhs(x, u_act, params) -> x_dot``: ``x`` (n_states,) whose first four entries
        are ``[theta, phi, theta_dot, phi_dot]`` (rad, rad/s; more may follow, e.g. motor
        states), ``u_act`` (2,) the actuator output (V), ``params`` the plant parameters.

      params: default (nominal) parameters, any pytree of numbers (``hj.PlantParams()``
        for the AERO's Table I; nested NamedTuples, dicts, registered dataclasses), its
        leaves named by path (``"Jp"``, ``"base.Jp"``; ``heli_jax.pytrees``). Monte Carlo
        draws multiply its uncertain leaves.

    Optional:
      n_states: length of the state (>= 4). A (4,) initial state given to ``simulate``
        starts the extra states at 0.
      shapes: params leaf path -> allowed shapes of one scenario (a leaf not listed must
        be a scalar); ``None`` (default): any shape.
      rules: params leaf path -> ``(predicate, message)``, checked on concrete parameters.
      uncertain: the leaves (paths) a float ``Uncertainty.plant`` level perturbs and a
        mapping may name; ``None``: every leaf. Declare a parameter uncertain here.
      assumptions: ``assumptions(params) -> bool`` (a scalar array): whether a drawn
        scenario satisfies the model's stated assumptions (Monte Carlo counts those that
        do not); default always true.
      accepts_torque: ``rhs`` takes a fourth argument, the (2,) [pitch, yaw] disturbance
        torque (N m) of ``Hardware.disturbance``; a plant without it refuses a disturbed
        ``SimConfig``.
    """

    name: str
    rhs: Callable
    params: Any = None
    n_states: int = 4
    shapes: Mapping | None = None
    rules: Mapping = dataclasses.field(default_factory=dict)
    uncertain: tuple | None = None
    assumptions: Callable | None = None
    accepts_torque: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Plant name={self.name!r} must be a non-empty string")
        if not callable(self.rhs):
            raise ValueError(f"Plant {self.name!r}: rhs must be callable")
        fields = _checked_params(f"Plant {self.name!r}", self.params)
        if not (
            isinstance(self.n_states, int)
            and not isinstance(self.n_states, bool)
            and self.n_states >= 4
        ):
            raise ValueError(f"Plant {self.name!r}: n_states={self.n_states!r} must be an int >= 4")
        uncertain = _uncertain_leaves(f"Plant {self.name!r}", self.uncertain, fields)
        object.__setattr__(self, "uncertain", uncertain)

    def __repr__(self) -> str:
        return f"Plant({self.name!r})"


@dataclasses.dataclass(frozen=True, eq=False)
class Actuator:
    """The actuators between the command and the plant, one per channel [pitch, yaw].

    Required:
      name: label used in reports.
      init: ``init(params, dtype) -> state``: the actuator's state at t = 0 (any pytree of
        arrays of ``dtype``), before the first command.
      step: ``step(state, u, params, dt) -> (u_act, state_next)``: ``u`` (2,) the command
        applied over the control period ``[t_k, t_k+1)`` (V, after saturation and delay),
        ``u_act`` (2,) the actuator output held over it (V), ``dt`` the period (s).
      params: default parameters, a pytree whose every leaf is per channel: a scalar (both
        channels alike) or a (2,) array [pitch, yaw]. Monte Carlo draws
        (``Uncertainty.hysteresis``) multiply its uncertain leaves, per channel when
        ``Uncertainty.hysteresis_per_channel``.

    Optional:
      rules: params leaf path -> ``(predicate, message)``, checked on concrete parameters.
      check: ``check(params)``, run on concrete unbatched parameters: raises
        ``ValueError`` for a combination the model excludes (the backlash's p_d > k_v).
      uncertain: the leaves (paths) a float ``Uncertainty.hysteresis`` level perturbs and
        a mapping may name; ``None``: every leaf.
      assumptions: ``assumptions(params) -> bool`` (a scalar array) of a drawn scenario
        (Monte Carlo counts those that fail); default always true.
    """

    name: str
    init: Callable
    step: Callable
    params: Any = None
    rules: Mapping = dataclasses.field(default_factory=dict)
    check: Callable | None = None
    uncertain: tuple | None = None
    assumptions: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Actuator name={self.name!r} must be a non-empty string")
        for field in ("init", "step"):
            if not callable(getattr(self, field)):
                raise ValueError(f"Actuator {self.name!r}: {field} must be callable")
        for field in ("check", "assumptions"):
            value = getattr(self, field)
            if value is not None and not callable(value):
                raise ValueError(f"Actuator {self.name!r}: {field} must be callable or None")
        fields = _checked_params(f"Actuator {self.name!r}", self.params)
        uncertain = _uncertain_leaves(f"Actuator {self.name!r}", self.uncertain, fields)
        object.__setattr__(self, "uncertain", uncertain)

    def __repr__(self) -> str:
        return f"Actuator({self.name!r})"


def _checked_params(owner: str, params) -> tuple[str, ...]:
    """The leaf paths of an extension's default ``params``, each leaf checked numeric.

    Raises:
      ValueError: naming ``owner``: no params, no leaves, or a leaf that is not a number.
    """
    what = (
        "a pytree of numbers (a NamedTuple, nested NamedTuples, a dict, a dataclass "
        "registered with jax.tree_util.register_dataclass)"
    )
    if params is None:
        raise ValueError(f"{owner}: params is required: {what}")
    leaves = named_leaves(params)
    if not leaves:
        raise ValueError(f"{owner}: params={params!r} has no leaves: give {what}")
    for path, leaf in leaves:
        try:
            numeric_leaf(f"params.{path}" if path else "params", leaf)
        except ValueError as err:
            raise ValueError(f"{owner}: {err}; params must be {what}") from None
    return tuple(path for path, _ in leaves)


def _uncertain_leaves(owner: str, uncertain, fields: tuple[str, ...]) -> tuple[str, ...]:
    """``uncertain`` (every leaf when ``None``) as a tuple, each a leaf path of ``fields``."""
    uncertain = fields if uncertain is None else tuple(uncertain)
    for name in uncertain:
        if name not in fields:
            raise ValueError(
                f"{owner}: uncertain parameter {name!r} is not a leaf of its params; choose "
                f"from the paths {list(fields)}"
            )
    return uncertain


def load_object(spec, kind: type, builtins: dict, field: str):
    """The ``kind`` object (``Controller`` or ``Plant``) that ``spec`` names.

    Args:
      spec: an instance of ``kind``; a key of ``builtins``; or
        ``"package.module:attribute"``, a module-level ``kind`` of a module importable from
        ``sys.path`` (the command line adds its working directory).
      kind: the class expected.
      builtins: name -> object.
      field: name used in error messages.

    Raises:
      ValueError: naming ``field`` and ``spec``: an unknown name, a module that cannot be
        imported, a missing attribute or one of another type.
    """
    what = kind.__name__
    if isinstance(spec, kind):
        return spec
    if not isinstance(spec, str):
        raise ValueError(
            f"{field}={spec!r} must be a heli_jax.{what}, a built-in name or "
            "'package.module:attribute'"
        )
    if spec in builtins:
        return builtins[spec]
    value = import_attribute(spec, field, list(builtins))
    if not isinstance(value, kind):
        raise ValueError(f"{field}={spec!r}: it is a {type(value).__name__}, not a {what}")
    return value


def import_attribute(spec: str, field: str, builtins: list):
    """The module-level attribute that ``"package.module:attribute"`` names.

    Raises:
      ValueError: naming ``field`` and ``spec``: not of that form (an unknown name:
        ``builtins`` listed), a module that cannot be imported, a missing attribute.
    """
    module_name, sep, attribute = spec.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(
            f"{field}={spec!r} is unknown; choose one of {builtins} or give "
            "'package.module:attribute'"
        )
    if module_name.startswith("."):
        raise ValueError(
            f"{field}={spec!r}: a relative module name; give it from the working directory "
            "or sys.path ('package.module:attribute')"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"{field}={spec!r}: cannot import {module_name!r} ({err})") from None
    except KeyboardInterrupt:
        raise
    except BaseException as err:  # the user's module failed on import (SyntaxError, exit...)
        raise ValueError(
            f"{field}={spec!r}: importing {module_name!r} failed: {type(err).__name__}: {err}"
        ) from None
    value = getattr(module, attribute, None)
    if value is None:
        raise ValueError(f"{field}={spec!r}: {module_name}.{attribute} is missing")
    return value
