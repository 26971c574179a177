"""Successful heli-jax runs with their options, outputs read back and checked: tune (files,
history, validation values, resume of a finished run), montecarlo with --sweep, --compare
and --resume, simulate with a set-point reference and with --gains FILE."""

import csv
import json
import math
import shutil

import numpy as np
import pytest
from test_cli import (
    check_metadata,
    check_statistics,
    check_summary_csv,
    numpy_study_statistics,
    undrawn_figures,
)

import heli_jax as hj
import heli_jax.montecarlo as mc
from heli_jax import tuning
from heli_jax.cli import main
from heli_jax.controllers import PAPER_CONTROLLERS
from heli_jax.uncertainty import UNCERTAIN_PLANT_FIELDS, sample_scenarios

Q = np.asarray(hj.Gains().q)

# ---------------------------------------------------------------- tune

# Forward mode: an exact gradient of 3 parameters, whose program compiles in less time than
# the reverse pass's. test_hardening.py resumes a run of this configuration too.
TUNE_TOML = """
[simulation]
t_final = 0.1
u_max = "none"

[tunable]
names = ["k", "Gamma_w"]

[cost]
aggregate = "mean"

[optimiser]
name = "adam"
steps = 2
learning_rate = 0.05

[gradient]
mode = "forward"
per_run_clip = "none"

[scenarios]
n_train = 2
fresh = false
seed = 0
n_validation = 3
validation_seed = 1
validate_every = 1
"""
LABELS = ["k_pitch", "k_yaw", "Gamma_w"]


def _numpy_validation(row, t_final=0.1, n_validation=3, seed=1):
    """The validation objective of a history row's gains, recomputed without the tuner: the
    held-out scenarios drawn as a Monte Carlo study draws them, simulate_batch, and the
    documented per-run cost (default CostWeights, u_ref = 24 V without a limit, q the
    default bound) averaged in NumPy. The batch also records z1 every 20 periods, as the
    run's report does for its bands: the two share one compiled program."""
    gains = hj.Gains(k=np.array([row["k_pitch"], row["k_yaw"]]), Gamma_w=row["Gamma_w"])
    scen = sample_scenarios(seed, np.arange(n_validation), hj.Uncertainty(), q=Q, x_d0=(0, 0))
    s, _ = hj.simulate_batch(
        gains,
        hj.SimConfig(t_final=t_final),
        plant=scen.plant,
        hysteresis=scen.hysteresis,
        x0=scen.x0,
        record_every=20,
    )
    s = hj.batch.Summary(*(np.asarray(v, float) for v in s))
    near = np.maximum(s.max_abs_z1 / Q - 0.5, 0.0)
    per_axis = (
        10.0 * (s.rms_z1 / Q) ** 2
        + 0.01 * (s.rms_u / 24.0) ** 2
        + 1.0 * (s.mean_abs_du / 24.0) ** 2
        + 0.1 * s.sat_time / t_final
        + 1.0 * (near / 0.5) ** 2
    )
    costs = per_axis.sum(axis=1) + 10.0 * (s.status != 0)
    return float(np.mean(costs))


def _read_history(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tune_command_writes_gains_history_and_resumes_a_finished_run(
    tmp_path, capsys, monkeypatch
):
    config = tmp_path / "tiny.toml"
    config.write_text(TUNE_TOML)
    out = tmp_path / "tuned"
    argv = ["tune", "--config", str(config), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {
        "gains.json",
        "final_gains.json",
        "history.csv",
        "tuning.md",
        "metadata.json",
        "tune.json",
        "state.npz",
    } <= names

    rows = _read_history(out / "history.csv")
    assert [int(r["step"]) for r in rows] == [0, 1, 2]  # steps + 1 rows
    assert set(LABELS) <= set(rows[0])
    rows = [{k: float(v) for k, v in r.items() if v != ""} for r in rows]
    assert all("objective" in r for r in rows[:2]) and "objective" not in rows[2]
    initial = [rows[0][label] for label in LABELS]
    np.testing.assert_allclose(initial, [50.0, 50.0, 64.0], rtol=1e-14)  # the initial gains
    assert rows[1]["k_pitch"] != rows[0]["k_pitch"]  # a step was taken
    for r in rows:  # validated every step
        assert r["validation"] == pytest.approx(_numpy_validation(r), rel=1e-10), r["step"]

    best = min(rows, key=lambda r: r["validation"])
    gains = hj.load_gains(out / "gains.json")
    assert isinstance(gains, hj.Gains)
    np.testing.assert_array_equal(np.asarray(gains.k, float), [best["k_pitch"], best["k_yaw"]])
    assert float(gains.Gamma_w) == best["Gamma_w"]
    assert float(gains.K2[0]) == 60.0 and float(gains.b1) == 0.1  # untuned: the initial
    final = hj.load_gains(out / "final_gains.json")
    np.testing.assert_array_equal(
        np.asarray(final.k, float), [rows[2]["k_pitch"], rows[2]["k_yaw"]]
    )
    doc = json.loads((out / "gains.json").read_text())
    assert doc["controller"] == "proposed"
    assert doc["info"]["validation_objective"] == best["validation"]
    assert doc["info"]["step"] == int(best["step"])
    assert f"{rows[0]['validation']:.4g} -> {best['validation']:.4g}" in printed
    meta = check_metadata(out / "metadata.json", seed=0)
    assert meta["validation_seed"] == 1 and meta["config"]["steps"] == 2
    assert (
        f"best {best['validation']:.4g} at step {int(best['step'])}"
        in (out / "tuning.md").read_text()
    )

    # a second run into the folder without --resume is refused, naming --resume
    capsys.readouterr()
    assert main(argv) == 2
    assert "resume" in capsys.readouterr().err

    # --resume of the finished run: no objective or gradient is evaluated, same outputs
    history_before = (out / "history.csv").read_bytes()
    gains_before = json.loads((out / "gains.json").read_text())
    calls = []
    real_value, real_grad = tuning.Objective.value, tuning.Objective.value_and_grad

    def counted(real):
        def wrapper(self, *args, **kwargs):
            calls.append(real.__name__)
            return real(self, *args, **kwargs)

        return wrapper

    monkeypatch.setattr(tuning.Objective, "value", counted(real_value))
    monkeypatch.setattr(tuning.Objective, "value_and_grad", counted(real_grad))
    assert main([*argv, "--resume"]) == 0
    assert calls == []
    assert (out / "history.csv").read_bytes() == history_before
    assert json.loads((out / "gains.json").read_text()) == gains_before


# ---------------------------------------------------------------- montecarlo

MC = ["--t-final", "0.05", "--quiet"]


def test_montecarlo_sweep(tmp_path):
    """--sweep 0,0.2 --sweep-runs 8: a study per level (8 runs; level 0 = the nominal plant,
    level 0.2 within +-20% and using most of it); robustness.json's statistics equal NumPy
    recomputations from each study's results.npz; report.md has a row per level."""
    out = tmp_path / "robust"
    argv = ["montecarlo", "--out", str(out), "--runs", "4", *MC]
    assert main([*argv, "--sweep", "0,0.2", "--sweep-runs", "8"]) == 0
    result = json.loads((out / "robustness.json").read_text())
    assert set(result) == {"main", "sweep"}
    main_arrays = check_summary_csv(out / "study")
    assert len(main_arrays["index"]) == 4
    check_statistics(result["main"], numpy_study_statistics(main_arrays, Q, 0.05))

    assert [row["level"] for row in result["sweep"]] == [0.0, 0.2]
    nominal = hj.PlantParams()
    deviations = {}
    for row, sub in zip(result["sweep"], ("level_0000", "level_0200"), strict=True):
        arrays = check_summary_csv(out / "sweep" / sub)
        assert len(arrays["index"]) == 8 and row["n_runs"] == 8
        check_statistics(row, numpy_study_statistics(arrays, Q, 0.05))
        deviations[sub] = np.concatenate(
            [arrays[f"plant.{f}"] / getattr(nominal, f) - 1 for f in UNCERTAIN_PLANT_FIELDS]
        )
    np.testing.assert_array_equal(deviations["level_0000"], 0.0)
    assert np.all(np.abs(deviations["level_0200"]) <= 0.2 * (1 + 1e-12))
    assert np.abs(deviations["level_0200"]).max() > 0.1
    assert (out / "failure_vs_level.png").read_bytes()[:4] == b"\x89PNG"
    report = (out / "report.md").read_text()
    for row in result["sweep"]:
        assert f"| {row['level']:.0%} | 8 | {row['n_failed']} |" in report
    meta = check_metadata(out / "metadata.json", seed=0)
    assert meta["config"]["sweep_levels"] == [0.0, 0.2] and meta["config"]["sweep_runs"] == 8


@pytest.mark.slow
def test_montecarlo_compare(tmp_path):
    """--compare: a study per paper controller on the main study's scenarios (same x0 and
    plants, different commands); robustness.json's statistics equal NumPy recomputations
    from each study's results.npz; report.md has a row per controller."""
    out = tmp_path / "robust"
    assert main(["montecarlo", "--out", str(out), "--runs", "4", *MC, "--compare"]) == 0
    result = json.loads((out / "robustness.json").read_text())
    main_arrays = check_summary_csv(out / "study")
    assert set(result["controllers"]) == set(PAPER_CONTROLLERS)
    assert result["controllers"]["proposed"] == result["main"]
    report = (out / "report.md").read_text()
    for name in PAPER_CONTROLLERS:
        if name != "proposed":
            arrays = check_summary_csv(out / "controllers" / name)
            np.testing.assert_array_equal(arrays["x0"], main_arrays["x0"])
            np.testing.assert_array_equal(arrays["plant.Jp"], main_arrays["plant.Jp"])
            check_statistics(result["controllers"][name], numpy_study_statistics(arrays, Q, 0.05))
            assert not np.array_equal(arrays["summary.rms_u"], main_arrays["summary.rms_u"])
        assert f"| {name} | {result['controllers'][name]['n_failed']} |" in report
    assert (out / "controllers.png").read_bytes()[:4] == b"\x89PNG"
    meta = check_metadata(out / "metadata.json", seed=0)
    assert meta["config"]["compare"] is True


def test_montecarlo_resume_recomputes_the_missing_chunk_only(tmp_path, capsys, monkeypatch):
    """An interrupted study (a chunk file and the final outputs missing) resumed with
    --resume computes one chunk and rewrites summary.csv byte for byte; without --resume
    the folder is refused. (The figures are not drawn: test_montecarlo_sweep draws them.)"""
    undrawn_figures(monkeypatch)
    out = tmp_path / "mc"
    argv = ["montecarlo", "--out", str(out), "--runs", "10", "--chunk-size", "4", "--seed", "3"]
    argv += [*MC, "--uncertainty", "0.3"]
    assert main(argv) == 0
    study = out / "study"
    before = (study / "summary.csv").read_bytes()
    results_before = check_summary_csv(study)
    report_before = (out / "report.md").read_text()
    shutil.copytree(out, tmp_path / "complete")
    for name in ("chunks/chunk_00001.npz", "results.npz", "summary.csv", "metadata.json"):
        (study / name).unlink()
    for name in ("report.md", "robustness.json", "metadata.json"):
        (out / name).unlink()

    capsys.readouterr()
    assert main(argv) == 2
    assert "resume" in capsys.readouterr().err

    calls = []
    real = mc._batch_rollout

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(mc, "_batch_rollout", counting)
    assert main([*argv, "--resume"]) == 0
    assert len(calls) == 1
    assert (study / "summary.csv").read_bytes() == before
    after = check_summary_csv(study)
    for key, value in results_before.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    assert (out / "report.md").read_text() == report_before
    for c in range(3):
        name = f"chunks/chunk_{c:05d}.npz"
        with np.load(study / name) as a, np.load(tmp_path / "complete" / "study" / name) as b:
            assert a.files == b.files
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name} {key}")


# ---------------------------------------------------------------- simulate


def test_simulate_setpoint_reference(tmp_path, monkeypatch):
    """--reference setpoint --target 0.1,0.05 --t-rise 0.04: x_d follows the quintic
    smoothstep from 0 to the target (closed form) and holds it after t_rise; the run is that
    of hj.simulate with the same reference; metadata.json records the reference. (The
    figure is not drawn: test_cli.py's simulate test draws it.)"""
    undrawn_figures(monkeypatch)
    out = tmp_path / "sp"
    argv = ["simulate", "--out", str(out), "--t-final", "0.1", "--reference", "setpoint"]
    assert main([*argv, "--target", "0.1,0.05", "--t-rise", "0.04"]) == 0
    with np.load(out / "trajectory.npz") as d:
        traj = {k: d[k] for k in d.files}
    t = traj["t"]
    r = np.clip(t / 0.04, 0.0, 1.0)
    smooth = 10 * r**3 - 15 * r**4 + 6 * r**5
    want = np.stack([0.1 * smooth, 0.05 * smooth], axis=1)
    np.testing.assert_allclose(traj["x_d"], want, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(traj["x_d"][t >= 0.04], np.tile([0.1, 0.05], (61, 1)))
    np.testing.assert_allclose(traj["z1"], traj["x"][:, :2] - traj["x_d"], rtol=0, atol=1e-15)
    ref = hj.SetpointReference(target=np.array([0.1, 0.05]), t_rise=0.04)
    single = hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.1), reference=ref)
    np.testing.assert_array_equal(traj["x"], np.asarray(single.x))
    assert int(traj["status"]) == 0
    meta = check_metadata(out / "metadata.json", seed=None)
    assert meta["config"]["reference"] == {
        "type": "SetpointReference",
        "target": [0.1, 0.05],
        "start": [0.0, 0.0],
        "t_rise": 0.04,
    }
    metrics = json.loads((out / "metrics.json").read_text())
    steady = t >= 0.05 - 1e-12
    np.testing.assert_allclose(
        metrics["rms_z1_steady"], np.sqrt(np.mean(traj["z1"][steady] ** 2, axis=0)), rtol=1e-12
    )


def test_simulate_with_a_gains_file(tmp_path, monkeypatch):
    """--gains FILE (written by hj.save_gains) then --gain overrides: metadata.json holds those
    gains and the trajectory is hj.simulate's with them (not the default gains'); a file of
    the PD baseline's gains selects that controller. (The figures are not drawn.)"""
    undrawn_figures(monkeypatch)
    path = tmp_path / "mine.json"
    mine = hj.Gains(k=np.array([37.0, 44.0]), Gamma_w=12.5, b1=0.15)
    hj.save_gains(path, mine)
    out = tmp_path / "sim"
    argv = ["simulate", "--out", str(out), "--t-final", "0.05", "--gains", str(path)]
    assert main([*argv, "--gain", "K2=70,65"]) == 0
    meta = check_metadata(out / "metadata.json", seed=None)
    g = meta["config"]["gains"]
    assert g["type"] == "Gains" and g["k"] == [37.0, 44.0] and g["Gamma_w"] == 12.5
    assert g["b1"] == 0.15 and g["K2"] == [70.0, 65.0] and g["Gamma_omega"] == 15.0
    used = mine._replace(K2=(70.0, 65.0))
    want = hj.simulate(used, hj.SimConfig(t_final=0.05))
    default = hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.05))
    with np.load(out / "trajectory.npz") as d:
        np.testing.assert_array_equal(d["u"], np.asarray(want.u))
        assert not np.allclose(d["u"], np.asarray(default.u))

    pd_path = tmp_path / "pd.json"
    hj.save_gains(pd_path, hj.PDGains(Kp=np.array([50.0, 70.0])), controller="pd")
    out = tmp_path / "pd"
    assert main(["simulate", "--out", str(out), "--t-final", "0.05", "--gains", str(pd_path)]) == 0
    meta = check_metadata(out / "metadata.json", seed=None)
    assert meta["config"]["sim_config"]["controller"] == "pd"
    assert meta["config"]["gains"]["type"] == "PDGains"
    assert meta["config"]["gains"]["Kp"] == [50.0, 70.0]
    want = hj.simulate(hj.PDGains(Kp=np.array([50.0, 70.0])), hj.SimConfig(0.05, controller="pd"))
    with np.load(out / "trajectory.npz") as d:
        np.testing.assert_array_equal(d["u"], np.asarray(want.u))
    assert not math.isnan(json.loads((out / "metrics.json").read_text())["rms_u"][0])
