"""``heli-jax falsify`` and ``heli-jax sensitivity`` resume after a kill, as ``montecarlo``
and ``tune`` do: a run stopped part-way (in-process: a ``KeyboardInterrupt`` raised right
after its k-th chunk or search state is written, the state of a process killed then),
then resumed with ``--resume``, ends with the files of an uninterrupted run, bitwise
(``metadata.json`` and the figures aside). Without ``--resume`` the started folder is
refused, and a folder written by other code (another program fingerprint) is refused
with ``outputs.CODE_CHANGED``, every byte kept. The slow test kills the command
processes with SIGKILL instead."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj
from heli_jax import chunked, cli
from heli_jax.outputs import CODE_CHANGED

search = importlib.import_module("heli_jax.worst_case")  # the module (hj.worst_case: its function)

# the shapes of the hardening tests' runs (tests/test_hardening.py): their programs
FALSIFY = ["falsify", "--t-final", "0.05", "--budget-runs", "40", "--starts", "2", "--sample", "8"]
FALSIFY += ["--patience", "1"]  # both starts restart after step 1: the resume carries it
SENSITIVITY = ["sensitivity", "--t-final", "0.05", "--n", "2", "--n-gradient", "2"]


def _results(out: Path) -> dict:
    """Every file of a finished run but ``metadata.json`` and the figures: bytes."""
    return {
        p.relative_to(out): p.read_bytes()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.suffix != ".png" and p.name != "metadata.json"
    }


def _files(out: Path) -> dict:
    return {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _stop_after(monkeypatch, module, name: str, k: int) -> None:
    """``module.name`` (a writer) raises ``KeyboardInterrupt`` right after its k-th write:
    the folder a process killed there leaves."""
    write, count = getattr(module, name), [0]

    def stopping(*args, **kwargs):
        write(*args, **kwargs)
        count[0] += 1
        if count[0] == k:
            raise KeyboardInterrupt

    monkeypatch.setattr(module, name, stopping)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The folders of an uninterrupted falsify and sensitivity run."""
    root = tmp_path_factory.mktemp("uninterrupted")
    for argv in (FALSIFY, SENSITIVITY):
        assert cli.main([*argv, "--out", str(root / argv[0])]) == 0
    return root


@pytest.mark.parametrize(
    ("argv", "writer", "k"),
    [
        (FALSIFY, (search, "_save_search"), 2),  # the sample and step 1 of 2 done
        (SENSITIVITY, (chunked, "_save_chunk"), 1),  # the design done, the DGSM sample not
    ],
    ids=["falsify", "sensitivity"],
)
def test_a_stopped_run_resumes_to_the_files_of_an_uninterrupted_one(
    argv, writer, k, uninterrupted, tmp_path, monkeypatch, capsys
):
    out = tmp_path / argv[0]
    with monkeypatch.context() as patch:
        _stop_after(patch, *writer, k)
        assert cli.main([*argv, "--out", str(out)]) == 130
    assert capsys.readouterr().err == "heli-jax: interrupted; resume with --resume\n"
    stopped = _files(out)
    assert cli.main([*argv, "--out", str(out)]) == 2  # started: refused without --resume
    assert "--resume" in capsys.readouterr().err and _files(out) == stopped
    assert cli.main([*argv, "--out", str(out), "--resume"]) == 0
    assert _results(out) == _results(uninterrupted / argv[0])
    assert cli.main([*argv, "--out", str(out), "--resume"]) == 0  # a finished run: the same
    assert _results(out) == _results(uninterrupted / argv[0])


def test_a_search_resumes_from_the_previous_state_when_the_last_is_corrupt(
    uninterrupted, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "falsify"
    with monkeypatch.context() as patch:
        _stop_after(patch, search, "_save_search", 2)
        assert cli.main([*FALSIFY, "--out", str(out)]) == 130
    state = out / "state.npz"
    state.write_bytes(state.read_bytes()[:100])  # truncated
    capsys.readouterr()
    assert cli.main([*FALSIFY, "--out", str(out), "--resume"]) == 0
    assert "resuming from state.prev.npz (step 0)" in capsys.readouterr().err
    assert _results(out) == _results(uninterrupted / "falsify")


def test_a_search_stopped_in_its_first_sample_resumes_from_its_chunks(tmp_path, monkeypatch):
    """The library call, a first sample of two chunks (of the command's batch of 16 runs):
    stopped after the first."""
    cfg = hj.SimConfig(t_final=0.05)  # the command's loop
    kwargs = {"budget_runs": 60, "starts": 2, "sample": 32, "chunk": 16}
    want = hj.worst_case(None, cfg, **kwargs, out_dir=tmp_path / "whole")
    out = tmp_path / "stopped"
    with monkeypatch.context() as patch:
        _stop_after(patch, chunked, "_save_chunk", 1)
        with pytest.raises(KeyboardInterrupt):
            hj.worst_case(None, cfg, **kwargs, out_dir=out)
    assert [p.name for p in (out / "chunks").iterdir()] == ["chunk_00000.npz"]
    assert not (out / "state.npz").exists()
    found = hj.worst_case(None, cfg, **kwargs, out_dir=out, resume=True)
    assert found.history == want.history and found.robustness == want.robustness
    np.testing.assert_array_equal(found.xi, want.xi)
    assert _results(out) == _results(tmp_path / "whole")


@pytest.mark.parametrize(
    ("argv", "spec"), [(FALSIFY, "search.json"), (SENSITIVITY, "study.json")], ids=["f", "s"]
)
def test_a_folder_of_other_code_is_refused_every_byte_kept(
    argv, spec, uninterrupted, tmp_path, capsys
):
    """A folder whose spec holds another program fingerprint (written by other code)."""
    out = tmp_path / argv[0]
    shutil.copytree(uninterrupted / argv[0], out)
    held = json.loads((out / spec).read_text())
    (out / spec).write_text(json.dumps(held | {"program": "0" * 16}))
    before = _files(out)
    assert cli.main([*argv, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert CODE_CHANGED in err and err.count("\n") == 1
    assert _files(out) == before


def _start(argv, out: Path, resume: bool, cwd: Path) -> subprocess.Popen:
    command = [sys.executable, "-m", "heli_jax.cli", *argv, "--out", str(out)]
    return subprocess.Popen(
        command + (["--resume"] if resume else []),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env={**os.environ, "HELI_JAX_DEVICES": "1"},
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "written"),
    [
        (
            ["falsify", "--t-final", "0.5", "--budget-runs", "200", "--starts", "2"],
            "state.npz",
        ),
        (
            ["sensitivity", "--t-final", "0.5", "--n", "32", "--n-gradient", "64"],
            "chunks/chunk_*.npz",
        ),
    ],
    ids=["falsify", "sensitivity"],
)
def test_a_killed_command_resumes_to_the_files_of_an_uninterrupted_one(argv, written, tmp_path):
    """SIGKILL once the command's first checkpoint (``written``: a state, a chunk) is
    written, then ``--resume``."""
    whole = _start(argv, tmp_path / "whole", False, tmp_path)
    stderr = whole.communicate(timeout=600)[1]
    assert whole.returncode == 0, stderr
    out = tmp_path / "killed"
    proc = _start(argv, out, False, tmp_path)
    deadline = time.monotonic() + 600
    while not any(out.glob(written)):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    resumed = _start(argv, out, True, tmp_path)
    stderr = resumed.communicate(timeout=600)[1]
    assert resumed.returncode == 0, stderr
    assert _results(out) == _results(tmp_path / "whole")
