"""Gain tuning: objective, parametrisation, gradient agreement (finite differences),
checkpointed / truncated scans, per-run gradient combination, resume, files and bad input."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

import heli_jax as hj
from heli_jax import tuning
from heli_jax.batch import Summary, summary_rollout
from heli_jax.gains_io import load_gains, save_gains
from heli_jax.objective import CostWeights, aggregate, run_cost
from heli_jax.rollout import prepare_inputs
from heli_jax.tuning import (
    Objective,
    Parametrisation,
    TuneConfig,
    combine_run_gradients,
    load_tune_config,
    tune,
)
from heli_jax.uncertainty import sample_scenarios

SMOOTH = hj.SimConfig(t_final=0.3)  # no voltage limit: the smooth regime
SATURATED = hj.SimConfig(t_final=0.3, u_max=24.0)


# ---------------------------------------------------------------- objective


def _fake_summary(rng, n):
    status = np.zeros(n, np.int32)
    status[1] = 1
    return Summary(
        rms_z1=rng.uniform(0.001, 0.02, (n, 2)),
        max_abs_z1=rng.uniform(0.0, 0.09, (n, 2)) * np.array([1.0, 1 / 3]),
        max_abs_z1_settled=rng.uniform(0.0, 0.02, (n, 2)),
        rms_u=rng.uniform(1.0, 20.0, (n, 2)),
        max_abs_u=rng.uniform(1.0, 24.0, (n, 2)),
        sat_time=rng.uniform(0.0, 2.0, (n, 2)),
        mean_abs_du=rng.uniform(0.0, 5.0, (n, 2)),
        status=status,
        t_fail=np.where(status != 0, 1.0, np.inf),
    )


def test_run_cost_equals_the_documented_formula():
    """J per run, written out term by term in NumPy from the module docstring."""
    rng = np.random.default_rng(0)
    s = _fake_summary(rng, 7)
    w = CostWeights(
        tracking=2.0,
        effort=0.3,
        chatter=0.7,
        saturation=0.4,
        bound=1.5,
        bound_margin=0.6,
        violation=5.0,
    )
    q, u_max, t_final = np.array([0.09, 0.03]), 24.0, 20.0
    want = np.zeros(7)
    for i in range(7):
        for a in range(2):
            near = max(s.max_abs_z1[i, a] / q[a] - 0.6, 0.0)
            want[i] += (
                2.0 * (s.rms_z1[i, a] / q[a]) ** 2
                + 0.3 * (s.rms_u[i, a] / u_max) ** 2
                + 0.7 * (s.mean_abs_du[i, a] / u_max) ** 2
                + 0.4 * s.sat_time[i, a] / t_final
                + 1.5 * (near / 0.4) ** 2
            )
        want[i] += 5.0 * (s.status[i] != 0)
    got = np.asarray(run_cost(s, q, u_max, t_final, w))
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_aggregates_against_numpy():
    rng = np.random.default_rng(1)
    costs = rng.exponential(1.0, 50)
    assert float(aggregate(costs, CostWeights(aggregate="mean"))) == pytest.approx(costs.mean())
    tail = np.sort(costs)[-5:]  # ceil(0.1 * 50) = 5 worst runs
    assert float(aggregate(costs, CostWeights(aggregate="cvar", beta=0.9))) == pytest.approx(
        tail.mean()
    )
    tail = np.sort(costs)[-13:]  # ceil(0.25 * 50) = 13
    assert float(aggregate(costs, CostWeights(aggregate="cvar", beta=0.75))) == pytest.approx(
        tail.mean()
    )
    for tau in (10.0, 0.5, 1e-3):
        want = tau * (logsumexp(costs / tau) - np.log(len(costs)))
        got = float(aggregate(costs, CostWeights(aggregate="smooth_max", tau=tau)))
        assert got == pytest.approx(want, rel=1e-10)
        assert costs.mean() - 1e-12 <= got <= costs.max() + 1e-12
    assert float(aggregate(costs, CostWeights(aggregate="smooth_max", tau=1e-4))) == (
        pytest.approx(costs.max(), abs=1e-3)
    )
    mixed = CostWeights(aggregate="cvar", beta=0.9, mean_weight=2.5)
    assert float(aggregate(costs, mixed)) == pytest.approx(
        np.sort(costs)[-5:].mean() + 2.5 * costs.mean()
    )


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"tracking": -1.0}, "tracking"),
        ({"aggregate": "median"}, "aggregate"),
        ({"beta": 1.0}, "beta"),
        ({"bound_margin": 0.0}, "bound_margin"),
        ({"tau": 0.0}, "tau"),
    ],
)
def test_cost_weights_refuse_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CostWeights(**kwargs)


# ---------------------------------------------------------------- parametrisation


def test_aggregate_descriptions():
    from heli_jax.objective import describe

    assert describe(CostWeights()) == "CVaR_0.9"
    assert describe(CostWeights(mean_weight=3.0, beta=0.95)) == "CVaR_0.95 + 3 x mean"
    assert describe(CostWeights(aggregate="smooth_max", tau=0.02)) == "smooth max (tau 0.02)"


@pytest.mark.parametrize("positivity", ["log", "softplus"])
def test_every_iterate_satisfies_condition_51(positivity):
    """Any theta (wide random draws) maps to gains with k > 0, K2 > 1/2 and positive
    adaptation rates and leakages; init inverts gains."""
    positive = (
        "Gamma_w",
        "Gamma_varpi",
        "Gamma_omega",
        "eta_w",
        "eta_varpi",
        "eta_omega",
        "b1",
        "rbf_width",
        "gamma",
        "omega_hat0",
    )
    names = ("k", "K2", *positive, "varpi_hat0")
    param = Parametrisation(names, positivity)
    rng = np.random.default_rng(2)
    for _ in range(50):
        theta = {
            n: jnp.asarray(rng.normal(0.0, 6.0, (2,) if n in ("k", "K2") else ())) for n in names
        }
        g = param.gains(theta, hj.Gains())
        assert np.all(np.asarray(g.k) > 0)
        assert np.all(np.asarray(g.K2) > 0.5)
        for n in positive:
            assert float(getattr(g, n)) > 0, n
    gains = hj.Gains(k=np.array([30.0, 70.0]), K2=np.array([0.75, 90.0]), varpi_hat0=-0.3)
    back = param.gains(param.init(gains), hj.Gains())
    for n in names:
        np.testing.assert_allclose(
            np.broadcast_to(np.asarray(getattr(back, n)), np.shape(getattr(gains, n))),
            np.asarray(getattr(gains, n)),
            rtol=1e-12,
            err_msg=n,
        )


@pytest.mark.parametrize(
    ("names", "match"),
    [(("k", "nope"), "nope"), (("q",), "specification"), (("k", "k"), "twice"), ((), "empty")],
)
def test_parametrisation_refuses_bad_names(names, match):
    with pytest.raises(ValueError, match=match):
        Parametrisation(names)


@pytest.mark.parametrize(
    ("gains", "match"),
    [
        (hj.Gains(k=np.array([50.0, 0.0])), "k="),
        (hj.Gains(K2=np.array([0.5, 60.0])), "K2="),
        (hj.Gains(Gamma_w=-1.0), "Gamma_w="),
    ],
)
def test_non_positive_initial_gains_are_refused(gains, match):
    with pytest.raises(ValueError, match=match):
        TuneConfig(initial=gains)


# ---------------------------------------------------------------- scans and gradients


def _one_scenario(cfg):
    s = sample_scenarios(3, np.arange(1), hj.Uncertainty())
    run = lambda tree: type(tree)(*(v[0] for v in tree))  # noqa: E731
    return prepare_inputs(hj.Gains(), cfg, run(s.plant), None, run(s.hysteresis), s.x0[0], None)


_LAYOUTS = [
    {"checkpoint_every": 20, "truncate_every": 400},
    *(
        pytest.param(layout, marks=pytest.mark.slow)
        for layout in ({"checkpoint_every": 17}, {"checkpoint_every": 2}, {"truncate_every": 400})
    ),
]


@pytest.mark.parametrize("options", _LAYOUTS, ids=["both", "ckpt17", "ckpt2", "trunc400"])
@pytest.mark.parametrize(
    "cfg",
    [pytest.param(SMOOTH, marks=pytest.mark.slow), SATURATED],
    ids=["smooth", "saturated"],
)
def test_checkpointed_scan_changes_neither_values_nor_gradients(cfg, options):
    """checkpoint_every and truncate_every >= the horizon give the plain scan's Summary
    bitwise and, in the smooth regime, its gradient to rounding (a saturated, chattering
    loop amplifies rounding in its gradient by orders of magnitude within 0.3 s).

    The default run checks the combined layout (checkpoint blocks and truncation windows
    together) in the saturated loop; the layouts alone and the smooth loop's gradients
    are slow."""
    g, p, m, h, x0, ref = _one_scenario(cfg)

    def cost(gains, **options):
        s = summary_rollout(cfg, gains, p, m, h, x0, ref, **options)
        return jnp.sum(s.rms_z1**2) + 1e-3 * jnp.sum(s.rms_u**2), s

    _, plain_summary = cost(g)
    _, summary = cost(g, **options)
    for a, b in zip(summary, plain_summary, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=str(options))
    if cfg.u_max is not None:
        return
    plain_grad = jax.grad(lambda gg: cost(gg)[0])(g)
    grad = jax.grad(lambda gg: cost(gg, **options)[0])(g)
    for name in hj.Gains._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(grad, name)),
            np.asarray(getattr(plain_grad, name)),
            rtol=1e-9,
            atol=1e-300,
            err_msg=f"{name} {options}",
        )


def test_truncation_cuts_the_gradient_through_the_state():
    """With truncate_every = 1, the gradient of sum_k |u_k|^2 w.r.t. omega_hat0 keeps only
    the first period's direct dependence: u_0 = omega_hat0 * (G^T (G G^T + gamma I)^-1 psi_0)
    with psi_0 independent of omega_hat0, so it is 2 |u_0|^2 / omega_hat0 in closed form;
    the full derivative (a central difference of the same sum over ``simulate``'s
    trajectories, one compiled program for every omega_hat0) is different."""
    cfg = SMOOTH
    g, p, m, h, x0, ref = _one_scenario(cfg)

    def cost(w0):
        s = summary_rollout(cfg, g._replace(omega_hat0=w0), p, m, h, x0, ref, truncate_every=1)
        return jnp.sum(s.rms_u**2) * (cfg.n_steps + 1)

    value, truncated = jax.jit(jax.value_and_grad(cost))(jnp.asarray(1.3))  # one program

    def sum_u2(w0):
        traj = hj.simulate(g._replace(omega_hat0=w0), cfg, plant=p, hysteresis=h, x0=x0)
        return np.asarray(traj.u), float(np.sum(np.asarray(traj.u) ** 2))

    u, total = sum_u2(1.3)
    assert float(value) == pytest.approx(total, rel=1e-12)  # the same sum
    closed_form = 2.0 * np.sum(u[0] ** 2) / 1.3
    assert float(truncated) == pytest.approx(closed_form, rel=1e-10)
    eps = 1e-6
    full = (sum_u2(1.3 + eps)[1] - sum_u2(1.3 - eps)[1]) / (2 * eps)
    assert full != pytest.approx(closed_form, rel=1e-2)


@pytest.mark.slow
def test_truncation_windows_do_not_depend_on_the_checkpoint_layout():
    """Smooth regime: a 5-period truncation gives the same gradient with no checkpointing and
    with checkpoint blocks of 5, 150 and 7 periods (windows across block boundaries), and
    the truncated gradient differs from the full one."""
    cfg = SMOOTH
    g, p, m, h, x0, ref = _one_scenario(cfg)

    def grad(**options):
        def cost(gains):
            s = summary_rollout(cfg, gains, p, m, h, x0, ref, **options)
            return jnp.sum(s.rms_z1**2) + 1e-3 * jnp.sum(s.rms_u**2)

        return np.concatenate([np.ravel(np.asarray(v)) for v in jax.grad(cost)(g)])

    want = grad(truncate_every=5)
    for block in (5, 150):
        np.testing.assert_allclose(
            grad(checkpoint_every=block, truncate_every=5), want, rtol=1e-9, atol=1e-300
        )
    assert not np.allclose(grad(), want, rtol=1e-3)
    np.testing.assert_allclose(
        grad(checkpoint_every=7, truncate_every=5), want, rtol=1e-9, atol=1e-300
    )


def _small_config(**overrides):
    base = dict(
        sim=SMOOTH,
        parametrisation=Parametrisation(("k", "K2", "Gamma_w", "Gamma_omega", "eta_w", "b1")),
        weights=CostWeights(aggregate="mean"),
        per_run_clip=None,
        n_train=3,
        n_validation=3,  # the training batch's shape: one value program serves both
        steps=3,
        validate_every=2,
    )
    return TuneConfig(**(base | overrides))


AGGREGATES = {
    "mean": CostWeights(aggregate="mean"),  # _small_config's
    "cvar": CostWeights(aggregate="cvar", beta=0.6),
    "smooth_max": CostWeights(aggregate="smooth_max", tau=0.05),
}


@pytest.mark.parametrize(
    ("mode", "aggregate_name"),
    [
        ("reverse", "mean"),
        ("forward", "cvar"),
        *(
            pytest.param(mode, name, marks=pytest.mark.slow)
            for mode, name in (
                ("reverse", "cvar"),
                ("reverse", "smooth_max"),
                ("forward", "mean"),
                ("forward", "smooth_max"),
            )
        ),
    ],
)
def test_objective_gradient_matches_central_differences(mode, aggregate_name):
    """d objective / d theta (reverse with checkpointing, or forward mode) equals a central
    finite difference of the objective's value, float64, smooth regime, every parameter.

    Four of the six mode x aggregate cases are slow; default counterparts: the other two
    (each mode once; reverse with the mean is the configuration, and the programs, of
    ``test_tuning_descends_the_objective_along_its_finite_difference_gradient``) and
    ``test_aggregates_against_numpy`` / ``test_cvar_gradient_weights_only_the_tail`` (each
    aggregate and its weights ``d aggregate / d costs``)."""
    config = _small_config(grad_mode=mode, weights=AGGREGATES[aggregate_name])
    objective = Objective(config)
    theta = config.parametrisation.init(config.initial)
    indices = np.arange(3)
    value, grad, info = objective.value_and_grad(theta, 0, indices)
    assert float(value) == pytest.approx(float(objective.value(theta, 0, indices)[0]), rel=1e-12)
    assert int(info["n_dropped"]) == 0
    h = 1e-5
    for name in config.parametrisation.names:
        for j in range(np.size(theta[name])):

            def shifted(delta, name=name, j=j):
                t = dict(theta)
                t[name] = jnp.asarray(np.asarray(theta[name], float).copy())
                t[name] = t[name].at[j].add(delta) if t[name].ndim else t[name] + delta
                return float(objective.value(t, 0, indices)[0])

            fd = (shifted(h) - shifted(-h)) / (2 * h)
            ad = float(np.asarray(grad[name]).reshape(-1)[j])
            assert ad == pytest.approx(fd, rel=2e-5, abs=1e-12), (name, j)


@pytest.mark.slow
def test_smoothing_estimate_is_the_directional_derivative_along_each_direction():
    """In the smooth regime with a small sigma, the smoothing estimate equals
    sum_j w_j (eps_j . grad J_j) eps_j, with each run's exact gradient J_j from reverse mode
    and the directions the estimator reports, to O(sigma^2); CVaR weights at the pair means.

    Slow; default counterparts: ``test_smoothing_targets_the_smoothed_function`` (the
    estimator against the smoothed function's gradient) and ``test_smoothing_directions_
    depend_on_seed_and_step_and_count_two_runs``."""
    weights = AGGREGATES["cvar"]
    config = _small_config(grad_mode="smoothing", smoothing_sigma=1e-5, weights=weights)
    theta = config.parametrisation.init(config.initial)
    indices = np.arange(3)
    value, grad, info = Objective(config).value_and_grad(theta, 0, indices, 4)
    exact = Objective(dataclasses.replace(config, grad_mode="reverse", weights=CostWeights()))
    costs = np.asarray(exact.value(theta, 0, indices)[1])
    np.testing.assert_allclose(np.asarray(info["costs"]), costs, rtol=1e-7)
    assert float(value) == pytest.approx(float(aggregate(jnp.asarray(costs), weights)), rel=1e-7)
    w = np.asarray(jax.grad(aggregate)(jnp.asarray(costs), weights))
    param = config.parametrisation
    eps = {k: np.asarray(v) for k, v in info["directions"].items()}
    want = np.zeros(len(param.labels()))
    for j in indices:
        g_j = param.flatten(exact.value_and_grad(theta, 0, indices[j : j + 1])[1])
        e_j = param.flatten({k: v[j] for k, v in eps.items()})
        want += w[j] * (e_j @ g_j) * e_j
    np.testing.assert_allclose(param.flatten(grad), want, rtol=2e-5, atol=1e-12)


def test_smoothing_targets_the_smoothed_function():
    """Closed forms: antithetic pairs are exact for a quadratic (mean over many directions
    -> its gradient); for |x| the estimates average to d/dx E|x + sigma eps| =
    erf(x / (sigma sqrt 2)), the smoothed kink, not sign(x)."""
    from scipy.special import erf

    n, sigma = 40000, 0.1
    eps = tuning.smoothing_directions(jax.random.key(3), {"a": jnp.zeros(3), "b": 0.0}, n)
    a = np.array([1.0, -2.0, 0.5])
    x = np.array([0.3, 0.1, -0.2])

    def quad(th):
        return 0.5 * np.sum(a * th**2, axis=-1) + 2.0 * th[..., 0]

    e = np.asarray(eps["a"])
    _, g = tuning.smoothed_run_gradients(quad(x + sigma * e), quad(x - sigma * e), eps, sigma)
    se = np.std(np.asarray(g["a"]), axis=0) / np.sqrt(n)
    want = a * x + np.array([2.0, 0.0, 0.0])
    assert np.all(np.abs(np.mean(np.asarray(g["a"]), axis=0) - want) < 4 * se)
    b = np.asarray(eps["b"])
    for x0 in (0.0, 0.05, -0.12, 0.5):
        _, g = tuning.smoothed_run_gradients(
            np.abs(x0 + sigma * b), np.abs(x0 - sigma * b), {"b": eps["b"]}, sigma
        )
        est, se = np.mean(np.asarray(g["b"])), np.std(np.asarray(g["b"])) / np.sqrt(n)
        assert abs(est - erf(x0 / (sigma * np.sqrt(2)))) < 4 * se + 1e-12, x0


def test_smoothing_directions_depend_on_seed_and_step_and_count_two_runs():
    """The directions come from (seed, step): the same for the same pair, others for another
    seed or step; a smoothing gradient costs two runs a scenario. The configuration and
    batch of ``test_resume_reproduces_an_uninterrupted_run[smoothing]``: one compiled
    estimator serves both."""
    config = _small_config(grad_mode="smoothing")
    objective = Objective(config)
    theta = config.parametrisation.init(config.initial)
    idx = np.arange(config.n_train)

    def directions(seed, step):
        info = objective.value_and_grad(theta, seed, idx, step)[2]
        return config.parametrisation.flatten(
            {k: np.asarray(v).ravel() for k, v in info["directions"].items()}
        )

    np.testing.assert_array_equal(directions(0, 1), directions(0, 1))
    assert not np.allclose(directions(0, 1), directions(0, 2))
    assert not np.allclose(directions(0, 1), directions(1, 1))
    assert objective.gradient_run_steps(3) == 2 * objective.run_steps(3)
    exact = Objective(_small_config(grad_mode="reverse"))
    assert exact.gradient_run_steps(3) == objective.run_steps(3)


def test_combine_run_gradients_clips_and_drops():
    """Per-run combination by hand: weights 1/n (mean), a run 1000x the median norm is
    rescaled to per_run_clip x median, a non-finite run is dropped; counts reported."""
    costs = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
    g = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0], [np.inf, 0.0], [6000.0, 8000.0]])
    total, info = combine_run_gradients(
        costs, {"a": jnp.asarray(g)}, CostWeights(aggregate="mean"), per_run_clip=2.0
    )
    norms = np.array([1.0, 2.0, 5.0, 10000.0])
    median = np.median(norms)  # over the finite runs: 3.5
    clipped = g[4] / 10000.0 * 2.0 * median
    want = (g[0] + g[1] + g[2] + clipped) / 5
    np.testing.assert_allclose(np.asarray(total["a"]), want, rtol=1e-12)
    assert int(info["n_clipped"]) == 1 and int(info["n_dropped"]) == 1


def test_cvar_gradient_weights_only_the_tail():
    costs = jnp.array([5.0, 1.0, 4.0, 2.0])
    g = jnp.eye(4)
    total, _ = combine_run_gradients(
        costs, {"a": g}, CostWeights(aggregate="cvar", beta=0.5), per_run_clip=None
    )
    np.testing.assert_allclose(np.asarray(total["a"]), [0.5, 0.0, 0.5, 0.0])


# ---------------------------------------------------------------- tuning loop, files


def _theta_of_row(row, param):
    """theta (flat, in label order) of a history row's gains: log(gain - lower) for the
    "log" positivity, lower = 1/2 for K2 (theorem (51)) and 0 for the other gains here."""
    lower = np.array([0.5 if label.startswith("K2") else 0.0 for label in param.labels()])
    return np.log(np.array([row[label] for label in param.labels()]) - lower)


def test_tuning_descends_the_objective_along_its_finite_difference_gradient():
    """A small smooth problem (no voltage limit, 3 fixed scenarios (fresh = False), reverse
    mode, mean cost, SGD): the first step taken is -learning_rate times a central finite
    difference of the objective (every parameter, rtol 1e-4), the recorded gradient norm is
    the finite difference's, and after 5 steps the objective on the same scenarios is at
    least 5% below the initial one."""
    lr = 2.0
    config = _small_config(
        steps=5, learning_rate=lr, grad_mode="reverse", fresh=False, optimiser="sgd"
    )
    param = config.parametrisation
    result = tune(config, None, progress=False)
    objective = Objective(config)
    indices = np.arange(config.n_train)
    theta0 = param.flatten(param.init(config.initial))

    def value(flat):
        return float(objective.value(param.unflatten(flat), config.seed, indices)[0])

    initial = value(theta0)
    assert result.history[0]["objective"] == pytest.approx(initial, rel=1e-12)
    fd = np.zeros_like(theta0)
    for j in range(len(theta0)):
        e = np.zeros_like(theta0)
        e[j] = 1e-5
        fd[j] = (value(theta0 + e) - value(theta0 - e)) / 2e-5
    assert np.all(fd != 0.0)
    assert result.history[0]["grad_norm"] == pytest.approx(np.linalg.norm(fd), rel=2e-5)
    np.testing.assert_allclose(_theta_of_row(result.history[0], param), theta0, rtol=1e-12)
    step = _theta_of_row(result.history[1], param) - theta0
    np.testing.assert_allclose(step, -lr * fd, rtol=1e-4, atol=1e-6 * lr * np.abs(fd).max())
    final = value(param.flatten(param.init(result.final_gains)))
    assert final < 0.95 * initial, (initial, final)
    training = [r["objective"] for r in result.history if "objective" in r]
    assert len(training) == 5 and training[-1] < training[0]


@pytest.mark.parametrize("mode", [pytest.param("reverse", marks=pytest.mark.slow), "smoothing"])
def test_resume_reproduces_an_uninterrupted_run(tmp_path, monkeypatch, mode):
    """An interrupted run resumed from its folder ends with the same history numbers and
    gains as one uninterrupted run (in smoothing mode: the same directions per step);
    gains.json loads with load_gains and holds the gains of the history row with the
    lowest validation objective."""
    config = _small_config(steps=4, learning_rate=0.1, grad_mode=mode)
    full = tune(config, tmp_path / "full", progress=False)
    assert len(full.history) == 5
    real = tuning.Objective.value_and_grad
    calls = {"n": 0}

    def failing(self, *args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, *args)

    monkeypatch.setattr(tuning.Objective, "value_and_grad", failing)
    with pytest.raises(KeyboardInterrupt):
        tune(config, tmp_path / "cut", progress=False)
    monkeypatch.setattr(tuning.Objective, "value_and_grad", real)
    with pytest.raises(ValueError, match="resume"):
        tune(config, tmp_path / "cut", progress=False)
    resumed = tune(config, tmp_path / "cut", resume=True, progress=False)
    keys = (
        "step",
        "objective",
        "validation",
        "grad_norm",
        "run_steps",
        *config.parametrisation.labels(),
    )
    for a, b in zip(full.history, resumed.history, strict=True):
        assert {k: a.get(k) for k in keys} == {k: b.get(k) for k in keys}
    for name in hj.Gains._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(full.gains, name)), np.asarray(getattr(resumed.gains, name))
        )
    loaded = load_gains(tmp_path / "cut" / "gains.json")
    for name in hj.Gains._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(loaded, name), float),
            np.asarray(getattr(resumed.gains, name), float),
        )
    validated = [r for r in full.history if "validation" in r]
    assert [r["step"] for r in validated] == [0, 2, 4]
    best = min(validated, key=lambda r: r["validation"])
    saved = json.loads((tmp_path / "full" / "gains.json").read_text())
    assert saved["info"]["validation_objective"] == best["validation"]
    assert saved["info"]["step"] == best["step"]
    loaded = load_gains(tmp_path / "full" / "gains.json")
    natural = np.concatenate(
        [np.ravel(np.asarray(getattr(loaded, n), float)) for n in config.parametrisation.names]
    )
    want = [best[label] for label in config.parametrisation.labels()]
    np.testing.assert_allclose(natural, want, rtol=1e-15)
    with pytest.raises(ValueError, match="another tuning run"):
        tune(dataclasses.replace(config, seed=5), tmp_path / "cut", progress=False)


def test_gains_file_round_trip_and_bad_files(tmp_path):
    gains = hj.Gains(k=np.array([31.0, 47.5]), Gamma_w=12.25, varpi_hat0=-0.5)
    save_gains(tmp_path / "g.json", gains, info={"note": "x"})
    back = load_gains(tmp_path / "g.json")
    for name in hj.Gains._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(back, name), float), np.asarray(getattr(gains, name), float)
        )
    cases = {
        "missing.json": (None, "does not exist"),
        "bad.json": ("{not json", "not valid JSON"),
        "type.json": (json.dumps({"type": "Other", "gains": {}}), "type"),
        "unknown.json": (json.dumps({"type": "Gains", "gains": {"kk": 1.0}}), "kk"),
        "negative.json": (json.dumps({"type": "Gains", "gains": {"K2": [60, -1]}}), "K2"),
        "length.json": (json.dumps({"type": "Gains", "gains": {"k": [1, 2, 3]}}), "k="),
        "scalar.json": (json.dumps({"type": "Gains", "gains": {"b1": [1, 2]}}), "b1="),
        "text.json": (json.dumps({"type": "Gains", "gains": {"b1": "big"}}), "b1="),
    }
    for name, (text, match) in cases.items():
        if text is not None:
            (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=match):
            load_gains(tmp_path / name)


def test_robust_config_file_loads():
    from pathlib import Path

    config = load_tune_config(Path(__file__).parent.parent / "tuning/configs/robust.toml")
    assert config.sim == hj.SimConfig(t_final=20.0, dt=1e-3, controller="proposed", u_max=24.0)
    assert config.weights.aggregate == "cvar" and config.weights.beta == 0.9


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[nonsense]\nx = 1\n", r"\[nonsense\]"),
        ("[cost]\ntrack = 1.0\n", r"\[cost\].track"),
        ("[scenarios]\nseed = 3\nvalidation_seed = 3\n", "held out"),
        ("[tunable]\nnames = ['k', 'zz']\n", "zz"),
        ("[optimiser]\nsteps = 0\n", "steps"),
        ("[gradient]\ntruncate = 0.0015\n", "truncate"),
        ("[gradient]\nsmoothing_sigma = 0.0\n", "smoothing_sigma"),
        ("[gradient]\nmode = 'smoothing'\ntruncate = 0.005\n", "truncate"),
        ("[gradient]\nmode = 'finite'\n", "grad_mode"),
        ("[initial]\nk = -1.0\n", "k"),
        ("[simulation]\ndt = 0.0\n", "dt"),
        ("steps = = 3", "TOML"),
    ],
)
def test_bad_config_files_name_the_problem(tmp_path, text, match):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_tune_config(path)


def test_cli_tune_bad_config_is_one_line(tmp_path, capsys):
    from heli_jax.cli import main

    path = tmp_path / "c.toml"
    path.write_text("[cost]\ntrack = 1.0\n")
    assert main(["tune", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "track" in err[0]
    assert not (tmp_path / "o").exists()
