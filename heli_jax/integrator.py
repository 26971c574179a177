"""Fixed-step classical Runge-Kutta integration of the plant over a hold period."""

from __future__ import annotations

from collections.abc import Callable

import jax

__all__ = ["rk4_step", "rk4"]


def rk4_step(f: Callable, x, h):
    """One classical fourth-order Runge-Kutta step of ``x_dot = f(x)`` of size ``h``."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4(f: Callable, dt, n_substeps: int = 1):
    """Return ``step(x) -> x(t + dt)`` taking ``n_substeps`` RK4 steps of ``dt / n_substeps``.

    Args:
      f: autonomous vector field ``f(x) -> x_dot`` (the input is held over ``dt``).
      dt: hold period (s).
      n_substeps: static number of RK4 steps per period (>= 1).
    """
    h = dt / n_substeps

    def step(x):
        if n_substeps == 1:
            return rk4_step(f, x, h)
        return jax.lax.fori_loop(0, n_substeps, lambda _, y: rk4_step(f, y, h), x)

    return step
