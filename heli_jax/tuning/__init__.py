"""Robust gain tuning by gradient descent through the simulator (optax).

The tuner minimises ``objective.aggregate`` of the per-run costs ``objective.run_cost``
over a Monte Carlo batch of uncertain scenarios, with respect to a user-chosen subset
of the gains of ``sim.controller`` (``Parametrisation``; any ``Controller``). One iteration:

1. draw ``n_train`` scenarios (fresh ones each iteration, or one fixed sample);
2. per run, the cost J_i and its gradient g_i with respect to the parameters theta
   (reverse mode through a checkpointed scan, or forward mode), or, in ``"smoothing"``
   mode, per scenario an antithetic pair of runs at ``theta +- sigma eps_j`` and the
   estimate ``g_j = (J_j^+ - J_j^-) / (2 sigma) eps_j`` of the gradient of the
   Gaussian-smoothed cost (``smoothed_run_gradients``);
3. the aggregate's weights w_i = d aggregate / d J_i (1/n for the mean, 1/m on the m
   worst runs for CVaR, a softmax for the smooth maximum);
4. the gradient sum_i w_i clip(g_i), where ``clip`` rescales a run's gradient to at
   most ``per_run_clip`` times the batch's median run-gradient norm and drops a
   non-finite one (both counted);
5. an optax update (Adam by default, global-norm clipping, constant or cosine schedule),
   or any other strategy's step (``strategies``: L-BFGS, CMA-ES, a switch between them...).

Estimators (measured, see the README's "Tuning the gains"): where the 24 V limit is
active the paper's loop can fall into a period-2 oscillation between the limits; its
linearisation is unstable, and the exact gradient of a 20 s cost of such a run is
astronomically large (1e19 to 1e145 and inf were measured) while the cost itself stays
below 1. Truncated backpropagation over short windows (``truncate = 0.005`` s) *and*
per-run clipping together improve the held-out objective for ~20 steps, then its bias
(it sees the gains' effect within a window, not through the slow states) takes it
back up. The smoothing estimator needs no derivative of the loop, is unbiased for the
smoothed objective however rough the cost is, and costs two forward runs per scenario;
the robust study uses it. In the smooth regime (no saturation) the exact gradient
(``truncate = None``) is the better estimator.

Every iterate satisfies the theorem's condition (51) (``k_i > 0``, ``K2_i > 1/2``,
positive adaptation rates and leakages) by construction of the parametrisation.

Submodules: ``config`` (``TuneConfig``, ``load_tune_config``), ``parametrisation``
(``Parametrisation``), ``estimators`` (``Objective`` and the gradient estimators), ``modes``
(the estimators as values), ``problem`` (``Problem``, what a strategy sees), ``strategies``
(``Strategy``, ``STRATEGIES``), ``budget`` (``Budget``), ``minimise`` (the one loop),
``loop`` (``tune``: the loop and its callbacks), ``state`` (the resumable state),
``records`` (evaluation records for comparisons), ``report`` (``tuning_report``) and
``validation`` (the held-out validation pipeline of ``tuning/validate*.py``).
"""

from heli_jax.tuning.budget import Budget
from heli_jax.tuning.config import TuneConfig, load_tune_config
from heli_jax.tuning.estimators import (
    Objective,
    combine_run_gradients,
    smoothed_run_gradients,
    smoothing_directions,
)
from heli_jax.tuning.loop import TuneResult, tune
from heli_jax.tuning.minimise import Minimised, Report, minimise
from heli_jax.tuning.modes import ESTIMATORS, Estimator, blend, forward, reverse, smoothing
from heli_jax.tuning.parametrisation import (
    DEFAULT_TUNABLE,
    POSITIVITY,  # noqa: F401 (public, not in __all__)
    Parametrisation,
    tunable,
)
from heli_jax.tuning.problem import Problem
from heli_jax.tuning.report import tuning_report
from heli_jax.tuning.strategies import (
    STRATEGIES,
    Strategy,
    from_optax,
    informative,
    make_strategy,
)

__all__ = [
    "tunable",
    "DEFAULT_TUNABLE",
    "Parametrisation",
    "TuneConfig",
    "TuneResult",
    "load_tune_config",
    "Objective",
    "Estimator",
    "ESTIMATORS",
    "reverse",
    "forward",
    "smoothing",
    "blend",
    "Problem",
    "Strategy",
    "STRATEGIES",
    "from_optax",
    "informative",
    "make_strategy",
    "Budget",
    "Report",
    "Minimised",
    "minimise",
    "combine_run_gradients",
    "smoothed_run_gradients",
    "smoothing_directions",
    "tune",
    "tuning_report",
]
