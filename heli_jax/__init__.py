"""heli_jax: differentiable, vectorised simulation of adaptive RBF-NN control of a 2-DOF helicopter.

Importing the package enables JAX's 64-bit mode (``jax_enable_x64``): float64 is
the reference precision of every simulation, and float32 is selected per run by
``SimConfig(dtype="float32")``.

It also splits the CPU into one JAX device per available core (before any JAX array
exists), over which ``simulate_batch`` and ``monte_carlo`` shard their runs; set
``HELI_JAX_DEVICES=1`` to keep a single device, or ``HELI_JAX_DEVICES=N`` for N (see
``heli_jax.devices``).
"""

import _signal  # built in and loaded with the interpreter: no import window

_held: list = []  # a SIGINT from here until interrupts.install, which decides what it means
_before = _signal.getsignal(_signal.SIGINT)  # None: not Python's to change
try:
    if _before is not None:
        _signal.signal(_signal.SIGINT, lambda signum, frame: _held.append(signum))
except ValueError:  # imported first in another thread than the main one: nothing to hold
    _before = None

from heli_jax import interrupts as _interrupts  # noqa: E402

_interrupts.install(_held, _before)  # a command or script: Ctrl-C is one line and 130

import jax  # noqa: E402

from heli_jax.devices import configure_host_devices  # noqa: E402

configure_host_devices()  # must precede every JAX computation of the process
jax.config.update("jax_enable_x64", True)

from heli_jax.barrier import barrier_gradient, blf  # noqa: E402
from heli_jax.baselines import LQR, PD, SMC, LQRGains, PDGains, SMCGains, lqr_gains  # noqa: E402
from heli_jax.batch import Summary, simulate_batch  # noqa: E402
from heli_jax.config import PRESETS, SimConfig, preset  # noqa: E402
from heli_jax.controller import ControllerState, Gains, adaptive_nn  # noqa: E402
from heli_jax.controllers import CONTROLLERS, default_gains, resolve_controller  # noqa: E402
from heli_jax.gains_io import load_gains, save_gains  # noqa: E402
from heli_jax.hardware import Hardware, quantise  # noqa: E402
from heli_jax.hysteresis import (  # noqa: E402
    ACTUATORS,
    BACKLASH,
    HysteresisParams,
    hysteresis_response,
    hysteresis_step,
)
from heli_jax.lyapunov import FTLE, Scales, lyapunov, lyapunov_batch  # noqa: E402
from heli_jax.montecarlo import MonteCarloResult, load_study, monte_carlo  # noqa: E402
from heli_jax.objective import CostWeights  # noqa: E402
from heli_jax.plant import (  # noqa: E402
    AERO,
    PlantParams,
    aero_params,
    drift,
    extend_params,
    input_matrix,
    plant_rhs,
)
from heli_jax.protocols import Actuator, Controller, Plant  # noqa: E402
from heli_jax.rbf import rbf_activation, rbf_centres, rbf_sq_distance  # noqa: E402
from heli_jax.reference import (  # noqa: E402
    REFERENCES,
    SETPOINT,
    SINE,
    Reference,
    SetpointReference,
    SineReference,
)
from heli_jax.robustness import robustness_study  # noqa: E402
from heli_jax.rollout import STATUS, Trajectory, simulate  # noqa: E402
from heli_jax.sensitivity import Sensitivity, sensitivity  # noqa: E402
from heli_jax.specs import SPECS, Spec  # noqa: E402
from heli_jax.tuning import (  # noqa: E402
    STRATEGIES,
    Budget,
    Parametrisation,
    Problem,
    Strategy,
    TuneConfig,
    load_tune_config,
    minimise,
    tune,
)
from heli_jax.uncertainty import Dist, Scenarios, Uncertainty, sample_scenarios  # noqa: E402
from heli_jax.worst_case import WorstCase, load_scenario, save_scenario, worst_case  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Actuator",
    "ACTUATORS",
    "BACKLASH",
    "Reference",
    "REFERENCES",
    "SINE",
    "SETPOINT",
    "worst_case",
    "WorstCase",
    "load_scenario",
    "save_scenario",
    "sensitivity",
    "Sensitivity",
    "Spec",
    "SPECS",
    "tune",
    "minimise",
    "Problem",
    "Strategy",
    "STRATEGIES",
    "Budget",
    "load_tune_config",
    "TuneConfig",
    "Parametrisation",
    "CostWeights",
    "save_gains",
    "load_gains",
    "AERO",
    "aero_params",
    "extend_params",
    "CONTROLLERS",
    "Controller",
    "LQR",
    "PD",
    "Plant",
    "SMC",
    "adaptive_nn",
    "resolve_controller",
    "PRESETS",
    "Hardware",
    "LQRGains",
    "PDGains",
    "SMCGains",
    "default_gains",
    "lqr_gains",
    "preset",
    "quantise",
    "STATUS",
    "ControllerState",
    "Dist",
    "Gains",
    "HysteresisParams",
    "MonteCarloResult",
    "PlantParams",
    "Scenarios",
    "Summary",
    "Uncertainty",
    "SetpointReference",
    "SimConfig",
    "SineReference",
    "Trajectory",
    "barrier_gradient",
    "blf",
    "drift",
    "hysteresis_response",
    "hysteresis_step",
    "input_matrix",
    "load_study",
    "lyapunov",
    "lyapunov_batch",
    "FTLE",
    "Scales",
    "monte_carlo",
    "plant_rhs",
    "rbf_activation",
    "rbf_centres",
    "rbf_sq_distance",
    "robustness_study",
    "sample_scenarios",
    "simulate",
    "simulate_batch",
]
