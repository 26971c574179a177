"""Desired trajectories x_d(t) with their first two derivatives (analytic).

A reference is a small pytree with a ``__call__(t) -> (x_d, x_d_dot, x_d_ddot)``,
each (2,) [pitch, yaw] in rad, rad/s, rad/s^2. The second derivative enters the
analytic ``alpha_dot`` of the controller (see ``controller.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

__all__ = ["SineReference", "SetpointReference"]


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
        a = jnp.asarray(self.amplitude)
        arg = self.omega * t + self.phase
        s, c = jnp.sin(arg), jnp.cos(arg)
        return a * s, a * self.omega * c, -a * self.omega**2 * s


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
        start = jnp.asarray(self.start)
        delta = jnp.asarray(self.target) - start
        r = jnp.clip(t / self.t_rise, 0.0, 1.0)
        moving = (t > 0.0) & (t < self.t_rise)
        s = r**3 * (10.0 - 15.0 * r + 6.0 * r**2)
        ds = jnp.where(moving, 30.0 * r**2 * (1.0 - r) ** 2 / self.t_rise, 0.0)
        dds = jnp.where(moving, 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / self.t_rise**2, 0.0)
        return start + delta * s, delta * ds, delta * dds
