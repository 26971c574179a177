"""Crash harness: ``heli-jax montecarlo`` and ``heli-jax tune`` in subprocesses, killed
with SIGKILL at random points and resumed with ``--resume``, end with the results of an
uninterrupted run, bitwise (``summary.csv`` and ``results.npz``; ``gains.json``,
``final_gains.json`` and ``history.csv`` but for its wall times). In one seed, files are
also truncated, swapped, corrupted or taken from another run between a kill and the
resume; the resume names each bad file on stderr.

Kill times are drawn from ``numpy.random.default_rng(seed)``, uniform over the measured
uninterrupted run: as delays after a run's first write of work (a chunk, a state), up to
the last such write and, for the last kill, up to the end of the run (the final outputs).
The log of the kills is printed (``pytest -s``)."""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

SEEDS = (0, 1, 2)
CORRUPT_SEED = 1  # files are damaged between the kills and the resumes of this seed
KILLS = 2  # kills per seed, each followed by a resume; the last resume runs to its end

MC_ARGS = ["--runs", "512", "--chunk-size", "64", "--t-final", "16", "--seed", "7"]

TUNE_TOML = """
[simulation]
t_final = 20.0
u_max = "none"

[tunable]
names = ["k", "Gamma_w"]

[cost]
aggregate = "mean"

[optimiser]
name = "adam"
steps = {steps}
learning_rate = 0.05

[gradient]
mode = "smoothing"
per_run_clip = "none"

[scenarios]
n_train = 16
fresh = true
seed = {seed}
n_validation = 4
validate_every = 2
"""


def _command(argv, out: Path, log: Path, resume: bool):
    full = [sys.executable, "-m", "heli_jax.cli", *argv, "--out", str(out), "--quiet"]
    full += ["--resume"] if resume else []
    return subprocess.Popen(full, stdout=log.open("w"), stderr=subprocess.STDOUT)


def _measure(argv, out: Path, work, log: Path) -> list[tuple[float, float]]:
    """An uninterrupted run, timed: the windows of the ``KILLS`` kills, as delays after
    the first write of work (``work(out)`` changes): up to its last change, and for the
    last kill to the end of the run (the final outputs)."""
    start = time.perf_counter()
    proc = _command(argv, out, log, resume=False)
    seen, t_first, t_last = (), None, None
    while proc.poll() is None:
        now, state = time.perf_counter() - start, work(out)
        if state != seen:
            seen, t_last = state, now
            t_first = now if t_first is None else t_first
        time.sleep(0.02)
    total = time.perf_counter() - start
    assert proc.returncode == 0, log.read_text()
    assert t_first is not None, "no work seen"
    return [(0.0, t_last - t_first)] * (KILLS - 1) + [(0.0, total - t_first)]


def _run_until(argv, out: Path, log: Path, resume: bool, delay: float, ready, work):
    """Run, and SIGKILL ``delay`` s after the run's first write of work (``work(out)``
    changes; the startup and compilation vary too much to count from the start), not
    before ``ready()``. Returns the time of the kill after that write, or None when the
    run ended first."""
    start, base, t_event = time.perf_counter(), work(out), None
    proc = _command(argv, out, log, resume)
    while proc.poll() is None:
        now = time.perf_counter() - start
        if t_event is None and work(out) != base:
            t_event = now
        if t_event is not None and now - t_event >= delay and ready():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return now - t_event
        time.sleep(0.01)
    assert proc.returncode == 0, log.read_text()
    return None


def _crash_and_resume(argv, root, seed, windows, work, ready, corrupt, done) -> Path:
    """One seed: ``KILLS`` kills at random times in ``windows``, each followed by
    ``corrupt(out, k)``
    (which returns the lines the resume must print) and a resume; the last resume runs
    to its end. Prints each kill with ``done(out)`` (the work found on disk after it).
    Returns the output folder."""
    rng = np.random.default_rng(seed)
    out = root / f"seed_{seed}"
    expected = []
    for k in range(KILLS + 1):
        log = root / f"seed_{seed}_{k}.log"

        def can_kill(log=log, expected=expected):  # not before the bad files are named
            return ready() and all(line in log.read_text() for line in expected)

        delay = rng.uniform(*windows[k]) if k < KILLS else np.inf
        killed = _run_until(argv, out, log, k > 0, delay, can_kill, work)
        if k < KILLS:
            when = "ended first" if killed is None else f"killed {killed:.1f} s after a write"
            print(f"seed {seed}, run {k}: {when}, {done(out)} on disk")
        text = log.read_text()
        for line in expected:
            assert line in text, (line, text)
        expected = corrupt(out, k) if k < KILLS else []
    return out


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_array_byte(path: Path, name: str) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    value = arrays[name].copy()
    value.view(np.uint8)[1] ^= 0x01
    arrays[name] = value
    np.savez_compressed(path, **arrays)


def test_montecarlo_killed_and_resumed_equals_an_uninterrupted_study(tmp_path):
    argv = ["montecarlo", *MC_ARGS]
    ref = tmp_path / "reference"

    def chunks(out):
        return sorted((out / "study" / "chunks").glob("chunk_*.npz"))

    def done(out):
        final = "summary.csv" if (out / "study" / "summary.csv").exists() else "no summary"
        return f"{len(chunks(out))}/8 chunks, {final}"

    def work(out):  # the chunks written so far, and when
        try:
            return tuple((p.name, p.stat().st_mtime_ns) for p in chunks(out))
        except OSError:
            return ()

    windows = _measure(argv, ref, work, tmp_path / "reference.log")
    print(f"uninterrupted: kill windows {windows} s")

    for seed in SEEDS:
        corrupting = seed == CORRUPT_SEED

        def ready(out=tmp_path / f"seed_{seed}", corrupting=corrupting):
            return not corrupting or len(chunks(out)) >= 3

        def corrupt(out, k, corrupting=corrupting):
            if not corrupting:
                return []
            files = chunks(out)
            if k == 0:  # truncate one chunk, copy chunk 0 over another
                _truncate(files[1])
                shutil.copyfile(files[0], files[2])
                return [
                    f"{files[1].name}: unreadable, truncated or corrupt",
                    f"{files[2].name}: is chunk 0, not chunk {int(files[2].stem[6:])}; recomputing",
                ]
            _flip_array_byte(files[0], "summary.rms_z1")  # a valid .npz, changed data
            (out / "study" / "chunks" / files[-1].name).write_bytes(b"")
            return [
                f"{files[0].name}: checksum mismatch (corrupt); recomputing",
                f"{files[-1].name}: empty; recomputing",
            ]

        out = _crash_and_resume(argv, tmp_path, seed, windows, work, ready, corrupt, done)
        assert (out / "study" / "summary.csv").read_bytes() == (
            ref / "study" / "summary.csv"
        ).read_bytes(), seed
        with (
            np.load(ref / "study" / "results.npz") as a,
            np.load(out / "study" / "results.npz") as b,
        ):
            assert a.files == b.files
            for name in a.files:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"{seed} {name}")


def _history_numbers(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def _state_written(out: Path) -> tuple:
    try:
        return (os.stat(out / "state.npz").st_mtime_ns,)
    except OSError:
        return ()


def test_tune_killed_and_resumed_equals_an_uninterrupted_run(tmp_path):
    config, other_config = tmp_path / "tune.toml", tmp_path / "other.toml"
    config.write_text(TUNE_TOML.format(seed=0, steps=8))
    other_config.write_text(TUNE_TOML.format(seed=3, steps=2))  # another run's state.npz
    argv = ["tune", "--config", str(config)]
    ref = tmp_path / "reference"
    windows = _measure(argv, ref, _state_written, tmp_path / "reference.log")
    print(f"uninterrupted: kill windows {windows} s")
    other = tmp_path / "other"

    def done(out):
        try:
            with np.load(out / "state.npz") as data:
                return f"state before step {int(data['next_step'])} of 8"
        except Exception:  # missing, or damaged by the corruption above
            return "no state"

    _measure(["tune", "--config", str(other_config)], other, _state_written, tmp_path / "o")

    for seed in SEEDS:
        corrupting = seed == CORRUPT_SEED

        def ready(out=tmp_path / f"seed_{seed}", corrupting=corrupting):
            return not corrupting or (out / "state.prev.npz").exists()

        def corrupt(out, k, corrupting=corrupting):
            if not corrupting:
                return []
            if k == 0:
                _truncate(out / "state.npz")
                return ["state.npz: unreadable, truncated or corrupt", "resuming from state.prev"]
            shutil.copyfile(other / "state.npz", out / "state.npz")
            return ["state.npz: from another tuning run; resuming from state.prev.npz"]

        out = _crash_and_resume(argv, tmp_path, seed, windows, _state_written, ready, corrupt, done)
        for name in ("gains.json", "final_gains.json"):
            assert (out / name).read_bytes() == (ref / name).read_bytes(), (seed, name)
        assert _history_numbers(out / "history.csv") == _history_numbers(ref / "history.csv")


STRATEGY_NAMES = (
    "adam",
    "sgd",
    "lbfgs",
    "switch",
    "cmaes",
    "sep_cmaes",
    "pycma",
    "guided_es",
    "random",
)
"""heli_jax.STRATEGIES (checked below), spelled out for the test ids."""


def test_the_names_are_the_built_in_strategies():
    import heli_jax as hj

    assert set(STRATEGY_NAMES) == set(hj.STRATEGIES)


@pytest.mark.parametrize("strategy", STRATEGY_NAMES)
def test_every_strategy_on_the_hardware_problem_killed_and_resumed(tmp_path, strategy):
    """``heli-jax tune --strategy NAME`` on ``tuning/configs/hardware.toml`` (a 0.4 s
    horizon, 4 training and 4 validation scenarios: the problem's loop, gains, cost and
    uncertainty), killed with SIGKILL twice and resumed, ends with the files of an
    uninterrupted run."""
    text = (Path(__file__).resolve().parents[1] / "tuning/configs/hardware.toml").read_text()
    for old, new in (
        ("t_final = 20.0", "t_final = 0.4"),
        ("n_train = 32", "n_train = 4"),
        ("n_validation = 256", "n_validation = 4"),
        ("validate_every = 10", "validate_every = 2"),
    ):
        assert old in text
        text = text.replace(old, new)
    config = tmp_path / "hardware.toml"
    config.write_text(text)
    argv = ["tune", "--config", str(config), "--strategy", strategy, "--steps", "6"]
    ref = tmp_path / "reference"
    windows = _measure(argv, ref, _state_written, tmp_path / "reference.log")

    def done(out):
        try:
            with np.load(out / "state.npz") as data:
                return f"state before step {int(data['next_step'])} of 6"
        except Exception:
            return "no state"

    out = _crash_and_resume(
        argv, tmp_path, 0, windows, _state_written, lambda: True, lambda out, k: [], done
    )
    for name in ("gains.json", "final_gains.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), (strategy, name)
    assert _history_numbers(out / "history.csv") == _history_numbers(ref / "history.csv")
