"""Second hardening round: a bad ``HELI_JAX_DEVICES``, a user's module that fails on import,
an option given without the one it needs, a misspelt key in a gains file, ``save_gains``
refusing what ``load_gains`` would refuse, and a corrupt study file: each a one-line
error naming the culprit (exit 2 on the command line), nothing written."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli import undrawn_figures
from test_cli_runs import TUNE_TOML

import heli_jax as hj
from heli_jax import cli
from heli_jax.montecarlo import load_study

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(capsys, name="heli-jax"):
    err = capsys.readouterr().err
    assert err.startswith(f"{name}: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("value", ["abc", "0", "-3", "2.5", "999999"])
def test_a_bad_device_count_is_refused_by_name(monkeypatch, value):
    """The rule itself, in-process: every process (the command, the script and a plain
    import of the subprocess test below) applies it when heli_jax is imported."""
    from heli_jax import devices

    monkeypatch.setenv("HELI_JAX_DEVICES", value)
    with pytest.raises(ValueError, match=re.escape(f"HELI_JAX_DEVICES='{value}' must be")):
        devices.default_device_count()
    monkeypatch.setenv("HELI_JAX_DEVICES", "3")
    assert devices.default_device_count() == 3


@pytest.mark.parametrize(
    "value",
    [
        "abc",
        pytest.param("0", marks=pytest.mark.slow),
        pytest.param("999999", marks=pytest.mark.slow),
    ],
)
def test_a_bad_device_count_is_one_line_in_the_cli_and_a_script_and_an_error_at_import(
    tmp_path, value
):
    """Slow for "0" and "999999": three processes each; their default counterparts are
    the "abc" case (the same boundary) and ``test_a_bad_device_count_is_refused_by_name``
    (the same rule for every value)."""
    env = {**os.environ, "HELI_JAX_DEVICES": value}
    for program in (
        [sys.executable, "-m", "heli_jax.cli", "simulate", "--out", str(tmp_path / "o")],
        [sys.executable, str(ROOT / "tuning" / "validate.py"), "--out", str(tmp_path / "v")],
    ):
        done = subprocess.run(program, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and f"HELI_JAX_DEVICES='{value}'" in lines[0], lines
    assert not (tmp_path / "o").exists() and not (tmp_path / "v").exists()
    done = subprocess.run(
        [sys.executable, "-c", "import heli_jax"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 1 and "ValueError: HELI_JAX_DEVICES" in done.stderr


@pytest.mark.parametrize(
    ("source", "says"),
    [
        ('raise RuntimeError("boom")\n', "importing 'mine' failed: RuntimeError: boom"),
        ("def f(:\n", "importing 'mine' failed: SyntaxError"),
        ("import sys\nsys.exit(7)\n", "importing 'mine' failed: SystemExit: 7"),
    ],
)
def test_a_user_module_that_fails_on_import_is_one_line(
    tmp_path, monkeypatch, capsys, source, says
):
    (tmp_path / "mine.py").write_text(source)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "mine", raising=False)
    for option in ("--controller", "--plant"):
        assert cli.main(["simulate", option, "mine:THING", "--out", "o"]) == 2
        err = _one_line_error(capsys)
        assert says in err and "='mine:THING'" in err, err
        assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match="relative module name"):
        hj.TuneConfig(optimiser=".mine:strategy")


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--sweep-runs", "4"], "--sweep-runs needs --sweep"),
        (["--num-processes", "2"], "--num-processes and --process-id need --coordinator"),
        (["--process-id", "0"], "--num-processes and --process-id need --coordinator"),
    ],
)
def test_an_option_without_the_one_it_needs_is_refused(tmp_path, capsys, argv, says):
    assert cli.main(["montecarlo", "--out", str(tmp_path / "o"), "--runs", "8", *argv]) == 2
    assert says in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_misspelt_keys_of_a_gains_file_are_named_with_the_nearest_one(tmp_path):
    hj.save_gains(tmp_path / "g.json", hj.Gains())
    doc = json.loads((tmp_path / "g.json").read_text())
    doc["controler"] = doc.pop("controller")
    (tmp_path / "a.json").write_text(json.dumps(doc))
    with pytest.raises(
        ValueError, match=r"unknown key 'controler' \(did you mean 'controller'\?\)"
    ):
        hj.load_gains(tmp_path / "a.json")
    doc = json.loads((tmp_path / "g.json").read_text())
    doc["gains"]["Gamma_W"] = 1.0
    (tmp_path / "b.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"unknown gain 'Gamma_W'.*did you mean 'Gamma_w'"):
        hj.load_gains(tmp_path / "b.json")


@pytest.mark.parametrize(
    ("gains", "info", "says"),
    [
        (hj.Gains()._replace(gamma=np.nan), None, "gamma=nan must be a finite number"),
        (hj.Gains()._replace(k=np.ones(3)), None, r"k=.* has shape \(3,\)"),
        (hj.Gains()._replace(k=np.array([-1.0, 1.0])), None, "k"),
        (hj.Gains(), {"x": object()}, "info is not JSON-able"),
    ],
)
def test_save_gains_refuses_what_load_gains_would_and_writes_nothing(tmp_path, gains, info, says):
    with pytest.raises(ValueError, match=says):
        hj.save_gains(tmp_path / "g.json", gains, info)
    assert not (tmp_path / "g.json").exists()


def test_save_gains_under_a_file_is_a_value_error_naming_it(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="cannot write gains file .*file/g.json"):
        hj.save_gains(tmp_path / "file" / "g.json", hj.Gains())


def test_a_truncated_study_file_is_a_value_error_naming_it(tmp_path):
    (tmp_path / "results.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="results.npz' cannot be read"):
        load_study(tmp_path)


USER_FAILURES = """
import jax.numpy as jnp
import heli_jax as hj
from heli_jax.controllers import CONTROLLERS

_P = CONTROLLERS["proposed"]


def _raise(*args):
    raise RuntimeError("boom")


LAW = hj.Controller("bad_law", _P.init, _raise, default_gains=hj.Gains)
INIT = hj.Controller("bad_init", _raise, _P.law, default_gains=hj.Gains)
DEFAULTS = hj.Controller("bad_defaults", _P.init, _P.law, default_gains=_raise)
RHS = hj.Plant("bad_rhs", _raise, params=hj.PlantParams())
"""


@pytest.mark.parametrize(
    ("option", "says"),
    [
        (
            ["--controller", "failing:LAW"],
            "controller 'failing:LAW': law raised RuntimeError: boom",
        ),
        (
            ["--controller", "failing:INIT"],
            "controller 'failing:INIT': init raised RuntimeError: boom",
        ),
        (
            ["--controller", "failing:DEFAULTS"],
            "controller 'failing:DEFAULTS': default_gains raised RuntimeError: boom",
        ),
        (["--plant", "failing:RHS"], "plant 'failing:RHS': rhs raised RuntimeError: boom"),
    ],
)
def test_user_code_that_raises_is_one_line_naming_it_before_anything_is_written(
    tmp_path, monkeypatch, capsys, option, says
):
    """simulate and montecarlo (and tune, through the same check_loop) with a controller
    or plant whose function raises: exit 2, one line naming the module:attribute, the
    function and the error; no output folder; --traceback adds the user's frames only."""
    (tmp_path / "failing.py").write_text(USER_FAILURES)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "failing", raising=False)
    for command in (["simulate"], ["montecarlo", "--runs", "2", "--quiet"]):
        argv = [*command, *option, "--t-final", "0.05", "--out", "o"]
        assert cli.main(argv) == 2
        err = _one_line_error(capsys)
        assert err == f"heli-jax: error: {says}\n"
        assert not (tmp_path / "o").exists()
    assert cli.main([*argv, "--traceback"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Traceback (the user's frames") and err.endswith(f"error: {says}\n")
    assert 'failing.py", line' in err and "heli_jax" not in err.split("\n")[-3]
    assert "site-packages" not in err and "/heli_jax/" not in err


def test_a_user_controller_that_raises_in_python_is_named_by_the_library_api():
    from heli_jax.user_code import UserCodeError

    def law(*args):
        raise ZeroDivisionError("division by zero")

    bad = hj.Controller("mine", hj.CONTROLLERS["proposed"].init, law, default_gains=hj.Gains)
    with pytest.raises(UserCodeError, match="law raised ZeroDivisionError: division by zero"):
        hj.simulate(None, hj.SimConfig(t_final=0.01, controller=bad))


def _files(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_refused_resume_of_a_tuning_run_or_a_sweep_changes_no_byte(tmp_path, capsys):
    """A tuning run resumed with another configuration, and a robustness sweep resumed
    with other sweep settings (its main study the same: that one was already rewritten
    before the sweep's level was refused), leave every file as it was. The tuning run is
    that of ``test_cli_runs.py`` (its configuration, one more step in the other one), the
    sweep's level the main study's uncertainty: their programs are compiled once."""
    one, two = tmp_path / "one.toml", tmp_path / "two.toml"
    one.write_text(TUNE_TOML)
    assert "\nsteps = 2\n" in TUNE_TOML
    two.write_text(TUNE_TOML.replace("\nsteps = 2\n", "\nsteps = 3\n"))
    tune_out = tmp_path / "tune"
    sweep_out = tmp_path / "sweep"
    mc = ["montecarlo", "--runs", "2", "--t-final", "0.05", "--quiet", "--out", str(sweep_out)]
    with pytest.MonkeyPatch.context() as patch:  # the folders, their figures not drawn
        undrawn_figures(patch)
        assert cli.main(["tune", "--config", str(one), "--out", str(tune_out), "--quiet"]) == 0
        assert cli.main([*mc, "--sweep", "0.2", "--sweep-runs", "2"]) == 0
    capsys.readouterr()
    for folder, argv in (
        (tune_out, ["tune", "--config", str(two), "--out", str(tune_out), "--resume"]),
        (tune_out, ["tune", "--config", str(one), "--out", str(tune_out)]),  # no --resume
        (sweep_out, [*mc, "--sweep", "0.2", "--sweep-runs", "4", "--resume"]),
    ):
        before = _files(folder)
        assert cli.main([*argv, "--quiet"] if "--quiet" not in argv else argv) == 2, argv
        _one_line_error(capsys)
        assert _files(folder) == before, argv


def test_an_output_name_too_long_for_the_file_system_is_one_line_and_leaves_nothing(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    for command in (["simulate", "--t-final", "0.01"], ["montecarlo", "--runs", "2", "--quiet"]):
        assert cli.main([*command, "--out", "x" * 300]) == 2
        assert "File name too long" in _one_line_error(capsys)
        assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "command",
    [
        ["falsify", "--t-final", "0.05", "--budget-runs", "40", "--starts", "2", "--sample", "8"],
        ["sensitivity", "--t-final", "0.05", "--n", "2", "--n-gradient", "2"],
    ],
    ids=["falsify", "sensitivity"],
)
def test_falsify_and_sensitivity_refuse_another_configuration_changing_no_byte(
    tmp_path, capsys, command
):
    out = tmp_path / command[0]
    with pytest.MonkeyPatch.context() as patch:  # the folder, its figure not drawn
        undrawn_figures(patch)
        assert cli.main([*command, "--out", str(out)]) == 0
    before = _files(out)
    capsys.readouterr()
    assert cli.main([*command, "--seed", "5", "--out", str(out)]) == 2
    assert "another" in _one_line_error(capsys)
    assert _files(out) == before
