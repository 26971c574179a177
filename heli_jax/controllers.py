"""The built-in controllers by name, and how a name (or a user's ``module:attribute``)
becomes a ``Controller`` object.

``CONTROLLERS`` holds the paper's four variants (``controller.adaptive_nn``) and the three
baselines (``baselines.py``). Everything that takes a controller (``SimConfig``, the gains
files, the tuner, the command line) takes either one of these names, a ``Controller``, or
``"package.module:attribute"`` naming a ``Controller`` in an importable module of the
user's (``examples/pid_controller.py`` is one: ``examples.pid_controller:PID``).
"""

from __future__ import annotations

import importlib

from heli_jax.baselines import LQR, PD, SMC
from heli_jax.controller import adaptive_nn
from heli_jax.protocols import Actuator, Controller, load_object

__all__ = ["CONTROLLERS", "PAPER_CONTROLLERS", "resolve_controller", "default_gains", "spec_of"]

PAPER_CONTROLLERS = ("proposed", "no_hysteresis_comp", "adaptive", "no_compensation")
"""The paper's variants (``controller.py``): Case 1, Case 2 (two readings), Case 3."""

CONTROLLERS: dict[str, Controller] = {
    **{name: adaptive_nn(name) for name in PAPER_CONTROLLERS},
    "lqr": LQR,
    "pd": PD,
    "smc": SMC,
}
"""Every built-in controller by name: the paper's variants, then the baselines."""


def resolve_controller(spec, field: str = "controller") -> Controller:
    """The ``Controller`` that ``spec`` names: a ``Controller``, a built-in name
    (``CONTROLLERS``) or ``"package.module:attribute"`` (``protocols.load_object``).

    Raises:
      ValueError: naming ``field`` and ``spec``.
    """
    return load_object(spec, Controller, CONTROLLERS, field)


def spec_of(obj) -> str:
    """How to name a ``Controller`` (or ``Plant``, ``Actuator``) in a file: its built-in
    name, else ``module:attribute`` when it is a module-level attribute of an importable
    module (the module of one of its functions), else its ``name``."""
    from heli_jax.hysteresis import ACTUATORS
    from heli_jax.plant import PLANTS

    for name, builtin in (*CONTROLLERS.items(), *PLANTS.items(), *ACTUATORS.items()):
        if builtin is obj:
            return name
    if isinstance(obj, Controller):
        functions = (obj.law, obj.init, obj.default_gains)
    elif isinstance(obj, Actuator):
        functions = (obj.step, obj.init)
    else:
        functions = (obj.rhs,)
    for module in dict.fromkeys(getattr(f, "__module__", None) for f in functions):
        if not module:
            continue
        try:
            found = importlib.import_module(module)
        except ImportError:
            continue
        for attribute, value in vars(found).items():
            if value is obj:
                return f"{module}:{attribute}"
    return obj.name


def default_gains(controller="proposed"):
    """Documented default gains of a controller (a name, ``module:attribute`` or object)."""
    return resolve_controller(controller).defaults("default_gains()")
