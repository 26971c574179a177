"""Bad input: explicit cases, each a ValueError that names the field and the value, raised
before anything is traced or written (README, "Bad input")."""

import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest

import heli_jax as hj
from heli_jax import rollout
from heli_jax.cli import main
from heli_jax.config import MAX_RECORD_BYTES, MAX_STEPS
from heli_jax.rollout import prepare_inputs
from heli_jax.tuning import TuneConfig, load_tune_config

ROOT = Path(__file__).resolve().parents[1]
TINY = hj.SimConfig(t_final=0.002)


def _toml(tmp_path, text):
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------- types


def test_gains_given_as_text_are_refused():
    """'50' is not a number (it was converted silently)."""
    with pytest.raises(ValueError, match=r"gains\.k='50' must be a number"):
        hj.simulate(hj.Gains(k="50"), TINY)


def test_gains_given_as_a_list_of_text_name_the_field():
    """['50'] was a TypeError from jnp.asarray."""
    with pytest.raises(ValueError, match=r"gains\.k=\['50'\] must be a number"):
        hj.simulate(hj.Gains(k=["50"]), TINY)


def test_a_bool_is_not_a_number_of_substeps():
    with pytest.raises(ValueError, match="^n_substeps=True"):
        hj.SimConfig(n_substeps=True)


def test_fresh_given_as_text_in_toml_is_refused(tmp_path):
    """fresh = "no" meant true."""
    with pytest.raises(ValueError, match="fresh='no' must be true or false"):
        load_tune_config(_toml(tmp_path, '[scenarios]\nfresh = "no"\n'))


def test_fresh_given_as_text_in_the_api_is_refused():
    with pytest.raises(ValueError, match="fresh='no'"):
        TuneConfig(fresh="no")


def test_per_channel_given_as_text_is_refused():
    with pytest.raises(ValueError, match="uncertainty.hysteresis_per_channel='no'"):
        hj.Uncertainty(hysteresis_per_channel="no")


def test_x0_fraction_given_as_text_in_toml_names_the_field(tmp_path):
    """A TypeError ('<=' between float and str) before."""
    with pytest.raises(ValueError, match=r"uncertainty\.x0_fraction='0\.5'"):
        load_tune_config(_toml(tmp_path, '[uncertainty]\nx0_fraction = "0.5"\n'))


def test_tunable_names_given_as_a_number_names_the_field(tmp_path):
    """A TypeError ('int' object is not iterable) before."""
    with pytest.raises(ValueError, match=r"tunable\.names=5"):
        load_tune_config(_toml(tmp_path, "[tunable]\nnames = 5\n"))


def test_monte_carlo_without_devices_names_devices():
    """devices=[] was a ZeroDivisionError."""
    with pytest.raises(ValueError, match=r"^devices=\[\]"):
        hj.monte_carlo(0, 4, hj.Gains(), TINY, devices=[], progress=False)


def test_a_401_digit_integer_in_a_gains_file_names_the_field(tmp_path):
    """An OverflowError (int too large to convert to float) before."""
    path = tmp_path / "g.json"
    path.write_text('{"controller": "proposed", "gains": {"b1": ' + "9" * 401 + "}}")
    with pytest.raises(ValueError, match=r"b1=<401-digit integer> must be a finite number"):
        hj.load_gains(path)


def test_a_seed_beyond_64_bits_names_the_seed():
    """An OverflowError from jax.random.key before."""
    with pytest.raises(ValueError, match="^seed=99999999999999999999 must be an integer"):
        hj.monte_carlo(99999999999999999999, 4, hj.Gains(), TINY, progress=False)
    with pytest.raises(ValueError, match="^seed="):
        TuneConfig(seed=99999999999999999999)


def test_an_infinite_uncertainty_level_is_refused_before_any_draw(monkeypatch):
    """A scale of inf was accepted and drew infinite plants."""

    def never(*args, **kwargs):
        raise AssertionError("drawn")

    monkeypatch.setattr(hj.montecarlo, "sample_scenarios", never)
    with pytest.raises(ValueError, match="^uncertainty.plant=inf must be"):
        hj.monte_carlo(0, 4, hj.Gains(), TINY, hj.Uncertainty(plant=float("inf")))


def test_the_cli_reports_a_huge_seed_in_one_line(tmp_path, capsys):
    """An OverflowError traceback before."""
    argv = ["montecarlo", "--out", str(tmp_path / "o"), "--runs", "4", "--t-final", "0.002"]
    assert main([*argv, "--seed", "99999999999999999999", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed=" in err[0]
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- messages name the field


def test_a_text_uncertainty_level_in_toml_names_the_field(tmp_path):
    """'could not convert string to float' before."""
    with pytest.raises(ValueError, match=r"uncertainty\.plant='high'") as err:
        load_tune_config(_toml(tmp_path, '[uncertainty]\nplant = "high"\n'))
    assert "c.toml" in str(err.value)


def test_a_bad_nominal_model_is_reported_as_the_model():
    """The nominal model's Jp, not a plant drawn from it."""
    model = hj.PlantParams()._replace(Jp=-1)
    with pytest.raises(ValueError, match=r"^model\.Jp=-1\.0 must be positive"):
        hj.monte_carlo(0, 4, hj.Gains(), TINY, model=model, progress=False)


def test_a_corrupt_study_json_names_the_file(tmp_path):
    """A bare json.JSONDecodeError before."""
    out = tmp_path / "study"
    out.mkdir()
    (out / "study.json").write_text('{"seed": 0, "n_ru')
    with pytest.raises(ValueError, match=r"study\.json.*corrupt"):
        hj.monte_carlo(0, 4, hj.Gains(), TINY, out_dir=out, progress=False)


# ---------------------------------------------------------------- impossible sizes


def test_a_horizon_beyond_max_steps_is_refused():
    assert MAX_STEPS == 10**8
    with pytest.raises(ValueError, match=r"^t_final=1000000000000\.0 .*MAX_STEPS"):
        hj.SimConfig(t_final=1e12)
    with pytest.raises(ValueError, match="^t_final="):
        hj.SimConfig(t_final=1e308, dt=1e-10)  # t_final / dt overflows
    with pytest.raises(ValueError, match="^n_substeps=.*RK4 plant steps"):
        hj.SimConfig(n_substeps=10**5)


def test_simulate_refuses_a_record_over_the_memory_budget():
    """40000 s at 1 kHz: 4e7 samples of 18 float64, 5.4 GiB; simulate_batch takes it."""
    assert MAX_RECORD_BYTES == 4 * 2**30
    cfg = hj.SimConfig(t_final=40000.0)
    with pytest.raises(ValueError, match="GiB.*simulate_batch"):
        prepare_inputs(None, cfg, None, None, None, None, None)
    plant = hj.PlantParams(*(np.full(1, v) for v in hj.PlantParams()))
    hyst = hj.HysteresisParams(*(np.full(1, v) for v in hj.HysteresisParams()))
    prepare_inputs(None, cfg, plant, None, hyst, np.zeros((1, 4)), None, (1,))  # no record
    prepare_inputs(None, hj.SimConfig(t_final=40000.0, dtype="float32"), *[None] * 5)  # 2.7 GiB


def test_simulate_checks_the_record_before_tracing(monkeypatch):
    monkeypatch.setattr(rollout, "MAX_RECORD_BYTES", 1000)

    def never(*args, **kwargs):
        raise AssertionError("traced")

    monkeypatch.setattr(rollout, "_rollout", never)
    with pytest.raises(ValueError, match="simulate_batch"):
        hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.1))


# ---------------------------------------------------------------- draws outside the assumptions


def test_batched_draws_get_shape_and_finiteness_checks_only():
    """A negative inertia in a batch is simulated; unbatched, or in the nominal model, it is
    refused; a non-finite draw is refused in both."""
    plant = hj.PlantParams(*(np.full(2, v) for v in hj.PlantParams()))._replace(
        Jp=np.array([0.02, -0.02])
    )
    hyst = hj.HysteresisParams(k_l=np.array([1.0, -1.0]), p_d=np.array([3.0, 1.0]), k_v=2.0)
    hyst = hyst._replace(k_v=np.array([2.0, 2.0]))
    x0 = np.zeros((2, 4))
    prepare_inputs(None, TINY, plant, None, hyst, x0, None, batch_shape=(2,))
    with pytest.raises(ValueError, match=r"^plant\.Jp=-0\.02 must be positive"):
        prepare_inputs(None, TINY, hj.PlantParams(Jp=-0.02), None, None, None, None)
    with pytest.raises(ValueError, match=r"^model\.Jp"):
        prepare_inputs(None, TINY, plant, hj.PlantParams(Jp=-0.02), hyst, x0, None, (2,))
    bad = plant._replace(Jp=np.array([0.02, np.nan]))
    with pytest.raises(ValueError, match=r"^plant\.Jp=\[0\.02, nan\] must be finite"):
        prepare_inputs(None, TINY, bad, None, hyst, x0, None, batch_shape=(2,))


def test_a_study_outside_the_assumptions_runs_and_counts_them():
    """--uncertainty 1.5 makes negative inertias: simulated as drawn, flagged, counted; no
    statistic is NaN (t_fail is +inf exactly for the runs that did not fail)."""
    result = hj.monte_carlo(
        0,
        32,
        hj.Gains(),
        hj.SimConfig(t_final=0.2),
        hj.Uncertainty(plant=1.5, hysteresis=1.5),
        progress=False,
    )
    inside = np.asarray(result.scenarios.in_assumptions)
    assert 0 < np.sum(~inside) < 32
    summary = result.summary
    for name in summary._fields:
        if name not in ("status", "t_fail"):
            assert np.all(np.isfinite(getattr(summary, name))), name
    status, t_fail = np.asarray(summary.status), np.asarray(summary.t_fail)
    assert set(np.unique(status)) <= {0, 1, 2}
    np.testing.assert_array_equal(np.isfinite(t_fail), status != 0)


# ---------------------------------------------------------------- tuning defaults and TOML


def test_the_default_gradient_is_smoothing():
    """The default loop has the 24 V limit, where the exact reverse gradient explodes."""
    config = TuneConfig()
    assert config.sim.u_max == 24.0 and config.grad_mode == "smoothing"


@pytest.mark.parametrize("name", ["ideal", "robust", "robust_truncated"])
def test_committed_tuning_configs_state_their_gradient_mode(name):
    """A committed result does not depend on the default estimator."""
    path = ROOT / "tuning" / "configs" / f"{name}.toml"
    assert "mode" in tomllib.loads(path.read_text())["gradient"]
    load_tune_config(path)


def test_toml_preset_hardware_then_overrides(tmp_path):
    text = '[simulation]\npreset = "hardware"\nt_final = 0.1\ncontroller = "lqr"\n'
    config = load_tune_config(_toml(tmp_path, text))
    assert config.sim == hj.preset("hardware", t_final=0.1, controller="lqr")
    text = '[simulation]\npreset = "hardware"\nt_final = 0.1\nn_substeps = 2\n'
    assert load_tune_config(_toml(tmp_path, text)).sim.plant_dt is None  # dt / n_substeps
    with pytest.raises(ValueError, match="simulation.preset='fast'"):
        load_tune_config(_toml(tmp_path, '[simulation]\npreset = "fast"\n'))


def test_toml_hardware_table(tmp_path):
    text = (
        '[simulation]\npreset = "hardware"\nt_final = 0.1\n'
        "[hardware]\ndelay = false\ndisturbance = [0.001, 0.0]\n"
    )
    sim = load_tune_config(_toml(tmp_path, text)).sim
    expected = hj.config.HARDWARE
    assert sim.hardware == hj.Hardware(
        delay=False,
        encoder_counts=expected.encoder_counts,
        velocity_cutoff=expected.velocity_cutoff,
        angle_noise=expected.angle_noise,
        disturbance=(0.001, 0.0),
    )
    sim = load_tune_config(_toml(tmp_path, "[hardware]\nencoder_counts = 1024\n")).sim
    assert sim.hardware == hj.Hardware(encoder_counts=1024) and sim.u_max == 24.0
    for text, match in [
        ('[hardware]\ndelay = "no"\n', "hardware.delay='no'"),
        ("[hardware]\nencoder_counts = true\n", "hardware.encoder_counts=True"),
        ("[hardware]\ndisturbance = [1.0, 2.0, 3.0]\n", "hardware.disturbance="),
        ("[hardware]\nangle_noise = -1.0\n", "hardware.angle_noise=-1.0"),
        ("[hardware]\nlag = 1\n", r"\[hardware\].lag"),
    ]:
        with pytest.raises(ValueError, match=match):
            load_tune_config(_toml(tmp_path, text))


def test_a_traced_record_check_does_not_block_jit():
    """The record check reads only the static config: simulate still runs under jit."""
    traj = jax.jit(lambda g: hj.simulate(g, TINY).z1)(hj.Gains(k=np.array([40.0, 45.0])))
    assert np.all(np.isfinite(np.asarray(traj)))


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: __import__("heli_jax.tuning").tuning.Parametrisation(names=5), "names"),
        (lambda: hj.CostWeights(tracking=True), "weights.tracking"),
        (lambda: hj.CostWeights(beta=10**400), "weights.beta"),
        (lambda: hj.Hardware(encoder_counts=True), "hardware.encoder_counts"),
        (lambda: hj.Hardware(disturbance=("a", "b")), "hardware.disturbance"),
        (lambda: hj.Hardware(angle_noise=10**400), "hardware.angle_noise"),
    ],
)
def test_api_objects_refuse_bools_strings_and_huge_numbers(make, field):
    with pytest.raises(ValueError, match=field):
        make()


@pytest.mark.parametrize("key", [True, -1, 10**30])
def test_noise_key_must_be_a_seed_or_a_key(key):
    with pytest.raises(ValueError, match="^noise_key="):
        hj.simulate(cfg=hj.preset("hardware", t_final=0.004), noise_key=key)


def test_cli_gain_without_a_number_names_the_gain(capsys):
    from heli_jax.cli import main

    assert main(["simulate", "--out", "/nonexistent-dir-xyz/out", "--gain", "k=abc"]) == 2
    assert "--gain k=" in capsys.readouterr().err
