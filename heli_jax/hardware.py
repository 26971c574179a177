"""Sensing and actuation effects of a digital loop on real hardware (the paper's Section V).

``Hardware`` is a frozen, hashable set of switches held by ``SimConfig.hardware``; each
effect is off by default, and with every effect off the rollout is the ideal loop,
operation for operation. The control period is ``SimConfig.dt``; the plant step is
``SimConfig.plant_dt`` (or ``dt / n_substeps``). Voltage saturation is ``SimConfig.u_max``.

Measurement at the sampling instant ``t_k`` (in this order):

=================  ==============================================================
angles             ``y_k = Q(x1_k) + n_k``: encoder quantisation ``Q`` then additive noise
quantisation       ``Q(a) = round(a / delta) delta``, ``delta = 2 pi / encoder_counts`` (rad);
                   its derivative is taken as 1 (straight-through), so gradients through
                   a quantised loop stay those of the unquantised signal path
noise              ``n_k ~ N(0, angle_noise^2)`` per axis, from ``fold_in(noise_key, k)``
rates              measured ``x2_k`` (+ ``N(0, rate_noise^2)``), or, with
                   ``velocity_cutoff`` set, the filtered backward difference of the
                   measured angles (below)
=================  ==============================================================

Filtered derivative (cut-off ``Hardware.velocity_cutoff``, or the controller's own
``gains.rate_cutoff`` where positive). The continuous filter ``s w_c / (s + w_c)``,
``w_c = 2 pi f_c``, is discretised as a first-order low-pass with matched pole
``a = exp(-w_c dt)`` acting on the backward difference,
``v_k = a v_{k-1} + (1 - a) (y_k - y_{k-1}) / dt``. A ramp of slope ``r`` gives
``v_k -> r``; a one-count step gives ``(1 - a) delta / dt`` decaying by ``a`` per
sample. It starts at ``v_0 = 0`` with ``y_{-1} = y_0`` (the rates are unknown at
power-up).

Computation delay. With ``delay=True`` the command computed from the samples of ``t_k``
is applied over ``[t_{k+1}, t_{k+2})`` (one sample of latency); the command applied over
the first period is 0 V.

Disturbance. An input torque ``tau_d(t_k) = disturbance + disturbance_amplitude *
sin(disturbance_omega t_k)`` (N m, [pitch, yaw]) is added to the plant's torques of
eqs. (1)-(2) and held over each control period, like the command.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.checks import is_finite_real

__all__ = [
    "Hardware",
    "SensorState",
    "quantise",
    "filter_coefficient",
    "filtered_derivative",
    "disturbance_torque",
    "read_angles",
    "measure",
    "AERO_ENCODER_COUNTS",
]

AERO_ENCODER_COUNTS = 2048
"""Counts per revolution of the Quanser AERO's pitch and yaw encoders."""


_finite = is_finite_real  # a finite real number: not a bool, a string or a huge integer


def _pair(name: str, value) -> tuple[float, float]:
    if _finite(value):
        return (float(value), float(value))
    try:
        values = tuple(value) if not isinstance(value, (str, bytes)) else ()
    except TypeError:
        values = ()
    if len(values) != 2 or not all(_finite(v) for v in values):
        raise ValueError(f"{name}={value!r} must be a finite number or a (pitch, yaw) pair (N m)")
    return tuple(float(v) for v in values)


@dataclasses.dataclass(frozen=True)
class Hardware:
    """Static switches of the sensing and actuation effects; all off by default.

    Attributes:
      delay: one-sample computation delay (the command of ``t_k`` applied from ``t_{k+1}``).
      encoder_counts: counts per revolution of the angle encoders (the AERO's 2048), or
        ``None`` for exact angles.
      velocity_cutoff: cut-off frequency ``f_c`` (Hz) of the filtered derivative that
        estimates the rates from the measured angles, or ``None`` for measured rates. A
        controller whose gains carry a positive ``rate_cutoff`` (every built-in's may)
        runs its filter at that cut-off instead: on a rig the filter is part of the
        controller, and its cut-off is then a traced, tunable gain.
      angle_noise: standard deviation of the additive angle noise (rad), >= 0.
      rate_noise: standard deviation of the additive noise on measured rates (rad/s), >= 0;
        only with ``velocity_cutoff=None`` (estimated rates carry the angle noise instead).
      disturbance: constant input torque [pitch, yaw] (N m); a scalar means both axes.
      disturbance_amplitude: amplitude of a sinusoidal input torque [pitch, yaw] (N m).
      disturbance_omega: its angular frequency (rad/s), >= 0.
    """

    delay: bool = False
    encoder_counts: int | None = None
    velocity_cutoff: float | None = None
    angle_noise: float = 0.0
    rate_noise: float = 0.0
    disturbance: tuple[float, float] = (0.0, 0.0)
    disturbance_amplitude: tuple[float, float] = (0.0, 0.0)
    disturbance_omega: float = 0.0

    def __post_init__(self):
        def require(ok, field, message):
            if not ok:
                raise ValueError(f"hardware.{field}={getattr(self, field)!r} {message}")

        require(isinstance(self.delay, bool), "delay", "must be True or False")
        require(
            self.encoder_counts is None
            or (
                isinstance(self.encoder_counts, int)
                and not isinstance(self.encoder_counts, bool)
                and 0 < self.encoder_counts < 2**31
            ),
            "encoder_counts",
            "must be None or a positive integer (counts per revolution)",
        )
        require(
            self.velocity_cutoff is None
            or (_finite(self.velocity_cutoff) and self.velocity_cutoff > 0),
            "velocity_cutoff",
            "must be None or a positive frequency (Hz)",
        )
        for name in ("angle_noise", "rate_noise", "disturbance_omega"):
            value = getattr(self, name)
            require(_finite(value) and value >= 0, name, "must be a non-negative number")
        require(
            self.rate_noise == 0 or self.velocity_cutoff is None,
            "rate_noise",
            "must be 0 when the rates are estimated (velocity_cutoff set)",
        )
        for name in ("disturbance", "disturbance_amplitude"):
            object.__setattr__(self, name, _pair(f"hardware.{name}", getattr(self, name)))

    @property
    def noisy(self) -> bool:
        """Whether the measurement draws random noise (then a noise key is used)."""
        return self.angle_noise > 0 or self.rate_noise > 0

    @property
    def disturbed(self) -> bool:
        """Whether an input torque acts on the plant."""
        return any(self.disturbance) or any(self.disturbance_amplitude)

    @property
    def ideal_sensing(self) -> bool:
        """Whether the controller reads the exact state (no quantisation, filter, noise)."""
        return self.encoder_counts is None and self.velocity_cutoff is None and not self.noisy


class SensorState(NamedTuple):
    """Carry of the velocity filter between samples."""

    y_prev: ArrayLike
    """(2,) measured angles of the previous sample (rad)."""
    v: ArrayLike
    """(2,) filtered rate estimate of the previous sample (rad/s)."""


@jax.custom_jvp
def _round_to_grid(a, delta):
    return jnp.round(a / delta) * delta


@_round_to_grid.defjvp
def _round_to_grid_jvp(primals, tangents):
    a, delta = primals
    return _round_to_grid(a, delta), tangents[0]


def quantise(angle, counts: int):
    """Encoder reading ``round(angle / delta) * delta``, ``delta = 2 pi / counts`` (rad).

    Args:
      angle: angles (rad), any shape.
      counts: counts per revolution (static).

    Returns:
      The quantised angles, same shape. The derivative with respect to ``angle`` is
      taken as 1 (straight-through estimator): the true derivative is 0 almost
      everywhere, which would hide every gradient that flows through the sensor.
    """
    angle = jnp.asarray(angle)
    return _round_to_grid(angle, jnp.asarray(2.0 * np.pi / counts, angle.dtype))


def filter_coefficient(cutoff_hz, dt):
    """Pole ``a = exp(-2 pi f_c dt)`` of the discretised ``s w_c / (s + w_c)``.

    A Python float for float arguments (the static ``Hardware.velocity_cutoff``); an
    array, traceable and differentiable, for array ones (a controller's ``rate_cutoff``).
    """
    if isinstance(cutoff_hz, (int, float)) and isinstance(dt, (int, float)):
        return math.exp(-2.0 * math.pi * cutoff_hz * dt)
    return jnp.exp(-2.0 * np.pi * cutoff_hz * dt)


def filtered_derivative(y, state: SensorState, a, dt):
    """One sample of ``v_k = a v_{k-1} + (1 - a) (y_k - y_{k-1}) / dt``.

    Args:
      y: (2,) measured angles at ``t_k`` (rad).
      state: previous angles and estimate.
      a: filter pole (``filter_coefficient``).
      dt: sample period (s).

    Returns:
      ``(v_k, SensorState(y, v_k))``; ``v_k`` (2,) in rad/s.
    """
    v = a * state.v + (1.0 - a) * (y - state.y_prev) / dt
    return v, SensorState(y_prev=y, v=v)


def read_angles(hardware: Hardware, x):
    """(2,) angles an encoder reads from the (4,) state: quantised, or exact (rad)."""
    if hardware.encoder_counts is None:
        return x[:2]
    return quantise(x[:2], hardware.encoder_counts)


def measure(hardware: Hardware, x, k, sensor: SensorState | None, noise_key, pole, dt):
    """The state the controller sees at ``t_k`` (module docstring), and the filter state.

    Args:
      hardware: the settings (static).
      x: (4,) true state at ``t_k``.
      k: () integer sample index; the noise of sample k is drawn from
        ``fold_in(noise_key, k)`` (4 standard normals: angles, then rates).
      sensor: velocity-filter state (``None`` without ``velocity_cutoff``).
      noise_key: the run's key (unused without noise).
      pole: filter pole ``filter_coefficient(velocity_cutoff, dt)``, or ``None``.
      dt: sample period (s).

    Returns:
      ``(x_meas (4,), sensor_next)``. With ideal sensing ``x`` itself is returned.
    """
    if hardware.ideal_sensing:
        return x, sensor
    if hardware.noisy:
        noise = jax.random.normal(jax.random.fold_in(noise_key, k), (4,), x.dtype)
    angles, rates = read_angles(hardware, x), x[2:]
    if hardware.angle_noise > 0:
        angles = angles + hardware.angle_noise * noise[:2]
    if hardware.velocity_cutoff is not None:
        rates, sensor = filtered_derivative(angles, sensor, pole, dt)
    elif hardware.rate_noise > 0:
        rates = rates + hardware.rate_noise * noise[2:]
    return jnp.concatenate([angles, rates]), sensor


def disturbance_torque(hardware: Hardware, t):
    """Input torque ``disturbance + disturbance_amplitude sin(disturbance_omega t)`` (N m).

    Args:
      hardware: the settings.
      t: () time (s), an array of the simulation's dtype.

    Returns:
      (2,) [pitch, yaw] torque (N m).
    """
    bias = jnp.asarray(hardware.disturbance, t.dtype)
    if not any(hardware.disturbance_amplitude):
        return bias
    amplitude = jnp.asarray(hardware.disturbance_amplitude, t.dtype)
    return bias + amplitude * jnp.sin(hardware.disturbance_omega * t)
