"""simulate_batch: its in-scan statistics against NumPy on single runs, isolation of failed
runs, decimated records, gradients through the batch, validation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.batch import Summary, simulate_batch
from heli_jax.uncertainty import Uncertainty, sample_scenarios

N = 5
# 0.2 s and a record every 20 periods: the batch and single-run loops of
# test_montecarlo.py's comparison (the persistent compilation cache shares them)
T_FINAL = 0.2
RECORD_EVERY = 20
GAINS0 = hj.Gains(*(jnp.asarray(v, jnp.float64) for v in hj.Gains()))


@functools.cache
def _drawn():
    """N scenarios sampled once for the module (seed 1)."""
    return sample_scenarios(1, np.arange(N), Uncertainty(x0_rate=0.2))


def _scenarios(n=N):
    """The first n <= N sampled scenarios as NumPy (writable copies)."""
    s = _drawn()
    plant = hj.PlantParams(*(np.array(v)[:n] for v in s.plant))
    hyst = hj.HysteresisParams(*(np.array(v)[:n] for v in s.hysteresis))
    return plant, hyst, np.array(s.x0)[:n]


def _run(tree, i):
    return type(tree)(*(np.asarray(v)[i] for v in tree))


def _numpy_summary(z1, u, dt, u_max):
    """The documented statistics of one recorded run, in NumPy: RMS and peaks over all T
    samples; time at the limit and mean |du| over the T - 1 applied commands (the last is not
    applied), the first change measured from u = 0."""
    z1, u = np.asarray(z1, float), np.asarray(u, float)
    lim = np.inf if u_max is None else u_max
    applied = np.concatenate([np.zeros((1, 2)), u[:-1]])
    return {
        "rms_z1": np.sqrt(np.mean(z1**2, axis=0)),
        "max_abs_z1": np.max(np.abs(z1), axis=0),
        "max_abs_z1_settled": np.max(np.abs(z1[-(-(len(z1) - 1) // 2) :]), axis=0),
        "rms_u": np.sqrt(np.mean(u**2, axis=0)),
        "max_abs_u": np.max(np.abs(u), axis=0),
        "sat_time": np.count_nonzero(np.abs(u[:-1]) >= lim, axis=0) * dt,
        "mean_abs_du": np.mean(np.abs(np.diff(applied, axis=0)), axis=0),
    }


def _failing_batch():
    """Five scenarios; run 2 starts next to the pitch bound at 20 rad/s (fails in period 1)."""
    plant, hyst, x0 = _scenarios()
    x0_bad = x0.copy()
    x0_bad[2] = [0.085, 0.0, 20.0, 0.0]
    return plant, hyst, x0, x0_bad


def test_summary_equals_numpy_statistics_of_single_runs():
    """No saturation: every field of the Summary equals NumPy statistics of hj.simulate on the
    same scenario (T = n_steps + 1 samples), status and t_fail exactly; one run fails."""
    cfg = hj.SimConfig(t_final=T_FINAL)
    plant, hyst, _, x0 = _failing_batch()
    summary = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    assert isinstance(summary, Summary)
    statuses = []
    for i in range(N):
        traj = hj.simulate(
            hj.Gains(), cfg, plant=_run(plant, i), hysteresis=_run(hyst, i), x0=x0[i]
        )
        assert np.shape(traj.z1) == (cfg.n_steps + 1, 2)
        want = _numpy_summary(traj.z1, traj.u, cfg.dt, None)
        for name, value in want.items():
            got = np.asarray(getattr(summary, name))[i]
            assert got.dtype == np.float64, name
            np.testing.assert_allclose(got, value, rtol=1e-12, atol=0, err_msg=f"{name}[{i}]")
        assert int(summary.status[i]) == int(traj.status)
        assert float(summary.t_fail[i]) == float(traj.t_fail)
        statuses.append(int(traj.status))
    assert statuses == [0, 0, 1, 0, 0]
    np.testing.assert_array_equal(np.asarray(summary.sat_time), 0.0)
    assert np.asarray(summary.status).dtype == np.int32


def test_summary_with_saturation_equals_numpy_statistics_of_its_record():
    """With u_max = 24 V (saturation active): the Summary equals NumPy statistics of the
    call's own full-rate record (record_every = 1): rms, peaks and sat_time = count(|u| >=
    u_max) * dt, over 0.2 s."""
    cfg = hj.SimConfig(t_final=T_FINAL, u_max=24.0)
    plant, hyst, _, x0 = _failing_batch()
    summary, (t, z1, u) = simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0, record_every=1
    )
    T = cfg.n_steps + 1
    assert np.shape(z1) == (N, T, 2) and np.shape(u) == (N, T, 2)
    assert np.all(np.abs(np.asarray(u)) <= 24.0)
    sat = np.asarray(summary.sat_time)
    assert np.all(sat[[0, 1, 3, 4]] > 0) and np.all(sat[[0, 1, 3, 4]] < T_FINAL)
    for i in range(N):
        want = _numpy_summary(z1[i], u[i], cfg.dt, 24.0)
        for name, value in want.items():
            got = np.asarray(getattr(summary, name))[i]
            np.testing.assert_allclose(got, value, rtol=1e-13, atol=0, err_msg=f"{name}[{i}]")


def test_saturated_summary_equals_numpy_statistics_of_single_runs():
    """With u_max = 24 V, every field of the batch Summary equals NumPy statistics of the
    single-run hj.simulate trajectory of the same scenario to 1e-12 relative (status and
    t_fail exactly, the saturated-period count exactly), float64. The horizon is 0.12 s,
    where every ok run already spends periods at the limit on at least one axis: over
    longer horizons the chattering loop amplifies the last-bit differences between the
    batched and the single program (1e-10 relative at 0.3 s for one of these runs)."""
    cfg = hj.SimConfig(t_final=0.12, u_max=24.0)
    plant, hyst, _, x0 = _failing_batch()
    summary = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    sat = np.asarray(summary.sat_time)
    assert np.all(sat[[0, 1, 3, 4]] > 0) and np.all(sat[[0, 1, 3, 4]].min(axis=1) < cfg.t_final)
    for i in range(N):
        traj = hj.simulate(
            hj.Gains(), cfg, plant=_run(plant, i), hysteresis=_run(hyst, i), x0=x0[i]
        )
        assert int(summary.status[i]) == int(traj.status)
        assert float(summary.t_fail[i]) == float(traj.t_fail)
        want = _numpy_summary(traj.z1, traj.u, cfg.dt, 24.0)
        n_sat = np.count_nonzero(np.abs(np.asarray(traj.u)[:-1]) >= 24.0, axis=0)
        np.testing.assert_array_equal(np.round(sat[i] / cfg.dt), n_sat)
        for name, value in want.items():
            got = np.asarray(getattr(summary, name))[i]
            assert got.dtype == np.float64, name
            np.testing.assert_allclose(got, value, rtol=1e-12, atol=0, err_msg=f"{name}[{i}]")
    assert np.asarray(summary.status).tolist() == [0, 0, 1, 0, 0]


def test_sat_time_never_exceeds_the_horizon():
    """sat_time is "the time the command spent at the voltage limit" over [0, t_final]: at
    most t_final, so the report's "fraction of time in saturation" is at most 1. A limit of
    1 mV saturates the command in every period, so sat_time must be t_final.

    (The last of the T = n_steps + 1 samples' command is computed but never applied, see
    Trajectory; counting it gives (n_steps + 1) * dt.)"""
    cfg = hj.SimConfig(t_final=0.2, u_max=1e-3)
    plant, hyst, x0 = _scenarios()
    summary = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    sat = np.asarray(summary.sat_time)
    assert np.all(sat <= cfg.t_final + 1e-12), sat.tolist()
    np.testing.assert_allclose(sat, cfg.t_final, rtol=1e-12)


def test_record_every_decimates_the_trajectory():
    """The record holds z1 and u at k = 0, r, 2r, ... : equal to simulate's [::r] (r = 20 does
    not divide T = 201, so the last block ends past the horizon: ceil(T / r) samples)."""
    record_every = RECORD_EVERY
    cfg = hj.SimConfig(t_final=T_FINAL)
    plant, hyst, x0 = _scenarios()
    summary, (t, z1, u) = simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0, record_every=record_every
    )
    T = cfg.n_steps + 1
    n_rec = -(-T // record_every)
    plain = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    for name in Summary._fields:  # recording does not change the statistics
        np.testing.assert_allclose(
            np.asarray(getattr(summary, name)),
            np.asarray(getattr(plain, name)),
            rtol=1e-13,
            err_msg=name,
        )
    assert T % record_every != 0
    t_want = np.arange(0, T, record_every) * cfg.dt
    assert len(t_want) == n_rec
    np.testing.assert_allclose(np.asarray(t), t_want, rtol=1e-15, atol=0)
    assert np.shape(z1) == (N, n_rec, 2) and np.shape(u) == (N, n_rec, 2)
    for i in range(N):
        traj = hj.simulate(
            hj.Gains(), cfg, plant=_run(plant, i), hysteresis=_run(hyst, i), x0=x0[i]
        )
        scale = np.max(np.abs(np.asarray(traj.z1)))
        np.testing.assert_allclose(
            np.asarray(z1)[i], np.asarray(traj.z1)[::record_every], rtol=1e-10, atol=1e-10 * scale
        )
        u_scale = np.max(np.abs(np.asarray(traj.u)))
        np.testing.assert_allclose(
            np.asarray(u)[i], np.asarray(traj.u)[::record_every], rtol=1e-9, atol=1e-9 * u_scale
        )


def test_record_time_axis_is_shared():
    """The docstring returns ``(t (T',), z1 (n, T', 2), u (n, T', 2))``: one time axis."""
    cfg = hj.SimConfig(t_final=T_FINAL)
    plant, hyst, x0 = _scenarios()
    _, (t, z1, _) = simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0, record_every=RECORD_EVERY
    )
    assert np.shape(t) == (np.shape(z1)[1],)


def test_failed_run_does_not_change_the_others():
    """Replacing run 2 by one that leaves its bound in the first period flags it (status 1,
    t_fail = dt) and leaves every other run's Summary and record bitwise unchanged."""
    cfg = hj.SimConfig(t_final=T_FINAL, u_max=24.0)
    plant, hyst, x0_good, x0_bad = _failing_batch()
    good, rec_good = simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0_good, record_every=1
    )
    bad, rec_bad = simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0_bad, record_every=1
    )
    assert np.asarray(good.status).tolist() == [0] * N
    assert int(bad.status[2]) == 1 and float(bad.t_fail[2]) == cfg.dt
    others = [0, 1, 3, 4]
    for name in Summary._fields:
        g, b = np.asarray(getattr(good, name)), np.asarray(getattr(bad, name))
        np.testing.assert_array_equal(b[others], g[others], err_msg=name)
        finite = b if name != "t_fail" else b[np.asarray(bad.status) != 0]
        assert np.all(np.isfinite(finite)), name
    for g, b in zip(rec_good, rec_bad, strict=True):
        np.testing.assert_array_equal(np.asarray(b)[others], np.asarray(g)[others])
        assert np.all(np.isfinite(np.asarray(b)))


def test_non_finite_run_is_flagged_and_the_summary_has_no_nan():
    """A plant with a vanishing inertia and mass (1e-300) overflows the state: status 2 with a
    finite t_fail, while a violating run has status 1; no NaN or inf anywhere in the Summary
    (t_fail = +inf for the runs that never failed), other runs bitwise unchanged."""
    cfg = hj.SimConfig(t_final=T_FINAL)
    plant, hyst, x0_good, x0_bad = _failing_batch()
    tiny = plant._replace(Jp=plant.Jp.copy(), Ma=plant.Ma.copy())
    tiny.Jp[3], tiny.Ma[3] = 1e-300, 1e-300
    good = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0_good)
    bad = simulate_batch(hj.Gains(), cfg, plant=tiny, hysteresis=hyst, x0=x0_bad)
    status = np.asarray(bad.status)
    assert status.tolist() == [0, 0, 1, 2, 0]
    t_fail = np.asarray(bad.t_fail)
    assert np.all(np.isfinite(t_fail[[2, 3]])) and np.all(t_fail[[0, 1, 4]] == np.inf)
    for name in Summary._fields:
        value = np.asarray(getattr(bad, name))
        assert not np.any(np.isnan(value)), name
        if name != "t_fail":
            assert np.all(np.isfinite(value)), name
        np.testing.assert_array_equal(
            value[[0, 1, 4]], np.asarray(getattr(good, name))[[0, 1, 4]], err_msg=name
        )


def test_hysteresis_outside_eq_8_is_simulated_in_a_batch():
    """A batch may hold a draw with p_d <= k_v (outside eq. (8)'s assumption; a single
    simulate refuses it): it runs, its Summary is finite, the other runs are unaffected."""
    cfg = hj.SimConfig(t_final=T_FINAL)
    plant, hyst, x0 = _scenarios()
    odd = hyst._replace(p_d=hyst.p_d.copy())
    odd.p_d[1] = [1.5, 1.5]  # k_v ~ 2
    ref_ = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    got = simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=odd, x0=x0)
    others = [0, 2, 3, 4]
    for name in Summary._fields:
        value = np.asarray(getattr(got, name))
        assert not np.any(np.isnan(value)), name
        np.testing.assert_array_equal(
            value[others], np.asarray(getattr(ref_, name))[others], err_msg=name
        )
    with pytest.raises(ValueError, match="p_d"):
        hj.simulate(hj.Gains(), cfg, hysteresis=_run(odd, 1))


@pytest.mark.slow
def test_jit_grad_of_a_batch_statistic_matches_central_differences():
    """jax.jit(jax.grad(mean(rms_z1 ** 2))) over 3 scenarios (float64, 0.2 s, no saturation)
    equals central finite differences for a few Gains fields (rtol 1e-5).

    Slow; default counterpart: ``test_tuning.py::test_objective_gradient_matches_central_
    differences[reverse-cvar]`` (the gradient of a batch statistic of ``summary_rollout``
    runs against central differences, every tuned gain)."""
    cfg = hj.SimConfig(t_final=0.2)
    plant, hyst, x0 = _scenarios(n=3)

    def cost(gains):
        s = simulate_batch(gains, cfg, plant=plant, hysteresis=hyst, x0=x0)
        return jnp.mean(s.rms_z1**2)

    grads = jax.jit(jax.grad(cost))(GAINS0)
    cost_jit = jax.jit(cost)
    assert np.isfinite(float(cost_jit(GAINS0)))
    for field, index in (("k", 0), ("K2", 1), ("Gamma_w", None), ("omega_hat0", None)):
        value = np.array(getattr(GAINS0, field), float)
        j = 0 if index is None else index
        # The exact hysteresis map has kinks where a command increment changes sign, so the
        # cost is only piecewise smooth in the gains: a small step (1e-6 relative) keeps the
        # central difference on one piece; rounding (eps * cost / h) stays ~1e-9 relative.
        h = 1e-6 * abs(value.flat[j])

        def at(delta, field=field, value=value, j=j):
            v = value.copy()
            v.flat[j] += delta
            return float(cost_jit(GAINS0._replace(**{field: jnp.asarray(v)})))

        fd = (at(h) - at(-h)) / (2 * h)
        ad = float(np.asarray(getattr(grads, field)).flat[j])
        assert fd != 0.0, field
        assert ad == pytest.approx(fd, rel=1e-5), field


def test_x0_batch_size_must_match_the_plant():
    cfg = hj.SimConfig(t_final=0.05)
    plant, hyst, x0 = _scenarios(n=4)
    with pytest.raises(ValueError, match="plant"):
        simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0[:3])
    with pytest.raises(ValueError, match="hysteresis"):
        simulate_batch(hj.Gains(), cfg, plant=_run(plant, slice(0, 3)), hysteresis=hyst, x0=x0[:3])
    with pytest.raises(ValueError, match="x0"):
        simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0[:, :3])
    with pytest.raises(ValueError, match="x0"):
        simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0[0])


@pytest.mark.parametrize("record_every", [0, -3, 2.0, "5"])
def test_record_every_must_be_a_positive_integer(record_every):
    cfg = hj.SimConfig(t_final=0.05)
    plant, hyst, x0 = _scenarios(n=2)
    with pytest.raises(ValueError, match="record_every"):
        simulate_batch(
            hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0, record_every=record_every
        )


def test_initial_state_outside_the_bound_is_refused():
    """A batch member starting outside |z1| < q is refused up front, naming the run."""
    cfg = hj.SimConfig(t_final=0.05)
    plant, hyst, x0 = _scenarios(n=3)
    x0[1, 0] = 0.2
    with pytest.raises(ValueError, match=r"x0\[1\]"):
        simulate_batch(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
