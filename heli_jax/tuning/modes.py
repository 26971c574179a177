"""The gradient estimators as values: ``Estimator`` and its makers ``reverse``,
``forward``, ``smoothing`` and ``blend`` (``ESTIMATORS``), each the ``TuneConfig`` fields
that select one of ``estimators.Objective``'s estimators (the pure functions of
``heli_jax.tuning.estimators``, unchanged).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Estimator:
    """A gradient estimator of the objective, as a value: the ``TuneConfig`` fields that
    select it (``grad_mode`` and its options; an option left None keeps the config's).

    Made by ``reverse``, ``forward``, ``smoothing`` and ``blend`` (``ESTIMATORS``); a
    ``Problem`` built with one estimates with it (``Problem(config, estimator=...)``,
    ``Problem.with_estimator``).
    """

    mode: str
    options: tuple = ()
    """``(TuneConfig field, value)`` pairs; a None value keeps the config's."""
    truncate: float | None = None
    """Reverse mode's truncation window (s), None: the whole horizon; set, not inherited."""

    def configure(self, config):
        """``config`` estimating with this estimator.

        Raises:
          ValueError: a value the config refuses (``TuneConfig``'s message).
        """
        changes = {k: v for k, v in self.options if v is not None}
        return dataclasses.replace(config, grad_mode=self.mode, truncate=self.truncate, **changes)


def reverse(truncate=None, checkpoint_every=None) -> Estimator:
    """Reverse mode through the checkpointed scan, per run: the exact gradient of the
    horizon (``truncate=None``) or truncated backpropagation over windows of ``truncate``
    seconds. The truncation is set, not inherited: None is the whole horizon."""
    return Estimator("reverse", (("checkpoint_every", checkpoint_every),), truncate)


def forward() -> Estimator:
    """Forward mode (one JVP per parameter), per run: the exact gradient."""
    return Estimator("forward")


def smoothing(sigma=None) -> Estimator:
    """The gradient of the Gaussian-smoothed cost from antithetic pairs of forward runs
    (``smoothed_run_gradients``), perturbation ``sigma`` (None: the config's
    ``smoothing_sigma``)."""
    return Estimator("smoothing", (("smoothing_sigma", sigma),))


def blend(sigma=None, confidence=None, truncate=None) -> Estimator:
    """Per scenario, the reverse-mode gradient at ``theta + sigma eps_j`` and the antithetic
    estimate of the same pair mixed by their empirical variances
    (``blend_run_gradients``); None keeps the config's ``smoothing_sigma`` and
    ``blend_confidence``."""
    options = (("smoothing_sigma", sigma), ("blend_confidence", confidence))
    return Estimator("blend", options, truncate)


ESTIMATORS = {"reverse": reverse, "forward": forward, "smoothing": smoothing, "blend": blend}
"""The estimators by name (each a function of its options returning an ``Estimator``)."""
