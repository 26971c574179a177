"""The heli-jax command line: outputs of each command, and one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from heli_jax.cli import main


def _fails_cleanly(argv, capsys, match):
    """Exit status 2, exactly one line on stderr naming the problem, no traceback."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("heli-jax: error: ") and match in err, err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["simulate", "--dt", "0"], "dt"),
        (["simulate", "--t-final", "0.0015"], "t_final"),
        (["simulate", "--controller", "pid"], "controller"),
        (["simulate", "--gain", "q=-0.1"], "q"),
        (["simulate", "--gain", "nope=1"], "nope"),
        (["simulate", "--gain", "k"], "NAME=VALUE"),
        (["simulate", "--x0", "0.5,0,0,0"], "x0"),
        (["simulate", "--u-max", "-3"], "u_max"),
        (["simulate", "--x0", "a,b"], "numbers"),
        (["simulate", "--gain", "k=a"], "numbers"),
        (["montecarlo", "--runs", "0"], "n_runs"),
        (["montecarlo", "--uncertainty", "-0.2"], "plant"),
        (["montecarlo", "--runs", "4", "--sweep", "-1"], "sweep_levels"),
        (["paper", "--dtype", "float16"], "dtype"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, match, capsys, tmp_path):
    _fails_cleanly([*argv[:1], "--out", str(tmp_path / "o"), *argv[1:]], capsys, match)
    assert not (tmp_path / "o" / "metadata.json").exists()  # nothing written


def test_missing_command_is_one_line(capsys):
    assert main([]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_simulate_writes_trajectory_figure_metrics_metadata(tmp_path, capsys):
    out = tmp_path / "sim"
    argv = ["simulate", "--out", str(out), "--t-final", "0.5", "--u-max", "24"]
    assert main([*argv, "--gain", "k=40,45", "--gain", "b1=0.2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "metadata.json",
        "metrics.json",
        "trajectory.npz",
        "trajectory.png",
    ]
    with np.load(out / "trajectory.npz") as traj:
        assert traj["x"].shape == (501, 4)
        assert np.abs(traj["u"]).max() <= 24.0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["config"]["gains"]["k"] == [40.0, 45.0]
    assert meta["config"]["sim_config"]["u_max"] == 24.0
    assert meta["git_revision"] and meta["versions"]["jax"]


def test_montecarlo_into_a_folder_of_another_study_fails_cleanly(tmp_path, capsys):
    out = str(tmp_path / "mc")
    common = ["montecarlo", "--out", out, "--runs", "4", "--t-final", "0.05", "--quiet"]
    assert main([*common, "--seed", "1"]) == 0
    assert (tmp_path / "mc" / "report.md").exists()
    capsys.readouterr()
    _fails_cleanly([*common, "--seed", "2"], capsys, "another study")


def test_paper_command_writes_every_figure_and_table(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "--out", str(out), "--t-final", "0.4"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "fig2_hysteresis.png",
        "fig3_case1.png",
        "fig4_case2.png",
        "fig4b_case2_no_compensation.png",
        "fig9_case3.png",
        "fig8_error_comparison.png",
        "metrics.md",
        "metrics.json",
        "metadata.json",
    } <= names
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["cases"]) == {"case1", "case2", "case2b", "case3"}
    readings = metrics["case2_readings_against_case1"]
    traj = np.load(out / "trajectories.npz")
    for name in ("case2", "case2b"):  # recomputed from the saved trajectories
        t, u1, u = traj["case1_t"], traj["case1_u"], traj[f"{name}_u"]
        early = t < 2.0 - 1e-12
        du = np.abs(np.diff(u[early], axis=0)).mean(axis=0)
        du1 = np.abs(np.diff(u1[early], axis=0)).mean(axis=0)
        np.testing.assert_allclose(readings[name]["early_du"], du / du1, rtol=1e-12)


def test_console_script_error_has_no_traceback(tmp_path):
    """The installed entry point (run as a module here) turns a ValueError into one line."""
    proc = subprocess.run(
        [sys.executable, "-m", "heli_jax.cli", "simulate", "--out", str(tmp_path), "--dt", "-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "heli-jax: error: dt=-1.0 must be a positive number"
    ]
