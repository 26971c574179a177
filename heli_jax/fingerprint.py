"""What a program computes, as a short hash: the part of a study's identity that is code.

A Monte Carlo study or a tuning run is resumed from its folder only when its spec (the
configuration, seeds, sizes: ``outputs.claim_folder``) is the one that wrote it. The spec
names a user's controller or plant by ``"module:attribute"``, which says nothing of what
their code computes: an edited ``law`` or ``rhs`` under the same name would have its
results mixed with the old ones. So the spec also holds, under ``"program"``,
``program_fingerprint`` of the function the study compiles: a SHA-256 of its jaxpr
(every primitive, shape, dtype and literal, the user's code traced through) and of the
values of the constants it captured (arrays closed over, e.g. a table in a user's plant
module). Editing a coefficient, an
equation or a captured array changes it; a comment, a blank line or a renamed local
variable does not. A new version of the library or of JAX that traces the same loop
differently changes it too, and the old folder is then refused rather than mixed (with
its own one-line reason: ``outputs.claim_folder``).

Tracing is abstract (``jax.make_jaxpr``: nothing is compiled or run), a fraction of a
second for a 20 s loop. The jaxpr's text holds no addresses or process state: the same code
gives the same fingerprint in every process (``tests/test_fingerprint.py``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import jax
import numpy as np

__all__ = ["program_fingerprint"]


def _const_bytes(value) -> bytes:
    if isinstance(value, jax.Array) and jax.dtypes.issubdtype(value.dtype, jax.dtypes.prng_key):
        value = jax.random.key_data(value)
    array = np.asarray(value)
    return f"{array.dtype.str}{array.shape}".encode() + array.tobytes()


def program_fingerprint(fn: Callable, *args, **kwargs) -> str:
    """16 hex digits of SHA-256 over the jaxpr of ``fn(*args, **kwargs)`` and its constants.

    Args:
      fn: the function a study compiles (or a wrapper of it with the static settings
        bound); traced, never run.
      args, kwargs: example inputs of the shapes and dtypes it is compiled for (arrays or
        ``jax.ShapeDtypeStruct``); their values do not enter the hash.
    """
    closed = jax.make_jaxpr(fn)(*args, **kwargs)
    digest = hashlib.sha256(str(closed.jaxpr).encode())
    for const in closed.consts:
        digest.update(_const_bytes(const))
    return digest.hexdigest()[:16]
