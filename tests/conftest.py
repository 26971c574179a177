"""Session set-up of the test suite: compiled programs shared, one device per worker.

* **One JAX persistent compilation cache per test session**, shared by the pytest-xdist
  workers and by every subprocess a test starts (the CLI, the README's commands, the
  scripts): the controller makes the folder and exports it as ``HELI_JAX_CACHE`` before
  the workers start, and each process turns the cache on (``heli_jax.compilation_cache``).
  A program one process compiled is then loaded by the next, not compiled again. A
  folder given by the caller (``HELI_JAX_CACHE`` already set) is used instead, and
  ``HELI_JAX_CACHE=off`` runs the suite without it.
* **One CPU device per worker** (``HELI_JAX_DEVICES=1``): the workers already use every
  core, and a 2-device process compiles every batch program for two shards. The tests of
  sharding start their own processes with their own device setting
  (``test_devices.py``, ``test_montecarlo.py``).
"""

from __future__ import annotations

import os
import shutil
import tempfile

os.environ.setdefault("HELI_JAX_DEVICES", "1")  # before heli_jax is imported

_OWNED = "HELI_JAX_TEST_CACHE_OWNED"


def pytest_configure(config):
    if not hasattr(config, "workerinput") and not os.environ.get("HELI_JAX_CACHE"):
        os.environ["HELI_JAX_CACHE"] = tempfile.mkdtemp(prefix="heli_jax_test_cache_")
        os.environ[_OWNED] = os.environ["HELI_JAX_CACHE"]
    from heli_jax import compilation_cache

    compilation_cache.enable()


def pytest_unconfigure(config):
    owned = os.environ.get(_OWNED)
    if owned and not hasattr(config, "workerinput"):
        shutil.rmtree(owned, ignore_errors=True)
