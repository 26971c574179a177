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
from heli_jax.protocols import Controller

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
    """The ``Controller`` that ``spec`` names.

    Args:
      spec: a ``Controller``; a built-in name (``CONTROLLERS``); or
        ``"package.module:attribute"``, an attribute that is a ``Controller`` of a module
        importable from ``sys.path`` (the working directory included for the CLI).
      field: name used in error messages.

    Raises:
      ValueError: naming ``field`` and ``spec``, for an unknown name, a module that
        cannot be imported, a missing attribute or one that is not a ``Controller``.
    """
    if isinstance(spec, Controller):
        return spec
    if not isinstance(spec, str):
        raise ValueError(
            f"{field}={spec!r} must be a heli_jax.Controller, a built-in name or "
            "'package.module:attribute'"
        )
    if spec in CONTROLLERS:
        return CONTROLLERS[spec]
    module_name, sep, attribute = spec.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(
            f"{field}={spec!r} is unknown; choose one of {list(CONTROLLERS)} or give "
            "'package.module:attribute'"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"{field}={spec!r}: cannot import {module_name!r} ({err})") from None
    value = getattr(module, attribute, None)
    if not isinstance(value, Controller):
        raise ValueError(
            f"{field}={spec!r}: {module_name}.{attribute} is "
            + ("missing" if value is None else f"a {type(value).__name__}, not a Controller")
        )
    return value


def spec_of(obj) -> str:
    """How to name a ``Controller`` (or ``Plant``) in a file: its built-in name, else
    ``module:attribute`` when it is a module-level attribute of an importable module, else
    its ``name``."""
    from heli_jax.plant import AERO

    for name, builtin in (*CONTROLLERS.items(), ("aero", AERO)):
        if builtin is obj:
            return name
    function = obj.law if isinstance(obj, Controller) else obj.rhs
    module = getattr(function, "__module__", None)
    if module:
        try:
            found = importlib.import_module(module)
        except ImportError:
            found = None
        for attribute, value in (vars(found) if found is not None else {}).items():
            if value is obj:
                return f"{module}:{attribute}"
    return obj.name


def default_gains(controller="proposed"):
    """Documented default gains of a controller (a name, ``module:attribute`` or object)."""
    return resolve_controller(controller).default_gains()
