"""How many JAX devices the CPU is split into, chosen when ``heli_jax`` is imported.

XLA:CPU presents the whole processor as one JAX device, and one device runs a batch on
one core. ``import heli_jax`` therefore asks for one CPU device per core available to
the process (``os.sched_getaffinity``, else ``os.cpu_count()``), by appending
``--xla_force_host_platform_device_count=N`` to ``XLA_FLAGS``; ``simulate_batch`` and
``monte_carlo`` then shard their runs over all local devices. Results do not depend on
the device count (bitwise: see ``batch.padded_size``).

Rules, in order:

* ``HELI_JAX_DEVICES=N`` (a positive integer) sets the count; ``HELI_JAX_DEVICES=1``
  opts out (one device, the XLA default).
* An explicit choice already made is kept: ``XLA_FLAGS`` that already holds
  ``--xla_force_host_platform_device_count``, or JAX's ``jax_num_cpu_devices`` option
  (``JAX_NUM_CPU_DEVICES``).
* If JAX's backends are already initialised when ``heli_jax`` is imported (a JAX array
  was created, or ``jax.devices()`` called, before the import), the device count can no
  longer change and is left as it is: import ``heli_jax`` first, or set ``XLA_FLAGS``
  yourself, to get one device per core in that case.

The flag only concerns the CPU platform; on a GPU or TPU, the local devices are the
accelerators whatever it says.
"""

from __future__ import annotations

import os
import re

import jax
import numpy as np

from heli_jax.interrupts import entry_point

__all__ = [
    "DEVICES_ENV",
    "default_device_count",
    "configure_host_devices",
    "host_device_setup",
    "shard_devices",
    "place_batch",
]

DEVICES_ENV = "HELI_JAX_DEVICES"
"""Environment variable: number of CPU devices (``1`` keeps XLA's single device)."""

_FLAG = "xla_force_host_platform_device_count"

host_device_setup: str = "not configured"
"""What ``configure_host_devices`` did at import, in words (for diagnostics)."""


def _available_cores() -> int:
    if hasattr(os, "process_cpu_count"):  # Python >= 3.13: honours the affinity mask
        count = os.process_cpu_count()
    elif hasattr(os, "sched_getaffinity"):
        count = len(os.sched_getaffinity(0))
    else:
        count = os.cpu_count()
    return max(1, count or 1)


environment_error: str | None = None
"""Why ``HELI_JAX_DEVICES`` was refused at import (None: it was not). In ``heli-jax`` and
the project's scripts the import goes on and the command reports it as its one-line error
before any work (``heli_jax.scripting``); elsewhere the import raises it."""


def max_device_count() -> int:
    """The largest ``HELI_JAX_DEVICES`` accepted: 16 per available core, at least 64 (XLA
    makes each device up front: a million of them hangs the process)."""
    return max(64, 16 * _available_cores())


def default_device_count() -> int:
    """``HELI_JAX_DEVICES`` if set, else the number of cores this process may run on.

    Raises:
      ValueError: ``HELI_JAX_DEVICES`` is not an integer in [1, ``max_device_count()``].
    """
    value = os.environ.get(DEVICES_ENV, "").strip()
    if not value:
        return _available_cores()
    try:
        count = int(value)
    except ValueError:
        count = 0
    limit = max_device_count()
    if not 1 <= count <= limit:
        raise ValueError(
            f"{DEVICES_ENV}={value!r} must be an integer from 1 (one device) to {limit} "
            f"(16 per core of this machine's {_available_cores()})"
        )
    return count


def _backends_initialised() -> bool:
    from jax._src import xla_bridge  # no public query of this state

    query = getattr(xla_bridge, "backends_are_initialized", None)
    if query is not None:
        return bool(query())
    return bool(getattr(xla_bridge, "_backends", {}))


def configure_host_devices() -> int | None:
    """Ask XLA for ``default_device_count()`` CPU devices, if nothing decided it yet.

    Must run before JAX's backends initialise (``heli_jax/__init__.py`` calls it right
    after ``import jax``). See the module's docstring for the rules.

    Returns:
      The device count requested, or ``None`` when the setting was left alone.
    """
    global host_device_setup, environment_error
    try:
        count = default_device_count()
    except ValueError as err:
        if not entry_point():
            raise
        environment_error = str(err)  # the command's one-line error (heli_jax.scripting)
        count = _available_cores()
    flags = os.environ.get("XLA_FLAGS", "")
    if re.search(rf"(^|\s)--?{_FLAG}\b", flags):
        host_device_setup = f"left alone: XLA_FLAGS already sets --{_FLAG}"
        return None
    if jax.config.jax_num_cpu_devices >= 0:
        host_device_setup = "left alone: jax_num_cpu_devices is set"
        return None
    if _backends_initialised():
        host_device_setup = "left alone: JAX's backends were initialised before heli_jax"
        return None
    if count == 1:
        host_device_setup = f"left alone: one device ({DEVICES_ENV}=1 or a single core)"
        return None
    os.environ["XLA_FLAGS"] = f"{flags} --{_FLAG}={count}".strip()
    host_device_setup = f"--{_FLAG}={count} appended to XLA_FLAGS"
    return count


def shard_devices(*trees) -> list | None:
    """The local devices to shard a batch over, or ``None`` not to shard it.

    ``None`` with a single local device, and when any leaf of ``trees`` is a JAX tracer
    (inside ``jax.jit``, ``jax.grad``, ``jax.vmap``...): a traced batch runs where the
    enclosing transformation puts it.
    """
    devices = jax.local_devices()
    if len(devices) == 1:
        return None
    if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(trees)):
        return None
    return devices


def place_batch(devices, per_run, shared):
    """``per_run`` split over ``devices`` along its leading (runs) axis, ``shared``
    replicated on each: the layout ``simulate_batch`` and ``monte_carlo`` compile for."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devices), ("runs",))
    return (
        jax.device_put(per_run, NamedSharding(mesh, PartitionSpec("runs"))),
        jax.device_put(shared, NamedSharding(mesh, PartitionSpec())),
    )
