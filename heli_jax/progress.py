"""Progress of long computations, on stderr, for every command.

One mechanism for ``montecarlo`` (and its sweep and comparison studies), ``tune``, ``paper``
and ``simulate``:

* in a terminal (stderr is a TTY) a ``tqdm`` progress bar on stderr;
* otherwise (a pipe, a log file) one plain line per update on stderr;
* nothing when disabled (``--quiet``, ``progress=False``).

Rates and ETAs count computed work only. Work loaded from disk (the chunks of a resumed
study) is counted as done but not timed, so it never yields a rate of ``nan``. The first
computed unit of a ``Progress`` includes JAX's compilation: it is timed on its own
("with compilation") and left out of the rate, so the first ETA comes with the second
computed unit (``warmup=False`` for work whose every unit compiles, such as the cases of
``paper``, each its own controller).

A single compiled run (``simulate``, each case of ``paper``) is one ``lax.scan`` and cannot
report from inside. For a long horizon (more than ``LONG_RUN_STEPS`` plant steps, about
7 s of compute on one core) ``announce_run`` prints one line before it with the time
estimated from a calibration: the same loop compiled and run for ``CALIBRATION_STEPS``
control periods (which costs one extra compilation, about 1-2 s).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

__all__ = [
    "Progress",
    "shared",
    "note",
    "echo",
    "close_all",
    "announce_run",
    "estimate_run_seconds",
    "LONG_RUN_STEPS",
    "CALIBRATION_STEPS",
]

LONG_RUN_STEPS = 10**6
"""Plant steps (``n_steps * n_substeps``) above which ``announce_run`` estimates the run's
time beforehand (1000 s at the paper's 1 kHz)."""

CALIBRATION_STEPS = 2000
"""Control periods of the calibration run of ``estimate_run_seconds``."""

_BAR_FORMAT = "{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}{postfix}]"
_OPEN: list[Progress] = []
_SHARED: dict[str, Progress] = {}


def _is_tty(stream) -> bool:
    """A terminal with a width (a terminal of width 0, as some pseudo-terminals report,
    gets plain lines: tqdm would draw nothing there)."""
    try:
        if not stream.isatty():
            return False
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False
    try:
        return os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, ValueError, OSError):  # no file descriptor: width unknown
        return True


def _seconds(s: float) -> str:
    if s >= 120:
        return f"{s / 60:.1f} min"
    return f"{s:.0f} s" if s >= 10 else f"{s:.1f} s"


def _rate(rate: float, unit: str) -> str:
    if rate >= 1:
        return f"{rate:.3g} {unit}/s"
    return f"{1 / rate:.3g} s/{unit[:-1] if unit.endswith('s') else unit}"


def _write(text: str, stream) -> None:
    """One line on ``stream``, clearing and redrawing any open bar around it."""
    if _OPEN:
        from tqdm import tqdm

        tqdm.write(text, file=stream)
    else:
        print(text, file=stream, flush=True)


def note(text: str, enabled: bool = True, stream=None) -> None:
    """A progress message (one line on stderr) unless disabled; keeps an open bar intact."""
    if enabled:
        _write(text, sys.stderr if stream is None else stream)


def echo(text: str) -> None:
    """A result line on stdout (``print``) that keeps an open bar on stderr intact."""
    _write(text, sys.stdout)


def close_all() -> None:
    """Close every open bar (before an error or an interruption message)."""
    for p in list(_OPEN):
        p.close()


class Progress:
    """Progress of ``total`` units (runs, steps, cases) on stderr.

    Args:
      label: line prefix, e.g. ``"[monte carlo]"``.
      total: units in all.
      unit: plural name of a unit (``"runs"``).
      enabled: False: nothing is shown (the counts are still kept).
      warmup: leave the first computed update out of the rate (it includes compilation).
      initial: units already done before this ``Progress`` (not timed).
      stream: default ``sys.stderr`` (at construction).
      elapsed: seconds the work of the first update had run before this ``Progress``
        was made (for a loop that makes it at its first report).
    """

    def __init__(
        self,
        label: str,
        total: int,
        unit: str,
        *,
        enabled: bool = True,
        warmup: bool = True,
        initial: int = 0,
        stream=None,
        elapsed: float = 0.0,
    ):
        self.label, self.total, self.unit = label, int(total), unit
        self.enabled, self.warmup = bool(enabled), warmup
        self.stream = sys.stderr if stream is None else stream
        self.done = int(initial)
        self.n_timed, self.t_timed, self.n_computed = 0, 0.0, 0
        self._last = time.perf_counter() - elapsed
        self._bar = None
        if self.enabled and _is_tty(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.done,
                desc=label,
                unit=unit,
                file=self.stream,
                bar_format=_BAR_FORMAT,
                dynamic_ncols=True,
            )
            _OPEN.append(self)

    @property
    def rate(self) -> float | None:
        """Units per second of the timed (computed, after warm-up) updates; None before."""
        return self.n_timed / self.t_timed if self.n_timed and self.t_timed > 0 else None

    def update(self, n: int = 1, computed: bool = True, note: str = "") -> None:
        """``n`` more units done; ``computed`` False for work loaded from disk (not timed).
        ``note`` is shown with the counts (e.g. ``"chunk 2/4"``)."""
        now = time.perf_counter()
        interval, self._last = now - self._last, now
        self.done += n
        first = False
        if computed and n:
            self.n_computed += 1
            first = self.warmup and self.n_computed == 1
            if not first:
                self.n_timed += n
                self.t_timed += interval
        if not self.enabled:
            return
        timing = []
        rate = self.rate
        if rate is not None:
            timing.append(_rate(rate, self.unit))
            if self.done < self.total:
                timing.append(f"ETA {_seconds((self.total - self.done) / rate)}")
        elif first:
            timing.append(f"{_seconds(interval)} with compilation")
        if self._bar is not None:
            self._bar.set_postfix_str(", ".join(([note] if note else []) + timing), refresh=False)
            self._bar.update(n)
            if not n:
                self._bar.refresh()
            return
        line = f"{self.label} {self.done}/{self.total} {self.unit}"
        line += (f" ({note})" if note else "") + "".join(f", {t}" for t in timing)
        print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar (a no-op for plain lines); idempotent."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self in _OPEN:
            _OPEN.remove(self)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def shared(label: str, total: int, unit: str, *, new: bool = False, **kwargs) -> Progress:
    """The ``Progress`` of ``label`` kept between calls, for a loop that reports through a
    function without state of its own; a new one (``Progress(label, total, unit,
    **kwargs)``) when ``new`` or when none is kept."""
    bar = _SHARED.get(label)
    if new or bar is None:
        if bar is not None:
            bar.close()
        bar = _SHARED[label] = Progress(label, total, unit, **kwargs)
    return bar


def estimate_run_seconds(gains, cfg, **simulate_kwargs) -> float:
    """Estimated wall time of ``simulate(gains, cfg, **simulate_kwargs)``, compilation
    included, from the same loop run for ``CALIBRATION_STEPS`` control periods twice (the
    first call's extra time is the compilation, the second gives the time per period)."""
    from heli_jax.rollout import simulate

    n = min(CALIBRATION_STEPS, cfg.n_steps)
    short = dataclasses.replace(cfg, t_final=n * cfg.dt)
    times = []
    for _ in range(2):
        start = time.perf_counter()
        simulate(gains, short, **simulate_kwargs).x.block_until_ready()
        times.append(time.perf_counter() - start)
    compile_s = max(times[0] - times[1], 0.0)
    return compile_s + times[1] / n * cfg.n_steps


def announce_run(label: str, gains, cfg, *, runs: int = 1, enabled: bool = True, **kwargs):
    """Before ``runs`` compiled runs of ``cfg`` with a long horizon (more than
    ``LONG_RUN_STEPS`` plant steps): one line on stderr with their estimated time
    (``estimate_run_seconds``). Returns the estimate in s, or None (short horizon, or
    disabled: then nothing is run)."""
    if not enabled or cfg.n_steps * cfg.n_substeps <= LONG_RUN_STEPS:
        return None
    seconds = runs * estimate_run_seconds(gains, cfg, **kwargs)
    what = "a run" if runs == 1 else f"{runs} runs"
    note(
        f"{label} {what} of {cfg.n_steps} control periods ({cfg.t_final:g} s): about "
        f"{_seconds(seconds)} (estimated from a {min(CALIBRATION_STEPS, cfg.n_steps)}-period "
        "calibration run; no progress is shown during a compiled run)"
    )
    return seconds
