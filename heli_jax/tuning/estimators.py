"""The objective and its gradient estimators (described in the ``heli_jax.tuning``
docstring): ``Objective``, the jitted aggregate cost of a batch of scenarios and its
gradient (reverse or forward mode per run, or the smoothing estimator from antithetic
pairs), with ``combine_run_gradients`` (per-run weighting, clipping and dropping),
``smoothing_directions`` and ``smoothed_run_gradients``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from heli_jax.batch import summary_rollout
from heli_jax.fingerprint import program_fingerprint
from heli_jax.objective import CostWeights, aggregate, run_cost
from heli_jax.plant import nominal_plant
from heli_jax.pytrees import get, replace
from heli_jax.reference import SineReference, initial_angles
from heli_jax.rollout import output_bound, prepare_inputs
from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.recent import Recent
from heli_jax.uncertainty import sample_scenarios, scenario_noise_keys


def combine_run_gradients(costs, grads: dict, weights: CostWeights, per_run_clip):
    """The aggregate's gradient from per-run costs (n,) and gradients (leaves (n, ...)).

    ``sum_i w_i c_i g_i`` with ``w = d aggregate / d costs`` and ``c_i`` = 0 for a
    non-finite g_i, ``min(1, L / |g_i|)`` with ``L = per_run_clip * median_j |g_j|``
    (median over the finite ones), 1 without clipping.

    Returns:
      ``(gradient, info)``; ``info`` holds ``costs``, ``grad_norms`` (n,) before
      clipping, ``n_clipped`` and ``n_dropped``.
    """
    w = jax.grad(aggregate)(costs, weights)
    norms = jnp.sqrt(sum(jnp.sum(g.reshape(g.shape[0], -1) ** 2, axis=1) for g in grads.values()))
    finite = jnp.isfinite(norms)
    limit = jnp.inf
    if per_run_clip is not None:
        limit = per_run_clip * jnp.nanmedian(jnp.where(finite, norms, jnp.nan))
    clipped = finite & (norms > limit)
    scale = jnp.where(clipped, limit / jnp.where(clipped, norms, 1.0), jnp.where(finite, 1.0, 0.0))
    coef = w * scale
    total = {
        name: jnp.tensordot(coef, jnp.where(_column(finite, g.ndim), g, 0.0), axes=1)
        for name, g in grads.items()
    }
    info = {
        "costs": costs,
        "grad_norms": norms,
        "n_clipped": jnp.sum(clipped),
        "n_dropped": jnp.sum(~finite),
    }
    return total, info


def _column(mask, ndim: int):
    return mask.reshape((-1,) + (1,) * (ndim - 1))


def smoothing_directions(key, theta: dict, n: int) -> dict:
    """n standard normal directions in theta's space: leaves (n, ...) shaped as theta's."""
    names = sorted(theta)
    keys = jax.random.split(key, len(names))
    return {
        name: jax.random.normal(k, (n,) + jnp.shape(theta[name]), jnp.result_type(theta[name]))
        for name, k in zip(names, keys, strict=True)
    }


def smoothed_run_gradients(costs_plus, costs_minus, directions: dict, sigma: float):
    """Per-scenario gradient estimates of the Gaussian-smoothed cost, from antithetic pairs.

    For scenario j with direction ``eps_j ~ N(0, I)``, ``J_j^+- = J_j(theta +- sigma eps_j)``
    give ``g_j = (J_j^+ - J_j^-) / (2 sigma) eps_j``, an unbiased estimate of the gradient of
    the smoothed cost ``E_eps J_j(theta + sigma eps)`` (Nesterov & Spokoiny, 2017), which
    exists however rough J_j is; for a smooth J_j it is ``eps_j eps_j^T grad J_j + O(sigma^2)``.

    Args:
      costs_plus, costs_minus: (n,) costs at ``theta + sigma eps_j`` and ``theta - sigma eps_j``.
      directions: leaves (n, ...), the ``eps_j`` (``smoothing_directions``).
      sigma: perturbation size > 0 (theta units).

    Returns:
      ``(costs, grads)``: the pair means (n,), an O(sigma^2) estimate of the smoothed cost,
      and the estimates ``g_j`` (leaves shaped as ``directions``).
    """
    slope = (costs_plus - costs_minus) / (2.0 * sigma)
    grads = {name: _column(slope, e.ndim) * e for name, e in directions.items()}
    return (costs_plus + costs_minus) / 2.0, grads


def _spread(g, w):
    """Mean (d,) and variance ``sum_j w_j |g_j - mean|^2`` of rows g (n, d), with weights
    w >= 0 summing to 1."""
    mean = w @ g
    return mean, w @ jnp.sum((g - mean) ** 2, axis=1)


def blend_run_gradients(path, zero, per_run_clip, confidence: float):
    """Per-scenario blend of pathwise and zeroth-order gradient estimates (alpha-order).

    For scenario j, ``path_j`` is the pathwise (reverse-mode, possibly truncated) gradient
    of ``J_j`` at ``theta + sigma eps_j`` and ``zero_j`` the antithetic estimate of the
    same pair (``smoothed_run_gradients``); both estimate the gradient of the smoothed
    cost, the first with low variance where the loop is smooth and non-chaotic, the
    second whatever the loop (Suh et al., ICML 2022, "Do differentiable simulators give
    better policy gradients?"; Parmas et al., PIPPS, ICML 2018, "total propagation").
    The blend is ``g_j = alpha path_j + (1 - alpha) zero_j`` with

    * ``alpha* = s_0^2 / (s_path^2 + s_0^2)``, the variance-minimising weight for two
      independent unbiased estimators, ``s^2`` the empirical variances (traces) over the
      m scenarios whose pathwise gradient is usable (the estimators' noise, whatever
      weights the aggregate then gives the scenarios);
    * ``alpha = alpha* min(1, delta / e)``: ``e = |mean path - mean zero|`` over those
      scenarios and ``delta = confidence * sqrt((s_path^2 + s_0^2) / m)`` the standard
      error of that difference; a larger ``e`` means the pathwise estimate is biased (a
      jump, a stiff or chaotic run), and its weight shrinks (Suh et al.'s
      ``alpha_gamma``).

    A pathwise gradient is unusable (dropped: the scenario gets ``zero_j``) when it is
    not finite, or above ``per_run_clip`` times the median pathwise norm (the exploding
    gradient of a chaotic run, ~1e19-1e145 in the saturated loop). With no usable one,
    alpha = 0 (the smoothing estimator).

    Args:
      path, zero: dicts of leaves (n, ...), the two estimates per scenario.
      per_run_clip: outlier limit (multiple of the median norm), or None.
      confidence: ``blend_confidence`` (standard errors), > 0.

    Returns:
      ``(grads, info)``: the blended estimates (leaves (n, ...)) and ``alpha``,
      ``alpha_star``, ``n_path_dropped``.
    """
    names = sorted(path)
    flat_p = jnp.concatenate([path[k].reshape(path[k].shape[0], -1) for k in names], axis=1)
    flat_0 = jnp.concatenate([zero[k].reshape(zero[k].shape[0], -1) for k in names], axis=1)
    norms = jnp.sqrt(jnp.sum(flat_p**2, axis=1))
    usable = jnp.isfinite(norms)
    if per_run_clip is not None:
        median = jnp.nanmedian(jnp.where(usable, norms, jnp.nan))
        usable = usable & (norms <= per_run_clip * median)
    usable = usable & jnp.all(jnp.isfinite(flat_0), axis=1)
    m = jnp.sum(usable)
    wn = usable / jnp.maximum(m, 1)
    safe_p = jnp.where(usable[:, None], flat_p, 0.0)
    safe_0 = jnp.where(usable[:, None], flat_0, 0.0)
    mean_p, var_p = _spread(safe_p, wn)
    mean_0, var_0 = _spread(safe_0, wn)
    spread = var_p + var_0
    alpha_star = jnp.where(spread > 0, var_0 / jnp.where(spread > 0, spread, 1.0), 1.0)
    gap = jnp.sqrt(jnp.sum((mean_p - mean_0) ** 2))
    delta = confidence * jnp.sqrt(spread / jnp.maximum(m, 1))
    shrink = jnp.where(gap > delta, delta / jnp.where(gap > delta, gap, 1.0), 1.0)
    alpha = jnp.where(m > 1, alpha_star * shrink, 0.0)
    grads = {}
    for k in names:
        mask = _column(usable, path[k].ndim)
        # The inner select is redundant in value, but without it XLA compiles the blend to
        # other floating-point arithmetic: last-bit differences that a tuning run amplifies
        # (measured: the committed hardware gains were then not reproduced bitwise).
        blended = alpha * jnp.where(mask, path[k], 0.0) + (1 - alpha) * zero[k]
        grads[k] = jnp.where(mask, blended, zero[k])
    info = {"alpha": alpha, "alpha_star": alpha_star, "n_path_dropped": jnp.sum(~usable)}
    return grads, info


class Objective:
    """The tuning objective on scenarios, as jitted functions of theta.

    ``value(theta, seed, indices)`` returns ``(aggregate, per-run costs, Summary)``;
    ``value_and_grad(theta, seed, indices, step)`` returns ``(aggregate, gradient, info)``
    with the estimator of the module docstring (``info``: per-run costs, per-run
    gradient norms before clipping, the number of dropped non-finite gradients); in
    ``"smoothing"`` mode the aggregate and costs are those of the antithetic pairs' means,
    and ``info["directions"]`` holds the directions, drawn from ``(seed, step)``
    (``direction_seed`` in place of seed when set); in ``"blend"`` mode likewise.
    ``run_steps(n)`` counts the simulated run-steps of n runs (the compute unit of the
    tuner comparison);
    ``gradient_run_steps(n)`` those of one ``value_and_grad`` on n scenarios (2n runs
    in ``"smoothing"`` mode).
    """

    def __init__(self, config: TuneConfig, reference=None, model=None):
        self.config = config
        self.reference = SineReference() if reference is None else reference
        self.model = model
        cfg = config.sim
        self._x_d0 = initial_angles(self.reference)
        base, _, model_p, _, _, ref_p = prepare_inputs(
            config.initial, cfg, None, model, None, None, self.reference, record=False
        )
        self._q = output_bound(base)
        self._plant = nominal_plant(cfg.plant_model, model)
        self._uncertainty = config.uncertainty.for_plant(cfg.plant_model)
        self._scenarios = Recent(4)
        self.spec, self._programs = _programs(config, base, model_p, ref_p, self._q)
        (
            self._value,
            self._value_and_grad,
            self._smoothed,
            self._blended,
            self._population,
        ) = self._programs

    def scenarios(self, seed: int, indices):
        """Prepared ``(plant, hysteresis, x0, noise keys)`` of scenarios ``indices`` of ``seed``
        (the keys are None without sensor noise); as ``monte_carlo`` draws them. The few
        drawn last are kept: a step that evaluates its scenarios twice (a gradient, then a
        line search on them) and every validation draw them once."""
        indices = np.asarray(indices)
        key = (int(seed), indices.dtype.str, indices.tobytes())
        return self._scenarios.get(key, lambda: self._draw(seed, indices))

    def _draw(self, seed: int, indices):
        cfg = self.config
        scen = sample_scenarios(
            seed,
            indices,
            self._uncertainty,
            plant=self._plant,
            q=np.asarray(self._q),
            x_d0=self._x_d0,
            plant_model=cfg.sim.plant_model,
        )
        n = len(indices)
        _, plant, _, hyst, x0, _ = prepare_inputs(
            cfg.initial,
            cfg.sim,
            scen.plant,
            self.model,
            scen.hysteresis,
            scen.x0,
            self.reference,
            batch_shape=(n,),
        )
        keys = scenario_noise_keys(seed, indices) if cfg.sim.hardware.noisy else None
        return plant, hyst, x0, keys

    def value(self, theta, seed: int, indices):
        return self._value(theta, *self.scenarios(seed, indices))

    def population(self, thetas, seed: int, indices):
        """The aggregate at each of k parameter sets ``thetas`` (leaves (k, ...)) on the same
        scenarios, one compiled call: (k,)."""
        return self._population(thetas, *self.scenarios(seed, indices))

    def value_function(self):
        """``(theta, scenarios) -> aggregate``, traceable (``value``'s aggregate with the
        prepared ``scenarios`` as an argument; see ``population_function``)."""
        return lambda theta, scenarios: self._value(theta, *scenarios)[0]

    def population_function(self):
        """``(thetas, scenarios) -> (k,)`` aggregates, traceable (``population`` with the
        prepared ``scenarios`` as an argument): for a caller's own compiled step that takes
        the scenarios as an input, so that one compiled program serves every sample."""
        return lambda thetas, scenarios: self._population(thetas, *scenarios)

    def fingerprint(self) -> str:
        """``heli_jax.fingerprint.program_fingerprint`` of the value program (the user's
        controller and plant traced through it) on one scenario: the code in a tuning
        run's identity."""
        param = self.config.parametrisation
        theta = param.init(self.config.initial)
        one = self.scenarios(self.config.seed, np.arange(1))
        return program_fingerprint(self.value_function(), theta, one)

    def value_and_grad(self, theta, seed: int, indices, step: int = 0, direction_seed=None):
        """See the class docstring; ``direction_seed`` replaces the config's (one compiled
        objective for several seeds of a smoothing or blend tuner)."""
        scenarios = self.scenarios(seed, indices)
        if self.config.grad_mode in ("smoothing", "blend"):
            own = self.config.direction_seed if direction_seed is None else direction_seed
            key = jax.random.key(seed if own is None else own)
            key = jax.random.fold_in(jax.random.split(key)[1], step)
            estimator = self._smoothed if self.config.grad_mode == "smoothing" else self._blended
            return estimator(theta, key, *scenarios)
        return self._value_and_grad(theta, *scenarios)

    def run_steps(self, n_runs: int) -> int:
        return n_runs * (self.config.sim.n_steps + 1)

    def gradient_run_steps(self, n_scenarios: int) -> int:
        pairs = 2 if self.config.grad_mode in ("smoothing", "blend") else 1
        return self.run_steps(pairs * n_scenarios)


_PROGRAMS = Recent(16)
"""Jitted programs of the most recent static specs (``_programs``)."""


def _static_spec(config: TuneConfig, *constants) -> tuple:
    """What an ``Objective``'s programs depend on: the configuration fields they read and
    the values (dtype, shape and bytes of every leaf, and the tree structure) of the
    constants they close over. Equal specs build the same programs."""

    def frozen(tree):
        leaves, treedef = jax.tree.flatten(tree)
        arrays = [np.asarray(leaf) for leaf in leaves]
        return treedef, tuple((a.dtype.str, a.shape, a.tobytes()) for a in arrays)

    fields = (
        config.sim,
        config.parametrisation,
        config.weights,
        config.grad_mode,
        config.blocks(),
        config.per_run_clip,
        config.smoothing_sigma,
        config.blend_confidence,
        config.grad_group,
    )
    return fields + tuple(frozen(c) for c in constants)


def _programs(config: TuneConfig, base, model_p, ref_p, q):
    """``(spec, programs)``: the static spec (``_static_spec``) and the jitted ``(value,
    value_and_grad, smoothed, blended, population)`` of the objective (see ``Objective``),
    built once per static spec in a process: a second ``Objective`` (a second ``tune()``)
    with the same configuration reuses the programs already compiled instead of tracing
    and compiling them again."""
    key = _static_spec(config, base, model_p, ref_p, q)
    return key, _PROGRAMS.get(key, lambda: _build_programs(config, base, model_p, ref_p, q))


def _build_programs(config: TuneConfig, base, model_p, ref_p, q):
    cfg, param, weights = config.sim, config.parametrisation, config.weights
    checkpoint_every, truncate_every = config.blocks()

    def one_cost(theta, plant, hysteresis, x0, key, options):
        gains = param.gains(theta, base)
        gains = replace(gains, {f: jnp.asarray(get(gains, f), cfg.dtype) for f in param.names})
        summary = summary_rollout(cfg, gains, plant, model_p, hysteresis, x0, ref_p, key, **options)
        return run_cost(summary, q, cfg.u_max, cfg.t_final, weights), summary

    grad_options = {"checkpoint_every": checkpoint_every, "truncate_every": truncate_every}

    def value(theta, plant, hysteresis, x0, key):
        costs, summary = jax.vmap(one_cost, (None, 0, 0, 0, 0, None))(
            theta, plant, hysteresis, x0, key, {}
        )
        return aggregate(costs, weights), costs, summary

    def per_run(theta, plant, hysteresis, x0, key):
        def cost(th):
            return one_cost(th, plant, hysteresis, x0, key, grad_options)[0]

        if config.grad_mode != "forward":  # reverse, and blend's pathwise part
            return jax.value_and_grad(cost)(theta)
        jac, value = jax.jacfwd(lambda th: (cost(th),) * 2, has_aux=True)(theta)
        return value, jac

    def smoothed(theta, directions_key, plant, hysteresis, x0, key):
        n, sigma = x0.shape[0], config.smoothing_sigma
        eps = smoothing_directions(directions_key, theta, n)
        pairs = {
            k: jnp.concatenate([theta[k] + sigma * e, theta[k] - sigma * e]) for k, e in eps.items()
        }
        twice = jax.tree.map(lambda a: jnp.concatenate([a, a]), (plant, hysteresis, x0, key))
        costs = jax.vmap(one_cost, (0, 0, 0, 0, 0, None))(pairs, *twice, {})[0]
        costs, grads = smoothed_run_gradients(costs[:n], costs[n:], eps, sigma)
        total, info = combine_run_gradients(costs, grads, weights, config.per_run_clip)
        return aggregate(costs, weights), total, info | {"directions": eps}

    def blended(theta, directions_key, plant, hysteresis, x0, key):
        n, sigma = x0.shape[0], config.smoothing_sigma
        eps = smoothing_directions(directions_key, theta, n)
        plus = {k: theta[k] + sigma * e for k, e in eps.items()}
        minus = {k: theta[k] - sigma * e for k, e in eps.items()}
        scen = (plant, hysteresis, x0, key)
        costs_plus, path = jax.lax.map(
            lambda run: per_run(*run), (plus, *scen), batch_size=min(config.grad_group, n)
        )
        costs_minus = jax.vmap(one_cost, (0, 0, 0, 0, 0, None))(minus, *scen, {})[0]
        costs, zero = smoothed_run_gradients(costs_plus, costs_minus, eps, sigma)
        grads, blend = blend_run_gradients(path, zero, config.per_run_clip, config.blend_confidence)
        total, info = combine_run_gradients(costs, grads, weights, config.per_run_clip)
        return aggregate(costs, weights), total, info | blend | {"directions": eps}

    def value_and_grad(theta, plant, hysteresis, x0, key):
        costs, grads = jax.lax.map(
            lambda run: per_run(theta, *run),
            (plant, hysteresis, x0, key),
            batch_size=min(config.grad_group, len(x0)),
        )
        total, info = combine_run_gradients(costs, grads, weights, config.per_run_clip)
        return aggregate(costs, weights), total, info

    def population(thetas, plant, hysteresis, x0, key):
        return jax.vmap(lambda th: value(th, plant, hysteresis, x0, key)[0])(thetas)

    return tuple(jax.jit(f) for f in (value, value_and_grad, smoothed, blended, population))
