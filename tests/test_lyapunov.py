"""heli_jax.lyapunov: the FTLE against NumPy finite differences of the period step, against
the spectral radius of the step's Jacobian at a fixed point, failed runs, batches, and the
checks of its options."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.lyapunov import (
    Scales,
    carry_floats,
    carry_scales,
    initial_tangent,
    lyapunov_batch,
    with_carry_floats,
)
from heli_jax.rollout import closed_loop, output_bound, prepare_inputs
from heli_jax.uncertainty import Uncertainty, sample_scenarios

LQR_CFG = hj.SimConfig(controller="lqr", t_final=0.25)
"""The loop of the single runs below, recorded every period: one compiled program."""
LQR = hj.default_gains("lqr")  # a Riccati solve and an eager linearisation: once
X0 = np.array([0.03, -0.01, 0.1, 0.0])
HOVER_T = 20.0
"""Horizon of both fixed-point tests (they share the compiled program)."""
N_SCENARIOS = 2
"""Scenarios of the batch tests."""


def _scenarios():
    """Scenarios 0..N_SCENARIOS-1 of seed 2 with one hysteresis for both channels: a
    scalar per run, as the nominal one, so that the single runs of a scenario share the
    program of the runs on the nominal."""
    return sample_scenarios(2, np.arange(N_SCENARIOS), Uncertainty(hysteresis_per_channel=False))


def _flat(leaves) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(a)) for a in leaves])


def _unflat(flat, like):
    sizes = np.cumsum([np.size(a) for a in like])[:-1]
    return [jnp.reshape(p, jnp.shape(a)) for p, a in zip(jnp.split(flat, sizes), like, strict=True)]


def _loop(cfg, gains=None, plant=None, x0=None, reference=None):
    """``(state0, all period inputs, jitted step, scales of the carry's components (flat))``."""
    inputs = prepare_inputs(gains, cfg, plant, None, None, x0, reference, record=False)
    gains_p, plant_p, model_p, hyst_p, x0_p, ref_p = inputs
    init, period_inputs, step = closed_loop(cfg, gains_p, plant_p, model_p, hyst_p, ref_p)
    state0 = init(x0_p)
    scale = carry_scales(state0, Scales(angle=output_bound(gains_p)))
    return state0, period_inputs(jnp.arange(cfg.n_steps)), jax.jit(step), scale


def test_log_growth_matches_finite_differences_of_the_period_step():
    """A 0.25 s run of the ideal LQR loop: the tangent propagated in NumPy through the Jacobian
    of every period step, each column a central difference of the jitted step (perturbations
    1e-7 of the component's scale), renormalised every period, gives the same cumulative
    log-growth at every period, the same exponent, plant exponent and largest growth."""
    seed, every, h = 3, 1, 1e-7
    state, shared_all, step, scale = _loop(LQR_CFG, LQR, x0=X0)
    S = _flat(scale)
    floats0 = carry_floats(state)
    n = S.size
    assert n == 10  # x (4), u_act (2), u (2), the LQR's integral xi (2)

    @jax.jit
    def advance(state, k, flats):
        """The next carry, and the next carry's float leaves from each of ``flats`` (m, n)."""
        shared = jax.tree.map(lambda a: a[k], shared_all)

        def one(flat):
            new = step(with_carry_floats(state, _unflat(flat, floats0)), shared)[0]
            return jnp.concatenate([jnp.ravel(a) for a in carry_floats(new)])

        return step(state, shared)[0], jax.vmap(one)(flats)

    v = _flat(initial_tangent(state, scale, jax.random.key(seed))) / S  # scaled coordinates
    v0_plant = np.linalg.norm(v[:4])
    assert np.linalg.norm(v) == pytest.approx(1.0, rel=1e-12)
    lg, records, lg_min, max_growth = 0.0, [], 0.0, 0.0
    for k in range(LQR_CFG.n_steps):
        if k % every == 0:
            records.append(lg)
        flat = _flat(carry_floats(state))
        pert = flat + h * np.concatenate([np.diag(S), -np.diag(S)])
        new, out = advance(state, k, jnp.asarray(pert))
        out = np.asarray(out)
        # no difference straddles the hysteresis's kink at du = 0: every perturbed command
        # moves the way the nominal one does (u is components 6, 7 of the carry)
        du = np.asarray(new.u) - np.asarray(state.u)
        assert np.all(np.sign(out[:, 6:8] - pert[:, 6:8]) == np.sign(du)), k
        J = ((out[:n] - out[n:]) / (2 * h)).T / S[:, None]  # scaled: S^-1 J S
        v = J @ v
        lg += np.log(np.linalg.norm(v))
        v /= np.linalg.norm(v)
        state = new
        lg_min = min(lg_min, lg)
        max_growth = max(max_growth, lg - lg_min)
    records.append(lg)

    res = hj.lyapunov(LQR, LQR_CFG, x0=X0, tangent_seed=seed, record_every=every)
    assert int(res.status) == 0
    t_records = np.append(np.arange(0, LQR_CFG.n_steps, every) * 1e-3, 0.25)
    np.testing.assert_allclose(res.t, t_records, atol=1e-15)
    np.testing.assert_allclose(res.log_growth, records, rtol=0, atol=1e-6)
    assert float(res.exponent) == pytest.approx(lg / 0.25, abs=1e-5)
    plant_lg = lg + np.log(np.linalg.norm(v[:4]) / v0_plant)
    assert float(res.plant_exponent) == pytest.approx(plant_lg / 0.25, abs=1e-5)
    assert float(res.max_log_growth) == pytest.approx(max_growth, abs=1e-6)
    assert 0.5 < max_growth < np.log(1e3)  # the initial tangent's transient
    assert float(res.horizon) == np.inf  # no window grows by 1e3: a stable loop


@functools.partial(jax.jit, static_argnums=0)
def _first_period_map(cfg, inputs):
    """The first period's step as a map of the carry's float leaves (flat), on the prepared
    ``inputs`` (arguments, not constants: one program for every gain): ``(the flat carry at
    t = 0, its image, the map's Jacobian there by jax.jacfwd, the carry at t = 0)``."""
    gains, plant, model, hysteresis, x0, reference = inputs
    init, period_inputs, step = closed_loop(cfg, gains, plant, model, hysteresis, reference)
    state = init(x0)
    floats0 = carry_floats(state)
    shared = jax.tree.map(lambda a: a[0], period_inputs(jnp.arange(1)))

    def advance(flat):
        new = step(with_carry_floats(state, _unflat(flat, floats0)), shared)[0]
        return jnp.concatenate([jnp.ravel(a) for a in carry_floats(new)])

    flat0 = jnp.concatenate([jnp.ravel(a) for a in floats0])
    return flat0, advance(flat0), jax.jacfwd(advance)(flat0), state


def _hover_fixed_point(factor: float, t_final: float, every: int = 50):
    """The LQR (gains times ``factor``, no feed-forward) on a plant without gravity torque
    (``ln = 0``) held at x = 0: the carry starts at an exact fixed point and stays there (every
    number 0), so the period step's Jacobian J (by ``jax.jacfwd``) is the same every period.

    Returns ``(moduli of J's eigenvalues, their eigenvectors' plant shares, the closed-form
    log-growth log |J^k v_0| (scaled coordinates) at the records, the same for the plant part
    P J^k v_0 at t_final, the FTLE)``."""
    gains = LQR._replace(K=LQR.K * factor, u0=np.zeros(2))
    plant = hj.PlantParams(ln=0.0)
    reference = hj.SetpointReference(target=np.zeros(2), start=np.zeros(2), t_rise=1.0)
    cfg = hj.SimConfig(controller="lqr", t_final=t_final)
    inputs = prepare_inputs(gains, cfg, plant, None, None, None, reference, record=False)
    flat0, image, jacobian, state = _first_period_map(cfg, inputs)
    scale = carry_scales(state, Scales(angle=output_bound(inputs[0])))
    np.testing.assert_array_equal(image, flat0)  # a fixed point, exactly
    S = _flat(scale)
    J = np.asarray(jacobian) * S[None, :] / S[:, None]  # S^-1 J S
    lam, vec = np.linalg.eig(J)
    plant_share = np.linalg.norm(vec[:4], axis=0) / np.linalg.norm(vec, axis=0)
    v = _flat(initial_tangent(state, scale, jax.random.key(0))) / S
    plant0, lg, records = np.linalg.norm(v[:4]), 0.0, []
    for k in range(cfg.n_steps):  # J^k v_0, renormalised (its norm under- or overflows)
        if k % every == 0:
            records.append(lg)
        v = J @ v
        lg += np.log(np.linalg.norm(v))
        v /= np.linalg.norm(v)
    records.append(lg)
    plant_lg = lg + np.log(np.linalg.norm(v[:4]) / plant0)
    res = hj.lyapunov(gains, cfg, plant=plant, reference=reference, record_every=every)
    assert int(res.status) == 0
    return np.abs(lam), plant_share, np.array(records), plant_lg, res


def test_growth_rate_is_the_log_spectral_radius_over_dt_at_an_unstable_fixed_point():
    """Gains 100 times the LQR's: the discrete loop is unstable at the fixed point (a real
    eigenvalue of modulus 2.2). The log-growth is log |J^k v_0| at every record, and the
    exponent tends to log(rho(J)) / dt: the slope of the log-growth over the second half of
    the horizon (20 s, the carry at the fixed point throughout) is that rate."""
    dt, t_final = 1e-3, HOVER_T
    modulus, _, records, _, res = _hover_fixed_point(100.0, t_final)
    rate = np.log(modulus.max()) / dt
    assert rate > 500.0
    np.testing.assert_allclose(res.log_growth, records, rtol=1e-9, atol=1e-9)
    half = len(records) // 2
    slope = (res.log_growth[-1] - res.log_growth[half]) / (t_final - res.t[half])
    assert float(slope) == pytest.approx(rate, rel=1e-6)
    assert float(res.exponent) == pytest.approx(rate, rel=0.02)  # plus O(1/T): alignment
    assert float(res.horizon) < 0.02


def test_at_rest_the_hysteresis_memory_is_neutral_and_the_plant_part_decays():
    """The LQR's own gains at the same fixed point: J has a double eigenvalue 1 (the actuator's
    memory: integral state and command shifted together, the same actuator output), whose
    eigenvectors do not move the plant, and every other mode decays. The log-growth is
    log |J^k v_0|, whose rate tends to log(rho(J)) / dt = 0, not to the loop's damping; the
    plant part's log-growth is log |P J^k v_0| / |P v_0|, whose rate tends to the slowest
    plant-visible mode's log|lambda| / dt = -1.0 /s."""
    dt, t_final = 1e-3, HOVER_T
    modulus, plant_share, records, plant_lg, res = _hover_fixed_point(1.0, t_final)
    neutral = np.abs(modulus - 1.0) < 1e-9
    assert neutral.sum() == 2 and modulus.max() < 1.0 + 1e-12
    np.testing.assert_allclose(plant_share[neutral], 0.0, atol=1e-9)
    visible = (plant_share > 1e-6) & ~neutral
    plant_rate = np.log(modulus[visible].max()) / dt
    assert -1.2 < plant_rate < -0.8
    np.testing.assert_allclose(res.log_growth, records, rtol=1e-9, atol=1e-9)
    # the plant part is e^-20 of the unit tangent at the end: its rounding is that of the
    # neutral part, 1e-16 of the tangent, leaking into it every period
    assert float(res.plant_exponent) * t_final == pytest.approx(plant_lg, abs=1e-4)
    half = len(records) // 2
    assert abs(records[-1] - records[half]) < 1e-3 * t_final  # rate log(rho) / dt = 0
    assert -0.1 < float(res.exponent) < 0.0
    assert float(res.plant_exponent) == pytest.approx(plant_rate, abs=0.05)  # plus O(1/T)
    assert float(res.horizon) == np.inf


def test_a_failed_run_is_frozen_and_its_exponent_covers_its_live_periods():
    """A run started at the edge of the pitch bound, moving out of it, fails within a few
    periods: its status is the rollout's, its log-growth is constant from the failure on, and
    its exponent is the log-growth over the periods before the failing one."""
    cfg = LQR_CFG
    x0 = np.array([0.085, 0.0, 1.0, 0.0])
    traj = hj.simulate(LQR, cfg, x0=x0)
    t_fail = float(traj.t_fail)
    assert int(traj.status) == 1 and 0.002 < t_fail < 0.05
    res = hj.lyapunov(LQR, cfg, x0=x0, record_every=1)
    assert int(res.status) == 1
    t, lg = np.asarray(res.t), np.asarray(res.log_growth)
    after = t >= t_fail - 1e-12
    np.testing.assert_array_equal(lg[after], lg[-1])
    assert np.all(np.diff(lg[~after]) != 0.0)  # moving until the failure
    assert float(res.exponent) == pytest.approx(lg[-1] / (t_fail - cfg.dt), rel=1e-12)


def test_the_batch_is_the_single_run_on_every_scenario():
    """lyapunov_batch run i is lyapunov on scenario i (same initial tangent), at every period,
    and the batch's record times are shared."""
    s = _scenarios()
    batch = lyapunov_batch(
        LQR, LQR_CFG, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0, record_every=1
    )
    n, n_records = N_SCENARIOS, LQR_CFG.n_steps + 1
    assert batch.exponent.shape == (n,) and batch.log_growth.shape == (n, n_records)
    assert batch.t.shape == (n_records,)
    for i in range(n):
        one = hj.lyapunov(
            LQR,
            LQR_CFG,
            plant=hj.PlantParams(*(a[i] for a in s.plant)),
            hysteresis=hj.HysteresisParams(*(a[i] for a in s.hysteresis)),
            x0=s.x0[i],
            record_every=1,
        )
        for field in ("exponent", "plant_exponent", "max_log_growth", "horizon", "status"):
            np.testing.assert_allclose(getattr(batch, field)[i], getattr(one, field), rtol=1e-9)
        np.testing.assert_allclose(batch.log_growth[i], one.log_growth, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(batch.t, one.t)


def test_the_tangent_covers_every_float_state_of_the_hardware_loop():
    """Hardware preset, paper's controller: the tangent's leaves are x (4), u_act, u (2 each),
    W_hat (2, 64), varpi_hat, omega_hat, the pending command and the velocity filter's
    angles and rate (2 each); not status (int) nor t_fail. Replacing them round-trips."""
    cfg = hj.preset("hardware", t_final=0.1)
    inputs = prepare_inputs(None, cfg, None, None, None, None, None, record=False)
    gains, plant, model, hyst, x0, ref = inputs
    init = closed_loop(cfg, gains, plant, model, hyst, ref, jax.random.key(0))[0]
    state = init(x0)
    floats = carry_floats(state)
    assert [np.shape(a) for a in floats] == [(4,), (2,), (2,), (2, 64), (), (), (2,), (2,), (2,)]
    assert all(jnp.issubdtype(a.dtype, jnp.floating) for a in floats)
    scale = carry_scales(state, Scales(angle=np.array([0.09, 0.03])))
    np.testing.assert_array_equal(scale[0], [0.09, 0.03, 1.0, 1.0])
    np.testing.assert_array_equal(scale[6], [24.0, 24.0])  # the pending command (V)
    np.testing.assert_array_equal(scale[7], [0.09, 0.03])  # the filter's previous angles
    shifted = with_carry_floats(state, [a + 1.0 for a in floats])
    assert shifted.status is state.status and shifted.t_fail is state.t_fail
    np.testing.assert_array_equal(shifted.hw.sensor.v, state.hw.sensor.v + 1.0)
    np.testing.assert_array_equal(shifted.ctrl.W_hat, state.ctrl.W_hat + 1.0)


@pytest.mark.parametrize(
    "options, field",
    [
        ({"growth_limit": 1.0}, "growth_limit"),
        ({"growth_limit": 0.5}, "growth_limit"),
        ({"growth_limit": float("inf")}, "growth_limit"),
        ({"growth_limit": "1e3"}, "growth_limit"),
        ({"record_every": 0}, "record_every"),
        ({"record_every": 2.0}, "record_every"),
        ({"tangent_seed": -1}, "tangent_seed"),
        ({"tangent_seed": True}, "tangent_seed"),
        ({"scales": Scales(rate=0.0)}, "scales.rate"),
        ({"scales": Scales(angle=[0.1, -0.1])}, "scales.angle"),
        ({"scales": Scales(voltage=[[24.0, 24.0]])}, "scales.voltage"),
        ({"scales": Scales(other=[1.0, 1.0])}, "scales.other"),
        ({"scales": Scales(other="big")}, "scales.other"),
        ({"scales": {"rate": 1.0}}, "scales"),
        ({"x0": np.array([0.2, 0.0, 0.0, 0.0])}, "x0"),
    ],
)
def test_bad_input_is_refused_naming_the_field(options, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        hj.lyapunov(LQR, LQR_CFG, **options)


def test_batch_refuses_an_unbatched_initial_state():
    s = _scenarios()
    with pytest.raises(ValueError, match=r"^x0 has shape \(4,\)"):
        lyapunov_batch(LQR, LQR_CFG, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0[0])


@pytest.mark.slow
def test_chattering_at_the_voltage_limit_is_chaotic_and_smooth_tracking_is_not():
    """The paper's gains on the ideal loop with the 24 V limit, 5 s: scenario 0 of seed 0
    chatters (mean |du| > 0.5 V a period) and its exponent is clearly positive, its horizon
    short; scenario 1 tracks smoothly and its exponent is negative, its horizon infinite."""
    cfg = hj.SimConfig(t_final=5.0, u_max=24.0)
    s = sample_scenarios(0, np.arange(2), Uncertainty())
    kwargs = {"plant": s.plant, "hysteresis": s.hysteresis, "x0": s.x0}
    du = np.asarray(hj.simulate_batch(hj.Gains(), cfg, **kwargs).mean_abs_du).max(axis=1)
    res = lyapunov_batch(hj.Gains(), cfg, **kwargs)
    assert du[0] > 0.5 and du[1] < 0.1
    assert float(res.exponent[0]) > 10.0 and float(res.horizon[0]) < 1.0
    assert float(res.exponent[1]) < -0.5 and float(res.horizon[1]) == np.inf
    np.testing.assert_array_equal(res.status, 0)
