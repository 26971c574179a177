"""Parameter groups of the paper's controller: per-node RBF centres and widths, W_hat(0) and
time schedules of the gains, against the slow NumPy loop, finite differences and closed
forms; their tuning parametrisation, files and errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

import heli_jax as hj
from heli_jax.controller import SCHEDULE_COLUMNS, schedule_weights
from heli_jax.tuning import Parametrisation

KNOTS = (0.0, 0.05, 0.12, 0.2)
FIELDS = ("x", "z1", "z2", "u", "u_act", "W_hat_norm", "varpi_hat", "omega_hat")


def _groups(n_nodes, n_knots, seed=0):
    rng = np.random.default_rng(seed)
    return dict(
        centre_shift=0.2 * rng.standard_normal((n_nodes, 8)),
        rbf_width=rng.uniform(1.0, 3.0, n_nodes),
        W_hat0=0.5 * rng.standard_normal((2, n_nodes)),
        schedule=rng.uniform(0.3, 2.0, (n_knots, len(SCHEDULE_COLUMNS))),
    )


def test_rollout_with_every_group_matches_numpy_loop():
    """0.3 s at 24 V (past the last knot at 0.2 s), 16 nodes, every group non-default."""
    ctrl = hj.adaptive_nn("proposed", n_nodes=16, schedule_knots=KNOTS)
    groups = _groups(16, len(KNOTS))
    gains = hj.Gains(**ref.SECTION_IV_GAINS)._replace(**groups)
    cfg = hj.SimConfig(t_final=0.3, controller=ctrl, u_max=24.0)
    traj = hj.simulate(gains, cfg, x0=jnp.array([0.03, -0.01, 0.2, 0.1]))
    want = ref.closed_loop(
        n_steps=cfg.n_steps,
        dt=cfg.dt,
        centres=hj.rbf_centres(16) + groups["centre_shift"],
        u_max=24.0,
        gains=dict(ref.SECTION_IV_GAINS, rbf_width=groups["rbf_width"]),
        x0=(0.03, -0.01, 0.2, 0.1),
        W_hat0=groups["W_hat0"].T,
        schedule=groups["schedule"],
        schedule_knots=KNOTS,
    )
    assert int(traj.status) == want["status"] == 0
    assert np.any(np.abs(want["u"]) == 24.0)
    for f in FIELDS:
        got, exp = np.asarray(getattr(traj, f)), want[f]
        scale = np.max(np.abs(exp))
        np.testing.assert_allclose(got, exp, rtol=1e-9, atol=1e-9 * scale, err_msg=f)


def test_full_size_defaults_equal_the_scalar_defaults():
    """The groups at their neutral full-size values (no shift, the common width, zero
    weights, a schedule of ones) run the paper's controller."""
    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    neutral = hj.Gains(
        centre_shift=np.zeros((64, 8)),
        rbf_width=np.full(64, 2.0),
        W_hat0=np.zeros((2, 64)),
        schedule=np.ones((4, 12)),
    )
    a, b = hj.simulate(hj.Gains(), cfg), hj.simulate(neutral, cfg)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=1e-12, atol=1e-12)


def test_scalar_groups_equal_their_full_size_broadcast():
    """A scalar centre_shift shifts every coordinate, a scalar schedule scales every gain's
    excess, a scalar W_hat0 and rbf_width set every weight and width: the same runs as the
    full-size arrays holding that value (to rounding: the schedule's interpolation weights
    sum to 1 within an ulp). The loop and shapes of
    ``test_full_size_defaults_equal_the_scalar_defaults``: its two programs serve both."""
    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    scalar = hj.Gains(centre_shift=0.1, schedule=1.3, W_hat0=0.05)
    full = hj.Gains(
        centre_shift=np.full((64, 8), 0.1),
        rbf_width=np.full(64, 2.0),
        W_hat0=np.full((2, 64), 0.05),
        schedule=np.full((4, 12), 1.3),
    )
    a, b = hj.simulate(scalar, cfg), hj.simulate(full, cfg)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-8, atol=1e-10)
    assert not np.allclose(a.u, hj.simulate(hj.Gains(), cfg).u)


def test_schedule_weights_interpolate_and_differentiate():
    """s(t) equals np.interp (constant after the last knot); s_dot is the segment slope,
    equal to a central difference inside a segment."""
    knots = (0.0, 0.1, 0.3, 1.0)
    values = np.array([2.0, 0.5, 1.5, 1.0])
    for t in (0.0, 0.03, 0.1, 0.2999, 0.3, 0.7, 1.0, 5.0):
        w, w_dot = schedule_weights(jnp.asarray(t), knots)
        s = sum(float(wj) * v for wj, v in zip(w, values, strict=True))
        s_dot = sum(float(wj) * v for wj, v in zip(w_dot, values, strict=True))
        assert s == pytest.approx(np.interp(t, knots, values), abs=1e-14)
        h = 1e-6
        fd = (np.interp(t + h, knots, values) - np.interp(t - h, knots, values)) / (2 * h)
        if all(abs(t - kn) > 1e-3 for kn in knots):
            assert s_dot == pytest.approx(fd, rel=1e-6)
        if t >= knots[-1]:
            assert s_dot == 0.0


GROUP_FIELDS = ("centre_shift", "rbf_width", "W_hat0", "schedule")


def test_gradient_of_each_group_matches_finite_differences():
    """d/d eps_g of a 0.2 s tracking cost at 24 V, the gains of group g moved along a random
    direction by eps_g: reverse mode against central differences, each group apart. One
    compiled program gives the cost and its gradient; the differences use its cost."""
    ctrl = hj.adaptive_nn("proposed", n_nodes=8, schedule_knots=KNOTS)
    base = hj.Gains()._replace(**_groups(8, len(KNOTS), seed=1))
    cfg = hj.SimConfig(t_final=0.2, controller=ctrl, u_max=24.0)
    x0 = jnp.array([0.02, 0.01, 0.0, 0.0])
    rng = np.random.default_rng(2)
    directions = {f: rng.standard_normal(np.shape(getattr(base, f))) for f in GROUP_FIELDS}
    directions["schedule"] *= 0.1

    @jax.jit
    @jax.value_and_grad
    def cost(eps):
        moved = {f: getattr(base, f) + eps[i] * directions[f] for i, f in enumerate(GROUP_FIELDS)}
        traj = hj.simulate(base._replace(**moved), cfg, x0=x0)
        return jnp.sum(traj.z1**2) * cfg.dt

    zero = jnp.zeros(len(GROUP_FIELDS))
    exact = np.asarray(cost(zero)[1])
    h = 1e-5
    for i, field in enumerate(GROUP_FIELDS):
        step = h * np.eye(len(GROUP_FIELDS))[i]
        fd = (float(cost(zero + step)[0]) - float(cost(zero - step)[0])) / (2 * h)
        assert exact[i] != 0.0, field
        assert exact[i] == pytest.approx(fd, rel=1e-5, abs=1e-12), field


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"centre_shift": np.full((64, 8), np.inf)}, "centre_shift"),
        ({"schedule": 0.0}, "schedule"),
        ({"schedule": -np.ones((4, 12))}, "schedule"),
        ({"centre_shift": np.zeros((63, 8))}, "centre_shift"),
        ({"rbf_width": np.full(64, -1.0)}, "rbf_width"),
        ({"W_hat0": np.zeros((64, 2))}, "W_hat0"),
        ({"schedule": np.ones((3, 12))}, "schedule"),
    ],
)
def test_bad_groups_are_refused_by_name(changes, field):
    with pytest.raises(ValueError, match=rf"gains\.{field}"):
        hj.simulate(hj.Gains()._replace(**changes), hj.SimConfig(t_final=0.01))


@pytest.mark.parametrize("knots", [(0.0,), (0.1, 0.2), (0.0, 0.2, 0.2), (0.0, -1.0)])
def test_bad_knots_are_refused(knots):
    with pytest.raises(ValueError, match="schedule_knots"):
        hj.adaptive_nn("proposed", schedule_knots=knots)


def test_parametrisation_groups_sizes_round_trip_and_errors(tmp_path):
    """The ladder's nested problems: 12, 60, 251 and 763 parameters; theta maps back to
    the starting gains; tuned groups save and load; an unknown group is named."""
    names = ("k", "K2", "Gamma_w", "Gamma_varpi", "Gamma_omega", "eta_w", "eta_varpi")
    names += ("eta_omega", "gamma", "rbf_width")
    rungs = [(), ("schedule",), ("schedule", "widths", "W_hat0")]
    rungs.append(("schedule", "widths", "W_hat0", "centres"))
    sizes = [Parametrisation(names=names, groups=g).size for g in rungs]
    assert sizes == [12, 12 + 48, 12 + 48 - 1 + 64 + 128, 12 + 48 - 1 + 64 + 128 + 512]
    param = Parametrisation(names=names, groups=rungs[-1])
    assert param.shape("rbf_width") == (64,) and param.shape("centre_shift") == (64, 8)
    theta = param.init(hj.Gains())
    assert param.flatten(theta).shape == (763,) and len(param.labels()) == 763
    gains = param.gains(theta, hj.Gains())
    np.testing.assert_allclose(gains.rbf_width, np.full(64, 2.0), rtol=1e-15)
    np.testing.assert_allclose(gains.schedule, np.ones((4, 12)), rtol=1e-15)
    np.testing.assert_array_equal(gains.centre_shift, np.zeros((64, 8)))
    rng = np.random.default_rng(3)
    moved = param.gains(param.unflatten(rng.standard_normal(763) * 0.1), hj.Gains())
    moved = jax.tree.map(np.asarray, moved)
    hj.save_gains(tmp_path / "g.json", moved)
    loaded = hj.load_gains(tmp_path / "g.json")
    for field in ("centre_shift", "rbf_width", "W_hat0", "schedule", "k"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(moved, field))
    with pytest.raises(ValueError, match="group 'nodes' is unknown"):
        Parametrisation(groups=("nodes",))
    with pytest.raises(ValueError, match="twice"):
        Parametrisation(groups=("widths", "widths"))


def test_highdim_config_and_committed_gains():
    """tuning/configs/highdim.toml tunes 763 parameters from the committed robust gains;
    tuning/results/highdim_gains.json loads as the paper's controller's Gains, every group
    full-size and within its constraints."""
    from pathlib import Path

    from heli_jax.tuning import load_tune_config

    root = Path(__file__).resolve().parents[1]
    config = load_tune_config(root / "tuning" / "configs" / "highdim.toml")
    assert config.parametrisation.size == 763
    robust = hj.load_gains(root / "tuning" / "results" / "robust_gains.json")
    for field in ("k", "K2", "Gamma_w", "gamma", "rbf_width"):
        np.testing.assert_array_equal(getattr(config.initial, field), getattr(robust, field))
    gains = hj.load_gains(root / "tuning" / "results" / "highdim_gains.json")
    assert np.shape(gains.centre_shift) == (64, 8) and np.shape(gains.W_hat0) == (2, 64)
    assert np.shape(gains.rbf_width) == (64,) and np.shape(gains.schedule) == (4, 12)
    assert np.all(gains.schedule > 0) and np.all(gains.rbf_width > 0)


def test_showcase_configs_pit_the_controllers_on_one_problem():
    """tuning/configs/showcase.toml (the proposed controller with every group, from the
    committed hardware-tuned gains) and showcase_lqr.toml (the LQR+I from its committed
    hardware-tuned gains) differ only in the controller, its start and what is tuned: the
    same loop, uncertainty, cost, scenarios, strategy and budgets."""
    from pathlib import Path

    from heli_jax.tuning import load_tune_config

    root = Path(__file__).resolve().parents[1]
    proposed = load_tune_config(root / "tuning" / "configs" / "showcase.toml")
    lqr = load_tune_config(root / "tuning" / "configs" / "showcase_lqr.toml")
    assert proposed.sim == hj.preset("hardware", controller="proposed")
    assert lqr.sim == hj.preset("hardware", controller="lqr")
    # k, K2, the three rates, the three leakages, gamma, b1, rate_cutoff; then the groups:
    # the schedule, the widths (in place of the common one), W_hat(0), the centres
    assert proposed.parametrisation.size == 2 + 2 + 3 + 3 + 1 + 1 + 2 + 48 + 64 + 128 + 512
    for field in ("uncertainty", "weights", "optimiser", "strategy_options", "steps"):
        assert getattr(proposed, field) == getattr(lqr, field), field
    for field in ("budget_run_steps", "budget_wall_s", "n_train", "fresh", "seed", "grad_mode"):
        assert getattr(proposed, field) == getattr(lqr, field), field
    assert proposed.optimiser == "switch" and not proposed.fresh
    results = root / "tuning" / "results"
    start = hj.load_gains(results / "hardware_gains.json")
    for field in ("k", "K2", "Gamma_w", "gamma", "rbf_width", "b1", "rate_cutoff"):
        np.testing.assert_array_equal(getattr(proposed.initial, field), getattr(start, field))
    start = hj.load_gains(results / "hardware_lqr_gains.json", "lqr")
    for field in ("K", "u0", "rate_cutoff"):
        np.testing.assert_array_equal(getattr(lqr.initial, field), getattr(start, field))
    tuned = hj.load_gains(results / "showcase_gains.json", "proposed")  # every group set
    assert np.shape(tuned.centre_shift) == (64, 8) and np.shape(tuned.schedule) == (4, 12)
    assert np.shape(tuned.rbf_width) == (64,) and np.shape(tuned.W_hat0) == (2, 64)
    assert np.shape(hj.load_gains(results / "showcase_lqr_gains.json", "lqr").K) == (2, 6)
