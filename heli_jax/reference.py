"""Desired trajectories x_d(t) with their first two derivatives: the ``Reference``
extension point of the loop.

A reference is ``hj.Reference(name, sample, params)``: ``sample(t, params) -> (x_d,
x_d_dot, x_d_ddot)``, each (2,) [pitch, yaw] in rad, rad/s, rad/s^2, with ``params`` any
pytree of arrays (traced like the gains: a tuner or a worst-case search may move them).
The second derivative enters the analytic ``alpha_dot`` of the paper's controller (see
``controller.py``), so the three must be consistent. A ``Reference`` is a pytree (its
params are the leaves), called as ``reference(t)``.

The built-ins are ``SINE`` (Section IV's sine, params ``SineReference``) and ``SETPOINT``
(a smooth move and hold, params ``SetpointReference``); wherever a reference is accepted,
a ``SineReference`` or ``SetpointReference`` stands for that built-in with these params.
A user's reference (``examples/waypoint_reference.py``: a C^2 spline through waypoints read
from a CSV file) is a ``Reference`` of its own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.user_code import describe_value, is_array, user_call

__all__ = [
    "Reference",
    "SineReference",
    "SetpointReference",
    "SINE",
    "SETPOINT",
    "REFERENCES",
    "as_reference",
    "checked_sample",
    "initial_angles",
]


@dataclasses.dataclass(frozen=True, eq=False)
class _Kind:
    """What a ``Reference`` is, without its params: the static part of its pytree."""

    name: str
    sample: Callable
    shapes: Mapping | None
    rules: Mapping


@jax.tree_util.register_pytree_with_keys_class
class Reference:
    """A desired trajectory ``x_d(t)``, frozen like ``hj.Controller``.

    Args:
      name: label used in reports and files.
      sample: ``sample(t, params) -> (x_d, x_d_dot, x_d_ddot)``, each (2,) [pitch, yaw]
        (rad, rad/s, rad/s^2) at time ``t`` (s, a scalar array, possibly traced).
      params: its parameters, any pytree of numbers (``()`` for none).
      shapes: params leaf path -> allowed shapes (a leaf not listed must be a scalar);
        ``None`` (default): any shape.
      rules: params leaf path -> ``(predicate on a NumPy array, message)``, checked on
        concrete params before anything is traced.

    ``reference(t)`` samples it; ``reference.replace(params)`` is the same reference with
    other params (it compiles nothing new: the params are the pytree's leaves).
    """

    FUNCTIONS = ("sample",)
    """The user's code it holds (named by ``user_code`` when it raises)."""

    def __init__(self, name, sample, params=(), shapes=None, rules=None, *, _kind=None):
        if _kind is None:
            if not isinstance(name, str) or not name:
                raise ValueError(f"Reference name={name!r} must be a non-empty string")
            if not callable(sample):
                raise ValueError(f"Reference {name!r}: sample must be callable")
            _kind = _Kind(name, sample, shapes, dict(rules or {}))
        self._kind = _kind
        self.params = params

    name = property(lambda self: self._kind.name)
    sample = property(lambda self: self._kind.sample)
    shapes = property(lambda self: self._kind.shapes)
    rules = property(lambda self: self._kind.rules)

    def __call__(self, t):
        """``(x_d, x_d_dot, x_d_ddot)`` at ``t`` (s)."""
        return self.sample(t, self.params)

    def replace(self, params) -> Reference:
        """This reference with ``params``."""
        return Reference(None, None, params, _kind=self._kind)

    def __setattr__(self, name, value):
        if hasattr(self, "params"):
            raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        object.__setattr__(self, name, value)

    def tree_flatten_with_keys(self):
        return ((jax.tree_util.GetAttrKey("params"), self.params),), self._kind

    @classmethod
    def tree_unflatten(cls, kind, children):
        return cls(None, None, children[0], _kind=kind)

    def __repr__(self) -> str:
        return f"Reference({self.name!r}, params={self.params!r})"


class SineReference(NamedTuple):
    """``x_d = amplitude * sin(omega t + phase)``; defaults are Section IV's.

    The paper's trajectory is ``x_d = [(5 pi / 36) sin t, (pi / 18) sin t]``.
    """

    amplitude: ArrayLike = np.array([5.0 * np.pi / 36.0, np.pi / 18.0])
    """(2,) amplitudes (rad)."""
    omega: ArrayLike = 1.0
    """Angular frequency (rad/s), scalar or (2,)."""
    phase: ArrayLike = 0.0
    """Phase (rad), scalar or (2,)."""

    def __call__(self, t):
        return sine(t, self)


def sine(t, p: SineReference):
    """``x_d = amplitude sin(omega t + phase)`` and its two derivatives (``SINE``)."""
    a = jnp.asarray(p.amplitude)
    arg = p.omega * t + p.phase
    s, c = jnp.sin(arg), jnp.cos(arg)
    return a * s, a * p.omega * c, -a * p.omega**2 * s


class SetpointReference(NamedTuple):
    """Smooth move from ``start`` to ``target`` over ``t_rise`` seconds, then hold.

    Uses the quintic smoothstep ``s(r) = 10 r^3 - 15 r^4 + 6 r^5`` (``r = t /
    t_rise`` clipped to [0, 1]), whose first and second derivatives vanish at both
    ends, so ``x_d`` is twice continuously differentiable.
    """

    target: ArrayLike = np.array([0.2, 0.3])
    """(2,) final angles (rad)."""
    start: ArrayLike = np.array([0.0, 0.0])
    """(2,) initial angles (rad)."""
    t_rise: ArrayLike = 2.0
    """Duration of the move (s), positive."""

    def __call__(self, t):
        return smooth_step(t, self)


def smooth_step(t, p: SetpointReference):
    """The quintic move from ``start`` to ``target`` and its two derivatives (``SETPOINT``)."""
    start = jnp.asarray(p.start)
    delta = jnp.asarray(p.target) - start
    r = jnp.clip(t / p.t_rise, 0.0, 1.0)
    moving = (t > 0.0) & (t < p.t_rise)
    s = r**3 * (10.0 - 15.0 * r + 6.0 * r**2)
    ds = jnp.where(moving, 30.0 * r**2 * (1.0 - r) ** 2 / p.t_rise, 0.0)
    dds = jnp.where(moving, 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / p.t_rise**2, 0.0)
    return start + delta * s, delta * ds, delta * dds


SINE = Reference(
    "sine",
    sine,
    SineReference(),
    shapes={"amplitude": ((2,),), "omega": ((), (2,)), "phase": ((), (2,))},
)
"""Section IV's sine (the default reference)."""

SETPOINT = Reference(
    "setpoint",
    smooth_step,
    SetpointReference(),
    shapes={"target": ((2,),), "start": ((2,),), "t_rise": ((),)},
    rules={"t_rise": (lambda v: v > 0, "must be positive (s)")},
)
"""A smooth move to a set point, then hold."""

REFERENCES = {"sine": SINE, "setpoint": SETPOINT}
"""The built-in references by name."""

_BY_PARAMS = {SineReference: SINE, SetpointReference: SETPOINT}


def as_reference(value) -> Reference:
    """``value`` as a ``Reference``: itself, or for a ``SineReference`` /
    ``SetpointReference`` the built-in it parametrises.

    Raises:
      ValueError: anything else.
    """
    if isinstance(value, Reference):
        return value
    builtin = _BY_PARAMS.get(type(value))
    if builtin is None:
        raise ValueError(
            f"reference must be a heli_jax.Reference (or a SineReference or "
            f"SetpointReference), got {type(value).__name__}"
        )
    return builtin.replace(value)


def initial_angles(reference) -> np.ndarray:
    """x_d(0) (2,) (rad) of ``reference`` (a ``Reference``, or a ``SineReference`` /
    ``SetpointReference``), on the host: one compiled program per kind of reference, not
    one per operation of its ``sample`` (which each compile on their first eager call)."""
    return np.asarray(_initial_angles(as_reference(reference)))


@jax.jit
def _initial_angles(reference):
    return checked_sample(reference, jnp.zeros((), jnp.result_type(float)))[0]


def checked_sample(reference, t, dtype=None) -> tuple:
    """``reference.sample(t, reference.params)``, a user's failure named
    (``user_code.user_call``) and its output checked at trace time: ``(x_d, x_d_dot,
    x_d_ddot)``, each a (2,) array (of ``dtype``, the loop's, where given); nothing
    broadcast or cast.

    Raises:
      ValueError: naming the reference and the output that breaks the contract.
    """
    out = user_call(reference, "sample", reference.sample, t, reference.params)
    where = f"reference {reference.name!r}: sample"
    if not isinstance(out, (tuple, list)) or len(out) != 3:
        raise ValueError(
            f"{where} must return (x_d, x_d_dot, x_d_ddot), got {describe_value(out)}"
            + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else "")
        )
    for name, value in zip(("x_d", "x_d_dot", "x_d_ddot"), out, strict=True):
        if not is_array(value, (2,), dtype):
            kind = f"a ({jnp.dtype(dtype).name})" if dtype is not None else "an"
            raise ValueError(
                f"{where}'s {name} must be {kind} array of shape (2,), [pitch, yaw]; got "
                f"{describe_value(value)}"
            )
    return tuple(out)
