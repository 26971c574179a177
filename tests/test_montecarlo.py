"""monte_carlo: reproducibility, chunk- and device-count invariance, output folder, resume,
refusals, load_study; its numbers against simulate_batch on the same sampled scenarios."""

import csv
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from test_batch import _numpy_summary
from test_cli import check_summary_csv

import heli_jax as hj
import heli_jax.montecarlo as mc
from heli_jax.batch import Summary, padded_size, simulate_batch
from heli_jax.montecarlo import load_study, monte_carlo
from heli_jax.uncertainty import Uncertainty, sample_scenarios

ROOT = Path(__file__).resolve().parents[1]
SEED, N_RUNS, CHUNK, N_RECORD = 5, 10, 4, 6
CFG = hj.SimConfig(t_final=0.2)
# +-8 rad/s initial rates make some runs leave their bound: a mixed study. No voltage limit
# here; the saturated case is test_chunk_size_invariance_under_saturation (slow).
UNC = Uncertainty(x0_rate=8.0)


def _run(out_dir=None, **kw):
    args = dict(seed=SEED, n_runs=N_RUNS, gains=hj.Gains(), cfg=CFG, uncertainty=UNC)
    args |= dict(chunk_size=CHUNK, n_record=N_RECORD, progress=False)
    args |= kw
    return monte_carlo(out_dir=out_dir, **args)


def _arrays(result) -> dict:
    """Every array of a MonteCarloResult as NumPy, keyed by name."""
    out = {"t_record": result.t_record, "z1_record": result.z1_record}
    out |= {f"summary.{f}": v for f, v in zip(Summary._fields, result.summary, strict=True)}
    s = result.scenarios
    out |= {"index": s.index, "x0": s.x0, "in_assumptions": s.in_assumptions}
    out |= {f"plant.{f}": v for f, v in zip(hj.PlantParams._fields, s.plant, strict=True)}
    out |= {
        f"hysteresis.{f}": v for f, v in zip(hj.HysteresisParams._fields, s.hysteresis, strict=True)
    }
    return {k: np.asarray(v) for k, v in out.items()}


def _assert_same(a, b, rtol=0.0):
    """Equal results: bitwise (rtol 0), or to rtol relative for floats."""
    a, b = _arrays(a), _arrays(b)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].shape == b[name].shape, name
        assert a[name].dtype == b[name].dtype, name
        if rtol == 0.0 or not np.issubdtype(a[name].dtype, np.floating):
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        else:
            np.testing.assert_allclose(a[name], b[name], rtol=rtol, atol=0, err_msg=name)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """One written study (10 runs in chunks of 4: 4 + 4 + 2, the last chunk padded)."""
    out = tmp_path_factory.mktemp("mc") / "study"
    return _run(out), out


def test_study_is_a_mix_of_ok_and_failed_runs(study):
    result, _ = study
    status = np.asarray(result.summary.status)
    assert 0 < np.count_nonzero(status) < N_RUNS
    np.testing.assert_array_equal(result.scenarios.index, np.arange(N_RUNS))


def test_same_seed_gives_the_same_study(study):
    """Rerunning the same study (in memory) reproduces it bitwise; another seed does not."""
    result, out = study
    _assert_same(_run(), result._replace(out_dir=None))
    other = _run(seed=SEED + 1, n_record=0)
    assert not np.array_equal(other.summary.rms_z1, result.summary.rms_z1)
    assert other.z1_record.shape == (0, *result.z1_record.shape[1:])


def test_study_equals_simulate_batch_on_the_sampled_scenarios(study):
    """The study's scenarios are sample_scenarios(seed, 0..n-1) (nominal = Table I, q and
    x_d(0) from the gains and the reference), and its Summary and recorded z1 equal one
    simulate_batch over all of them (record_every = 20)."""
    result, _ = study
    scen = sample_scenarios(SEED, np.arange(N_RUNS), UNC, q=hj.Gains().q, x_d0=(0.0, 0.0))
    for f in hj.PlantParams._fields:
        np.testing.assert_array_equal(
            getattr(result.scenarios.plant, f), np.asarray(getattr(scen.plant, f)), err_msg=f
        )
    for f in hj.HysteresisParams._fields:
        np.testing.assert_array_equal(
            getattr(result.scenarios.hysteresis, f),
            np.asarray(getattr(scen.hysteresis, f)),
            err_msg=f,
        )
    np.testing.assert_array_equal(result.scenarios.x0, np.asarray(scen.x0))
    np.testing.assert_array_equal(result.scenarios.in_assumptions, np.asarray(scen.in_assumptions))

    summary, (t, z1, _) = simulate_batch(
        hj.Gains(),
        CFG,
        plant=scen.plant,
        hysteresis=scen.hysteresis,
        x0=scen.x0,
        record_every=mc.RECORD_EVERY,
    )
    for f in Summary._fields:
        want, got = np.asarray(getattr(summary, f)), getattr(result.summary, f)
        assert got.dtype == want.dtype, f
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0, err_msg=f)
    n_rec = -(-(CFG.n_steps + 1) // mc.RECORD_EVERY)
    assert result.z1_record.shape == (N_RECORD, n_rec, 2)  # spans chunks 0 and 1
    np.testing.assert_allclose(result.z1_record, np.asarray(z1)[:N_RECORD], rtol=1e-12, atol=0)
    np.testing.assert_allclose(result.t_record, np.arange(n_rec) * mc.RECORD_EVERY * CFG.dt)


def test_saved_runs_equal_numpy_statistics_of_single_simulations(study):
    """Per-run numbers read from results.npz (no library loader) equal NumPy statistics of
    hj.simulate on the scenario stored beside them (plant, hysteresis, x0), for an ok and a
    failed run of each chunk (1e-12 relative; status and t_fail exactly); the recorded z1
    is that simulation's z1 every RECORD_EVERY periods; summary.csv holds the same values."""
    _, out = study
    arrays = check_summary_csv(out)
    status = arrays["summary.status"]
    picks = set()
    for first in range(0, N_RUNS, CHUNK):
        chunk = np.arange(first, min(first + CHUNK, N_RUNS))
        picks |= {int(chunk[status[chunk] == 0][0])} if np.any(status[chunk] == 0) else set()
        picks |= {int(chunk[status[chunk] != 0][0])} if np.any(status[chunk] != 0) else set()
    assert len(picks) >= 4 and {int(status[i] != 0) for i in picks} == {0, 1}
    for i in sorted(picks):
        plant = hj.PlantParams(*(arrays[f"plant.{f}"][i] for f in hj.PlantParams._fields))
        hyst = hj.HysteresisParams(
            *(arrays[f"hysteresis.{f}"][i] for f in hj.HysteresisParams._fields)
        )
        traj = hj.simulate(hj.Gains(), CFG, plant=plant, hysteresis=hyst, x0=arrays["x0"][i])
        assert int(arrays["summary.status"][i]) == int(traj.status), i
        assert float(arrays["summary.t_fail"][i]) == float(traj.t_fail), i
        for name, value in _numpy_summary(traj.z1, traj.u, CFG.dt, None).items():
            np.testing.assert_allclose(
                arrays[f"summary.{name}"][i], value, rtol=1e-12, atol=0, err_msg=f"{name}[{i}]"
            )
        if i < N_RECORD:
            np.testing.assert_allclose(
                arrays["z1_record"][i],
                np.asarray(traj.z1)[:: mc.RECORD_EVERY],
                rtol=1e-12,
                atol=1e-15,
                err_msg=str(i),
            )


def test_chunk_size_does_not_change_the_results(study):
    """chunk_size 3, 7 and None (one chunk) give the same study as chunk_size 4, bitwise."""
    result, _ = study
    for chunk_size in (3, 7):
        _assert_same(_run(chunk_size=chunk_size), result._replace(out_dir=None))
    # one chunk, and n_record beyond n_runs: every run's trajectory is kept
    whole = _run(chunk_size=None, n_record=100)
    assert whole.z1_record.shape[0] == N_RUNS
    np.testing.assert_array_equal(whole.z1_record[:N_RECORD], result.z1_record)
    whole = whole._replace(z1_record=whole.z1_record[:N_RECORD])
    _assert_same(whole, result._replace(out_dir=None))


@pytest.mark.slow
def test_chunk_size_invariance_under_saturation():
    """monte_carlo documents that a scenario's result "does not depend on the chunk size, on
    the batch layout or on the number of devices". With the 24 V limit active (the hardware
    setting of Section V), where the chattering loop amplifies any last-bit difference, the
    same 10 scenarios in chunks of 4 and in one chunk of 10 agree bitwise.

    Slow; default counterpart: test_chunk_size_does_not_change_the_results (the same
    bitwise comparison of chunk layouts without the limit, on the module's study)."""
    cfg = hj.SimConfig(t_final=0.2, u_max=24.0)
    unc = Uncertainty(x0_rate=1.0)
    chunked = _run(cfg=cfg, uncertainty=unc, chunk_size=4)
    whole = _run(cfg=cfg, uncertainty=unc, chunk_size=None)
    assert np.count_nonzero(chunked.summary.status) > 0  # a mixed study here too
    _assert_same(chunked, whole)


_TWO_DEVICES = textwrap.dedent(
    """
    import sys
    import jax
    import heli_jax as hj
    from heli_jax.montecarlo import monte_carlo
    from heli_jax.uncertainty import Uncertainty

    assert jax.local_device_count() == 2, jax.local_devices()
    monte_carlo(
        {seed}, {n_runs}, hj.Gains(), hj.SimConfig(t_final={t_final}, u_max={u_max}),
        Uncertainty(x0_rate={x0_rate}), chunk_size=3, n_record={n_record},
        out_dir=sys.argv[1], progress=False,
    )
    """
)


@pytest.mark.slow
def test_device_count_does_not_change_the_results(study, tmp_path):
    """The study sharded over 2 (forced host) devices, in a subprocess, with chunk_size 3,
    equals the 1-device study in this process bitwise (each device's share of a chunk is
    padded to whole SIMD groups, see batch.padded_size)."""
    result, _ = study
    out = tmp_path / "two_devices"
    script = _TWO_DEVICES.format(
        seed=SEED,
        n_runs=N_RUNS,
        t_final=CFG.t_final,
        u_max=CFG.u_max,
        x0_rate=UNC.x0_rate,
        n_record=N_RECORD,
    )
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", script, str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = load_study(out)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["device_count"] == 2
    assert json.loads((out / "study.json").read_text())["chunk_size"] == 3
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [
        f"chunk_{c:05d}.npz" for c in range(-(-N_RUNS // 3))
    ]
    single = _run(devices=jax.local_devices()[:1])
    _assert_same(two._replace(out_dir=None), single)
    _assert_same(single, result._replace(out_dir=None))


def test_output_folder_contents(study):
    """study.json, one chunk per chunk, summary.csv (one row per run; columns name the
    parameters and metrics; values round-trip exactly), results.npz, metadata.json."""
    result, out = study
    assert sorted(p.name for p in out.iterdir()) == [
        "chunks",
        "metadata.json",
        "results.npz",
        "study.json",
        "summary.csv",
    ]
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [
        "chunk_00000.npz",
        "chunk_00001.npz",
        "chunk_00002.npz",
    ]
    spec = json.loads((out / "study.json").read_text())
    assert spec["seed"] == SEED and spec["n_runs"] == N_RUNS and spec["chunk_size"] == CHUNK
    assert spec["sim_config"]["t_final"] == CFG.t_final
    assert spec["uncertainty"]["x0_rate"] == UNC.x0_rate

    meta = json.loads((out / "metadata.json").read_text())
    assert meta["seed"] == SEED
    assert meta["versions"]["jax"] and meta["versions"]["numpy"]
    assert isinstance(meta["git_revision"], str) and meta["git_revision"]
    assert meta["config"]["n_runs"] == N_RUNS

    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert len(body) == N_RUNS
    assert all(len(r) == len(header) for r in body)
    assert len(set(header)) == len(header)
    cols = {name: np.array([r[j] for r in body]) for j, name in enumerate(header)}

    s, summ = result.scenarios, result.summary
    expected = {"index": s.index, "in_assumptions": s.in_assumptions.astype(int)}
    expected |= {f"plant.{f}": v for f, v in zip(hj.PlantParams._fields, s.plant, strict=True)}
    for f, v in zip(hj.HysteresisParams._fields, s.hysteresis, strict=True):
        expected |= {f"hysteresis.{f}_pitch": v[:, 0], f"hysteresis.{f}_yaw": v[:, 1]}
    for j, name in enumerate(("theta", "phi", "theta_dot", "phi_dot")):
        expected[f"x0_{name}"] = s.x0[:, j]
    per_axis = ("rms_z1", "max_abs_z1", "max_abs_z1_settled", "rms_u", "max_abs_u", "sat_time")
    for f in (*per_axis, "mean_abs_du"):
        v = getattr(summ, f)
        expected |= {f"{f}_pitch": v[:, 0], f"{f}_yaw": v[:, 1]}
    expected |= {"status": summ.status, "t_fail": summ.t_fail}
    assert set(header) == set(expected)
    for name, want in expected.items():
        got = cols[name].astype(float)
        np.testing.assert_array_equal(got, np.asarray(want, float), err_msg=name)
    assert np.any(cols["t_fail"] == "inf") and np.any(cols["status"] != "0")
    assert np.all(cols["rms_z1_pitch"] == [format(v, ".17g") for v in summ.rms_z1[:, 0]])

    with np.load(out / "results.npz") as d:
        np.testing.assert_array_equal(d["summary.rms_z1"], summ.rms_z1)
        np.testing.assert_array_equal(d["z1_record"], result.z1_record)


def test_load_study_round_trip(study):
    result, out = study
    loaded = load_study(out)
    assert loaded.out_dir == out
    _assert_same(loaded, result)
    with pytest.raises(ValueError, match="results.npz"):
        load_study(out / "chunks")


def test_resume_recomputes_only_the_missing_chunk(study, tmp_path, monkeypatch):
    """An interrupted study (last chunk and final outputs missing) resumed with resume=True
    computes only that chunk, leaves the finished chunk files untouched, and ends with the
    same results; resuming a finished study computes nothing."""
    result, out = study
    copy = tmp_path / "interrupted"
    shutil.copytree(out, copy)
    for name in ("chunks/chunk_00002.npz", "results.npz", "summary.csv", "metadata.json"):
        (copy / name).unlink()
    kept = {c: os.stat(copy / "chunks" / f"chunk_{c:05d}.npz") for c in (0, 1)}

    calls = []
    real = mc._batch_rollout

    def counting(*args, **kwargs):
        calls.append(args[3].Jp.shape)  # the chunk's plant batch
        return real(*args, **kwargs)

    monkeypatch.setattr(mc, "_batch_rollout", counting)
    resumed = _run(copy, resume=True)
    # one chunk of 4 runs, padded to whole SIMD groups on each of the local devices
    assert len(calls) == 1 and calls[0] == (padded_size(CHUNK, jax.local_device_count()),)
    for c, before in kept.items():
        after = os.stat(copy / "chunks" / f"chunk_{c:05d}.npz")
        assert (after.st_ino, after.st_mtime_ns, after.st_size) == (
            before.st_ino,
            before.st_mtime_ns,
            before.st_size,
        )
    assert (copy / "chunks" / "chunk_00002.npz").exists()
    _assert_same(resumed._replace(out_dir=None), result._replace(out_dir=None))
    _assert_same(load_study(copy)._replace(out_dir=None), result._replace(out_dir=None))
    assert (copy / "summary.csv").read_text() == (out / "summary.csv").read_text()

    calls.clear()
    again = _run(copy, resume=True)
    assert calls == []
    _assert_same(again._replace(out_dir=None), result._replace(out_dir=None))


def test_rerun_without_resume_is_refused(study):
    _, out = study
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="resume"):
        _run(out)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(
    "change",
    [
        {"seed": SEED + 1},
        {"n_runs": N_RUNS + 1},
        {"chunk_size": CHUNK + 1},
        {"uncertainty": Uncertainty(x0_rate=0.5)},
        {"cfg": hj.SimConfig(t_final=0.2, u_max=24.0)},
        {"gains": hj.Gains(K2=(70.0, 70.0))},
    ],
    ids=["seed", "n_runs", "chunk_size", "uncertainty", "cfg", "gains"],
)
@pytest.mark.parametrize("resume", [False, True])
def test_folder_of_another_study_is_refused(study, change, resume):
    _, out = study
    with pytest.raises(ValueError, match="another study"):
        _run(out, resume=resume, **change)


def test_non_empty_folder_without_a_study_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        _run(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_runs": 0}, "n_runs"),
        ({"n_runs": -3}, "n_runs"),
        ({"n_runs": 2.5}, "n_runs"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"chunk_size": -1}, "chunk_size"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"n_record": -1}, "n_record"),
        ({"cfg": "fast"}, "cfg"),
        ({"gains": {"k": 50.0}}, "gains"),
        ({"uncertainty": 0.2}, "uncertainty"),
    ],
)
def test_invalid_arguments_name_the_argument(tmp_path, kwargs, match):
    """Refused before anything is written."""
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=match):
        _run(out, **kwargs)
    assert not out.exists()


def test_initial_state_range_outside_the_bound_is_refused(tmp_path):
    """Validation of gains and scenario ranges happens before any folder is written."""
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="q"):
        _run(out, gains=hj.Gains(q=(-0.09, 0.03)))
    assert not out.exists()
