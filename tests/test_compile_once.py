"""Programs are compiled once per static spec within a process: a second ``Objective`` or
``tune()`` with the same configuration builds no program (counted by JAX's compile events,
``heli_jax.compilation_cache.Compilations``), and one whose programs would differ (another
constant, another static field) gets its own."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.compilation_cache import Compilations
from heli_jax.tuning import estimators
from heli_jax.tuning.estimators import Objective


@pytest.fixture(scope="module")
def config():
    cfg = hj.load_tune_config("tuning/configs/robust.toml")
    return dataclasses.replace(
        cfg,
        sim=dataclasses.replace(cfg.sim, t_final=0.3),
        steps=2,
        n_train=4,
        n_validation=4,
        validate_every=1,
        grad_mode="smoothing",  # the cheapest estimator to compile
    )


def test_a_second_tune_with_the_same_configuration_compiles_nothing(config):
    with Compilations() as first:
        one = hj.tune(config, progress=False)
    with Compilations() as second:
        two = hj.tune(config, progress=False)
    assert first.lowered > 0  # the counter sees the first run's programs
    assert second.lowered == 0 and second.compiled == 0
    assert [r.get("objective") for r in one.history] == [r.get("objective") for r in two.history]


def test_objectives_of_equal_specs_share_programs_and_of_other_specs_do_not(config):
    a, b = Objective(config), Objective(config)
    assert a._programs is b._programs
    other = dataclasses.replace(config, weights=dataclasses.replace(config.weights, effort=1.0))
    assert Objective(other)._programs is not a._programs
    assert Objective(dataclasses.replace(config, grad_group=3))._programs is not a._programs


def test_a_shared_program_computes_with_its_own_constants(config):
    """Two configurations that differ only in an untuned gain (a constant the programs close
    over) give each its own value: the one a freshly built program gives."""
    tuned = config.parametrisation.names
    untuned = next(f for f in ("b1", "omega_hat0") if f not in tuned)
    gains = config.initial._replace(**{untuned: 2.0 * np.asarray(getattr(config.initial, untuned))})
    changed = dataclasses.replace(config, initial=gains)
    theta = config.parametrisation.init(changed.initial)
    indices = np.arange(4)
    shared = Objective(config)  # warms the cache for config
    value = float(Objective(changed).value(theta, 0, indices)[0])
    estimators._PROGRAMS.clear()
    fresh = float(Objective(changed).value(theta, 0, indices)[0])
    assert value == fresh
    assert value != float(shared.value(theta, 0, indices)[0])


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    from heli_jax import compilation_cache as cc

    monkeypatch.delenv(cc.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cc.cache_folder() == tmp_path / "xdg" / "heli_jax" / "jax"
    for off in ("off", "OFF", "0", "none", "false", "no"):
        monkeypatch.setenv(cc.CACHE_ENV, off)
        assert cc.cache_folder() is None and cc.enable() is None
    monkeypatch.setenv(cc.CACHE_ENV, str(tmp_path / "mine"))
    assert cc.cache_folder() == tmp_path / "mine"


def test_an_unusable_cache_folder_is_an_error_only_when_chosen(monkeypatch, tmp_path):
    from heli_jax import compilation_cache as cc

    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(cc.CACHE_ENV, str(blocker / "cache"))
    with pytest.raises(ValueError, match=r"^HELI_JAX_CACHE='.*file/cache': it cannot be created"):
        cc.enable()
    monkeypatch.delenv(cc.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # the default folder, under a file
    assert cc.enable() is None


def test_a_bad_cache_folder_is_one_line_before_any_work(monkeypatch, tmp_path, capsys):
    from heli_jax import compilation_cache as cc
    from heli_jax.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(cc.CACHE_ENV, str(blocker / "cache"))
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--t-final", "0.01"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("heli-jax: error: HELI_JAX_CACHE=") and err.count("\n") == 1
    assert not out.exists()


def test_a_second_monte_carlo_study_of_the_same_configuration_compiles_nothing():
    """Another seed and other gains values: the same draw and batch programs. (The draw was
    a new program for every study: a jitted closure over its seed.)"""
    cfg = hj.SimConfig(t_final=0.05)
    first = hj.monte_carlo(0, 4, hj.Gains(), cfg, progress=False)
    with Compilations() as second:
        other = hj.monte_carlo(7, 4, hj.Gains(b1=0.2), cfg, progress=False)
    assert second.lowered == 0 and second.compiled == 0
    want = hj.sample_scenarios(7, np.arange(4), hj.Uncertainty(), q=np.asarray(hj.Gains().q))
    np.testing.assert_array_equal(np.asarray(other.scenarios.x0), np.asarray(want.x0))
    assert not np.array_equal(np.asarray(other.scenarios.x0), np.asarray(first.scenarios.x0))


def test_a_monte_carlo_chunk_and_simulate_batch_of_its_scenarios_share_one_program():
    """On one device, a study's chunk and ``simulate_batch`` of the same scenarios (same
    loop, batch and record) run one compiled closed-loop program: the chunk's batch is not
    committed to a one-device layout of its own (it was, and the loop compiled twice). The
    two agree bitwise."""
    from heli_jax import batch
    from heli_jax.montecarlo import RECORD_EVERY

    if len(jax.local_devices()) != 1:
        pytest.skip("the shared program is the one-device layout's")
    cfg = hj.SimConfig(t_final=0.05)
    study = hj.monte_carlo(3, 8, hj.Gains(), cfg, progress=False)
    scen = study.scenarios
    before = batch._batch_rollout._cache_size()
    summary, _ = hj.simulate_batch(
        hj.Gains(),
        cfg,
        plant=scen.plant,
        hysteresis=scen.hysteresis,
        x0=scen.x0,
        record_every=RECORD_EVERY,
    )
    assert batch._batch_rollout._cache_size() == before
    np.testing.assert_array_equal(np.asarray(summary.rms_z1), np.asarray(study.summary.rms_z1))
