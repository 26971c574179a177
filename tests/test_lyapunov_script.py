"""experiments/lyapunov.py end to end on a small study, and its refusal of bad input."""

import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "lyapunov.py"
_spec = importlib.util.spec_from_file_location("lyapunov_script", SCRIPT)
ly = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = ly
_spec.loader.exec_module(ly)


@pytest.mark.slow
def test_script_end_to_end(tmp_path):
    """Hardware preset, 4 scenarios of 1 s, the two default gains sets: one CSV row per set and
    scenario, matching lyapunov_batch on the same scenarios; the table, the figure and the
    metadata."""
    out = tmp_path / "ftle"
    assert ly.main(["--out", str(out), "--n", "4", "--t-final", "1"]) == 0
    with open(out / "lyapunov.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["gains"], r["scenario"]) for r in rows] == [
        (name, str(i)) for name in ("paper", "robust") for i in range(4)
    ]
    cfg = hj.preset("hardware", t_final=1.0)
    plant, hysteresis, x0, keys, _ = ly._scenarios(0, 4, hj.Gains(), cfg)
    ref = hj.lyapunov_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hysteresis, x0=x0, noise_key=keys
    )
    for column, field in (("exponent_per_s", "exponent"), ("horizon_s", "horizon")):
        got = [float(r[column]) for r in rows if r["gains"] == "paper"]
        np.testing.assert_allclose(got, getattr(ref, field), rtol=1e-5)
    assert all(r["status"] == "0" for r in rows)
    table = (out / "lyapunov.md").read_text()
    for name in ("paper", "robust"):
        assert f"\n| {name} | 4 | 0 |" in table
    assert (out / "lyapunov.png").stat().st_size > 0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["config"]["n"] == 4 and set(meta["statistics"]) == {"paper", "robust"}


@pytest.mark.slow
def test_a_gains_file_brings_its_controller(tmp_path):
    """``--gains name=path`` adds a set after the two defaults, run with the controller its
    file names."""
    path = tmp_path / "lqr.json"
    hj.save_gains(path, hj.default_gains("lqr"), controller="lqr")
    sets = ly._parse_gains([f"mine={path}"])
    assert list(sets) == ["paper", "robust", "mine"]
    controller, gains, source = sets["mine"]
    assert controller == "lqr" and isinstance(gains, hj.LQRGains) and source == str(path)
    args = ly._parser().parse_args(["--out", "x", "--u-max", "none", "--t-final", "2"])
    cfg = ly._config(args, controller)
    assert cfg.controller is hj.CONTROLLERS["lqr"] and cfg.u_max is None
    assert cfg.t_final == 2.0 and cfg.dt == hj.PRESETS["hardware"]["dt"]


@pytest.mark.parametrize(
    "argv, word",
    [
        (["--n", "0"], "--n"),
        (["--gains", "nameonly"], "--gains"),
        (["--gains", "paper=x.json"], "already used"),
        (["--u-max", "lots"], "--u-max"),
        (["--t-final", "-1"], "t_final"),
        (["--growth-limit", "1"], "--growth-limit"),
        (["--seed", "-2"], "--seed"),
    ],
)
def test_script_refuses_bad_input(tmp_path, capsys, argv, word):
    assert ly.main(["--out", str(tmp_path / "x"), *argv]) == 2
    assert word in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
