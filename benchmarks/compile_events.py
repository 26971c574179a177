"""A pytest plugin: JAX's compilation events per test, to see where the suite's time goes.

    COMPILE_EVENTS_DIR=/tmp/events PYTHONPATH=benchmarks \\
        .venv/bin/python -m pytest -p compile_events -p no:cacheprovider
    PYTHONPATH=benchmarks .venv/bin/python -c \\
        "import compile_events; compile_events.summarise('/tmp/events')"
    PYTHONPATH=benchmarks .venv/bin/python -c \\
        "import compile_events; compile_events.programs('/tmp/events')"

Each test process (the xdist workers) writes ``events_<worker>.json``: per test, its wall
time and, per JAX monitoring event (``jax.monitoring``'s duration events:
``backend_compile_duration`` for XLA's compilation, ``jaxpr_trace_duration``,
``jaxpr_to_mlir_module_duration``, ``compile_time_saved_sec`` for a program loaded from the
persistent cache), the count and the seconds, and under ``programs`` the name, seconds,
persistent-cache key and whether it was loaded from the cache, of each program compiled or
loaded (``duplicates(folder)`` then counts the programs compiled more than once, by two
workers at the same time, and the programs only one test needs). Subprocesses a test
starts (the CLI, the README's commands) are not seen: their time is in the test's wall time
only.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import pytest

_events: dict = {}
_test = {"id": None}
_last_read = {"key": None, "hit": None}


def _listener(event: str, duration: float, fun_name: str | None = None, **_) -> None:
    if _test["id"] is None:
        return
    counts = _events.setdefault(_test["id"], {})
    name = event.rsplit("/", 1)[-1]
    n, total = counts.get(name, (0, 0.0))
    counts[name] = (n + 1, total + duration)
    if name == "backend_compile_duration":
        entry = (fun_name, duration, _last_read["key"], _last_read["hit"])
        counts.setdefault("programs", []).append(entry)
        _last_read.update(key=None, hit=None)


def pytest_configure(config):
    import jax.monitoring
    from jax._src import compiler

    jax.monitoring.register_event_duration_secs_listener(_listener)
    read = compiler._cache_read

    def recording_read(module_name, cache_key, *args, **kwargs):
        executable, seconds = read(module_name, cache_key, *args, **kwargs)
        _last_read.update(key=cache_key, hit=executable is not None)
        return executable, seconds

    compiler._cache_read = recording_read


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import time

    _test["id"] = item.nodeid
    start = time.perf_counter()
    yield
    _events.setdefault(item.nodeid, {})["wall"] = (1, time.perf_counter() - start)
    _test["id"] = None


def pytest_sessionfinish(session):
    folder = Path(os.environ.get("COMPILE_EVENTS_DIR", "compile_events"))
    folder.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (folder / f"events_{worker}.json").write_text(json.dumps(_events))


def _read(folder: str) -> dict:
    events = {}
    for path in sorted(Path(folder).glob("events_*.json")):
        events.update(json.loads(path.read_text()))
    return events


def summarise(folder: str, top: int = 30) -> None:
    """Print the totals of every event and the ``top`` tests by wall time."""
    events = _read(folder)
    counts, seconds = Counter(), Counter()
    for per_test in events.values():
        for name, (n, total) in ((k, v) for k, v in per_test.items() if k != "programs"):
            counts[name] += n
            seconds[name] += total
    for name in sorted(counts):
        print(f"{name}: {counts[name]} events, {seconds[name]:.1f} s")
    rows = sorted(events.items(), key=lambda kv: -kv[1].get("wall", (0, 0.0))[1])[:top]
    for test, per_test in rows:
        compiles = per_test.get("backend_compile_duration", (0, 0.0))
        print(
            f"{per_test['wall'][1]:7.1f} s  {compiles[0]:4d} compilations "
            f"{compiles[1]:6.1f} s  {test}"
        )


def programs(folder: str, top: int = 20, compiled_s: float = 0.3) -> None:
    """Print, per program name (``jit(<function>)``), the ``top`` names by seconds: how many
    programs of that name were built, how many took over ``compiled_s`` (compiled, not
    loaded from the persistent cache: a load takes ~0.01-0.1 s), their seconds, and in how
    many test files."""
    seconds, built, compiled, files = Counter(), Counter(), Counter(), {}
    for test, per_test in _read(folder).items():
        for name, duration, *_ in per_test.get("programs", []):
            seconds[name] += duration
            built[name] += 1
            compiled[name] += duration > compiled_s
            files.setdefault(name, set()).add(test.split("::")[0])
    print(f"{sum(seconds.values()):.1f} s in {sum(built.values())} programs")
    for name, total in seconds.most_common(top):
        print(
            f"{total:7.1f} s  {built[name]:4d} built {compiled[name]:4d} compiled "
            f"{len(files[name]):3d} files  {name}"
        )


def duplicates(folder: str, top: int = 25) -> None:
    """Print the seconds spent compiling a program (one persistent-cache key) that another
    process had compiled or was compiling (both workers at once), and the ``top`` tests by
    the seconds of programs that no other test needs."""
    compiles, needed_by = {}, {}
    for test, per_test in _read(folder).items():
        for _, duration, key, hit in per_test.get("programs", []):
            if key is None:
                continue
            needed_by.setdefault(key, set()).add(test)
            if not hit:
                compiles.setdefault(key, []).append(duration)
    twice = {k: v for k, v in compiles.items() if len(v) > 1}
    wasted = sum(sum(sorted(v)[:-1]) for v in twice.values())
    total = sum(sum(v) for v in compiles.values())
    print(
        f"{len(compiles)} programs compiled, {total:.1f} s; {len(twice)} compiled more than "
        f"once, {wasted:.1f} s of it repeated"
    )
    own = Counter()
    for key, tests in needed_by.items():
        if len(tests) == 1:
            own[next(iter(tests))] += sum(compiles.get(key, []))
    print("tests by the compiling seconds of programs no other test needs:")
    for test, seconds in own.most_common(top):
        print(f"{seconds:7.1f} s  {test}")
