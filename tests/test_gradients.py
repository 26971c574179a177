"""Differentiability of the rollout: jax.grad vs finite differences, no recompiles, failed runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.rollout import _rollout

CFG = hj.SimConfig(t_final=0.5)
GAINS0 = hj.Gains(*(jnp.asarray(v, jnp.float64) for v in hj.Gains()))


def _cost(gains, cfg=CFG, x0=None):
    """Short-horizon tracking cost sum_k |z1_k|^2 dt."""
    traj = hj.simulate(gains, cfg, x0=x0)
    return jnp.sum(traj.z1**2) * cfg.dt


@pytest.fixture(scope="module")
def grad_and_cost():
    """One reverse-mode gradient w.r.t. every Gains field, and the cost for FDs (``simulate``
    runs the compiled loop of ``CFG``, compiled once for every evaluation)."""
    return jax.grad(_cost)(GAINS0), _cost


# (field, component): step is 1e-4 of the value, so the O(h^2) truncation error is ~1e-8
# relative while rounding (eps * cost / h) stays far below the gradient.
CASES = [
    ("k", 0),
    ("k", 1),
    ("K2", 0),
    ("K2", 1),
    ("gamma", None),
    ("Gamma_w", None),
    ("Gamma_varpi", None),
    ("Gamma_omega", None),
    ("eta_w", None),
    ("eta_varpi", None),
    ("eta_omega", None),
    ("b1", None),
    ("q", 0),
    ("q", 1),
    ("rbf_width", None),
    ("omega_hat0", None),
    ("varpi_hat0", None),
]


@pytest.mark.parametrize(("field", "index"), CASES)
def test_gradient_matches_central_differences(grad_and_cost, field, index):
    """d cost / d gain from jax.grad equals a central finite difference (float64, rtol 1e-5)."""
    grads, cost = grad_and_cost
    value = np.array(getattr(GAINS0, field), float)
    flat_index = 0 if index is None else index
    h = 1e-4 * max(abs(value.flat[flat_index]), 1e-2)

    def shifted(delta):
        v = value.copy()
        v.flat[flat_index] += delta
        return float(cost(GAINS0._replace(**{field: jnp.asarray(v)})))

    fd = (shifted(h) - shifted(-h)) / (2.0 * h)
    ad = float(np.asarray(getattr(grads, field)).flat[flat_index])
    assert fd != 0.0
    assert ad == pytest.approx(fd, rel=1e-5)


def test_grad_with_respect_to_default_gains(grad_and_cost):
    """jax.grad of a cost w.r.t. the default Gains() (NumPy-array and Python-float fields)
    works and equals the gradient at the same values given as JAX arrays.

    Gains documents that every field may be traced and differentiated; the natural
    call ``jax.grad(loss)(Gains())`` must not need a manual conversion to arrays.
    """
    grads_arrays, _ = grad_and_cost
    grads = jax.grad(_cost)(hj.Gains())
    for name in hj.Gains._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(grads, name), float),
            np.asarray(getattr(grads_arrays, name)),
            rtol=1e-12,
            err_msg=name,
        )


@pytest.mark.slow
def test_gradient_with_respect_to_the_true_plant():
    """d cost / d (true plant parameter) from jax.grad equals central finite differences.

    Slow; default counterpart: ``test_user_extensions.py::test_grad_wrt_friction_matches_
    finite_difference_of_reference`` (the gradient with respect to a true plant parameter,
    through the same loop, against finite differences of an independent NumPy loop)."""
    plant0 = hj.PlantParams(*(jnp.asarray(v, jnp.float64) for v in hj.PlantParams()))

    def cost(plant):
        traj = hj.simulate(GAINS0, CFG, plant=plant)
        return jnp.sum(traj.z1**2) * CFG.dt

    grads = jax.grad(cost)(plant0)
    cost_jit = jax.jit(cost)
    for name in ("Ma", "Dp", "Kpp", "Kyy"):
        value = float(getattr(plant0, name))
        h = 1e-4 * abs(value)
        up = cost_jit(plant0._replace(**{name: jnp.asarray(value + h)}))
        dn = cost_jit(plant0._replace(**{name: jnp.asarray(value - h)}))
        fd = (float(up) - float(dn)) / (2 * h)
        assert float(getattr(grads, name)) == pytest.approx(fd, rel=1e-5), name


@pytest.mark.slow
def test_gradient_under_saturation_matches_central_differences():
    """With u_max = 24 V (clip active) the gradient w.r.t. K2 still matches finite differences.

    Slow; default counterpart: ``test_baselines.py::test_baseline_gradient_matches_finite_
    differences`` (the gradient through the rollout's 24 V clip against central differences)."""
    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    cost = jax.jit(lambda g: _cost(g, cfg))
    ad = np.asarray(jax.grad(lambda g: _cost(g, cfg))(GAINS0).K2)
    for i in range(2):
        h = 1e-4 * 60.0
        up = np.array([60.0, 60.0])
        dn = up.copy()
        up[i] += h
        dn[i] -= h
        fd = (
            float(cost(GAINS0._replace(K2=jnp.asarray(up))))
            - float(cost(GAINS0._replace(K2=jnp.asarray(dn))))
        ) / (2 * h)
        assert ad[i] == pytest.approx(fd, rel=1e-5)


def test_new_gain_values_do_not_recompile():
    """_rollout is traced once per (SimConfig, shapes): new values reuse the compiled program,
    scalar or (2,) k alike (both are broadcast to (2,) before the jit boundary)."""
    hj.simulate(hj.Gains(), CFG)
    before = _rollout._cache_size()
    hj.simulate(hj.Gains(k=(40.0, 45.0), K2=(70.0, 55.0), Gamma_w=10.0, q=(0.1, 0.05)), CFG)
    hj.simulate(hj.Gains(k=35.0, b1=0.2), CFG, plant=hj.PlantParams(Jp=0.02))
    assert _rollout._cache_size() == before
    hj.simulate(hj.Gains(), hj.SimConfig(t_final=0.06))  # a new static config does compile
    assert _rollout._cache_size() == before + 1


def test_gradient_through_a_violated_bound_is_finite():
    """A run that leaves its bound (status 1) after some periods and is frozen has finite
    gradients everywhere (through the periods before the failure and the frozen ones after)."""
    x0 = jnp.asarray([0.0, 0.0, 10.0, 0.0])
    traj = hj.simulate(GAINS0, CFG, x0=x0)
    assert int(traj.status) == 1 and CFG.dt < float(traj.t_fail) < CFG.t_final
    grads = jax.grad(lambda g: _cost(g, CFG, x0))(GAINS0)
    for name, leaf in zip(grads._fields, grads, strict=True):
        assert np.all(np.isfinite(np.asarray(leaf))), name


def test_the_weight_norm_record_has_a_zero_derivative_at_zero_weights():
    """The paper's controller records |W_hat|_F from W_hat = W_hat0 = 0 on: its derivative
    there is 0, not NaN (which would make the gradient of any cost that reads the record
    NaN), and W_hat / |W_hat|_F elsewhere."""
    controller = hj.CONTROLLERS["proposed"]
    state = controller.init(GAINS0, jnp.float64)

    def norm(W):
        return controller.records(state._replace(W_hat=W))["W_hat_norm"]

    np.testing.assert_array_equal(np.asarray(state.W_hat), 0.0)
    assert float(norm(state.W_hat)) == 0.0
    np.testing.assert_array_equal(np.asarray(jax.grad(norm)(state.W_hat)), 0.0)
    W = np.random.default_rng(0).normal(size=state.W_hat.shape)
    assert float(norm(jnp.asarray(W))) == pytest.approx(np.linalg.norm(W), rel=1e-14)
    np.testing.assert_allclose(jax.grad(norm)(jnp.asarray(W)), W / np.linalg.norm(W), rtol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["proposed", "no_hysteresis_comp", "adaptive"])
def test_batch_statistic_gradient_is_finite_with_a_failed_member(controller):
    """Mean cost over a batch holding one failed run: finite value and gradient (all variants).

    Slow; default counterparts: ``test_gradient_through_a_violated_bound_is_finite`` (the
    gradient through a failed, frozen run: the freezing is the rollout's, batched or not,
    whatever the law) and ``test_the_weight_norm_record_has_a_zero_derivative_at_zero_
    weights`` (the record of W_hat's norm the cost reads)."""
    cfg = hj.SimConfig(t_final=0.2, controller=controller)
    X0 = jnp.asarray([[0.0, 0.0, 0.0, 0.0], [0.085, 0.0, 20.0, 0.0]])

    def mean_cost(g):
        trajs = jax.vmap(lambda x0: hj.simulate(g, cfg, x0=x0))(X0)
        per_run = jnp.sum(trajs.z1**2, axis=(1, 2)) + jnp.sum(trajs.W_hat_norm, axis=1)
        return jnp.mean(per_run), trajs.status

    (value, status), grads = jax.value_and_grad(mean_cost, has_aux=True)(GAINS0)
    assert list(np.asarray(status)) == [0, 1]
    assert np.isfinite(float(value))
    for name, leaf in zip(grads._fields, grads, strict=True):
        assert np.all(np.isfinite(np.asarray(leaf))), name


def _as(tree, dtype):
    return type(tree)(*(jnp.asarray(v, dtype) for v in tree))


@pytest.mark.slow
def test_float32_gradient_agrees_with_float64():
    """jax.grad of a 0.2 s tracking cost with dtype float32 (gradient computed in float32)
    equals the float64 gradient to 1e-3 relative, every Gains field and component.

    Slow; default counterparts: ``test_gradient_matches_central_differences`` (the float64
    gradient) and ``test_closed_loop.py``'s float32 trajectory against float64."""
    cfgs = {d: hj.SimConfig(t_final=0.2, dtype=d) for d in ("float64", "float32")}
    grads, costs = {}, {}
    for dtype, cfg in cfgs.items():
        gains = _as(hj.Gains(), dtype)
        costs[dtype], grads[dtype] = jax.value_and_grad(lambda g, c=cfg: _cost(g, c))(gains)
    assert costs["float32"].dtype == jnp.float32 and costs["float64"].dtype == jnp.float64
    assert float(costs["float32"]) == pytest.approx(float(costs["float64"]), rel=1e-4)
    # the rate filter's cut-off acts only where the loop estimates its rates: not here
    np.testing.assert_array_equal(np.asarray(grads["float64"].rate_cutoff), 0.0)
    for name in (f for f in hj.Gains._fields if f != "rate_cutoff"):
        g32 = np.asarray(getattr(grads["float32"], name))
        g64 = np.asarray(getattr(grads["float64"], name))
        assert g32.dtype == np.float32, name
        assert np.all(g64 != 0.0), name
        np.testing.assert_allclose(g32, g64, rtol=1e-3, atol=0, err_msg=name)


def _check_against_central_differences(controller, fields, t_final=0.5):
    """jax.grad of the tracking cost w.r.t. each entry of ``fields`` of the controller's
    default gains equals a central difference (float64, step 1e-6 relative: the hysteresis
    map has kinks where a command increment changes sign, so the cost is only piecewise
    smooth; a small step keeps the difference on one piece)."""
    cfg = hj.SimConfig(t_final=t_final, controller=controller)
    gains0 = _as(hj.default_gains(controller), jnp.float64)
    grads = jax.grad(lambda g: _cost(g, cfg))(gains0)

    def cost(g):  # simulate runs one compiled loop for every evaluation
        return _cost(g, cfg)

    checked = 0
    for field in fields:
        value = np.array(getattr(gains0, field), float)
        for j in range(value.size):
            h = 1e-6 * max(abs(value.flat[j]), 1e-2)

            def at(delta, field=field, value=value, j=j):
                v = value.copy()
                v.flat[j] += delta
                return float(cost(gains0._replace(**{field: jnp.asarray(v)})))

            fd = (at(h) - at(-h)) / (2.0 * h)
            ad = float(np.asarray(getattr(grads, field)).flat[j])
            assert fd != 0.0, (field, j)
            assert ad == pytest.approx(fd, rel=1e-5), (field, j)
            checked += 1
    return checked


def test_lqr_gradient_matches_central_differences():
    """Every entry of the LQR's feedback matrix K (2 x 6) and operating-point command u0."""
    assert _check_against_central_differences("lqr", ("K", "u0")) == 14


@pytest.mark.slow
def test_smc_gradient_matches_central_differences():
    """The sliding-surface slope lam and the reaching gain k_s, both axes.

    Slow; default counterparts: ``test_lqr_gradient_matches_central_differences`` (the same
    check on another baseline law) and ``test_baselines.py::test_baseline_gradient_matches_
    finite_differences``."""
    assert _check_against_central_differences("smc", ("lam", "k_s")) == 4
