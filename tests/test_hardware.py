"""Hardware effects: quantisation, filtered derivative, delay, noise and disturbance against
hand-computed cases, and the hardware loop with every effect off equal to the ideal loop."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj
from heli_jax.hardware import (
    SensorState,
    disturbance_torque,
    filter_coefficient,
    filtered_derivative,
    measure,
)

DELTA = 2 * math.pi / 2048
C = float(hj.HysteresisParams().p_d)


def _trajectories_equal(a, b):
    a, b = a.arrays(), b.arrays()
    assert sorted(a) == sorted(b)
    for f in a:
        np.testing.assert_array_equal(a[f], b[f], f)


def test_quantise_hand_cases_and_straight_through_gradient():
    a = jnp.array([0.0, 0.4 * DELTA, 0.6 * DELTA, -1.6 * DELTA, 10.2 * DELTA, math.pi])
    want = np.array([0.0, 0.0, DELTA, -2 * DELTA, 10 * DELTA, 1024 * DELTA])
    np.testing.assert_allclose(hj.quantise(a, 2048), want, rtol=1e-15, atol=0)
    np.testing.assert_allclose(hj.quantise(1.0, 4), math.pi / 2, rtol=1e-15)  # 90-degree grid
    grad = jax.grad(lambda v: jnp.sum(3.0 * hj.quantise(v, 2048)))(a)
    np.testing.assert_array_equal(grad, np.full(6, 3.0))


def test_filtered_derivative_hand_computed():
    """v_k = a v_{k-1} + (1 - a)(y_k - y_{k-1}) / dt on angles 0, d, d, 3d."""
    dt, fc = 2e-3, 50.0
    a = math.exp(-2 * math.pi * fc * dt)
    assert filter_coefficient(fc, dt) == pytest.approx(a, rel=1e-15)
    v1 = (1 - a) * DELTA / dt
    v2 = a * v1
    v3 = a * v2 + (1 - a) * 2 * DELTA / dt
    state = SensorState(jnp.zeros(2), jnp.zeros(2))
    got = []
    for y in (DELTA, DELTA, 3 * DELTA):
        v, state = filtered_derivative(jnp.array([y, -y]), state, a, dt)
        got.append(np.asarray(v))
    np.testing.assert_allclose(np.array(got)[:, 0], [v1, v2, v3], rtol=1e-13)
    np.testing.assert_allclose(np.array(got)[:, 1], [-v1, -v2, -v3], rtol=1e-13)


def test_filtered_derivative_of_a_ramp_and_a_slow_sine():
    """A ramp of slope r gives r; a sine at w << w_c is differentiated with the gain and
    phase of s w_c / (s + w_c)."""
    dt, fc = 1e-3, 50.0
    a = filter_coefficient(fc, dt)
    t = np.arange(4000) * dt
    w, wc = 2.0 * np.pi * 2.0, 2 * np.pi * fc
    y = np.stack([0.7 * t, np.sin(w * t)], axis=1)
    state, out = SensorState(jnp.asarray(y[0]), jnp.zeros(2)), []
    for yk in y:
        v, state = filtered_derivative(jnp.asarray(yk), state, a, dt)
        out.append(np.asarray(v))
    out = np.array(out)
    np.testing.assert_allclose(out[-100:, 0], 0.7, rtol=1e-9)
    h = 1j * w * wc / (1j * w + wc)
    want = np.abs(h) * np.sin(w * t + np.angle(h))
    np.testing.assert_allclose(out[2000:, 1], want[2000:], atol=0.01 * w)  # 1% of the peak


def test_measure_noise_is_seeded_per_sample_with_the_stated_level():
    hw = hj.Hardware(angle_noise=1e-3, rate_noise=2e-2)
    x = jnp.array([0.1, -0.2, 0.3, 0.4])
    key = jax.random.key(5)
    draws = np.array([np.asarray(measure(hw, x, k, None, key, None, 1e-3)[0]) for k in range(400)])
    noise = draws - np.asarray(x)
    np.testing.assert_allclose(noise.std(axis=0), [1e-3, 1e-3, 2e-2, 2e-2], rtol=0.15)
    assert abs(np.corrcoef(noise[:-1, 0], noise[1:, 0])[0, 1]) < 0.2  # white
    again = measure(hw, x, 7, None, key, None, 1e-3)[0]
    np.testing.assert_array_equal(again, draws[7])  # a function of (key, k) only
    other = measure(hw, x, 7, None, jax.random.key(6), None, 1e-3)[0]
    assert not np.array_equal(other, draws[7])


def test_disturbance_torque_enters_the_accelerations():
    hw = hj.Hardware(
        disturbance=(0.01, -0.02), disturbance_amplitude=(0.005, 0.0), disturbance_omega=3.0
    )
    t = jnp.asarray(0.4)
    tau = disturbance_torque(hw, t)
    np.testing.assert_allclose(tau, [0.01 + 0.005 * math.sin(1.2), -0.02], rtol=1e-15)
    x, u_act = np.array([0.2, 0.1, 0.3, -0.4]), np.array([4.0, -3.0])
    p = ref.TABLE_I
    j_p = p["Jp"] + p["Ma"] * p["ln"] ** 2
    j_y = p["Jy"] + p["Ma"] * p["ln"] ** 2 * math.cos(0.2) ** 2
    want = ref.plant_rhs(x, u_act, p) + np.array([0, 0, tau[0] / j_p, tau[1] / j_y])
    got = hj.plant_rhs(jnp.asarray(x), jnp.asarray(u_act), hj.PlantParams(), tau)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def _pd_command_numpy(x, t, gains):
    """The PD law written out in NumPy (see heli_jax.baselines), for the delay test."""
    p = ref.TABLE_I
    x_d, xd_dot, _ = ref.sine_reference()(t)
    j_p = p["Jp"] + p["Ma"] * p["ln"] ** 2
    grav = np.array([p["Ma"] * p["g"] * p["ln"] * math.cos(x[0]) / j_p, 0.0])
    accel = -gains.Kp * (x[:2] - x_d) - gains.Kd * (x[2:] - xd_dot) + grav
    return np.linalg.solve(ref.input_matrix(x, p), accel) / C


def test_delay_applies_the_previous_command():
    """With the delay, u[0] = 0 and u[k+1] = clip(command computed from x[k] at t_k)."""
    gains = hj.PDGains()
    cfg = hj.SimConfig(t_final=0.3, controller="pd", u_max=24.0, hardware=hj.Hardware(delay=True))
    traj = hj.simulate(gains, cfg)
    x, t, u = np.asarray(traj.x), np.asarray(traj.t), np.asarray(traj.u)
    np.testing.assert_array_equal(u[0], 0.0)
    want = np.array(
        [np.clip(_pd_command_numpy(x[k], t[k], gains), -24, 24) for k in range(len(t) - 1)]
    )
    np.testing.assert_allclose(u[1:], want, rtol=1e-10, atol=1e-10)
    ideal = hj.simulate(gains, dataclasses.replace(cfg, hardware=hj.Hardware()))
    assert not np.allclose(ideal.u, traj.u)


def test_rollout_rates_are_the_filtered_derivative_of_the_encoder_angles():
    """Under PD (whose recorded z2 is the measured rate minus x_d_dot), the rates the
    controller used equal a NumPy filter run on round(x / delta) delta of the true angles."""
    hw = hj.Hardware(encoder_counts=2048, velocity_cutoff=30.0)
    cfg = hj.SimConfig(t_final=1.0, dt=2e-3, controller="pd", u_max=24.0, hardware=hw)
    traj = hj.simulate(hj.PDGains(), cfg)
    y = np.round(np.asarray(traj.x)[:, :2] / DELTA) * DELTA
    a = math.exp(-2 * math.pi * 30.0 * 2e-3)
    v, prev, want = np.zeros(2), y[0], []
    for yk in y:
        v = a * v + (1 - a) * (yk - prev) / 2e-3
        prev = yk
        want.append(v)
    xd_dot = np.array([ref.sine_reference()(t)[1] for t in np.asarray(traj.t)])
    np.testing.assert_allclose(np.asarray(traj.z2) + xd_dot, np.array(want), rtol=1e-9, atol=1e-9)
    x_d = np.asarray(traj.x_d)
    np.testing.assert_allclose(traj.z1, np.asarray(traj.x)[:, :2] - x_d, rtol=0, atol=1e-15)  # true


def test_the_controllers_own_rate_cutoff_sets_the_filter_per_axis():
    """``PDGains.rate_cutoff`` (80 / 12 Hz) overrides the loop's 30 Hz: the rates the
    controller used equal a NumPy filter with those poles; 0 keeps the loop's cut-off. (The
    loop of the test above: the gains are traced, one compiled program for the three.)"""
    hw = hj.Hardware(encoder_counts=2048, velocity_cutoff=30.0)
    cfg = hj.SimConfig(t_final=1.0, dt=2e-3, controller="pd", u_max=24.0, hardware=hw)
    for own, cutoff in ((np.array([80.0, 12.0]), np.array([80.0, 12.0])), (0.0, 30.0)):
        traj = hj.simulate(hj.PDGains(rate_cutoff=own), cfg)
        y = np.round(np.asarray(traj.x)[:, :2] / DELTA) * DELTA
        a = np.exp(-2 * np.pi * cutoff * 2e-3)
        v, prev, want = np.zeros(2), y[0], []
        for yk in y:
            v = a * v + (1 - a) * (yk - prev) / 2e-3
            prev = yk
            want.append(v)
        xd_dot = np.array([ref.sine_reference()(t)[1] for t in np.asarray(traj.t)])
        rates = np.asarray(traj.z2) + xd_dot
        np.testing.assert_allclose(rates, np.array(want), rtol=1e-9, atol=1e-9)


def test_gradient_with_respect_to_the_rate_cutoff_matches_finite_differences():
    """Reverse mode against central differences of the same cost (its values taken from
    ``jax.value_and_grad``: the compiled programs of the gradient, no forward-only one)."""
    cfg = hj.preset("hardware", t_final=0.3, controller="proposed")
    # no quantisation (its straight-through derivative is not that of the rounded loop)
    hw = dataclasses.replace(cfg.hardware, angle_noise=0.0, encoder_counts=None)
    cfg = dataclasses.replace(cfg, hardware=hw)

    def cost(rc):
        traj = hj.simulate(hj.Gains(rate_cutoff=rc), cfg)
        return jnp.sum(traj.z1**2) + 1e-4 * jnp.sum(traj.u**2)

    def value(rc):
        return jax.value_and_grad(cost)(rc)[0]

    rc = jnp.array([40.0, 25.0])
    grad = jax.grad(cost)(rc)
    h = 1e-4
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (value(rc + e) - value(rc - e)) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-12)
    assert np.all(np.asarray(grad) != 0)


@pytest.mark.parametrize("controller", ["proposed", pytest.param("lqr", marks=pytest.mark.slow)])
def test_hardware_preset_with_every_effect_off_is_the_ideal_loop(controller):
    """Slow for "lqr"; default counterpart:
    ``test_hardware_preset_with_every_effect_off_is_the_ideal_loop[proposed]`` (the same
    hardware loop, its effects off, against the ideal one)."""
    gains = hj.default_gains(controller)
    hw = hj.preset("hardware", t_final=0.5, controller=controller)
    off = dataclasses.replace(hw, u_max=None, hardware=hj.Hardware())
    ideal = hj.SimConfig(t_final=0.5, dt=hw.dt, n_substeps=hw.n_substeps, controller=controller)
    _trajectories_equal(hj.simulate(gains, off), hj.simulate(gains, ideal))
    silent = hj.Hardware(angle_noise=0.0, rate_noise=0.0, disturbance=0.0, delay=False)
    _trajectories_equal(
        hj.simulate(gains, dataclasses.replace(off, hardware=silent)), hj.simulate(gains, ideal)
    )


def test_plant_dt_is_substeps():
    a = hj.SimConfig(t_final=0.2, dt=2e-3, plant_dt=5e-4)
    assert a.n_substeps == 4
    _trajectories_equal(
        hj.simulate(hj.Gains(), a),
        hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.2, dt=2e-3, n_substeps=4)),
    )


def test_noise_seeded_per_run_in_batches_and_monte_carlo():
    """A run's sensor noise is a function of its key only: batch or single run, the chunk
    of a Monte Carlo study it falls in (chunks of 6 and of 16 runs, each padded to one
    batch of 16: one compiled program for both) or its place in that chunk."""
    cfg = hj.preset("hardware", t_final=0.4, controller="pd")
    gains = hj.default_gains("pd")
    s = hj.sample_scenarios(0, np.arange(3), hj.Uncertainty())
    keys = jax.random.split(jax.random.key(11), 3)
    batch = hj.simulate_batch(
        gains, cfg, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0, noise_key=keys
    )
    for i in range(3):
        plant_i = hj.PlantParams(*(np.asarray(v)[i] for v in s.plant))
        hyst_i = hj.HysteresisParams(*(np.asarray(v)[i] for v in s.hysteresis))
        traj = hj.simulate(
            gains, cfg, plant=plant_i, hysteresis=hyst_i, x0=s.x0[i], noise_key=keys[i]
        )
        rms = np.sqrt(np.mean(np.asarray(traj.z1) ** 2, axis=0))
        np.testing.assert_allclose(batch.rms_z1[i], rms, rtol=1e-9)
    a = hj.simulate(gains, cfg, noise_key=1)
    b = hj.simulate(gains, cfg, noise_key=2)
    _trajectories_equal(a, hj.simulate(gains, cfg, noise_key=jax.random.key(1)))
    assert not np.array_equal(a.x, b.x)
    small = hj.monte_carlo(0, 20, gains, cfg, chunk_size=6, progress=False, n_record=0)
    large = hj.monte_carlo(0, 20, gains, cfg, chunk_size=16, progress=False, n_record=0)
    np.testing.assert_array_equal(small.summary.rms_z1, large.summary.rms_z1)


@pytest.mark.slow
def test_gradient_through_the_hardware_loop_is_finite_and_nonzero():
    """Slow; default counterpart: ``test_gradient_with_respect_to_the_rate_cutoff_matches_
    finite_differences`` (a gradient through the hardware loop against finite differences)."""
    cfg = hj.preset("hardware", t_final=0.5)

    def loss(k2):
        return jnp.mean(hj.simulate(hj.Gains(K2=k2), cfg).z1 ** 2)

    g = jax.grad(loss)(jnp.array([60.0, 60.0]))
    assert np.all(np.isfinite(g)) and np.any(g != 0)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: hj.Hardware(encoder_counts=0), "hardware.encoder_counts"),
        (lambda: hj.Hardware(encoder_counts=20.5), "hardware.encoder_counts"),
        (lambda: hj.Hardware(velocity_cutoff=0.0), "hardware.velocity_cutoff"),
        (lambda: hj.Hardware(velocity_cutoff=-50.0), "hardware.velocity_cutoff"),
        (lambda: hj.Hardware(angle_noise=-1e-3), "hardware.angle_noise"),
        (lambda: hj.Hardware(rate_noise=-1.0), "hardware.rate_noise"),
        (lambda: hj.Hardware(rate_noise=0.1, velocity_cutoff=50.0), "hardware.rate_noise"),
        (lambda: hj.Hardware(disturbance_omega=-1.0), "hardware.disturbance_omega"),
        (lambda: hj.Hardware(disturbance=(1.0, 2.0, 3.0)), "hardware.disturbance"),
        (lambda: hj.Hardware(delay=1), "hardware.delay"),
        (lambda: hj.SimConfig(plant_dt=0.0), "plant_dt"),
        (lambda: hj.SimConfig(plant_dt=-1e-4), "plant_dt"),
        (lambda: hj.SimConfig(dt=1e-3, plant_dt=3e-4), "plant_dt"),
        (lambda: hj.SimConfig(dt=1e-3, plant_dt=2e-3), "plant_dt"),
        (lambda: hj.SimConfig(dt=1e-3, plant_dt=2.5e-4, n_substeps=2), "n_substeps"),
        (lambda: hj.SimConfig(hardware="hardware"), "hardware"),
        (lambda: hj.preset("lab"), "preset"),
        (lambda: hj.preset("hardware", controller="pid"), "controller"),
        (
            lambda: hj.simulate(hj.Gains(), hj.preset("hardware", t_final=0.01), noise_key=-1),
            "noise_key",
        ),
    ],
)
def test_bad_hardware_input_names_the_field(make, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        make()


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["simulate", "--preset", "lab"], "preset"),
        (["simulate", "--controller", "lqr", "--gain", "k=1"], "'k'"),
        (["simulate", "--preset", "hardware", "--dt", "1.25e-3"], "plant_dt"),
        (["montecarlo", "--controller", "pid"], "controller"),
        (["paper", "--preset", "hardware", "--dt", "1e-3"], "--dt"),
    ],
)
def test_cli_bad_hardware_input_is_one_line(argv, match, capsys, tmp_path):
    from heli_jax.cli import main

    assert main([*argv[:1], "--out", str(tmp_path / "o"), *argv[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("heli-jax: error: ") and match in err, err


def test_cli_paper_hardware_writes_cases_1_2_beside_ideal(tmp_path):
    from heli_jax.cli import main

    out = tmp_path / "hw"
    # the README's command is checked at this horizon too (test_readme_commands.py)
    assert main(["paper", "--preset", "hardware", "--out", str(out), "--t-final", "0.4"]) == 0
    for name in (
        "fig6_case1_hardware.png",
        "fig7_case2_hardware.png",
        "fig8_error_comparison_hardware.png",
        "ideal_vs_hardware.png",
        "metrics.md",
        "metrics.json",
        "metadata.json",
    ):
        assert (out / name).exists(), name
    table = (out / "metrics.md").read_text()
    for row in ("case1 ideal", "case1 hardware", "case2 ideal", "case2 hardware"):
        assert f"| {row} (" in table


def test_cli_simulate_baseline_with_hardware_preset(tmp_path, capsys):
    from heli_jax.cli import main

    out = tmp_path / "s"
    argv = ["simulate", "--out", str(out), "--preset", "hardware", "--controller", "lqr"]
    assert main([*argv, "--t-final", "0.5"]) == 0
    assert "status: ok" in capsys.readouterr().out


@pytest.mark.parametrize(
    "page", ["hardware.md", pytest.param("baselines.md", marks=pytest.mark.slow)]
)
def test_docs_examples_run(page):
    """The Python example of the page runs and gives a finite, in-bound run.

    Slow for baselines.md (a 20 s run and a 64-run study of 20 s); default counterpart:
    ``test_docs_examples_run[hardware.md]`` (a page's example, run the same way; the calls
    of baselines.md's are those of ``test_baselines.py`` and ``test_montecarlo.py``)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / page).read_text()
    block = text.split("```python\n")[1].split("```")[0]
    scope = {}
    exec(compile("import heli_jax as hj\n" + block, page, "exec"), scope)
    traj = scope["traj"]
    assert int(traj.status) == 0 and np.all(np.isfinite(np.asarray(traj.z1)))
    if "result" in scope:
        assert len(scope["result"].summary.status) == 64
