"""The tuned parameters: ``Parametrisation``, the map between unconstrained parameters
theta and a subset of a controller's gains (a positivity transform above each gain's
lower bound, so that every iterate satisfies the theorem's condition (51)), with
``tunable`` (the fields a tuner may change), ``DEFAULT_TUNABLE`` (the paper's design
constants) and ``POSITIVITY`` (the transforms).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.controller import Gains
from heli_jax.controllers import resolve_controller
from heli_jax.pytrees import get, named_leaves, replace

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
not fix (``tunable``) but ``rate_cutoff`` (tuned only when named: it matters only where
the loop estimates the rates)."""

OPT_IN = ("rate_cutoff",)
"""Fields left out of a default parametrisation; tuned when named."""

POSITIVITY = ("log", "softplus")


def tunable(controller, template=None) -> tuple[str, ...]:
    """Gains fields (leaf paths) of ``controller`` a tuner may change: all but its
    ``fixed`` ones (the output bound ``q`` by default: it is the specification). A
    controller without ``default_gains`` has the fields of ``template`` (the gains to
    tune: ``Parametrisation.template``)."""
    obj = resolve_controller(controller)
    return tuple(f for f, _ in _leaf_shapes(obj, template) if f not in obj.fixed)


def _leaf_shapes(obj, template) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """``(path, shape)`` of every gains leaf: the defaults', else ``template``'s."""
    if obj.default_gains is not None or template is None:
        template = obj.defaults("a tuner's parametrisation (or a template of the gains)")
    if isinstance(template, tuple) and all(
        isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in template
    ):
        return template  # already (path, shape) pairs
    return tuple((f, tuple(np.shape(v))) for f, v in named_leaves(template))


@dataclasses.dataclass(frozen=True)
class Parametrisation:
    """Unconstrained parameters theta for a subset of a controller's gains.

    ``gain = lower + exp(theta)`` (``"log"``) or ``lower + softplus(theta)``
    (``"softplus"``), with ``lower`` the controller's ``Controller.lower`` bound (1/2 for
    the paper's K2, theorem (51)) and 0 otherwise; a field in ``Controller.free`` (the
    paper's ``varpi_hat0``, the LQR's gain matrix ``K`` and ``u0``) is unconstrained
    (``gain = theta``), unless it is ``relative``: then ``gain = base * exp(theta)``
    entry by entry, with ``base`` the starting gains (a scale-free step for entries of
    very different sizes, such as the LQR's gain matrix; signs are kept, a zero entry
    stays zero). A per-axis field (k, K2) gets one parameter per axis, an array field
    (the LQR's ``K``) one per entry.

    Attributes:
      names: the tuned fields, in order; ``None``: ``DEFAULT_TUNABLE`` for the paper's
        controllers, every ``tunable`` field but ``OPT_IN`` for another.
      positivity: ``"log"`` or ``"softplus"``.
      controller: whose gains (a ``Controller`` or its name; stored as the object).
      relative: free fields tuned as multiples of their starting value (above).
      groups: parameter groups of the controller switched on by name
        (``Controller.groups``; the paper's controller: ``"centres"``, ``"widths"``,
        ``"W_hat0"``, ``"schedule"``). A group tunes its field at the group's shape (the
        starting value broadcast to it: the common ``rbf_width`` becomes one width per
        node), after ``names`` (a field named there too is tuned at the group's shape:
        ``"widths"`` with ``rbf_width`` in ``names`` tunes one width per node).
      template: for a controller without ``default_gains``, gains of the structure to
        tune (``TuneConfig`` passes its ``initial``); stored as their ``(leaf path,
        shape)`` pairs. Ignored (``None``) for a controller with defaults.
    """

    names: tuple[str, ...] | None = None
    positivity: str = "log"
    controller: object = "proposed"
    relative: tuple[str, ...] = ()
    groups: tuple[str, ...] = ()
    template: object = None

    def __post_init__(self):
        obj = resolve_controller(self.controller, "tunable.controller")
        object.__setattr__(self, "controller", obj)
        leaf_shapes = _leaf_shapes(obj, self.template)
        object.__setattr__(self, "template", None if obj.default_gains is not None else leaf_shapes)
        allowed = tunable(obj, leaf_shapes)
        if self.names is None:
            paper = obj.gains_type is Gains
            names = DEFAULT_TUNABLE if paper else tuple(n for n in allowed if n not in OPT_IN)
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
        if not isinstance(self.groups, (list, tuple)) or not all(
            isinstance(g, str) for g in self.groups
        ):
            raise ValueError(f"tunable groups={self.groups!r} must be a list of group names")
        group_shapes = {}
        for group in self.groups:
            if group not in obj.groups:
                raise ValueError(
                    f"tunable group {group!r} is unknown for controller {obj.name!r}; "
                    f"choose from {list(obj.groups)}"
                )
            field, shape = obj.groups[group]
            if field in group_shapes:
                raise ValueError(f"tunable groups={list(self.groups)} name group {group!r} twice")
            group_shapes[field] = tuple(shape)
        object.__setattr__(self, "groups", tuple(self.groups))
        names = names + tuple(f for f in group_shapes if f not in names)
        object.__setattr__(self, "names", names)
        if not isinstance(self.relative, (list, tuple)) or not all(
            isinstance(n, str) for n in self.relative
        ):
            raise ValueError(f"tunable relative={self.relative!r} must be a list of gain names")
        object.__setattr__(self, "relative", tuple(self.relative))
        for name in self.relative:
            if name not in names or name not in obj.free:
                raise ValueError(
                    f"tunable relative gain {name!r} must be a tuned free field of controller "
                    f"{obj.name!r} (tuned free fields: {[n for n in names if n in obj.free]})"
                )
        if self.positivity not in POSITIVITY:
            raise ValueError(f"positivity={self.positivity!r} must be one of {POSITIVITY}")
        found = dict(leaf_shapes)  # once: the LQR's default is a Riccati solve
        shapes = {n: (2,) if n in obj.per_axis else found[n] for n in names}
        shapes |= group_shapes
        object.__setattr__(self, "_shapes", shapes)  # derived, not a field (eq, hash, repr)

    def shape(self, name: str) -> tuple[int, ...]:
        """Shape of the parameter of tuned field ``name``: its group's, (2,) per axis, else
        the default's."""
        return self._shapes[name]

    def _forward(self, name, theta, base):
        if name in self.relative:
            return get(base, name) * jnp.exp(theta)
        if name in self.controller.free:
            return theta
        pos = jnp.exp(theta) if self.positivity == "log" else jax.nn.softplus(theta)
        return self.controller.lower.get(name, 0.0) + pos

    def init(self, gains) -> dict:
        """theta of ``gains`` (a dict name -> float64 array of ``shape(name)``); a
        ``relative`` field's theta is 0 (``gains`` is then the ``base`` of ``gains``).

        Raises:
          ValueError: a tuned gain at or below its lower bound (non-positive, or K2 <= 1/2).
        """
        theta = {}
        for name in self.names:
            value = np.broadcast_to(np.asarray(get(gains, name), float), self.shape(name))
            value = value.copy()
            if name in self.relative:
                theta[name] = jnp.zeros(self.shape(name))
                continue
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
        return replace(base, {n: self._forward(n, theta[n], base) for n in self.names})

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

    def split(self, vectors) -> dict:
        """``unflatten`` of a batch, traceable: (..., n) vectors (a NumPy or JAX array, or a
        tracer) as a theta whose leaves are (..., *shape)."""
        theta, i = {}, 0
        lead = jnp.shape(vectors)[:-1]
        for name in self.names:
            shape = self.shape(name)
            size = math.prod(shape)
            theta[name] = jnp.reshape(vectors[..., i : i + size], lead + shape)
            i += size
        return theta

    @property
    def size(self) -> int:
        """The number n of scalar parameters (the length of ``flatten``)."""
        return sum(math.prod(self.shape(n)) for n in self.names)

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
