"""Study statistics (Clopper-Pearson against SciPy's binomtest, NaN-free quantiles over the
runs that stayed ok), the Markdown report, and a tiny end-to-end robustness study."""

import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest
from test_cli import check_statistics, numpy_study_statistics

import heli_jax as hj
from heli_jax.batch import Summary
from heli_jax.controllers import PAPER_CONTROLLERS
from heli_jax.montecarlo import load_study
from heli_jax.report import clopper_pearson, report_markdown, study_statistics
from heli_jax.robustness import robustness_study
from heli_jax.uncertainty import UNCERTAIN_PLANT_FIELDS, Uncertainty

Q = np.array([0.09, 0.03])
CASES = [(0, 1), (1, 1), (0, 10), (1, 10), (5, 10), (9, 10), (10, 10), (3, 1000), (17, 50)]


@pytest.mark.parametrize("confidence", [0.95, 0.90, 0.99])
@pytest.mark.parametrize(("k", "n"), CASES)
def test_clopper_pearson_equals_scipy_binomtest(k, n, confidence):
    want = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    lo, hi = clopper_pearson(k, n, confidence)
    assert lo == pytest.approx(want.low, rel=1e-10, abs=1e-15)
    assert hi == pytest.approx(want.high, rel=1e-10, abs=1e-15)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


@pytest.mark.parametrize("n", [1, 3, 10, 100, 1024])
def test_clopper_pearson_closed_forms_at_the_ends(n):
    """k = 0: [0, 1 - (alpha/2)^(1/n)]; k = n: [(alpha/2)^(1/n), 1]."""
    alpha = 0.05
    lo, hi = clopper_pearson(0, n)
    assert lo == 0.0
    assert hi == pytest.approx(1 - (alpha / 2) ** (1 / n), rel=1e-12)
    lo, hi = clopper_pearson(n, n)
    assert hi == 1.0
    assert lo == pytest.approx((alpha / 2) ** (1 / n), rel=1e-12)


@pytest.mark.parametrize(("k", "n"), [(1, 0), (-1, 5), (6, 5), (0, 0)])
def test_clopper_pearson_refuses_impossible_counts(k, n):
    with pytest.raises(ValueError, match="k"):
        clopper_pearson(k, n)


def _summary(status, rng):
    """A Summary made by hand: ok runs with plausible values, failed runs with huge ones."""
    n = len(status)
    status = np.asarray(status, np.int32)
    failed = status != 0
    rms_z1 = rng.uniform(0.001, 0.02, (n, 2))
    max_z1 = rms_z1 * rng.uniform(1.5, 3.0, (n, 2))
    rms_u = rng.uniform(1.0, 20.0, (n, 2))
    max_u = rms_u * rng.uniform(1.1, 1.5, (n, 2))
    sat = rng.uniform(0.0, 0.5, (n, 2))
    for a in (rms_z1, max_z1, rms_u, max_u):
        a[failed] = 1e300
    sat[failed] = 1.0
    t_fail = np.where(failed, rng.uniform(0.0, 1.0, n), np.inf)
    du = rng.uniform(0.0, 1.0, (n, 2))
    return Summary(rms_z1, max_z1, 0.5 * max_z1, rms_u, max_u, sat, du, status, t_fail)


def _no_nan(value, where="stats"):
    if isinstance(value, dict):
        for k, v in value.items():
            _no_nan(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _no_nan(v, f"{where}[{i}]")
    elif isinstance(value, float):
        assert not math.isnan(value), where


def test_study_statistics_counts_and_quantiles_over_the_ok_runs():
    """Two violations and one non-finite run among 12 with huge (1e300) statistics: counted,
    excluded from the quantiles (which equal np.quantile of the ok runs), no NaN anywhere."""
    rng = np.random.default_rng(3)
    status = [0, 1, 0, 0, 2, 0, 0, 0, 1, 0, 0, 0]
    s = _summary(status, rng)
    in_assumptions = np.ones(12, bool)
    in_assumptions[[3, 8]] = False
    t_final = 1.0
    stats = study_statistics(s, Q, 24.0, t_final, in_assumptions)
    _no_nan(stats)
    json.dumps(stats)  # plain JSON values
    assert stats["n_runs"] == 12
    assert stats["n_failed"] == 3 and stats["n_violations"] == 2 and stats["n_non_finite"] == 1
    assert stats["n_outside_assumptions"] == 2
    assert stats["p_fail"] == 3 / 12
    want = binomtest(3, 12).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(stats["p_fail_ci95"], [want.low, want.high], rtol=1e-10)
    one_sided = binomtest(3, 12, alternative="less").proportion_ci(0.95, method="exact")
    assert stats["p_fail_upper95_one_sided"] == pytest.approx(one_sided.high, rel=1e-10)
    assert stats["u_max"] == 24.0

    ok = np.asarray(status) == 0
    levels = stats["quantile_levels"]
    assert levels == [0.05, 0.5, 0.95]
    expected = {
        "rms_z1": s.rms_z1,
        "rms_z1_over_q": s.rms_z1 / Q,
        "max_abs_z1_over_q": s.max_abs_z1 / Q,
        "max_abs_u": s.max_abs_u,
        "rms_u": s.rms_u,
        "sat_fraction": s.sat_time / t_final,
    }
    for key, values in expected.items():
        want = np.quantile(values[ok], levels, axis=0)
        got = np.asarray(stats[key])
        assert got.shape == (3, 2), key
        np.testing.assert_allclose(got, want, rtol=1e-13, err_msg=key)
        assert np.all(got < 1e299), key  # the failed runs' huge values are left out


def test_study_statistics_with_non_finite_values_in_failed_runs():
    """Failed runs holding inf and NaN (a frozen run need not be tidy) change no statistic."""
    rng = np.random.default_rng(4)
    status = [0, 2, 0, 1, 0]
    s = _summary(status, rng)
    dirty = s._replace(
        rms_z1=np.where(np.asarray(status)[:, None] != 0, np.nan, s.rms_z1),
        max_abs_u=np.where(np.asarray(status)[:, None] != 0, np.inf, s.max_abs_u),
    )
    clean_stats = study_statistics(s, Q, None, 0.5)
    dirty_stats = study_statistics(dirty, Q, None, 0.5)
    _no_nan(dirty_stats)
    assert dirty_stats == clean_stats
    assert dirty_stats["n_outside_assumptions"] == 0 and dirty_stats["u_max"] is None


def test_study_statistics_when_every_run_failed():
    """All runs failed: p_fail = 1 with upper bound 1, no quantiles (None), no NaN."""
    s = _summary([1, 2, 1, 1], np.random.default_rng(5))
    stats = study_statistics(s, Q, 24.0, 1.0)
    _no_nan(stats)
    assert stats["n_failed"] == 4 and stats["p_fail"] == 1.0
    assert stats["p_fail_ci95"][1] == 1.0
    assert stats["p_fail_ci95"][0] == pytest.approx(0.025 ** (1 / 4), rel=1e-12)
    for key in ("rms_z1", "rms_z1_over_q", "max_abs_z1_over_q", "max_abs_u", "rms_u"):
        assert stats[key] is None, key
    text = report_markdown(stats, "all failed")
    assert "nan" not in text.lower()
    assert "runs: 4" in text


def test_study_statistics_with_no_failure_uses_the_rule_of_three_bound():
    """0 failures in n: the one-sided 95% upper bound is 1 - 0.05^(1/n) (~3/n)."""
    s = _summary([0] * 40, np.random.default_rng(6))
    stats = study_statistics(s, Q, None, 1.0)
    assert stats["n_failed"] == 0 and stats["p_fail"] == 0.0
    assert stats["p_fail_ci95"][0] == 0.0
    assert stats["p_fail_ci95"][1] == pytest.approx(1 - 0.025 ** (1 / 40), rel=1e-12)
    assert stats["p_fail_upper95_one_sided"] == pytest.approx(1 - 0.05 ** (1 / 40), rel=1e-12)


def test_report_markdown_states_the_counts_and_the_interval():
    rng = np.random.default_rng(7)
    status = [0, 1, 0, 0, 2, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    in_assumptions = np.ones(20, bool)
    in_assumptions[5] = False
    stats = study_statistics(_summary(status, rng), Q, 24.0, 1.0, in_assumptions)
    text = report_markdown(stats, "My study")
    assert text.startswith("# My study\n")
    assert "runs: 20" in text
    assert "violations: 2" in text
    assert "non-finite: 1" in text
    assert "simulated as drawn): 1" in text
    lo, hi = clopper_pearson(3, 20)
    assert f"[{lo:.3g}, {hi:.3g}]" in text
    assert f"{3 / 20:.4g}" in text
    assert f"{clopper_pearson(3, 20, 0.90)[1]:.3g}" in text
    # one table row per quantity, with the 50% quantile of the ok runs' RMS z1 / q
    med = stats["rms_z1_over_q"][1]
    assert "| RMS z1 / q | " in text and ", ".join(f"{v:.3f}" for v in med) in text
    assert "nan" not in text.lower()
    assert "No voltage limit" not in text
    no_limit = report_markdown(study_statistics(_summary(status, rng), Q, None, 1.0), "x")
    assert "No voltage limit" in no_limit


@pytest.mark.slow
def test_robustness_study_end_to_end(tmp_path):
    """16 runs of 0.3 s, a sweep over levels (0, 0.3) and the three controllers: every file is
    written; the numbers in robustness.json are the statistics of the studies on disk; the
    sweep scales the uncertainty (level 0 = nominal plant); the controllers share scenarios."""
    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    out = tmp_path / "robust"
    result = robustness_study(
        out,
        seed=2,
        n_runs=16,
        cfg=cfg,
        uncertainty=Uncertainty(x0_rate=0.5),
        sweep_levels=(0.0, 0.3),
        compare=True,
        progress=False,
    )
    for name in ("report.md", "robustness.json", "metadata.json"):
        assert (out / name).stat().st_size > 0, name
    for name in ("bands.png", "histograms.png", "failure_vs_level.png", "controllers.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000, name

    on_disk = json.loads((out / "robustness.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    main = load_study(out / "study")
    assert len(main.summary.status) == 16

    def numpy_stats(sub):
        with np.load(out / sub / "results.npz") as d:
            return numpy_study_statistics({k: d[k] for k in d.files}, hj.Gains().q, 0.3)

    check_statistics(on_disk["main"], numpy_stats("study"))
    assert on_disk["main"]["u_max"] == 24.0
    assert on_disk["main"]["quantile_levels"] == [0.05, 0.5, 0.95]
    assert on_disk["main"]["n_failed"] > 0  # x0_rate 0.5 at 24 V: a mixed study

    assert [row["level"] for row in on_disk["sweep"]] == [0.0, 0.3]
    nominal = hj.PlantParams()
    level0 = load_study(out / "sweep" / "level_0000")
    for f in UNCERTAIN_PLANT_FIELDS:
        np.testing.assert_array_equal(getattr(level0.scenarios.plant, f), getattr(nominal, f))
    level3 = load_study(out / "sweep" / "level_0300")
    plant3 = level3.scenarios.plant
    rel = np.concatenate(
        [getattr(plant3, f) / getattr(nominal, f) - 1 for f in UNCERTAIN_PLANT_FIELDS]
    )
    assert np.all(np.abs(rel) <= 0.3 * (1 + 1e-12)) and np.abs(rel).max() > 0.2
    for row, sub in zip(on_disk["sweep"], ("level_0000", "level_0300"), strict=True):
        assert row["n_runs"] == 16
        check_statistics(row, numpy_stats(f"sweep/{sub}"))

    assert set(on_disk["controllers"]) == set(PAPER_CONTROLLERS)
    assert on_disk["controllers"]["proposed"] == on_disk["main"]
    assert sorted(p.name for p in (out / "controllers").iterdir() if p.is_dir()) == sorted(
        set(PAPER_CONTROLLERS) - {"proposed"}
    )
    for name in PAPER_CONTROLLERS:
        if name == "proposed":
            continue
        check_statistics(on_disk["controllers"][name], numpy_stats(f"controllers/{name}"))
        other = load_study(out / "controllers" / name)
        np.testing.assert_array_equal(other.scenarios.x0, main.scenarios.x0)
        np.testing.assert_array_equal(other.scenarios.plant.Jp, main.scenarios.plant.Jp)
        np.testing.assert_array_equal(other.scenarios.hysteresis.p_d, main.scenarios.hysteresis.p_d)
        assert not np.array_equal(other.summary.rms_z1, main.summary.rms_z1), name

    report = (out / "report.md").read_text()
    assert "runs: 16" in report
    assert "## Failure probability against the uncertainty level" in report
    assert "## The paper's controllers on the same scenarios" in report
    for name in PAPER_CONTROLLERS:
        row = on_disk["controllers"][name]
        median = ", ".join(f"{v:.3f}" for v in row["rms_z1_over_q"][1])
        assert f"| {name} | {row['n_failed']} | {median} |" in report
    assert "nan" not in report.lower()
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["seed"] == 2 and meta["config"]["sweep_levels"] == [0.0, 0.3]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sweep_levels": ()}, "sweep_levels"),
        ({"sweep_levels": (0.1, -0.1)}, "sweep_levels"),
        ({"sweep_runs": 0}, "sweep_runs"),
    ],
)
def test_robustness_study_refuses_bad_sweeps(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        robustness_study(tmp_path / "r", n_runs=4, progress=False, **kwargs)
    assert not (tmp_path / "r").exists()


def test_a_study_of_a_user_controller_and_plant_names_them_and_their_uncertain_parameters(
    tmp_path,
):
    """The report's title names the controller and plant as a file loads them, and its
    list of uncertain parameters includes the user plant's own (``Fc_y``)."""
    import heli_jax as hj
    from examples.coulomb_plant import COULOMB
    from examples.pid_controller import PID, PIDGains

    cfg = hj.SimConfig(t_final=0.05, controller=PID, plant_model=COULOMB)
    hj.robustness_study(tmp_path / "mc", n_runs=2, gains=PIDGains(), cfg=cfg, progress=False)
    text = (tmp_path / "mc" / "report.md").read_text()
    title = text.splitlines()[0]
    assert "controller examples.pid_controller:PID on plant examples.coulomb_plant:COULOMB" in title
    assert "Controller(" not in text
    plant_line = next(line for line in text.splitlines() if line.startswith("- plant: "))
    assert "`Fc_y` (uniform +-20%)" in plant_line and "`Jp` (uniform +-20%)" in plant_line
