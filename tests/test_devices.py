"""One JAX CPU device per core at ``import heli_jax``, and results that do not depend on
the device count: simulate_batch and a monte_carlo study resumed on another count.

Every check runs in fresh processes (the device count is fixed when JAX's backend starts)."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import heli_jax as hj
from heli_jax import devices
from heli_jax.batch import Summary
from heli_jax.devices import DEVICES_ENV
from heli_jax.plant import UNCERTAIN_PLANT_FIELDS

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, *args, count: int | None = None, env: dict | None = None) -> str:
    """Run ``code`` in a fresh interpreter with no device setting of its own (no XLA_FLAGS,
    no JAX_NUM_CPU_DEVICES) but ``HELI_JAX_DEVICES=count``; returns its stdout."""
    drop = ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES", DEVICES_ENV)
    full = {k: v for k, v in os.environ.items() if k not in drop}
    full["JAX_PLATFORMS"] = "cpu"
    if count is not None:
        full[DEVICES_ENV] = str(count)
    full |= env or {}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        cwd=ROOT,
        env=full,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


_COUNT = """
    import json, os
    import heli_jax, jax
    print(json.dumps({
        "local": jax.local_device_count(),
        "default": heli_jax.devices.default_device_count(),
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "setup": heli_jax.devices.host_device_setup,
    }))
"""


def test_default_is_one_device_per_core_and_the_variable_overrides_it():
    """Without any flag: one device per available core; HELI_JAX_DEVICES=3 gives 3 (1 and 2:
    the processes of test_simulate_batch_is_bitwise_the_same_on_one_and_two_devices)."""
    default = json.loads(_python(_COUNT))
    assert default["local"] == default["default"] == default["cores"], default
    got = json.loads(_python(_COUNT, count=3))
    assert got["local"] == got["default"] == 3, got


def test_explicit_settings_and_an_initialised_backend_are_left_alone():
    """XLA_FLAGS that already force a count win over HELI_JAX_DEVICES; a backend that JAX
    started before ``import heli_jax`` keeps its single device."""
    flags = {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    got = json.loads(_python(_COUNT, count=2, env=flags))
    assert got["local"] == 3 and "left alone" in got["setup"], got
    late = _python(
        """
        import jax
        jax.numpy.zeros(1)  # starts the backend: one CPU device
        import heli_jax
        print(jax.local_device_count(), heli_jax.devices.host_device_setup)
        """,
        count=2,
    )
    assert late.split()[0] == "1" and "initialised" in late, late


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_device_count_is_refused(monkeypatch, value):
    monkeypatch.setenv(DEVICES_ENV, value)
    with pytest.raises(ValueError, match=DEVICES_ENV):
        devices.default_device_count()


N_RUNS = 40


def _write_scenarios(path: Path) -> None:
    """N_RUNS scenarios of the default uncertainty, drawn with NumPy (seed 7): every
    uncertain plant parameter and both channels' hysteresis within +-20 % of nominal,
    angles within half the bound, at rest; the processes below read them."""
    rng = np.random.default_rng(7)

    def spread(value, shape):
        return value * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, shape))

    arrays = {
        f"plant.{f}": spread(v, N_RUNS) if f in UNCERTAIN_PLANT_FIELDS else np.full(N_RUNS, v)
        for f, v in hj.PlantParams()._asdict().items()
    }
    for f, v in hj.HysteresisParams()._asdict().items():
        arrays[f"hysteresis.{f}"] = spread(v, (N_RUNS, 2))
    angles = 0.5 * np.asarray(hj.Gains().q) * rng.uniform(-1.0, 1.0, (N_RUNS, 2))
    arrays["x0"] = np.concatenate([angles, np.zeros((N_RUNS, 2))], axis=1)
    np.savez(path, **arrays)


_BATCH = """
    import json, sys
    import jax
    import numpy as np
    import heli_jax as hj

    with np.load(sys.argv[2]) as d:
        plant = hj.PlantParams(*(d[f"plant.{f}"] for f in hj.PlantParams._fields))
        hyst = hj.HysteresisParams(*(d[f"hysteresis.{f}"] for f in hj.HysteresisParams._fields))
        x0 = d["x0"]
    cfg = hj.SimConfig(t_final=0.5, u_max=24.0)  # float64, saturated and chattering

    def run(gains):
        return hj.simulate_batch(gains, cfg, plant=plant, hysteresis=hyst, x0=x0, record_every=10)

    summary, (t, z1, u) = run(hj.Gains())
    assert len(summary.rms_z1.sharding.device_set) == jax.local_device_count()
    if jax.local_device_count() > 1:
        traced = jax.jit(run)(hj.Gains())[0]  # traced inputs: not sharded, runs all the same
        assert traced.status.shape == (x0.shape[0],)
    np.save(sys.argv[1], np.asarray(z1))
    for name, value in zip(summary._fields, summary):
        np.save(f"{sys.argv[1]}.{name}.npy", np.asarray(value))
    print(json.dumps({
        "local": jax.local_device_count(),
        "default": hj.devices.default_device_count(),
        "saturated": int(np.sum(np.asarray(summary.sat_time) > 0)),
    }))
"""


def test_simulate_batch_is_bitwise_the_same_on_one_and_two_devices(tmp_path):
    """40 runs x 0.5 s at a 24 V limit (float64): the Summary and the record of a 1-device
    and a 2-device process (HELI_JAX_DEVICES=1 / 2, which give 1 / 2 devices) are equal
    bitwise; on two devices a jitted call (traced inputs, not sharded) runs too."""
    scenarios = tmp_path / "scenarios.npz"
    _write_scenarios(scenarios)
    outputs = {}
    for count in (1, 2):
        base = tmp_path / f"d{count}.npy"
        got = json.loads(_python(_BATCH, base, scenarios, count=count))
        assert got["local"] == got["default"] == count, got
        assert got["saturated"] > 0  # some runs reach the limit
        outputs[count] = base
    names = ["", *(f".{f}.npy" for f in Summary._fields)]
    for suffix in names:
        one = np.load(str(outputs[1]) + suffix)
        two = np.load(str(outputs[2]) + suffix)
        assert one.dtype == two.dtype and one.shape == two.shape, suffix
        np.testing.assert_array_equal(one, two, err_msg=suffix)


_STUDY = """
    import sys
    import jax
    import heli_jax as hj

    hj.monte_carlo(
        3, 1100, hj.Gains(), hj.SimConfig(t_final=0.05, u_max=24.0), n_record=8,
        out_dir=sys.argv[1], resume=sys.argv[2] == "resume", progress=False,
    )
    print(jax.local_device_count())
"""


@pytest.mark.slow
def test_a_study_started_on_one_device_resumes_on_two(tmp_path):
    """1100 runs with the default chunk size (1024 + 76) on one device; a copy without its
    last chunk and results resumes on two devices (the default chunk does not depend on the
    device count, so the folder is accepted) into the same summary.csv and results, bitwise."""
    first = tmp_path / "one_device"
    assert _python(_STUDY, first, "new", count=1).strip() == "1"
    spec = json.loads((first / "study.json").read_text())
    assert spec["chunk_size"] == 1024
    assert sorted(p.name for p in (first / "chunks").iterdir()) == [
        "chunk_00000.npz",
        "chunk_00001.npz",
    ]
    second = tmp_path / "resumed"
    shutil.copytree(first, second)
    for name in ("chunks/chunk_00001.npz", "results.npz", "summary.csv", "metadata.json"):
        (second / name).unlink()
    assert _python(_STUDY, second, "resume", count=2).strip() == "2"
    assert json.loads((second / "metadata.json").read_text())["device_count"] == 2
    assert (second / "summary.csv").read_bytes() == (first / "summary.csv").read_bytes()
    with np.load(first / "results.npz") as a, np.load(second / "results.npz") as b:
        assert a.files == b.files
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    with (
        np.load(first / "chunks" / "chunk_00001.npz") as a,
        np.load(second / "chunks" / "chunk_00001.npz") as b,
    ):
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
