"""Barrier Lyapunov function of the output constraint ``|z_1i| < q_i``, eq. (24).

The controller (33) uses the gradient term ``z_1i / (q_i^2 - z_1i^2)``, singular at
``|z_1i| = q_i``. A run that reaches the bound has violated its constraint: the
rollout flags and freezes it. So that such a run stays finite *and* so that its
gradients stay finite, the term is evaluated with a double ``where``: the
argument is first replaced by 0 outside the bound (the inner ``where``), then the
result is masked (the outer ``where``). Inside the bound both ``where`` select the
true branch, so values and derivatives are exact there.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["inside_bound", "barrier_gradient", "blf"]


def inside_bound(z1, q):
    """Elementwise ``|z1| < q`` (False for non-finite z1)."""
    return jnp.abs(z1) < q


def barrier_gradient(z1, q):
    """Guarded BLF term ``z1 / (q^2 - z1^2)`` of eq. (33) (1/rad).

    Args:
      z1: (2,) tracking error x_1 - x_d (rad).
      q: (2,) output bound (rad), positive.

    Returns:
      (2,) the term where ``|z1| < q``, 0 elsewhere (the run is then flagged).
    """
    inside = inside_bound(z1, q)
    z1_safe = jnp.where(inside, z1, 0.0)
    return jnp.where(inside, z1_safe / (q**2 - z1_safe**2), 0.0)


def blf(z1, q):
    """Barrier Lyapunov function V_BLF of eq. (24), guarded like ``barrier_gradient``.

    Returns:
      scalar ``0.5 sum log(q^2 / (q^2 - z1^2))``; +inf outside the bound.
    """
    inside = inside_bound(z1, q)
    z1_safe = jnp.where(inside, z1, 0.0)
    terms = jnp.where(inside, jnp.log(q**2 / (q**2 - z1_safe**2)), jnp.inf)
    return 0.5 * jnp.sum(terms)
