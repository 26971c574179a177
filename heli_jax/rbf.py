"""Radial-basis-function network, eqs. (16)-(17).

``O_j(X) = exp(-|X - c_j|^2 / b^2)``, ``j = 1..n_nodes``, on the network input
``X = [x_1, x_2, x_d, x_d_dot]`` (8,) of eq. (31). The paper fixes the node count
(64, from ``Gamma_w = 64 I_64``) but not the centres ``c_j`` nor the widths
``b_j``. The defaults here:

* centres: the first ``n_nodes`` points of the Halton sequence (bases 2, 3, 5,
  ..., the first ``dim`` primes, index 1 onwards), mapped to the box
  ``[-centre_range, centre_range]^dim``; deterministic, space filling, and with
  no preference for any axis. ``centre_range = 1`` covers the angles (rad) and
  rates (rad/s) the paper's trajectory visits.
* width: one scalar ``b`` shared by all nodes (``Gains.rbf_width``, default 2),
  so that a typical operating point activates many nodes with ``O_j`` of order
  0.1-0.5.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["halton", "rbf_centres", "rbf_sq_distance", "rbf_activation"]

_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37)


def halton(n: int, dim: int) -> np.ndarray:
    """First ``n`` points (index 1..n) of the ``dim``-dimensional Halton sequence.

    Returns:
      (n, dim) array in [0, 1).
    """
    if dim > len(_PRIMES):
        raise ValueError(f"dim must be at most {len(_PRIMES)}, got {dim}")
    out = np.zeros((n, dim))
    for d, base in enumerate(_PRIMES[:dim]):
        for i in range(n):
            f, r, k = 1.0, 0.0, i + 1
            while k > 0:
                f /= base
                r += f * (k % base)
                k //= base
            out[i, d] = r
    return out


def rbf_centres(n_nodes: int = 64, dim: int = 8, centre_range: float = 1.0) -> np.ndarray:
    """Default RBF centres: Halton points in ``[-centre_range, centre_range]^dim``.

    Returns:
      (n_nodes, dim) NumPy array (a compile-time constant of the rollout).
    """
    return centre_range * (2.0 * halton(n_nodes, dim) - 1.0)


def rbf_sq_distance(X, centres):
    """Squared distances ``|X - c_j|^2`` over the dims of ``X``.

    Args:
      X: (dim,) input (or a group of its dims).
      centres: (n_nodes, dim) the centres' coordinates in the same dims.

    Returns:
      (n_nodes,) squared distances.
    """
    # A sum over the (few) input dimensions of (X_d - c_jd)^2: batched over runs, this is one
    # fused element-wise loop over (runs, nodes). A matrix product (|X|^2 + |c|^2 - 2 C X)
    # would instead become several thin matrix products on a CPU (XLA splits the
    # concatenated input), 5x slower.
    return sum((X[d] - centres[:, d]) ** 2 for d in range(centres.shape[1]))


def rbf_activation(X, centres, width, sq_dist_rest=0.0):
    """Gaussian activations O(X) of eq. (17).

    Args:
      X: (dim,) network input, or its leading ``d`` dims when ``sq_dist_rest`` holds the
        squared distances over the others.
      centres: (n_nodes, dim) centres c_j.
      width: scalar or (n_nodes,) widths b_j (same unit as X).
      sq_dist_rest: (n_nodes,) ``sum_{i >= d} (X_i - c_ji)^2``, precomputed (for the part
        of the input a batch of runs shares), or 0 when ``X`` is the whole input.

    Returns:
      (n_nodes,) activations in (0, 1].
    """
    sq_dist = rbf_sq_distance(X, centres[:, : X.shape[0]]) + sq_dist_rest
    return jnp.exp(-sq_dist / width**2)
