"""Progress (heli_jax.progress): a tqdm bar on a terminal, plain lines otherwise, nothing when
quiet; all on stderr; rates and ETAs from computed work only (no "nan" for chunks loaded
from disk, the compilation left out of the first ETA)."""

import io
import re
import shutil

import pytest
from test_cli import undrawn_figures

from heli_jax import progress
from heli_jax.cli import main
from heli_jax.tuning.loop import _print_progress


class _Clock:
    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


@pytest.fixture
def clock(monkeypatch):
    fake = _Clock()
    monkeypatch.setattr(progress, "time", fake)
    return fake


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_plain_lines_time_computed_chunks_after_the_first(clock):
    """A chunk from disk: counted, no rate; the first computed chunk (compilation): its own
    time, no ETA; then the rate and ETA of the computed chunks after it."""
    out = io.StringIO()
    bar = progress.Progress("[monte carlo]", 64, "runs", stream=out)
    clock.now = 0.1
    bar.update(16, False, "chunk 1/4 from disk")
    clock.now = 10.1
    bar.update(16, True, "chunk 2/4")
    clock.now = 11.1
    bar.update(16, True, "chunk 3/4")
    clock.now = 12.1
    bar.update(16, True, "chunk 4/4")
    bar.close()
    assert out.getvalue().splitlines() == [
        "[monte carlo] 16/64 runs (chunk 1/4 from disk)",
        "[monte carlo] 32/64 runs (chunk 2/4), 10 s with compilation",
        "[monte carlo] 48/64 runs (chunk 3/4), 16 runs/s, ETA 1.0 s",
        "[monte carlo] 64/64 runs (chunk 4/4), 16 runs/s",
    ]


def test_without_warmup_every_unit_is_timed(clock):
    out = io.StringIO()
    with progress.Progress("[paper]", 4, "cases", stream=out, warmup=False) as bar:
        clock.now = 2.0
        bar.update(1, note="case1")
    assert out.getvalue() == "[paper] 1/4 cases (case1), 2 s/case, ETA 6.0 s\n"


def test_a_terminal_gets_a_tqdm_bar_and_notes_keep_it(clock):
    term = _Terminal()
    bar = progress.Progress("[monte carlo]", 64, "runs", stream=term)
    clock.now = 5.0
    bar.update(32, True, "chunk 1/2")
    progress.note("[robustness] a message", stream=term)
    clock.now = 6.0
    bar.update(32, True, "chunk 2/2")
    bar.close()
    text = term.getvalue()
    assert "%|" in text and "32/64" in text and "64/64" in text and "\r" in text
    assert "[robustness] a message\n" in text
    assert "nan" not in text and text.endswith("\n")
    assert progress._OPEN == []


def test_disabled_shows_nothing(clock, capsys):
    for stream in (io.StringIO(), _Terminal()):
        bar = progress.Progress("[x]", 3, "runs", enabled=False, stream=stream)
        bar.update(1)
        bar.update(2, False)
        bar.close()
        assert stream.getvalue() == ""
        assert bar.done == 3
    progress.note("hidden", enabled=False)
    assert capsys.readouterr() == ("", "")


def test_tune_progress_lines(clock, capsys):
    """One line per iteration on stderr; the first (compiling) iteration's time is its
    training wall time; the final validation row closes the bar."""
    steps, history = 3, []
    rows = [
        {"step": 0, "objective": 1.5, "validation": 2.0, "wall_s": 4.0},
        {"step": 1, "objective": 1.25, "n_clipped": 2, "wall_s": 4.5},
        {"step": 2, "objective": 1.0, "wall_s": 5.0},
        {"step": 3, "validation": 1.75, "wall_s": 5.0},
    ]
    for row, now in zip(rows, (4.0, 4.5, 5.0, 5.2), strict=True):
        clock.now = now
        history.append(row)
        _print_progress(row, steps, 0, history)
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        "[tune] 1/3 steps (objective 1.5, validation 2), 4.0 s with compilation",
        "[tune] 2/3 steps (objective 1.25, 2 runs clipped), 2 steps/s, ETA 0.5 s",
        "[tune] 3/3 steps (objective 1), 2 steps/s",
        "[tune] 3/3 steps (validation 1.75), 2 steps/s",
    ]


# ---------------------------------------------------------------- the commands


def test_montecarlo_progress_on_stderr_no_nan_and_quiet(tmp_path, capsys, monkeypatch):
    """A study's lines on stderr, a resumed one's, none with --quiet (its figures not
    drawn: what is checked here is on stderr)."""
    undrawn_figures(monkeypatch)
    out = tmp_path / "mc"
    argv = ["montecarlo", "--out", str(out), "--runs", "8", "--chunk-size", "4"]
    argv += ["--t-final", "0.05"]
    assert main(argv) == 0
    stdout, stderr = capsys.readouterr()
    assert len(stdout.splitlines()) == 1 and "runs failed" in stdout  # the result only
    lines = stderr.splitlines()
    assert lines[0] == "[robustness] study: 8 runs, controller proposed"
    assert len(lines) == 3 and lines[1].startswith("[monte carlo] 4/8 runs (chunk 1/2), ")
    assert lines[1].endswith("with compilation")
    assert re.fullmatch(r"\[monte carlo\] 8/8 runs \(chunk 2/2\), [\d.]+ (runs/s|s/run)", lines[2])

    # resumed: the first chunk from disk, the second computed
    (out / "study" / "chunks" / "chunk_00001.npz").unlink()
    for name in ("summary.csv", "results.npz", "metadata.json"):
        (out / "study" / name).unlink()
    assert main([*argv, "--resume"]) == 0
    stderr = capsys.readouterr().err
    assert "[monte carlo] 4/8 runs (chunk 1/2 from disk)\n" in stderr
    assert "nan" not in stderr.lower()

    # quiet: nothing on stderr
    shutil.rmtree(out)
    assert main([*argv, "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_a_long_simulate_announces_its_estimated_time(tmp_path, capsys, monkeypatch):
    """One line before the compiled run, from a calibration run (here "long" is made short)."""
    undrawn_figures(monkeypatch)
    argv = ["simulate", "--out", str(tmp_path / "short"), "--t-final", "0.2"]
    assert main(argv) == 0
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(progress, "LONG_RUN_STEPS", 100)
    monkeypatch.setattr(progress, "CALIBRATION_STEPS", 50)
    argv = ["simulate", "--out", str(tmp_path / "long"), "--t-final", "0.2"]
    assert main(argv) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    assert re.match(
        r"\[simulate\] a run of 200 control periods \(0\.2 s\): about [\d.]+ (s|min) "
        r"\(estimated from a 50-period calibration run",
        lines[0],
    ), lines


def test_paper_progress_per_case(tmp_path, capsys, monkeypatch):
    """The estimate line (its calibration the whole 400-period run of case 1: no other
    program), then a line per case."""
    undrawn_figures(monkeypatch)
    monkeypatch.setattr(progress, "LONG_RUN_STEPS", 5)
    monkeypatch.setattr(progress, "CALIBRATION_STEPS", 400)
    # test_cli.py's horizon: the same compiled programs
    assert main(["paper", "--out", str(tmp_path / "p"), "--t-final", "0.4"]) == 0
    stdout, stderr = capsys.readouterr()
    lines = stderr.splitlines()
    assert re.match(r"\[paper\] 4 runs of 400 control periods \(0\.4 s\): about ", lines[0])
    assert [re.match(r"\[paper\] (\d/4) cases \((case\w+)\)", x).groups() for x in lines[1:]] == [
        ("1/4", "case1"),
        ("2/4", "case2"),
        ("3/4", "case2b"),
        ("4/4", "case3"),
    ]
    assert "nan" not in stderr and "case1: " in stdout and "[paper]" not in stdout
