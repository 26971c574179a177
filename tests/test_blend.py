"""The blended (alpha-order) gradient estimator, the relative parametrisation and the
tunable rate-filter cut-off: hand-computed blends, closed forms, the smooth loop where
the blend must follow the exact gradient, and the configuration's checks."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.objective import CostWeights, aggregate
from heli_jax.tuning import Objective, Parametrisation, TuneConfig, load_tune_config
from heli_jax.tuning.estimators import blend_run_gradients


def _numpy_alpha(p, z, confidence):
    """Suh et al.'s alpha_gamma written out in NumPy over the rows of p, z (m, d)."""
    var_p = np.mean(np.sum((p - p.mean(0)) ** 2, axis=1))
    var_z = np.mean(np.sum((z - z.mean(0)) ** 2, axis=1))
    alpha = var_z / (var_p + var_z)
    gap = np.linalg.norm(p.mean(0) - z.mean(0))
    delta = confidence * np.sqrt((var_p + var_z) / len(p))
    return alpha * min(1.0, delta / gap), alpha


def test_blend_weights_by_variance_and_drops_unusable_pathwise_gradients():
    rng = np.random.default_rng(0)
    n, d = 12, 3
    truth = rng.normal(size=d)
    zero = truth + 2.0 * rng.normal(size=(n, d))  # noisy, unbiased
    path = truth + 0.3 * rng.normal(size=(n, d))  # quiet, unbiased
    path[4] = np.nan  # non-finite
    path[7] = 1e30  # exploded: above 10x the median norm
    grads, info = blend_run_gradients(
        {"a": jnp.asarray(path)}, {"a": jnp.asarray(zero)}, per_run_clip=10.0, confidence=2.0
    )
    usable = np.ones(n, bool)
    usable[[4, 7]] = False
    alpha, alpha_star = _numpy_alpha(path[usable], zero[usable], 2.0)
    assert float(info["alpha_star"]) == pytest.approx(alpha_star, rel=1e-12)
    assert float(info["alpha"]) == pytest.approx(alpha, rel=1e-12)
    assert alpha > 0.9  # the quiet estimator dominates
    assert int(info["n_path_dropped"]) == 2
    want = np.where(usable[:, None], alpha * path + (1 - alpha) * zero, zero)
    np.testing.assert_allclose(np.asarray(grads["a"]), want, rtol=1e-12)


def test_blend_shrinks_a_biased_pathwise_gradient():
    """A pathwise estimate offset far beyond both estimators' noise gets
    alpha* delta / gap; with no usable pathwise gradient the blend is the zeroth-order."""
    rng = np.random.default_rng(1)
    zero = 1.0 * rng.normal(size=(16, 2))
    path = 50.0 + 0.01 * rng.normal(size=(16, 2))  # confident and wrong
    _, info = blend_run_gradients(
        {"a": jnp.asarray(path)}, {"a": jnp.asarray(zero)}, per_run_clip=None, confidence=2.0
    )
    alpha, alpha_star = _numpy_alpha(path, zero, 2.0)
    assert alpha < 0.05 * alpha_star
    assert float(info["alpha"]) == pytest.approx(alpha, rel=1e-10)
    dead = np.full((16, 2), np.inf)
    grads, info = blend_run_gradients(
        {"a": jnp.asarray(dead)}, {"a": jnp.asarray(zero)}, per_run_clip=10.0, confidence=2.0
    )
    assert float(info["alpha"]) == 0.0 and int(info["n_path_dropped"]) == 16
    np.testing.assert_array_equal(np.asarray(grads["a"]), zero)


def _smooth_config(**overrides):
    base = dict(
        sim=hj.SimConfig(t_final=0.3),  # no voltage limit: the smooth regime
        parametrisation=Parametrisation(names=("k", "K2", "Gamma_w")),
        weights=CostWeights(aggregate="mean"),
        n_train=6,
        steps=2,
        n_validation=2,
        grad_group=3,
    )
    return TuneConfig(**(base | overrides))


def test_blend_objective_reports_its_pairs_and_counts_twice_the_runs():
    """The blend estimator through ``Objective`` (one compiled program): a finite gradient
    of theta's shape, alpha in [0, 1], no pathwise gradient dropped in the smooth loop,
    the aggregate that of the pair means, and two runs per scenario counted."""
    config = _smooth_config(grad_mode="blend", smoothing_sigma=1e-4)
    theta = config.parametrisation.init(config.initial)
    objective = Objective(config)
    value, grad, info = objective.value_and_grad(theta, 0, np.arange(6), 3)
    param = config.parametrisation
    assert param.flatten(grad).shape == param.flatten(theta).shape
    assert np.all(np.isfinite(param.flatten(grad)))
    assert 0.0 <= float(info["alpha"]) <= 1.0 and int(info["n_path_dropped"]) == 0
    costs = np.asarray(info["costs"])
    assert float(value) == pytest.approx(float(aggregate(jnp.asarray(costs), config.weights)))
    assert objective.gradient_run_steps(6) == 2 * objective.run_steps(6)


@pytest.mark.slow
def test_blend_follows_the_exact_gradient_in_the_smooth_loop():
    """Smooth loop, small sigma: the pathwise gradients are quieter than the antithetic
    ones (whose variance grows with the dimension), alpha > 1/2, and the blended aggregate
    gradient is much closer to the exact one (reverse mode of the mean at theta) than the
    smoothing estimate from the same directions; the aggregate is that of the pair means.

    Slow (three estimators compiled); default counterparts: ``test_blend_objective_reports_
    its_pairs_and_counts_twice_the_runs`` (the same estimator, its plumbing) and
    ``test_blend_weights_by_variance_and_drops_unusable_pathwise_gradients`` (its
    arithmetic against NumPy)."""
    config = _smooth_config(grad_mode="blend", smoothing_sigma=1e-4)
    theta = config.parametrisation.init(config.initial)
    idx = np.arange(6)
    value, grad, info = Objective(config).value_and_grad(theta, 0, idx, 3)
    exact = Objective(dataclasses.replace(config, grad_mode="reverse"))
    v_exact, g_exact, _ = exact.value_and_grad(theta, 0, idx)
    param = config.parametrisation
    assert float(info["alpha"]) > 0.5
    assert int(info["n_path_dropped"]) == 0
    smoothing = Objective(dataclasses.replace(config, grad_mode="smoothing"))
    g_smooth = param.flatten(smoothing.value_and_grad(theta, 0, idx, 3)[1])
    g, ge = param.flatten(grad), param.flatten(g_exact)
    error = np.linalg.norm(g - ge)
    assert error < 0.5 * np.linalg.norm(g_smooth - ge)
    assert error < 0.5 * np.linalg.norm(ge)
    assert float(value) == pytest.approx(float(v_exact), rel=1e-6)
    costs = np.asarray(info["costs"])
    assert float(value) == pytest.approx(float(aggregate(jnp.asarray(costs), config.weights)))
    assert Objective(config).gradient_run_steps(6) == 2 * exact.run_steps(6)


def test_relative_parametrisation_keeps_signs_and_scales():
    lqr = hj.default_gains("lqr")
    param = Parametrisation(names=("K", "u0"), controller="lqr", relative=("K",))
    theta = param.init(lqr)
    np.testing.assert_array_equal(np.asarray(theta["K"]), np.zeros((2, 6)))
    np.testing.assert_allclose(np.asarray(param.gains(theta, lqr).K), lqr.K, rtol=0)
    theta["K"] = jnp.full((2, 6), np.log(2.0))
    np.testing.assert_allclose(np.asarray(param.gains(theta, lqr).K), 2.0 * lqr.K, rtol=1e-14)
    assert param.labels()[:2] == ["K[0,0]", "K[0,1]"]
    for kwargs, match in (
        (dict(names=("K",), relative=("u0",)), "relative gain 'u0'"),
        (dict(names=("K", "rate_cutoff"), relative=("rate_cutoff",)), "free field"),
        (dict(names=("K",), relative="K"), "must be a list"),
    ):
        with pytest.raises(ValueError, match=match):
            Parametrisation(controller="lqr", **kwargs)


def test_rate_cutoff_is_opt_in_and_starts_at_the_loops_cut_off():
    assert "rate_cutoff" not in Parametrisation(controller="lqr").names
    hw = hj.preset("hardware", t_final=0.1)
    config = TuneConfig(
        sim=hw, parametrisation=Parametrisation(names=("k", "rate_cutoff")), n_validation=2
    )
    np.testing.assert_array_equal(np.broadcast_to(config.initial.rate_cutoff, 2), [50.0, 50.0])
    own = TuneConfig(
        sim=hw,
        initial=hj.Gains(rate_cutoff=np.array([30.0, 0.0])),
        parametrisation=Parametrisation(names=("rate_cutoff",)),
        n_validation=2,
    )
    np.testing.assert_array_equal(own.initial.rate_cutoff, [30.0, 50.0])
    with pytest.raises(ValueError, match="rate_cutoff.*measures its rates"):
        TuneConfig(
            sim=hj.SimConfig(t_final=0.1), parametrisation=Parametrisation(names=("rate_cutoff",))
        )


def test_blend_options_are_checked():
    with pytest.raises(ValueError, match="blend_confidence"):
        _smooth_config(grad_mode="blend", blend_confidence=0.0)
    config = _smooth_config(grad_mode="blend", truncate=0.01)
    assert config.blocks()[1] == 10  # truncation applies to the pathwise part
    with pytest.raises(ValueError, match="truncate applies"):
        _smooth_config(grad_mode="smoothing", truncate=0.01)


@pytest.mark.parametrize("name", ["hardware.toml", "hardware_lqr.toml"])
def test_hardware_configs_load(name):
    config = load_tune_config(f"tuning/configs/{name}")
    assert config.sim.hardware == hj.preset("hardware").hardware
    assert config.sim.dt == 2e-3 and config.sim.u_max == 24.0
    assert config.grad_mode == "blend" and "rate_cutoff" in config.parametrisation.names
    np.testing.assert_array_equal(np.broadcast_to(config.initial.rate_cutoff, 2), [50.0, 50.0])
    if name == "hardware_lqr.toml":
        assert config.parametrisation.relative == ("K",)
        lqr = hj.default_gains("lqr")
        np.testing.assert_allclose(config.initial.K, lqr.K)
