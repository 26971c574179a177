"""tuning/validate_hardware.py: the targets against the tuned LQR+I, the chaos rows,
files written, refusals (tiny horizons)."""

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "validate_hardware.py"
_spec = importlib.util.spec_from_file_location("validate_hardware_script", SCRIPT)
vh = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vh)


def _files(tmp_path, proposed, lqr):
    hj.save_gains(tmp_path / "p.json", proposed, controller="proposed")
    hj.save_gains(tmp_path / "l.json", lqr, controller="lqr")
    return ["--gains", str(tmp_path / "p.json"), "--lqr-gains", str(tmp_path / "l.json")]


@pytest.mark.slow
def test_lqr_against_itself_and_the_report(tmp_path, capsys):
    """Tuned sets equal to the defaults: the tuned LQR+I's statistics are the default's;
    the proposed (paper's gains, chattering at 24 V) fails the limit-time target; the
    chaos rows and files are written, one per set and scenario."""
    argv = _files(tmp_path, hj.Gains(), hj.default_gains("lqr"))
    out = tmp_path / "out"
    status = vh.main(
        [*argv, "--runs", "4", "--chaos-runs", "2", "--t-final", "0.2", "--out", str(out)]
        + ["--quiet", "--label", "my-tuned"]
    )
    assert status == 1
    doc = json.loads((out / "validation.json").read_text())
    stats = doc["statistics"]
    lqr_default, lqr_tuned = dict(stats["lqr_default"]), dict(stats["lqr_tuned"])
    assert {k: v for k, v in lqr_default.items() if k != "chaos"} == {
        k: v for k, v in lqr_tuned.items() if k != "chaos"
    }
    assert stats["paper"]["n_runs"] == 4
    assert "gradient_usable" in stats["tuned"]["chaos"]
    assert doc["checks"]["median time at the limit <= 5% (both axes)"] is False
    rows = list(csv.DictReader((out / "chaos.csv").open()))
    assert len(rows) == 5 * 2
    assert all(np.isfinite(float(r["exponent"])) for r in rows)
    assert (out / "lyapunov.png").stat().st_size > 0
    report = (out / "validation.md").read_text()
    assert "| violations |" in report
    # the tuned sets under the given label, and the footer is this command
    assert "proposed, my-tuned" in report and "LQR+I, my-tuned" in report
    assert "hardware-tuned" not in report and "--label my-tuned" in report
    assert "FAIL  median time at the limit" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--seed", "0"], "was used in tuning"),
        (["--runs", "0"], "--runs=0"),
        (["--runs", "4", "--chaos-runs", "8"], "exceeds --runs"),
        (["--runs", "many"], "invalid int value"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, capsys, extra, match):
    argv = _files(tmp_path, hj.Gains(), hj.default_gains("lqr"))
    assert vh.main([*argv, "--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("validate_hardware: error: ")
    assert match in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_a_gains_file_of_another_controller_is_refused(tmp_path, capsys):
    argv = _files(tmp_path, hj.Gains(), hj.default_gains("lqr"))
    argv[3] = argv[1]  # the proposed's file as the LQR's
    assert vh.main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert "lqr" in capsys.readouterr().err


def test_the_gradient_rows_take_the_groups_the_tuned_gains_hold():
    """Gains tuned with ``[tunable] groups`` (full-size fields) are validated with those
    groups in the parametrisation of the exact-gradient row; scalar fields add none."""
    from heli_jax.tuning import Parametrisation

    param = Parametrisation(("k", "rbf_width"))
    assert vh.with_groups_of(param, hj.Gains()) is param
    gains = hj.Gains()._replace(rbf_width=np.full(64, 2.0), W_hat0=np.zeros((2, 64)))
    wider = vh.with_groups_of(param, gains)
    assert set(wider.groups) == {"widths", "W_hat0"}
    assert wider.size == 2 + 64 + 128
    wider.init(gains)  # the full-size fields fit their slots
