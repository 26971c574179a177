"""experiments/sensing_ablation.py: each variant's loop, the report's rows, resume and the
refusals (tiny horizons)."""

import importlib.util
import json
from pathlib import Path

import pytest

import heli_jax as hj
from heli_jax.tuning import load_tune_config

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "sensing_ablation.py"
_spec = importlib.util.spec_from_file_location("sensing_ablation_script", SCRIPT)
sa = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sa)


def test_variants_remove_the_effects_cumulatively():
    config = load_tune_config(sa.TUNING / "configs" / "hardware.toml")
    loops = [sa.with_hardware(config, **c).sim.hardware for c in sa.VARIANTS.values()]
    assert loops[0] == config.sim.hardware and loops[0].angle_noise > 0
    assert loops[1].angle_noise == 0 and loops[1].encoder_counts == 2048
    assert loops[2].encoder_counts is None and loops[2].delay
    assert not loops[3].delay and loops[3].velocity_cutoff == config.sim.hardware.velocity_cutoff


@pytest.mark.slow
def test_report_rows_and_resume(tmp_path):
    """Slow (eight studies, each its own loop); default counterparts: the variants' loops
    (``test_variants_remove_the_effects_cumulatively``), the bad
    arguments below and ``test_scripts.py``'s boundary; the studies themselves are
    ``hj.monte_carlo``'s, resumed as ``test_montecarlo.py`` checks."""
    out = tmp_path / "out"
    argv = ["--out", str(out), "--runs", "3", "--t-final", "0.2", "--quiet"]
    assert sa.main(argv) == 0
    rows = json.loads((out / "ablation.json").read_text())
    assert [(r["set"], r["variant"]) for r in rows] == [
        (s, v) for s in ("proposed", "lqr") for v in sa.VARIANTS
    ]
    assert all(r["n_runs"] == 3 for r in rows)
    # the noise is an effect: removing it changes the noisy loop's numbers
    by = {(r["set"], r["variant"]): r for r in rows}
    for s in ("proposed", "lqr"):
        assert by[s, "hardware"]["median_rms_u"] != by[s, "no noise"]["median_rms_u"]
    text = (out / "ablation.md").read_text()
    assert text.count("| hardware |") == 2 and "Regenerate" in text
    first = (out / "ablation.json").read_text()
    assert sa.main(argv) == 0  # resumed from the studies: the same numbers
    assert (out / "ablation.json").read_text() == first
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["seed"] == 2027 and meta["config"]["runs"] == 3


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--runs", "0"], "--runs=0"),
        (["--seed", "-1"], "--seed=-1"),
        (["--seed", "1"], "was used in tuning"),
        (["--config", "no/such.toml"], "no/such.toml"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, capsys, extra, match):
    assert sa.main(["--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sensing_ablation: error: ") and match in err
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_a_gains_file_of_another_controller_is_refused(tmp_path, capsys):
    hj.save_gains(tmp_path / "p.json", hj.Gains(), controller="proposed")
    argv = ["--out", str(tmp_path / "out"), "--lqr-gains", str(tmp_path / "p.json")]
    assert sa.main(argv) == 2
    assert "lqr" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
