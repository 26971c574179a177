"""Closed-loop rollout: parity with the slow NumPy loop, failure handling, batching, dtypes."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj
from heli_jax.rollout import _rollout, prepare_inputs

FIELDS = ("x", "x_d", "z1", "z2", "u", "u_act", "W_hat_norm", "varpi_hat", "omega_hat")
# Horizon of the short runs: test_montecarlo.py's single runs are these loops (the
# persistent compilation cache shares the programs between the files).
T_SHORT = 0.2
Q = np.asarray(ref.SECTION_IV_GAINS["q"])


def _assert_matches(traj, want, upto=None, rtol=1e-9):
    """Every recorded signal of ``traj`` equals the reference (relative to its scale)."""
    sl = slice(None) if upto is None else slice(0, upto + 1)
    np.testing.assert_array_equal(np.asarray(traj.t)[sl], want["t"][sl])
    for f in FIELDS:
        got, exp = np.asarray(getattr(traj, f))[sl], want[f][sl]
        scale = np.max(np.abs(exp))
        np.testing.assert_allclose(got, exp, rtol=rtol, atol=rtol * scale, err_msg=f)


def _all_finite(traj):
    return all(np.all(np.isfinite(np.asarray(getattr(traj, f)))) for f in ("t", *FIELDS))


def test_gains_defaults_are_section_iv():
    """Gains() holds Section IV's constants and the documented gap defaults."""
    for name, value in ref.SECTION_IV_GAINS.items():
        np.testing.assert_array_equal(np.asarray(getattr(hj.Gains(), name), float), value)
    assert hj.SimConfig().t_final == 20.0 and hj.SimConfig().u_max is None


@pytest.mark.parametrize("u_max", [None, pytest.param(24.0, marks=pytest.mark.slow)])
@pytest.mark.parametrize(
    "controller", ["proposed", "no_hysteresis_comp", "adaptive", "no_compensation"]
)
def test_rollout_matches_numpy_closed_loop(controller, u_max):
    """0.4 s of the Section IV scenario: the JAX rollout equals the per-step NumPy loop.

    The runs with the 24 V limit are slow; default counterparts: the same controller's
    ``test_rollout_matches_numpy_closed_loop[<controller>-None]`` (the same loop but the
    clip) and ``test_bound_violation_is_flagged_and_frozen`` (the clip, active, against
    the NumPy loop)."""
    # 0.4 s: the loops test_cli.py's paper command compiles (the persistent cache shares them)
    cfg = hj.SimConfig(t_final=0.4, controller=controller, u_max=u_max)
    traj = hj.simulate(hj.Gains(**ref.SECTION_IV_GAINS), cfg, plant=hj.PlantParams(**ref.TABLE_I))
    want = ref.closed_loop(
        n_steps=cfg.n_steps, dt=cfg.dt, centres=hj.rbf_centres(), controller=controller, u_max=u_max
    )
    assert int(traj.status) == want["status"] == 0
    if u_max is not None and controller != "no_compensation":  # its command stays below 24 V
        assert np.any(np.abs(want["u"]) == u_max)  # the saturation is exercised
    if controller == "adaptive":
        assert np.all(want["W_hat_norm"] == 0.0)
    if controller in ("no_hysteresis_comp", "no_compensation"):
        assert np.all(want["varpi_hat"] == 0.0)
    if controller == "no_compensation":
        assert np.all(want["omega_hat"] == ref.SECTION_IV_GAINS["omega_hat0"])
    _assert_matches(traj, want)


def test_rollout_matches_numpy_with_everything_non_default():
    """Perturbed true plant (controller keeps Table I), per-axis hysteresis, non-zero x0,
    set-point reference, non-default gains, 2 RK4 sub-steps, 32 nodes, dt = 2 ms."""
    rng = np.random.default_rng(5)
    plant = {k: v * (1 + 0.2 * rng.uniform(-1, 1)) for k, v in ref.TABLE_I.items()}
    hysteresis = {"k_l": (0.8, 1.2), "p_d": (3.0, 3.4), "k_v": (1.5, 2.2)}
    gains = dict(
        ref.SECTION_IV_GAINS,
        k=(30.0, 40.0),
        K2=(45.0, 70.0),
        b1=0.3,
        rbf_width=1.5,
        omega_hat0=0.8,
        varpi_hat0=0.4,
        gamma=0.5,
        Gamma_w=20.0,
    )
    x0 = (0.02, -0.01, 0.1, -0.05)
    setpoint = {"target": (0.1, -0.05), "start": (0.0, 0.0), "t_rise": 1.0}
    cfg = hj.SimConfig(
        t_final=0.5,
        dt=2e-3,
        u_max=24.0,
        n_substeps=2,
        controller=hj.adaptive_nn(n_nodes=32, centre_range=0.8),
    )
    traj = hj.simulate(
        hj.Gains(**gains),
        cfg,
        plant=hj.PlantParams(**plant),
        hysteresis=hj.HysteresisParams(*(jnp.asarray(v) for v in hysteresis.values())),
        x0=jnp.asarray(x0),
        reference=hj.SetpointReference(**setpoint),
    )
    want = ref.closed_loop(
        n_steps=cfg.n_steps,
        dt=cfg.dt,
        centres=hj.rbf_centres(32, 8, 0.8),
        u_max=24.0,
        n_substeps=2,
        gains=gains,
        plant=plant,
        hysteresis=hysteresis,
        x0=x0,
        reference=ref.setpoint_reference(**setpoint),
    )
    assert int(traj.status) == want["status"] == 0
    assert np.any(np.abs(want["u"]) == 24.0)
    _assert_matches(traj, want)


def test_bound_violation_is_flagged_and_frozen():
    """A fast initial pitch rate with 24 V saturation overshoots q_1: status 1, t_fail as in
    the NumPy loop, identical records up to the failure, frozen and finite afterwards."""
    x0 = (0.0, 0.0, 3.0, 0.0)
    cfg = hj.SimConfig(t_final=0.5, u_max=24.0)
    traj = hj.simulate(hj.Gains(), cfg, x0=jnp.asarray(x0))
    want = ref.closed_loop(
        n_steps=cfg.n_steps, dt=cfg.dt, centres=hj.rbf_centres(), u_max=24.0, x0=x0
    )
    k_fail = want["fail_index"]
    assert want["status"] == 1 and 0 < k_fail < cfg.n_steps - 1
    assert int(traj.status) == 1 and traj.status.dtype == jnp.int32
    assert float(traj.t_fail) == want["t_fail"] == (k_fail + 1) * cfg.dt
    _assert_matches(traj, want, upto=k_fail)
    x = np.asarray(traj.x)
    np.testing.assert_array_equal(x[k_fail:], np.broadcast_to(x[k_fail], x[k_fail:].shape))
    assert _all_finite(traj)


def test_violation_in_the_first_period():
    """Starting next to the bound at 20 rad/s leaves it within one period: t_fail = dt."""
    cfg = hj.SimConfig(t_final=T_SHORT)
    traj = hj.simulate(hj.Gains(), cfg, x0=jnp.asarray([0.085, 0.0, 20.0, 0.0]))
    assert int(traj.status) == 1 and float(traj.t_fail) == cfg.dt
    assert _all_finite(traj)


def test_non_finite_state_is_status_2():
    """An overflowing control (K2 = 1e305) makes the state non-finite: status 2, finite record."""
    cfg = hj.SimConfig(t_final=T_SHORT)
    traj = hj.simulate(hj.Gains(K2=1e305), cfg, x0=jnp.asarray([0.0, 0.0, 0.1, 0.0]))
    assert int(traj.status) == 2 and np.isfinite(float(traj.t_fail))
    assert _all_finite(traj)


def test_non_finite_command_is_rejected_or_kept_out_of_the_record():
    """A nominal model with a zero first row of G and gamma = 0 makes G G^T + gamma I singular.

    Validation accepts both values, so the command is 0/0 = NaN in the very first
    period. The documented contract ("every recorded number stays finite", and no
    NaN poisoning a batch) then requires either a ValueError up front or a status-2
    run whose recorded arrays are all finite.
    """
    cfg = hj.SimConfig(t_final=T_SHORT)
    model = hj.PlantParams(Kpp=0.0, Kpy=0.0)
    try:
        traj = hj.simulate(hj.Gains(gamma=0.0), cfg, model=model)
    except ValueError:
        return
    assert int(traj.status) == 2
    bad = [f for f in FIELDS if not np.all(np.isfinite(np.asarray(getattr(traj, f))))]
    assert not bad, f"non-finite values recorded in {bad}"


@pytest.mark.parametrize("controller", ["proposed", "no_hysteresis_comp", "adaptive"])
def test_section_iv_cases_stay_inside_the_bound(controller):
    """The paper's 20 s runs (SimConfig defaults) never violate |z1_i| < q_i (Figs. 3-5);
    Case 1 tracks well within the bound (max |z1| < q / 4)."""
    traj = hj.simulate(hj.Gains(), hj.SimConfig(controller=controller))
    z1 = np.asarray(traj.z1)
    assert int(traj.status) == 0 and float(traj.t_fail) == np.inf
    assert np.all(np.abs(z1) < Q)
    assert _all_finite(traj)
    if controller == "proposed":
        assert np.all(np.max(np.abs(z1), axis=0) < 0.25 * Q)


def test_trajectory_shapes_and_exact_time_grid():
    """T = n_steps + 1 samples, t[k] == k * dt exactly (integer index, no float accumulation)."""
    cfg = hj.SimConfig(t_final=0.5, dt=1e-3, u_max=24.0)
    traj = hj.simulate(hj.Gains(), cfg)
    T = cfg.n_steps + 1
    assert cfg.n_steps == 500
    shapes = {
        "t": (T,),
        "x": (T, 4),
        "x_d": (T, 2),
        "z1": (T, 2),
        "z2": (T, 2),
        "u": (T, 2),
        "u_act": (T, 2),
        "W_hat_norm": (T,),
        "varpi_hat": (T,),
        "omega_hat": (T,),
        "status": (),
        "t_fail": (),
    }
    for name, shape in shapes.items():
        assert np.shape(getattr(traj, name)) == shape, name
    np.testing.assert_array_equal(np.asarray(traj.t), np.arange(T) * cfg.dt)
    assert np.asarray(traj.t).dtype == np.float64
    np.testing.assert_array_equal(np.asarray(traj.x[0]), np.zeros(4))
    # x_d is recorded at the sample times
    x_d = np.array([ref.sine_reference()(k * cfg.dt)[0] for k in range(T)])
    np.testing.assert_allclose(np.asarray(traj.x_d), x_d, rtol=1e-14, atol=1e-16)


def test_setpoint_regulation_settles():
    """A 2 s quintic move to (0.2, 0.3) rad stays in the bound and settles close to it."""
    target = np.array([0.2, 0.3])
    traj = hj.simulate(
        hj.Gains(),
        hj.SimConfig(t_final=6.0),
        reference=hj.SetpointReference(target=tuple(target), t_rise=2.0),
    )
    x = np.asarray(traj.x)
    assert int(traj.status) == 0
    assert np.all(np.abs(x[-1, :2] - target) < 0.05 * Q)  # steady error well inside the bound
    assert np.all(np.abs(x[-1000:, 2:]) < 1e-5)  # at rest over the last second
    assert np.all(np.ptp(x[-1000:, :2], axis=0) < 1e-6)


def test_vmap_over_x0_equals_loop():
    """jax.vmap of simulate over x0 equals single runs; a failing run does not disturb the rest.

    No saturation here: a saturated (bang-bang) run amplifies rounding differences
    between the batched and the single-run programs by orders of magnitude.
    """
    cfg = hj.SimConfig(t_final=T_SHORT)
    X0 = jnp.asarray(
        [
            [0.0, 0.0, 0.0, 0.0],
            [0.02, -0.01, 0.1, 0.0],
            [0.085, 0.0, 20.0, 0.0],
            [-0.03, 0.01, 0.0, -0.2],
        ]
    )
    batch = jax.vmap(lambda x0: hj.simulate(hj.Gains(), cfg, x0=x0))(X0)
    statuses = []
    for i in range(X0.shape[0]):
        single = hj.simulate(hj.Gains(), cfg, x0=X0[i])
        statuses.append(int(single.status))
        batched = batch.arrays()
        for f, want in single.arrays().items():
            scale = np.max(np.abs(want[np.isfinite(want)]), initial=0.0)
            np.testing.assert_allclose(
                batched[f][i], want, rtol=1e-10, atol=1e-10 * scale, err_msg=f
            )
    assert statuses == [0, 0, 1, 0]
    assert np.isfinite(float(jnp.mean(jnp.sum(batch.z1**2, axis=(1, 2)))))


def _monte_carlo(cfg, plant, hysteresis, x0):
    """Batched rollout over per-run plant, hysteresis and x0 via prepare_inputs + vmap."""
    B = x0.shape[0]
    inputs = prepare_inputs(hj.Gains(), cfg, plant, None, hysteresis, x0, None, batch_shape=(B,))
    return jax.vmap(functools.partial(_rollout, cfg), in_axes=(None, 0, None, 0, 0, None))(*inputs)


def _per_run(tree, i):
    return type(tree)(*(np.asarray(v)[i] for v in tree))


def test_monte_carlo_batch_equals_loop():
    """Sampled true plants and hysteresis (batch axis on every leaf) equal single runs."""
    B, rng = 3, np.random.default_rng(8)
    cfg = hj.SimConfig(t_final=T_SHORT)
    plant = hj.PlantParams(*(v * (1 + 0.1 * rng.uniform(-1, 1, B)) for v in ref.TABLE_I.values()))
    hyst = hj.HysteresisParams(
        k_l=rng.uniform(0.8, 1.2, (B, 2)),
        p_d=rng.uniform(3.0, 3.3, (B, 2)),
        k_v=rng.uniform(1.8, 2.2, (B, 2)),
    )
    x0 = np.concatenate([rng.uniform(-0.02, 0.02, (B, 2)), np.zeros((B, 2))], axis=1)
    batch = _monte_carlo(cfg, plant, hyst, x0)
    for i in range(B):
        single = hj.simulate(
            hj.Gains(), cfg, plant=_per_run(plant, i), hysteresis=_per_run(hyst, i), x0=x0[i]
        )
        np.testing.assert_allclose(
            np.asarray(batch.x)[i], np.asarray(single.x), rtol=1e-12, atol=1e-15
        )


def test_monte_carlo_batch_mixed_hysteresis_shapes():
    """Batched hysteresis may mix per-run scalars (B,) and per-axis values (B, 2), as the shape
    check of prepare_inputs allows; the run must equal the loop of single runs (each given
    its scalars on both axes)."""
    B, rng = 3, np.random.default_rng(9)
    cfg = hj.SimConfig(t_final=T_SHORT)
    plant = hj.PlantParams(*(np.full(B, v) for v in ref.TABLE_I.values()))
    hyst = hj.HysteresisParams(
        k_l=np.ones(B), p_d=rng.uniform(3.0, 3.3, (B, 2)), k_v=np.full(B, 2.0)
    )
    x0 = np.zeros((B, 4))
    batch = _monte_carlo(cfg, plant, hyst, x0)
    for i in range(B):
        per_axis = hj.HysteresisParams(*(np.broadcast_to(v, (2,)) for v in _per_run(hyst, i)))
        single = hj.simulate(hj.Gains(), cfg, hysteresis=per_axis)
        np.testing.assert_allclose(
            np.asarray(batch.x)[i], np.asarray(single.x), rtol=1e-12, atol=1e-15
        )


def test_float32_runs_and_is_close_to_float64():
    """dtype="float32" returns float32 arrays that agree with float64 to float32-level noise
    amplified by the loop (loose: a few per cent of each signal's range)."""
    cfg64 = hj.SimConfig(t_final=5.0)
    cfg32 = hj.SimConfig(t_final=5.0, dtype="float32")
    t64, t32 = hj.simulate(hj.Gains(), cfg64), hj.simulate(hj.Gains(), cfg32)
    assert int(t32.status) == 0
    for f in ("t", *FIELDS):
        a32 = np.asarray(getattr(t32, f))
        assert a32.dtype == np.float32, f
        a64 = np.asarray(getattr(t64, f))
        assert np.max(np.abs(a32 - a64)) <= 0.02 * np.max(np.abs(a64)) + 1e-6, f
    np.testing.assert_allclose(np.asarray(t32.x), np.asarray(t64.x), rtol=0, atol=1e-4)
    T = cfg32.n_steps + 1
    np.testing.assert_array_equal(
        np.asarray(t32.t), np.arange(T, dtype=np.float32) * np.float32(cfg32.dt)
    )
