"""Specifications as values: ``Spec(name, robustness)``, a run's robustness, positive when
the run satisfies the specification and negative when it violates it, and the built-ins of
``SPECS``.

``robustness(summary, q, cfg) -> scalar``: from a run's ``batch.Summary`` (unbatched fields:
its peak |z1|, time at the limit, status, ...), the output bound q (2,) (rad) and the
``SimConfig``; a pure, differentiable function (a subgradient where it takes a max), so
that a worst-case search can follow its gradient with respect to the scenario.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Spec:
    """A specification of a closed-loop run.

    Attributes:
      name: its name in messages and outputs.
      robustness: ``(summary, q, cfg) -> scalar``, > 0 satisfied, < 0 violated.
      description: what it asks, in words.
    """

    name: str
    robustness: Callable
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Spec name must be a non-empty string, got {self.name!r}")
        if not callable(self.robustness):
            raise ValueError(f"Spec {self.name!r}: robustness must be callable")

    def __call__(self, summary, q, cfg):
        """The robustness of a run; a run that failed (status 1, it left the bound; status
        2, it went non-finite) counts as at most 0 (violated) whatever its statistics say:
        the loop is frozen at its last valid state, so its recorded error after the failure
        is not the plant's (it can stay inside the bound over a horizon that ends soon after).

        Raises:
          ValueError: ``robustness`` does not return a real scalar (naming the spec).
        """
        value = self.robustness(summary, q, cfg)
        if jnp.shape(value) != () or not jnp.issubdtype(jnp.result_type(value), jnp.floating):
            raise ValueError(
                f"spec {self.name!r}: robustness must return a real scalar, got "
                f"{jnp.result_type(value)} {jnp.shape(value)}"
            )
        return jnp.where(summary.status != 0, jnp.minimum(value, 0.0), value)


def violates(robustness):
    """Whether a robustness is a violation: ``<= 0`` (elementwise). A satisfied run is
    positive; a failed run's robustness is at most 0 (``Spec.__call__``), and 0 exactly is
    what a failed run whose recorded margin stayed positive gets."""
    return robustness <= 0


def bound_robustness(summary, q, cfg):
    """``min_i (1 - max_t |z1_i(t)| / q_i)``: the margin to the output constraint
    ``|z1_i| < q_i`` (Theorem 1), as a fraction of the bound."""
    return jnp.min(1.0 - summary.max_abs_z1 / q)


SETTLE_TOLERANCE = 0.25
"""The ``settle`` spec's tolerance: a quarter of the bound q."""


def settle_robustness(summary, q, cfg, tolerance: float = SETTLE_TOLERANCE):
    """``min_i (1 - max_{t >= t_final/2} |z1_i(t)| / (tolerance q_i))``: once settled (the
    second half of the horizon), the error stays within ``tolerance`` of the bound."""
    return jnp.min(1.0 - summary.max_abs_z1_settled / (tolerance * q))


def voltage_robustness(summary, q, cfg, fraction: float = 0.05):
    """``fraction - max_i sat_time_i / t_final``: the time at the voltage limit below
    ``fraction`` of the horizon (motor wear; always satisfied without a limit)."""
    return fraction - jnp.max(summary.sat_time) / cfg.t_final


SPECS = {
    "bound": Spec("bound", bound_robustness, "always |z1_i| < q_i (the output constraint)"),
    "settle": Spec(
        "settle", settle_robustness, "|z1_i| < q_i / 4 over the second half of the horizon"
    ),
    "voltage": Spec(
        "voltage", voltage_robustness, "at most 5% of the horizon at the voltage limit"
    ),
}
"""The built-in specifications by name."""


def resolve_spec(spec) -> Spec:
    """The ``Spec`` that ``spec`` names: a ``Spec``, a name in ``SPECS`` or
    ``"package.module:attribute"``.

    Raises:
      ValueError: an unknown name, a module that cannot be imported, an attribute that is
        not a ``Spec``.
    """
    from heli_jax.protocols import load_object

    return load_object(spec, Spec, SPECS, "spec")
