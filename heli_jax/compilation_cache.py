"""JAX's persistent compilation cache, on for every ``heli-jax`` command and script.

Compiling the closed loop (one ``lax.scan`` of a 20 s horizon, its reverse-mode gradient,
a tuner's line search) takes seconds to tens of seconds on a CPU, often more than the
work itself. With the cache on, every program a process compiles is written to a folder,
and a later process that builds the same program (same shapes, same static
configuration, same JAX and XLA versions: JAX's own cache key) loads it instead of
compiling it.

``heli_jax.scripting.run`` (the boundary of the CLI and of every script) calls
``enable()`` before the program's body; a library user may call it too. The folder:

* ``HELI_JAX_CACHE=/some/folder``: that folder (created);
* ``HELI_JAX_CACHE=off`` (or ``0``, ``none``, ``false``, ``no``): no persistent cache;
* unset or empty: ``$XDG_CACHE_HOME/heli_jax/jax`` (``~/.cache/heli_jax/jax``).

Every program is kept, however short its compile (JAX's default keeps only those over
1 s): the many small programs of a command add up. JAX's cache is safe to share between
processes; deleting the folder only costs the next run its compilations.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "Compilations", "cache_folder", "enable", "use"]

CACHE_ENV = "HELI_JAX_CACHE"
"""Environment variable: the cache folder, or ``off``."""

_OFF = ("off", "0", "none", "false", "no")


def cache_folder() -> Path | None:
    """The folder ``HELI_JAX_CACHE`` selects (see the module docstring), ``None`` for off."""
    value = os.environ.get(CACHE_ENV, "").strip()
    if value.lower() in _OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join("~", ".cache")
    return Path(base).expanduser() / "heli_jax" / "jax"


def enable() -> Path | None:
    """Turn JAX's persistent compilation cache on in ``cache_folder()`` (created).

    Returns:
      The folder, or ``None`` when ``HELI_JAX_CACHE`` turns the cache off, or when the
      default folder (no ``HELI_JAX_CACHE``) cannot be created or written: the program
      then runs without the cache.

    Raises:
      ValueError: naming ``HELI_JAX_CACHE`` and the folder, when the folder it names
        cannot be created or written.
    """
    folder = cache_folder()
    if folder is None:
        return None
    chosen = bool(os.environ.get(CACHE_ENV, "").strip())
    try:
        folder.mkdir(parents=True, exist_ok=True)
        problem = None if os.access(folder, os.W_OK | os.X_OK) else "it is not writable"
    except OSError as err:
        problem = f"it cannot be created ({err.strerror or err})"
    if problem is not None:
        if not chosen:  # the default folder (a read-only home): run without the cache
            return None
        raise ValueError(
            f"{CACHE_ENV}={str(folder)!r}: {problem}; set {CACHE_ENV} to another folder or to 'off'"
        )
    use(folder)
    return folder


def use(folder: str | os.PathLike) -> None:
    """Keep every compiled program, whatever its compile time, in JAX's persistent cache in
    ``folder`` (an existing, writable folder: ``enable`` checks the one it chooses)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", os.fspath(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


class Compilations:
    """Counts the programs JAX builds while it is active (``with Compilations() as c``):
    ``c.lowered`` programs lowered to XLA (each one either compiled, ``c.compiled``, or
    loaded from the persistent cache). A program reused from a jitted function's
    in-memory cache is neither: a second run of the same static spec counts 0."""

    def __init__(self):
        self.lowered = 0
        self.compiled = 0

    _LOWERED = "/jax/core/compile/jaxpr_to_mlir_module_duration"  # JAX's event names
    _COMPILED = "/jax/core/compile/backend_compile_duration"

    def _listen(self, event: str, duration: float, **_) -> None:
        if event == self._LOWERED:
            self.lowered += 1
        elif event == self._COMPILED:
            self.compiled += 1

    def __enter__(self) -> Compilations:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc) -> None:
        import jax.monitoring

        jax.monitoring.unregister_event_duration_listener(self._listen)
