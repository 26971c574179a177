"""tuning/validate.py: targets checked on fresh scenarios, files written, refusals."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj
from heli_jax.tuning import load_tune_config
from heli_jax.tuning import validation as pipeline

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "validate.py"
_spec = importlib.util.spec_from_file_location("validate_script", SCRIPT)
validate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(validate)

TINY = """
[simulation]
t_final = 0.2
u_max = 24.0
[scenarios]
seed = 0
validation_seed = 1
"""


def _run(tmp_path, gains, config_text=TINY, extra=()):
    """Validate ``gains`` on 8 scenarios of seed 7 with the tiny config: (status, json)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    config = tmp_path / "c.toml"
    config.write_text(config_text)
    hj.save_gains(tmp_path / "g.json", gains)
    out = tmp_path / "out"
    argv = ["--gains", str(tmp_path / "g.json"), "--config", str(config), "--runs", "8"]
    status = validate.main([*argv, "--seed", "7", "--out", str(out), "--quiet", *extra])
    return status, json.loads((out / "validation.json").read_text())


def test_paper_gains_against_themselves_fail_the_halving_target(tmp_path, capsys):
    """The paper's gains validated against the paper's: same CVaR (not half of it), same
    tracking (no worse: passes), every statistic equal for both; exit status 1."""
    status, doc = _run(tmp_path, hj.Gains())
    assert status == 1
    paper, tuned = doc["statistics"]["baseline"], doc["statistics"]["tuned"]
    assert paper == tuned
    checks = doc["checks"]
    assert checks["median tracking no worse (both axes)"] is True
    assert checks["CVaR_0.9 <= 0.5x the baseline's"] is False
    assert checks["peak |u| within the limit"] is True
    assert "FAIL  CVaR_0.9" in capsys.readouterr().out
    assert (tmp_path / "out" / "validation.md").exists()
    assert (tmp_path / "out" / "metadata.json").exists()


def test_cvar_is_the_tail_alone_whatever_the_tuners_mean_weight(tmp_path):
    """A config whose tuner adds ``mean_weight`` times the mean: validate.py still reports
    CVaR_0.9 of the per-run cost alone (the same number as without mean_weight)."""
    gains = hj.Gains(k=np.array([30.0, 40.0]))
    _, plain = _run(tmp_path / "a", gains)
    _, weighted = _run(tmp_path / "b", gains, TINY + "[cost]\nmean_weight = 3.0\n")
    for who in ("baseline", "tuned"):
        assert weighted["statistics"][who]["cvar"] == plain["statistics"][who]["cvar"]
        assert weighted["statistics"][who]["mean_cost"] == plain["statistics"][who]["mean_cost"]


def test_softer_gains_track_worse_and_are_flagged(tmp_path):
    _, doc = _run(tmp_path, hj.Gains(k=np.array([5.0, 5.0]), K2=np.array([6.0, 6.0])))
    assert doc["checks"]["median tracking no worse (both axes)"] is False


def test_training_seeds_and_missing_files_are_refused(tmp_path, capsys):
    _run(tmp_path, hj.Gains())
    config = tmp_path / "c.toml"
    base = ["--config", str(config), "--runs", "8", "--out", str(tmp_path / "o"), "--quiet"]
    assert validate.main(["--gains", str(tmp_path / "g.json"), "--seed", "1", *base]) == 2
    assert "validation seed" in capsys.readouterr().err
    assert validate.main(["--gains", str(tmp_path / "none.json"), "--seed", "7", *base]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]


def test_a_baseline_file_and_ratio_targets(tmp_path):
    """--baseline replaces the config's initial gains; --cvar-ratio and --median-ratio set
    the targets (a set against itself meets ratio 1 and misses 0.99); the tracking target
    can be left out."""
    hj.save_gains(tmp_path / "base.json", hj.Gains(k=np.array([30.0, 40.0])))
    same = hj.Gains(k=np.array([30.0, 40.0]))
    extra = ["--baseline", str(tmp_path / "base.json"), "--cvar-ratio", "1", "--median-ratio"]
    status, doc = _run(tmp_path / "a", same, extra=[*extra, "1", "--no-tracking-target"])
    assert status == 0
    assert doc["statistics"]["baseline"] == doc["statistics"]["tuned"]
    assert "median tracking no worse (both axes)" not in doc["checks"]
    status, doc = _run(tmp_path / "b", same, extra=[*extra, "0.99"])
    assert status == 1
    assert doc["checks"]["median per-run cost <= 0.99x the baseline's"] is False
    assert validate.main(["--gains", "g.json", "--cvar-ratio", "0", "--out", "o", "--quiet"]) == 2


def test_an_interrupted_validation_says_how_to_resume(tmp_path, capsys, monkeypatch):
    """Ctrl-C during a study: one line with the resume hint, exit status 130 (the
    ``heli_jax.scripting`` boundary); an argparse error is one line and status 2."""

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "monte_carlo", interrupted)
    hj.save_gains(tmp_path / "g.json", hj.Gains())
    (tmp_path / "c.toml").write_text(TINY)
    argv = ["--gains", str(tmp_path / "g.json"), "--config", str(tmp_path / "c.toml")]
    assert validate.main([*argv, "--seed", "7", "--out", str(tmp_path / "o"), "--quiet"]) == 130
    assert capsys.readouterr().err == "validate: interrupted; run again to resume\n"
    assert validate.main([*argv, "--runs", "x", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("validate: error: argument --runs") and err.count("\n") == 1


def test_the_shared_pipeline_with_its_hooks(tmp_path, capsys):
    """``heli_jax.tuning.validation.validate`` on one set: the ``per_set`` entries join the
    statistics, ``extra_files`` writes beside the report, the table has the set's column;
    set names must be unique."""
    (tmp_path / "c.toml").write_text(TINY)
    config = load_tune_config(tmp_path / "c.toml")
    one = pipeline.GainSet("mine", "my gains", hj.Gains(), config)
    kwargs = dict(
        cost=config,
        seed=7,
        runs=8,
        out=tmp_path / "out",
        command="validate",
        spec={"gains": hj.Gains()},
        report=pipeline.Report("Title", ["Intro."], lambda s: [("n", str(s["mine"]["n_runs"]))]),
        progress=False,
    )
    status = pipeline.validate(
        [one],
        [
            pipeline.Check("has runs", lambda s: s["mine"]["n_runs"] == 8),
            pipeline.Check("no", lambda s: False),
        ],
        per_set=lambda s: {"extra": s.name},
        extra_files=lambda out: (out / "extra.txt").write_text("x"),
        **kwargs,
    )
    assert status == 1
    doc = json.loads((tmp_path / "out" / "validation.json").read_text())
    assert doc["statistics"]["mine"]["extra"] == "mine"
    assert doc["checks"] == {"has runs": True, "no": False}
    md = (tmp_path / "out" / "validation.md").read_text()
    assert md.startswith("# Title\n\nIntro.\n\n| | my gains |\n|---|---|\n| n | 8 |\n")
    assert (tmp_path / "out" / "extra.txt").exists()
    assert capsys.readouterr().out == "PASS  has runs\nFAIL  no\n"
    with pytest.raises(ValueError, match="unique"):
        pipeline.validate([one, one], [], **kwargs)
