"""The heli-jax error boundary: every error a user can cause is one stderr line
``heli-jax: error: ...`` and exit status 2, found before anything is written; an interruption
is one line and status 130; every command claims its --out folder and refuses the folder
of another command or configuration."""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_cli import undrawn_figures

import heli_jax.cli as cli
from heli_jax.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY_MC = ["--runs", "4", "--t-final", "0.05", "--quiet"]


def _one_error_line(capsys, *matches) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n") and "Traceback" not in err, err
    assert lines[0].startswith("heli-jax: error: "), err
    for match in matches:
        assert match in lines[0], err
    return lines[0]


def _listing(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes."""
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- checked before writing


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["paper", "--gain", "k=nan"], "gains.k=nan"),
        (["paper", "--preset", "hardware", "--gain", "b1=-1"], "gains.b1"),
        (["simulate", "--gain", "q=nan"], "gains.q"),
        (["montecarlo", "--gain", "K2=nan", *TINY_MC], "gains.K2=nan"),
        (["montecarlo", "--sweep", "0.1,0.1", *TINY_MC], "level_0100"),
        (["montecarlo", "--sweep", "0.1,0.1004", *TINY_MC], "level_0100"),
        (["montecarlo", "--sweep", "0,inf", *TINY_MC], "sweep_levels"),
        (["montecarlo", "--sweep", "0,nan", *TINY_MC], "sweep_levels"),
        (["montecarlo", "--sweep", "0,12", *TINY_MC], "sweep_levels"),
        (["montecarlo", "--sweep", "0.1", "--sweep-runs", "0", *TINY_MC], "sweep_runs"),
        (["montecarlo", "--seed", "99999999999999999999", *TINY_MC], "seed="),
        (["montecarlo", "--chunk-size", "99999999999999999999", *TINY_MC], "chunk_size"),
        (["montecarlo", "--controller", "lqr", "--compare", *TINY_MC], "controller"),
        (["montecarlo", "--x0-fraction", "inf", *TINY_MC], "x0_fraction"),
    ],
)
def test_bad_input_is_refused_before_anything_is_written(argv, match, tmp_path, capsys):
    """``paper --gain k=nan`` wrote fig2_hysteresis.png and metadata.json before failing,
    ``montecarlo --gain K2=nan`` left an empty folder, ``--sweep 0.1,0.1`` failed after the
    main study and ``--sweep 0,inf`` was an OverflowError traceback."""
    out = tmp_path / "o"
    assert main([argv[0], "--out", str(out), *argv[1:]]) == 2
    _one_error_line(capsys, match)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_a_bad_tuning_config_is_refused_before_the_folder_is_made(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text("[optimiser]\nsteps = 0\n")
    out = tmp_path / "o"
    assert main(["tune", "--config", str(config), "--out", str(out)]) == 2
    _one_error_line(capsys, "steps")
    assert not out.exists()


# ---------------------------------------------------------------- --out on the file system


def test_out_is_an_existing_file(tmp_path, capsys):
    path = tmp_path / "results"
    path.write_text("mine\n")
    assert main(["simulate", "--out", str(path), "--t-final", "0.01"]) == 2
    _one_error_line(capsys, str(path), "existing file")
    assert path.read_text() == "mine\n" and sorted(tmp_path.iterdir()) == [path]


def test_out_lies_under_a_file(tmp_path, capsys):
    path = tmp_path / "results"
    path.write_text("mine\n")
    assert main(["montecarlo", "--out", str(path / "mc"), *TINY_MC]) == 2
    _one_error_line(capsys, str(path / "mc"), str(path))
    assert path.read_text() == "mine\n" and sorted(tmp_path.iterdir()) == [path]


@pytest.mark.skipif(not Path("/proc/1").is_dir(), reason="needs Linux /proc")
def test_out_in_a_folder_nobody_may_write(capsys):
    """/proc/1 cannot be written, not even by root."""
    assert main(["paper", "--out", "/proc/1/heli_out", "--t-final", "0.01"]) == 2
    _one_error_line(capsys, "/proc/1/heli_out", "permission denied")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root may write anywhere")
def test_out_in_a_read_only_folder(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        assert main(["tune", "--config", "x.toml", "--out", str(folder / "t")]) == 2
        _one_error_line(capsys, str(folder / "t"), "permission denied")
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o700)


@pytest.mark.parametrize(
    "error",
    [
        FileExistsError(17, "File exists", "/data/a"),
        NotADirectoryError(20, "Not a directory", "/data/a/b"),
        PermissionError(13, "Permission denied", "/data/c"),
        IsADirectoryError(21, "Is a directory", "/data/d"),
    ],
)
def test_a_file_system_error_during_a_command_is_one_line_naming_the_path(
    error, tmp_path, capsys, monkeypatch
):
    def fail(args):
        raise error

    monkeypatch.setattr(cli, "_run_simulate", fail)
    assert main(["simulate", "--out", str(tmp_path / "o")]) == 2
    line = _one_error_line(capsys, error.filename, error.strerror)
    assert "Errno" not in line


@pytest.mark.parametrize(
    "error",
    [OverflowError("int too large to convert"), MemoryError(), ValueError("two\nlines")],
)
def test_other_user_errors_are_one_line(error, tmp_path, capsys, monkeypatch):
    def fail(args):
        raise error

    monkeypatch.setattr(cli, "_run_paper", fail)
    assert main(["paper", "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys)


# ---------------------------------------------------------------- interruption, usage


@pytest.mark.parametrize(
    ("command", "argv", "line"),
    [
        ("_run_paper", ["paper"], "heli-jax: interrupted"),
        ("_run_simulate", ["simulate"], "heli-jax: interrupted"),
        ("_run_montecarlo", ["montecarlo"], "heli-jax: interrupted; resume with --resume"),
        (
            "_run_tune",
            ["tune", "--config", "c.toml"],
            "heli-jax: interrupted; resume with --resume",
        ),
    ],
)
def test_an_interruption_is_one_line_and_status_130(
    command, argv, line, tmp_path, capsys, monkeypatch
):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, command, interrupted)
    assert main([*argv, "--out", str(tmp_path / "o")]) == 130
    assert capsys.readouterr().err == line + "\n"


def test_a_bare_command_prints_the_usage_and_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "heli_jax.cli"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("usage: heli-jax") and "Traceback" not in proc.stderr


def test_the_help_has_a_plain_description(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "``" not in text and "2-DOF helicopter" in text
    assert {"paper", "simulate", "montecarlo", "tune"} <= set(text.replace(",", " ").split())


@pytest.mark.slow
def test_sigint_during_a_study_then_resume_gives_the_uninterrupted_summary(tmp_path):
    """SIGINT after the first of two chunks: exit 130 with one line naming --resume; then
    --resume finishes the study with a summary.csv equal, byte for byte, to that of a run
    without interruption."""
    argv = ["montecarlo", "--runs", "32", "--chunk-size", "16", "--t-final", "4", "--quiet"]
    command = [sys.executable, "-m", "heli_jax.cli", *argv]
    env = {**os.environ, "HELI_JAX_DEVICES": "1"}

    def start(out, *extra):
        return subprocess.Popen(
            [*command, "--out", str(out), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=tmp_path,
        )

    out = tmp_path / "cut"
    first_chunk = out / "study" / "chunks" / "chunk_00000.npz"
    whole = start(tmp_path / "whole")  # alongside, the same study without interruption
    proc = start(out)
    try:
        deadline = time.monotonic() + 300
        while not first_chunk.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, "the study ended before its first chunk was seen"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
        whole_err = whole.communicate(timeout=300)[1]
    finally:
        for p in (proc, whole):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert whole.returncode == 0, whole_err
    assert proc.returncode == 130, stderr
    assert stderr == "heli-jax: interrupted; resume with --resume\n" and stdout == ""
    assert not (out / "study" / "summary.csv").exists()

    resumed = start(out, "--resume")
    resumed_err = resumed.communicate(timeout=300)[1]
    assert resumed.returncode == 0, resumed_err
    summary = (out / "study" / "summary.csv").read_bytes()
    assert summary == (tmp_path / "whole" / "study" / "summary.csv").read_bytes()


# ---------------------------------------------------------------- folders of other commands


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """A montecarlo, a simulate and a paper folder (tiny runs; their figures not drawn)."""
    root = tmp_path_factory.mktemp("folders")
    made = {
        "montecarlo": ["montecarlo", *TINY_MC],
        "simulate": ["simulate", "--t-final", "0.01"],
        "paper": ["paper", "--t-final", "0.4"],  # test_cli.py's horizon: shared programs
    }
    with pytest.MonkeyPatch.context() as patch:
        undrawn_figures(patch)
        for name, argv in made.items():
            assert main([argv[0], "--out", str(root / name), *argv[1:]]) == 0
    return root


REFUSED = {
    "montecarlo": ["montecarlo", *TINY_MC],
    "montecarlo --resume": ["montecarlo", *TINY_MC, "--resume"],
    "simulate": ["simulate", "--t-final", "0.01"],
    "paper": ["paper", "--t-final", "0.4"],
    "tune": ["tune", "--config", str(ROOT / "tuning" / "configs" / "robust.toml")],
    "falsify": ["falsify", "--t-final", "0.05", "--budget-runs", "40", "--starts", "2"],
    "sensitivity": ["sensitivity", "--t-final", "0.05", "--n", "2", "--n-gradient", "2"],
}


@pytest.mark.parametrize(
    ("owner", "intruder"),
    [
        (owner, intruder)
        for owner in ("montecarlo", "simulate", "paper")
        for intruder in REFUSED
        if intruder.split()[0] != owner  # the same command: the configuration tests
    ],
)
def test_the_folder_of_another_command_is_refused_untouched(owner, intruder, folders, capsys):
    """``simulate --out <a montecarlo folder>`` overwrote that study's metadata.json;
    ``paper`` and ``montecarlo`` into a ``simulate`` folder mixed their files."""
    folder = folders / owner
    before = _listing(folder)
    argv = REFUSED[intruder]
    capsys.readouterr()
    assert main([argv[0], "--out", str(folder), *argv[1:]]) == 2
    _one_error_line(capsys, str(folder), f"heli-jax {owner}", f"not of heli-jax {argv[0]}")
    assert _listing(folder) == before


def test_the_same_command_with_another_configuration_is_refused(folders, capsys):
    for name, argv in (
        ("simulate", ["simulate", "--t-final", "0.02"]),
        ("paper", ["paper", "--t-final", "0.02"]),
        ("paper", ["paper", "--t-final", "0.4", "--preset", "hardware"]),
        ("montecarlo", ["montecarlo", *TINY_MC, "--seed", "5"]),
        ("montecarlo", ["montecarlo", *TINY_MC, "--seed", "5", "--resume"]),
    ):
        folder = folders / name
        before = _listing(folder)
        capsys.readouterr()
        assert main([argv[0], "--out", str(folder), *argv[1:]]) == 2, argv
        _one_error_line(capsys, str(folder), "another")
        assert _listing(folder) == before


def test_the_same_command_and_configuration_is_accepted(folders, capsys, monkeypatch):
    """simulate rewrites its identical results; montecarlo needs --resume."""
    undrawn_figures(monkeypatch)
    assert main(["simulate", "--out", str(folders / "simulate"), "--t-final", "0.01"]) == 0
    mc = ["montecarlo", "--out", str(folders / "montecarlo"), *TINY_MC]
    capsys.readouterr()
    assert main(mc) == 2
    _one_error_line(capsys, "--resume")
    assert main([*mc, "--resume"]) == 0
    marker = json.loads((folders / "montecarlo" / ".heli_jax").read_text())
    assert marker["command"] == "montecarlo" and marker["config"]["n_runs"] == 4


def test_a_folder_with_other_files_is_refused_an_empty_one_accepted(tmp_path, capsys):
    full, empty = tmp_path / "full", tmp_path / "empty"
    full.mkdir()
    empty.mkdir()
    (full / "notes.txt").write_text("mine\n")
    assert main(["simulate", "--out", str(full), "--t-final", "0.01"]) == 2
    _one_error_line(capsys, str(full), "not empty")
    assert sorted(p.name for p in full.iterdir()) == ["notes.txt"]
    assert main(["simulate", "--out", str(empty), "--t-final", "0.01"]) == 0
    assert (empty / "trajectory.npz").exists()


def test_a_folder_left_by_a_write_killed_before_its_rename_is_claimed(tmp_path, capsys):
    """A process killed inside ``atomic_write_bytes`` of the folder's first file (its
    marker) leaves only the temporary ``.NAME.XXXX.tmp``: the folder is still empty for
    the next run, which removes the temporary; a real hidden file still counts."""
    out = tmp_path / "out"
    out.mkdir()
    (out / ".heli_jax.k3j_x9.tmp").write_text('{"comm')
    assert main(["simulate", "--out", str(out), "--t-final", "0.01"]) == 0
    assert not list(out.glob("*.tmp")) and (out / "trajectory.npz").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / ".notes").write_text("mine\n")
    assert main(["simulate", "--out", str(other), "--t-final", "0.01"]) == 2
    _one_error_line(capsys, str(other), "not empty")


# ---------------------------------------------------------------- labels and units


def test_report_md_gives_units_and_sat_time_in_seconds(folders):
    report = (folders / "montecarlo" / "report.md").read_text()
    assert "time at the voltage limit (fraction of the horizon)" in report
    assert "## Columns of summary.csv" in report
    assert "`sat_time` (s)" in report and "`rms_z1`, `max_abs_z1` (rad)" in report
    header = (folders / "montecarlo" / "study" / "summary.csv").read_text().splitlines()[0]
    for column in header.split(","):  # every column is described
        base = column.removesuffix("_pitch").removesuffix("_yaw")
        name = base.split(".", 1)[1] if "." in base else base
        assert f"`{name}`" in report or f"`{base.split('.')[0]}.*`" in report, column


def test_validate_labels_its_report_with_the_dtype_it_ran(tmp_path):
    spec = importlib.util.spec_from_file_location("validate", ROOT / "tuning" / "validate.py")
    validate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(validate)
    import heli_jax as hj

    config = tmp_path / "c.toml"
    config.write_text("[simulation]\nt_final = 0.05\ndtype = 'float64'\n")
    hj.save_gains(tmp_path / "g.json", hj.Gains())
    out = tmp_path / "v"
    argv = ["--gains", str(tmp_path / "g.json"), "--config", str(config), "--runs", "4"]
    validate.main([*argv, "--seed", "7", "--out", str(out), "--dtype", "float32", "--quiet"])
    text = (out / "validation.md").read_text()
    assert "float32" in text and "float64" not in text
