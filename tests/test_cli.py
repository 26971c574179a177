"""The heli-jax command line: outputs of each command, and one-line errors with exit status 2."""

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import beta

import heli_jax as hj
from heli_jax.cli import main


def _git_head():
    """HEAD of the tree holding the heli_jax sources, or None outside a git checkout."""
    source = Path(hj.__file__).resolve().parent
    proc = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=source, capture_output=True, text=True, timeout=30
    )
    return proc.stdout.strip() if proc.returncode == 0 else None


def check_metadata(path, seed):
    """metadata.json: the config, the seed, the package versions and the git revision of the
    source tree (HEAD, "-dirty" with uncommitted changes); returns it."""
    meta = json.loads(Path(path).read_text())
    assert {"config", "seed", "git_revision", "versions", "command"} <= set(meta)
    assert isinstance(meta["config"], dict) and meta["config"]
    assert meta["seed"] == seed
    assert meta["versions"]["jax"] and meta["versions"]["numpy"]
    head = _git_head()
    if head is None:
        assert meta["git_revision"] == "unknown"
    else:
        assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?", meta["git_revision"]), meta["git_revision"]
    return meta


def metrics_of(t, z1, u, t_steady):
    """trajectory_metrics' numbers recomputed in NumPy from saved arrays."""
    steady = t >= t_steady - 1e-12
    return {
        "max_abs_z1": np.abs(z1).max(axis=0),
        "rms_z1_steady": np.sqrt((z1[steady] ** 2).mean(axis=0)),
        "max_abs_u": np.abs(u).max(axis=0),
        "rms_u": np.sqrt((u**2).mean(axis=0)),
    }


def check_summary_csv(study_dir):
    """summary.csv of a study against its results.npz: one row per run, one column per
    scenario parameter / statistic axis (names derived here from the npz keys and shapes),
    every value equal to the npz's; returns the npz arrays."""
    study_dir = Path(study_dir)
    with np.load(study_dir / "results.npz") as d:
        arrays = {k: d[k] for k in d.files}
    n = len(arrays["index"])
    want = {"index": arrays["index"]}
    axes = ("pitch", "yaw")
    for key, value in arrays.items():
        group, _, field = key.partition(".")
        if group not in ("plant", "hysteresis", "summary"):
            continue
        name = field if group == "summary" else key
        if value.ndim == 1:
            want[name] = value
        else:
            assert value.shape == (n, 2), key
            want |= {f"{name}_{a}": value[:, j] for j, a in enumerate(axes)}
    for j, name in enumerate(("theta", "phi", "theta_dot", "phi_dot")):
        want[f"x0_{name}"] = arrays["x0"][:, j]
    want["in_assumptions"] = arrays["in_assumptions"].astype(int)
    with open(study_dir / "summary.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert len(body) == n and all(len(r) == len(header) for r in body)
    assert sorted(header) == sorted(want), set(header) ^ set(want)
    for j, name in enumerate(header):
        got = np.array([float(r[j]) for r in body])
        np.testing.assert_array_equal(got, np.asarray(want[name], float), err_msg=name)
    return arrays


def numpy_study_statistics(arrays, q, t_final):
    """Counts, failure probability with its Clopper-Pearson interval (scipy.stats.beta) and
    quantiles over the ok runs, from a study's per-run arrays (results.npz)."""
    status = arrays["summary.status"]
    n, k = len(status), int(np.count_nonzero(status))
    ok = status == 0
    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    upper = 1.0 if k == n else beta.ppf(0.95, k + 1, n - k)
    out = {
        "n_runs": n,
        "n_failed": k,
        "n_violations": int(np.sum(status == 1)),
        "n_non_finite": int(np.sum(status == 2)),
        "n_outside_assumptions": int(np.sum(~arrays["in_assumptions"].astype(bool))),
        "p_fail": k / n,
        "p_fail_ci95": [lo, hi],
        "p_fail_upper95_one_sided": upper,
    }
    per_run = {
        "rms_z1": arrays["summary.rms_z1"],
        "rms_z1_over_q": arrays["summary.rms_z1"] / q,
        "max_abs_z1_over_q": arrays["summary.max_abs_z1"] / q,
        "max_abs_u": arrays["summary.max_abs_u"],
        "rms_u": arrays["summary.rms_u"],
        "sat_fraction": arrays["summary.sat_time"] / t_final,
    }
    for key, v in per_run.items():
        out[key] = np.quantile(v[ok], [0.05, 0.5, 0.95], axis=0) if ok.any() else None
    return out


def check_statistics(got, want):
    """A study_statistics dict (as read from JSON) against numpy_study_statistics."""
    for key, value in want.items():
        if value is None or isinstance(value, int):
            assert got[key] == value, key
        else:
            np.testing.assert_allclose(got[key], value, rtol=1e-12, atol=1e-300, err_msg=key)


def undrawn_figures(monkeypatch):
    """Figures made but not drawn, for the tests of what a command prints, claims or refuses:
    ``save_figure`` (of ``heli_jax.plotting``, ``paper`` and ``robustness``) closes each
    figure and writes an empty file in its place. Drawing is most of the time of a short
    command; the figures themselves are checked by the output tests (this file's,
    ``test_cli_runs.py``'s, ``test_atomic_figures.py``)."""
    from heli_jax import paper, plotting, robustness
    from heli_jax.outputs import atomic_write_bytes

    def save_undrawn(fig, path):
        plotting.pyplot().close(fig)
        atomic_write_bytes(path, b"")

    for module in (plotting, paper, robustness):
        monkeypatch.setattr(module, "save_figure", save_undrawn)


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
    """The files of a simulate run, read back: the trajectory is that of hj.simulate with the
    command line's gains and limit, metrics.json holds its statistics (recomputed here from
    trajectory.npz, steady window = second half), metadata.json the config."""
    out = tmp_path / "sim"
    argv = ["simulate", "--out", str(out), "--t-final", "0.5", "--u-max", "24"]
    assert main([*argv, "--gain", "k=40,45", "--gain", "b1=0.2"]) == 0
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "metadata.json",
        "metrics.json",
        "trajectory.npz",
        "trajectory.png",
    ]
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out / "trajectory.npz") as d:
        traj = {k: d[k] for k in d.files}
    fields = set(hj.Trajectory._fields) - {"records"}
    assert set(traj) == fields | {"W_hat_norm", "varpi_hat", "omega_hat"}  # records by name
    assert traj["x"].shape == (501, 4)
    assert np.abs(traj["u"]).max() <= 24.0
    assert np.any(np.abs(traj["u"]) == 24.0)  # the limit is active
    want = hj.simulate(hj.Gains(k=(40.0, 45.0), b1=0.2), hj.SimConfig(t_final=0.5, u_max=24.0))
    for name in ("t", "x", "z1", "u", "u_act", "status", "t_fail"):
        np.testing.assert_array_equal(traj[name], np.asarray(getattr(want, name)), err_msg=name)

    metrics = json.loads((out / "metrics.json").read_text())
    numpy = metrics_of(traj["t"], traj["z1"], traj["u"], t_steady=0.25)
    for name, value in numpy.items():
        np.testing.assert_allclose(metrics[name], value, rtol=1e-12, err_msg=name)
    assert metrics["status"] == int(traj["status"]) == 0
    assert metrics["status_text"] == "ok" and metrics["t_fail"] is None

    meta = check_metadata(out / "metadata.json", seed=None)
    assert meta["config"]["gains"]["k"] == [40.0, 45.0]
    assert meta["config"]["gains"]["b1"] == 0.2
    assert meta["config"]["gains"]["K2"] == [60.0, 60.0]  # the default where not overridden
    assert meta["config"]["sim_config"]["u_max"] == 24.0
    assert meta["config"]["sim_config"]["t_final"] == 0.5
    assert meta["config"]["sim_config"]["controller"] == "proposed"
    assert meta["config"]["x0"] == [0.0, 0.0, 0.0, 0.0]


def test_montecarlo_into_a_folder_of_another_study_fails_cleanly(tmp_path, capsys, monkeypatch):
    """A study's files read back (its figures not drawn: ``test_cli_runs.py`` draws them),
    then another study into its folder: one line, exit 2."""
    undrawn_figures(monkeypatch)
    out = str(tmp_path / "mc")
    common = ["montecarlo", "--out", out, "--runs", "4", "--t-final", "0.05", "--quiet"]
    assert main([*common, "--seed", "1"]) == 0
    mc = tmp_path / "mc"
    arrays = check_summary_csv(mc / "study")
    assert len(arrays["index"]) == 4
    np.testing.assert_array_equal(arrays["summary.sat_time"], 0.0)  # ideal preset: no limit
    check_metadata(mc / "metadata.json", seed=1)
    meta = check_metadata(mc / "study" / "metadata.json", seed=1)
    assert meta["config"]["n_runs"] == 4 and meta["config"]["sim_config"]["t_final"] == 0.05
    stats = json.loads((mc / "robustness.json").read_text())["main"]
    check_statistics(stats, numpy_study_statistics(arrays, hj.Gains().q, 0.05))
    report = (mc / "report.md").read_text()
    assert f"runs: 4; output-constraint violations: {stats['n_violations']}" in report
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
    for name in names:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["cases"]) == {"case1", "case2", "case2b", "case3"}
    readings = metrics["case2_readings_against_case1"]
    with np.load(out / "trajectories.npz") as d:
        traj = {k: d[k] for k in d.files}
    controllers = {"case1": "proposed", "case2": "no_hysteresis_comp"}
    controllers |= {"case2b": "no_compensation", "case3": "adaptive"}
    for name, controller in controllers.items():  # each case is its controller's run
        want = hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.4, controller=controller))
        np.testing.assert_array_equal(traj[f"{name}_z1"], np.asarray(want.z1), err_msg=name)
        numpy = metrics_of(traj[f"{name}_t"], traj[f"{name}_z1"], traj[f"{name}_u"], 0.2)
        for key, value in numpy.items():
            got = metrics["cases"][name][key]
            np.testing.assert_allclose(got, value, rtol=1e-12, err_msg=f"{name} {key}")
        assert metrics["cases"][name]["status"] == 0
    base = metrics_of(traj["case1_t"], traj["case1_z1"], traj["case1_u"], 0.2)["rms_z1_steady"]
    for name in ("case2", "case2b", "case3"):
        rms = metrics_of(traj[f"{name}_t"], traj[f"{name}_z1"], traj[f"{name}_u"], 0.2)
        np.testing.assert_allclose(
            metrics["rms_z1_steady_ratio_to_case1"][name], rms["rms_z1_steady"] / base, rtol=1e-12
        )
    for name in ("case2", "case2b"):  # recomputed from the saved trajectories
        t, u1, u = traj["case1_t"], traj["case1_u"], traj[f"{name}_u"]
        early = t < 2.0 - 1e-12
        du = np.abs(np.diff(u[early], axis=0)).mean(axis=0)
        du1 = np.abs(np.diff(u1[early], axis=0)).mean(axis=0)
        np.testing.assert_allclose(readings[name]["early_du"], du / du1, rtol=1e-12)
        np.testing.assert_allclose(readings[name]["early_du_volts"], du, rtol=1e-12)
        peak = np.abs(traj[f"{name}_z1"]).max(axis=0) / np.abs(traj["case1_z1"]).max(axis=0)
        np.testing.assert_allclose(readings[name]["max_abs_z1"], peak, rtol=1e-12)
    table = (out / "metrics.md").read_text()
    for name, controller in controllers.items():
        assert f"| {name} ({controller}) |" in table
    check_metadata(out / "metadata.json", seed=None)


def test_console_script_error_has_no_traceback(tmp_path):
    """The installed ``heli-jax`` entry point (the README's commands run it) turns a
    ValueError into one line. (``python -m heli_jax.cli``: ``test_cli_errors.py``.)"""
    heli_jax = Path(sys.executable).parent / "heli-jax"
    proc = subprocess.run(
        [str(heli_jax), "simulate", "--out", str(tmp_path), "--dt", "-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(r"heli-jax: error: dt=-1\.0 must be .*positive.*", lines[0]), lines[0]
