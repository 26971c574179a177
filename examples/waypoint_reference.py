"""A user reference: a smooth path through waypoints read from a CSV file.

The file has a header and one row per waypoint, times strictly increasing from 0::

    t,pitch,yaw
    0.0,0.0,0.0
    2.0,0.15,0.2
    4.0,-0.1,0.35

(s, rad, rad). Between the waypoints, each axis follows the clamped cubic spline through
them (zero rate at the first and last waypoint): x_d is twice continuously
differentiable there, and x_d_dot and x_d_ddot are its exact derivatives, as the paper's
controller needs (its ``alpha_dot`` uses x_d_ddot). After the last waypoint the path
holds it (x_d_dot = 0; x_d_ddot steps to 0). The spline is solved from the waypoints
inside ``sample`` (an (m, m) linear system, computed once per batch of samples), so the
waypoints are the reference's traced params: moving them compiles nothing new, and a
gradient reaches them.

    import heli_jax as hj
    from examples.waypoint_reference import load_waypoints
    ref = load_waypoints("path.csv")
    traj = hj.simulate(hj.Gains(), hj.SimConfig(t_final=4.0), reference=ref)
"""

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import heli_jax as hj


class Waypoints(NamedTuple):
    t: np.ndarray  # (m,) times (s), strictly increasing from 0
    x: np.ndarray  # (m, 2) [pitch, yaw] angles (rad)


def spline(t, p: Waypoints):
    """``(x_d, x_d_dot, x_d_ddot)`` (each (2,)) of the clamped cubic spline at ``t`` (s)."""
    knots, y = p.t, p.x
    m = knots.shape[0]
    h = jnp.diff(knots)
    slopes = jnp.diff(y, axis=0) / h[:, None]
    # Second derivatives M (m, 2): the tridiagonal system of a clamped spline (zero end slopes).
    diag = jnp.concatenate([2 * h[:1], 2 * (h[:-1] + h[1:]), 2 * h[-1:]])
    a = jnp.diag(diag) + jnp.diag(h, 1) + jnp.diag(h, -1)
    zero = jnp.zeros((1, 2), y.dtype)
    b = 6 * (jnp.concatenate([slopes, zero]) - jnp.concatenate([zero, slopes]))
    M = jnp.linalg.solve(a, b)
    i = jnp.clip(jnp.searchsorted(knots, t, side="right") - 1, 0, m - 2)
    hi, left, right = h[i], knots[i + 1] - t, t - knots[i]
    c0, c1 = y[i] / hi - M[i] * hi / 6, y[i + 1] / hi - M[i + 1] * hi / 6
    value = (M[i] * left**3 + M[i + 1] * right**3) / (6 * hi) + c0 * left + c1 * right
    rate = (-M[i] * left**2 + M[i + 1] * right**2) / (2 * hi) - c0 + c1
    accel = (M[i] * left + M[i + 1] * right) / hi
    after = t >= knots[-1]
    zeros2 = jnp.zeros(2, y.dtype)
    return (
        jnp.where(after, y[-1], value),
        jnp.where(after, zeros2, rate),
        jnp.where(after, zeros2, accel),
    )


def _increasing(v):
    return np.concatenate([[True], np.diff(v) > 0])


WAYPOINTS = hj.Reference(
    "waypoints",
    spline,
    Waypoints(t=np.array([0.0, 2.0, 4.0]), x=np.array([[0.0, 0.0], [0.15, 0.2], [-0.1, 0.35]])),
    shapes=None,
    rules={"t": (_increasing, "must be strictly increasing (s)")},
)


def load_waypoints(path) -> hj.Reference:
    """The ``WAYPOINTS`` reference through the waypoints of the CSV file ``path``.

    Raises:
      ValueError: naming the file: missing, not three numeric columns ``t,pitch,yaw``,
        fewer than two waypoints, times not strictly increasing from 0, a non-finite value.
    """
    where = f"waypoint file {str(path)!r}"
    try:
        rows = np.loadtxt(Path(path), delimiter=",", skiprows=1, ndmin=2)
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except ValueError as err:
        raise ValueError(f"{where}: expected numeric rows t,pitch,yaw ({err})") from None
    if rows.shape[1] != 3 or rows.shape[0] < 2:
        raise ValueError(f"{where}: expected at least two rows of t,pitch,yaw, got {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise ValueError(f"{where}: every value must be finite")
    t = rows[:, 0]
    if t[0] != 0.0 or not np.all(np.diff(t) > 0):
        raise ValueError(f"{where}: times must start at 0 and increase strictly, got {t.tolist()}")
    return WAYPOINTS.replace(Waypoints(t=t, x=rows[:, 1:]))
