"""tuning/gradient_estimators.py: a subset of estimators, its outputs, refusals."""

import csv
import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "tuning" / "gradient_estimators.py"
_spec = importlib.util.spec_from_file_location("estimators_script", SCRIPT)
estimators = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(estimators)

TINY = ["--steps", "2", "--n-train", "2", "--n-validation", "2", "--t-final", "0.05"]


@pytest.mark.slow
def test_only_runs_the_named_estimators_and_writes_its_table(tmp_path):
    """Two estimators (one reverse, one smoothing, names with commas): one table row and
    validation points at steps 0 and 2 each, both starting from the same objective.

    Slow; default counterparts: ``test_unknown_estimator_exits_2_with_one_line`` (the
    script's selection) and ``test_tuning.py``'s reverse and smoothing estimators."""
    names = ["truncated 5 ms, per-run clip", "smoothing sigma 0.1, per-scenario clip"]
    out = tmp_path / "est"
    assert estimators.main(["--out", str(out), "--only", ";".join(names), *TINY]) == 0
    with open(out / "estimators.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted({r["estimator"] for r in rows}) == sorted(names)
    for name in names:
        mine = [r for r in rows if r["estimator"] == name]
        assert [int(r["step"]) for r in mine][0] == 0 and int(mine[-1]["step"]) == 2
    starts = {r["validation"] for r in rows if r["step"] == "0"}
    assert len(starts) == 1
    table = (out / "estimators.md").read_text().splitlines()
    assert len(table) == 2 + len(names)
    assert all(any(line.startswith(f"| {n} |") for line in table) for n in names)
    assert (out / "estimators.png").exists() and (out / "metadata.json").exists()


def test_unknown_estimator_exits_2_with_one_line(tmp_path, capsys):
    out = tmp_path / "est"
    assert estimators.main(["--out", str(out), "--only", "no such one", *TINY]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such one" in err[0]
    assert not out.exists()
