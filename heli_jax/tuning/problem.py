"""The tuning problem: ``Problem``, what a strategy (``heli_jax.tuning.strategies``) may
ask of the simulator. Its parameter is the flat vector x (n,) of ``Parametrisation.flatten``
(float64); its objective is the tuning objective (``objective.aggregate`` of the per-run
costs) on the training scenarios of a step (``TuneConfig.n_train`` of ``seed``: a fresh
sample each step with ``fresh``, else one fixed sample). Every call that simulates counts
its run-steps (runs x samples per run) in ``run_steps``, the compute unit of budgets.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from heli_jax.tuning.config import TuneConfig
from heli_jax.tuning.estimators import Objective
from heli_jax.tuning.modes import Estimator


class _Meter:
    """The run-steps spent, shared by a problem and its views."""

    def __init__(self, spent: int = 0):
        self.spent = int(spent)


class Problem:
    """The objective of a ``TuneConfig`` as a strategy sees it.

    Its programs are those of ``Objective``: compiled once per static spec in a process (a
    second ``Problem`` of the same configuration compiles nothing).

    Attributes:
      config: the configuration (estimating with ``estimator`` if one was given).
      param: ``config.parametrisation``.
      x0: (n,) the initial gains' parameters, ``param.flatten(param.init(config.initial))``.
      dim: n.
      step: the step whose training scenarios the calls use (``at``).

    Args:
      config: a ``TuneConfig``.
      reference: the reference trajectory (None: ``SineReference()``).
      estimator: an ``Estimator`` replacing the config's ``grad_mode`` (None: the config's).
    """

    def __init__(self, config: TuneConfig, reference=None, estimator: Estimator | None = None):
        if not isinstance(config, TuneConfig):
            raise ValueError(f"config must be a TuneConfig, got {type(config).__name__}")
        if estimator is not None:
            if not isinstance(estimator, Estimator):
                raise ValueError(
                    f"estimator must be an Estimator (heli_jax.tuning.ESTIMATORS), "
                    f"got {type(estimator).__name__}"
                )
            config = estimator.configure(config)
        self.config = config
        self.reference = reference
        self.objective = Objective(config, reference=reference)
        self.param = config.parametrisation
        self.x0 = self.param.flatten(self.param.init(config.initial))
        self.dim = self.x0.size
        self.step = 0
        self._meter = _Meter()
        self._views: dict = {}

    # ------------------------------------------------------------ views

    def at(self, step: int) -> Problem:
        """This problem on the training scenarios of ``step`` (sharing its counter)."""
        view = self._view()
        view.step = int(step)
        return view

    def with_estimator(self, estimator: Estimator) -> Problem:
        """This problem estimating gradients with ``estimator`` (its programs compiled once
        per spec as any), on the same scenarios and step, sharing the counter."""
        key = estimator
        if key not in self._views:
            other = Problem(self.config, self.reference, estimator)
            other._meter, other._views = self._meter, self._views
            self._views[key] = other
        view = self._views[key]._view()
        view.step = self.step
        return view

    def _view(self) -> Problem:
        view = object.__new__(Problem)
        view.__dict__.update(self.__dict__)
        return view

    # ------------------------------------------------------------ counting

    @property
    def run_steps(self) -> int:
        """Run-steps spent so far by this problem and its views."""
        return self._meter.spent

    @run_steps.setter
    def run_steps(self, value: int) -> None:
        self._meter.spent = int(value)

    def charge(self, n_runs: int) -> None:
        """Count ``n_runs`` runs simulated outside the problem's own calls (a caller's
        compiled step around ``population_function``)."""
        self._meter.spent += self.objective.run_steps(int(n_runs))

    # ------------------------------------------------------------ the objective

    @property
    def n_train(self) -> int:
        return self.config.n_train

    def indices(self) -> np.ndarray:
        """The training scenarios' indices of ``step``."""
        first = self.step * self.config.n_train if self.config.fresh else 0
        return first + np.arange(self.config.n_train)

    def scenarios(self):
        """The prepared training scenarios of ``step`` (``Objective.scenarios``)."""
        return self.objective.scenarios(self.config.seed, self.indices())

    def value(self, x) -> float:
        """The objective at x (n,); counts ``n_train`` runs."""
        value = self.objective.value(self.param.unflatten(x), self.config.seed, self.indices())[0]
        self.charge(self.n_train)
        return float(value)

    def population(self, xs) -> np.ndarray:
        """The objective at each row of xs (k, n), one compiled call; counts k ``n_train``
        runs. A non-finite value is returned as it is."""
        xs = np.asarray(xs, float)
        if xs.ndim != 2 or xs.shape[1] != self.dim:
            raise ValueError(f"population of shape {xs.shape}: expected (k, {self.dim})")
        thetas = self.param.split(xs)
        values = self.objective.population(thetas, self.config.seed, self.indices())
        self.charge(len(xs) * self.n_train)
        return np.array(values, float)

    def population_function(self):
        """``(xs (k, n), scenarios) -> (k,)``, traceable: ``population`` for a caller's own
        jitted step, the scenarios (``scenarios()``) passed in; the caller counts the runs
        (``charge``)."""
        split, evaluate = self.param.split, self.objective.population_function()
        return lambda xs, scenarios: evaluate(split(xs), scenarios)

    def value_and_grad(self, x, direction_seed=None):
        """The configured estimator at x: ``(value, gradient (n,), info)`` (``info``: the
        per-run ``costs`` and ``grad_norms``, ``n_clipped``, ``n_dropped``, and ``alpha`` in
        blend mode); counts ``Objective.gradient_run_steps``. In smoothing and blend modes
        the value is the antithetic pairs' mean and the directions come from
        ``(direction_seed or config's, step)``."""
        value, grad, info = self.objective.value_and_grad(
            self.param.unflatten(x), self.config.seed, self.indices(), self.step, direction_seed
        )
        self._meter.spent += self.objective.gradient_run_steps(self.n_train)
        return float(value), self.param.flatten(grad), info

    @property
    def exact_value(self) -> bool:
        """Whether ``value_and_grad``'s value is the objective at x (reverse, forward)."""
        return self.config.grad_mode in ("reverse", "forward")

    def validation(self, x) -> float:
        """The objective at x on the held-out scenarios (``n_validation`` of
        ``validation_seed``); not counted in ``run_steps``."""
        indices = np.arange(self.config.n_validation)
        theta = self.param.unflatten(x)
        return float(self.objective.value(theta, self.config.validation_seed, indices)[0])

    def replace(self, **changes) -> Problem:
        """A new problem of ``dataclasses.replace(config, **changes)``."""
        return Problem(dataclasses.replace(self.config, **changes), self.reference)
