"""Closed-loop rollout: digital controller, actuator hysteresis, RK4 plant, one ``lax.scan``.

One control period ``[t_k, t_k+1)``, ``t_k = k dt`` from the integer index k:

1. the controller (``SimConfig.controller``, a ``heli_jax.Controller``) samples ``x_k``
   (exactly, or through the sensors of ``SimConfig.hardware``: quantised, noisy angles,
   estimated rates) and ``x_d(t_k)`` and computes ``u_k`` and its next state (for the
   paper's controller eqs. 20-33 and one Euler step of the adaptive laws (34)-(36));
2. the command is saturated to ``[-u_max, u_max]`` if ``SimConfig.u_max`` is set;
3. the command applied over the period is ``u_k``, or ``u_{k-1}`` with the one-sample
   computation delay of ``Hardware.delay``;
4. the actuator output moves exactly along the hysteresis (8) from
   ``(u_{k-1}, u_act_{k-1})`` to ``u_act_k`` and is held over the period;
5. the true plant (``SimConfig.plant_model``, a ``heli_jax.Plant``, plus any disturbance
   torque) is integrated by RK4 to ``x_{k+1}`` in ``n_substeps`` steps of the plant step
   ``dt / n_substeps``.

Every hardware effect is a static switch: with all off the step is the ideal loop,
operation for operation. The output constraint is checked on the *true* state.

Output constraint. If ``x_{k+1}`` leaves ``|z_1i| < q_i`` or any state goes
non-finite, the run is flagged (``status`` 1 or 2, ``t_fail = t_{k+1}``) and
frozen: its state, actuator and controller states keep their last valid values for
the rest of the horizon, so every recorded number stays finite. The barrier term
is guarded (``barrier.py``), so the frozen run also keeps finite gradients; in a
run that stays inside the bound every ``where`` selects the live branch and values
and gradients are exact.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from heli_jax.barrier import inside_bound
from heli_jax.config import MAX_RECORD_BYTES, SimConfig, check_pytree, numeric_leaf, show_value
from heli_jax.hardware import (
    SensorState,
    disturbance_torque,
    filter_coefficient,
    measure,
    read_angles,
)
from heli_jax.integrator import rk4
from heli_jax.plant import PLANT_RULES, PlantParams
from heli_jax.protocols import DEFAULT_BOUND
from heli_jax.pytrees import get, map_named, paths
from heli_jax.reference import SINE, as_reference, checked_sample, initial_angles
from heli_jax.user_code import describe_value, is_array, user_call

__all__ = [
    "Trajectory",
    "STATUS",
    "LoopState",
    "HardwareState",
    "Sample",
    "closed_loop",
    "PeriodInputs",
    "scan_periods",
    "simulate",
    "prepare_inputs",
    "output_bound",
]

STATUS = {0: "ok", 1: "output constraint violated", 2: "non-finite state"}
"""Meaning of ``Trajectory.status``."""


class Trajectory(NamedTuple):
    """Sampled closed-loop trajectory, T = n_steps + 1 samples at ``t_k = k dt``.

    ``u[k]`` and ``u_act[k]`` are the (saturated) command and the actuator output
    applied over ``[t_k, t_k+1)``; the last sample's are computed but not applied. With
    ``Hardware.delay`` the command applied at ``t_k`` is the one computed at ``t_{k-1}``.
    ``z1`` is the true tracking error; ``z2`` is the controller's (from the measured state):
    for the paper's controller ``x_2 - alpha``, for others the rate error ``x_2 - x_d_dot``
    unless their law reports one. ``W_hat_norm``, ``varpi_hat``, ``omega_hat`` are the
    controller's ``records`` (0 for a controller without).
    """

    t: ArrayLike
    """(T,) time (s)."""
    x: ArrayLike
    """(T, n_states) plant state, first [theta, phi, theta_dot, phi_dot] (rad, rad/s)."""
    x_d: ArrayLike
    """(T, 2) desired angles (rad)."""
    z1: ArrayLike
    """(T, 2) tracking error x_1 - x_d of the true state (rad)."""
    z2: ArrayLike
    """(T, 2) velocity error x_2 - alpha as the controller computed it (rad/s)."""
    u: ArrayLike
    """(T, 2) command [V_p, V_y] after saturation (V)."""
    u_act: ArrayLike
    """(T, 2) actuator output Phi(u) (V)."""
    records: dict
    """The controller's records, name -> (T,) (``Controller.records``; ``{}`` without)."""
    status: ArrayLike
    """() int32: 0 ok, 1 output constraint violated, 2 non-finite (see ``STATUS``)."""
    t_fail: ArrayLike
    """() time of the first invalid state (s); +inf if the run never failed."""

    def _record(self, name):
        found = self.records.get(name)
        return jnp.zeros_like(self.t) if found is None else found

    W_hat_norm = property(lambda self: self._record("W_hat_norm"))
    """(T,) Frobenius norm of the paper's NN weights (``records``)."""
    varpi_hat = property(lambda self: self._record("varpi_hat"))
    """(T,) the paper's hysteresis-compensation estimate (``records``)."""
    omega_hat = property(lambda self: self._record("omega_hat"))
    """(T,) the paper's estimate of 1/p_d (``records``)."""

    def arrays(self) -> dict:
        """Every field as a NumPy array, the records under their own names (the layout of
        ``trajectory.npz``)."""
        fields = {k: v for k, v in self._asdict().items() if k != "records"}
        return {k: np.asarray(v) for k, v in (fields | dict(self.records)).items()}


def prepare_inputs(
    gains,
    cfg: SimConfig,
    plant,
    model,
    hysteresis,
    x0,
    reference,
    batch_shape: tuple[int, ...] = (),
    *,
    record: bool | None = None,
):
    """Fill defaults, validate, broadcast and cast every input to ``cfg.dtype``.

    Raises ``ValueError`` naming the offending field. Value checks run on concrete
    inputs only (see ``config.check_pytree``): every leaf must be numeric, of an allowed
    shape and finite in ``cfg.dtype``. The value rules (positive inertias, ``k_l``,
    ``p_d > k_v``, ...) hold for the gains, the nominal ``model``, the reference and an
    unbatched ``plant`` / ``hysteresis``; batched ones (``batch_shape`` non-empty: Monte
    Carlo draws, ``simulate_batch``) get the shape and finiteness checks only, and a draw
    outside the model's assumptions is simulated as drawn (a run that goes non-finite is
    flagged, status 2) and counted by ``uncertainty.in_assumptions``.

    Args:
      record: whether the caller records every sample (``simulate``); then a record over
        ``config.MAX_RECORD_BYTES`` is refused. Default: unbatched calls record.

    Returns:
      ``(gains, plant, model, hysteresis, x0, reference)`` as arrays of ``cfg.dtype``.
    """
    if not isinstance(cfg, SimConfig):
        raise ValueError(f"cfg must be a SimConfig, got {type(cfg).__name__}")
    if record if record is not None else not batch_shape:
        _check_record(cfg)
    controller, plant_model, actuator = cfg.controller, cfg.plant_model, cfg.actuator
    if gains is None:
        gains = controller.defaults("a run without gains")
    plant = plant_model.params if plant is None else plant
    model = PlantParams() if model is None else model
    hysteresis = actuator.params if hysteresis is None else hysteresis
    reference = as_reference(SINE if reference is None else reference)
    x0 = np.zeros(batch_shape + (4,)) if x0 is None else x0
    controller.check_gains(gains)
    for name, value, kind in (
        ("plant", plant, type(plant_model.params)),
        ("model", model, PlantParams),
        ("hysteresis", hysteresis, type(actuator.params)),
    ):
        if not isinstance(value, kind):
            raise ValueError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")

    vec = ((), (2,))
    dtype = jnp.dtype(cfg.dtype)
    batched = bool(batch_shape)  # draws: shapes and finiteness only (see the docstring)
    check_pytree("gains", gains, controller.shapes, controller.rules, dtype=dtype)
    plant_rules = {} if batched else plant_model.rules
    check_pytree("plant", plant, plant_model.shapes, plant_rules, batch_shape, dtype)
    check_pytree("model", model, {}, PLANT_RULES, dtype=dtype)
    check_pytree(
        "hysteresis",
        hysteresis,
        dict.fromkeys(paths(hysteresis), vec),
        {} if batched else actuator.rules,
        batch_shape,
        dtype,
    )
    check_pytree("reference", reference.params, reference.shapes, reference.rules, dtype=dtype)
    for name, value, owner in (("plant", plant, plant_model), ("hysteresis", hysteresis, actuator)):
        _check_paths(name, value, paths(owner.params), repr(owner))
    _check_paths("model", model, paths(PlantParams()), "the nominal model")
    if controller.default_gains is not None:
        _check_paths("gains", gains, controller.gain_paths, repr(controller))
    if not batched and actuator.check is not None and not _traced(hysteresis):
        user_call(actuator, "check", actuator.check, hysteresis)
    x0 = numeric_leaf("x0", x0)

    gains, plant, model, hysteresis, reference = (
        _cast_fields(p, dtype) for p in (gains, plant, model, hysteresis, reference)
    )  # a Reference's leaves are its params
    per_axis = controller.per_axis
    gains = map_named(lambda f, v: jnp.broadcast_to(v, (2,)) if f in per_axis else v, gains)
    x0 = jnp.asarray(x0, dtype)
    n_states = plant_model.n_states
    if x0.shape == batch_shape + (4,) and n_states > 4:  # the plant's extra states start at 0
        x0 = jnp.concatenate([x0, jnp.zeros(batch_shape + (n_states - 4,), dtype)], axis=-1)
    if x0.shape != batch_shape + (n_states,):
        expected = {batch_shape + (4,), batch_shape + (n_states,)}
        raise ValueError(f"x0 has shape {x0.shape}; expected {' or '.join(map(str, expected))}")
    _check_initial_state(x0, reference, output_bound(gains))
    return gains, plant, model, hysteresis, x0, reference


def _check_paths(name: str, value, want: tuple[str, ...], owner) -> None:
    """``value`` has the leaves (paths) ``want`` of ``owner``'s parameters.

    Raises:
      ValueError: naming the first leaf that is missing (or not one array) or extra.
    """
    got = paths(value)
    if got == want:
        return
    missing = [p for p in want if p not in got]
    if missing:
        problem = f"is missing or not one array of numbers (a parameter of {owner})"
    else:
        problem = f"is not a parameter of {owner}"
    first = (missing or [p for p in got if p not in want])[0]
    raise ValueError(f"{name}.{first} {problem}; its parameters are {list(want)}")


def output_bound(gains):
    """The output bound q (2,) (rad) of ``gains``: ``gains.q``, or ``DEFAULT_BOUND``."""
    q = get(gains, "q")
    return jnp.broadcast_to(jnp.asarray(DEFAULT_BOUND if q is None else q), (2,))


def _cast_fields(params, dtype):
    """Each leaf of a parameter pytree as one array of ``dtype`` (tuple defaults included)."""
    return map_named(lambda _, leaf: jnp.asarray(leaf, dtype), params)


def _check_record(cfg: SimConfig) -> None:
    """Refuse a ``simulate`` record (every sample) larger than ``MAX_RECORD_BYTES``."""
    n_samples = cfg.n_steps + 1
    per_sample = 4 + 5 * 2 + cfg.plant_model.n_states  # Trajectory: 4 scalars, 5 pairs, x
    size = n_samples * per_sample * jnp.dtype(cfg.dtype).itemsize
    if size > MAX_RECORD_BYTES:
        raise ValueError(
            f"t_final={cfg.t_final!r} is {n_samples:.3g} samples of {per_sample} numbers: a "
            f"{size / 2**30:.3g} GiB trajectory, over simulate's record limit of "
            f"{MAX_RECORD_BYTES / 2**30:g} GiB (heli_jax.config.MAX_RECORD_BYTES); use "
            "simulate_batch (per-run statistics, memory independent of the horizon)"
        )


def _traced(*trees) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(trees))


def _check_initial_state(x0, reference, q) -> None:
    if _traced(x0, q, reference):
        return
    x0_np = np.asarray(x0).reshape(-1, np.shape(x0)[-1])
    z1_0 = x0_np[:, :2] - initial_angles(reference)
    for ok, problem in (
        (np.all(np.isfinite(x0_np), axis=1), "must be finite"),
        (
            np.all(np.abs(z1_0) < np.asarray(q), axis=1),
            f"is outside the output bound: |x1(0) - x_d(0)| must be < q={np.asarray(q).tolist()}",
        ),
    ):
        if not np.all(ok):
            i = int(np.argmin(ok))
            where = "x0" if np.ndim(x0) == 1 else f"x0[{i}] ({int((~ok).sum())} runs)"
            raise ValueError(f"{where}={x0_np[i].tolist()} {problem}")


def simulate(
    gains=None,
    cfg: SimConfig = SimConfig(),
    *,
    plant=None,
    model=None,
    hysteresis=None,
    x0=None,
    reference=None,
    noise_key=None,
) -> Trajectory:
    """Simulate the closed loop of the paper for one scenario.

    Args:
      gains: the gains of ``cfg.controller`` (``Gains`` for the paper's controllers, the
        baseline's NamedTuple for ``"lqr"``, ``"pd"``, ``"smc"``, a user controller's
        own); default ``cfg.controller.default_gains()``. Any leaf may be traced.
      cfg: static settings (``SimConfig``), the controller and plant model included.
      plant: true plant parameters (of ``cfg.plant_model``); default its ``params``
        (Table I for the AERO).
      model: the controller's nominal model of the plant; default Table I
        (*not* ``plant``: the controller never sees the true parameters).
      hysteresis: true actuator hysteresis; default Section IV's.
      x0: (4,) or (n_states,) initial state of the plant; default zeros (Section IV).
      reference: a ``heli_jax.Reference`` (``SINE``, ``SETPOINT`` or a user's), or a
        ``SineReference`` / ``SetpointReference`` for that built-in with these params;
        default Section IV's sine.
      noise_key: seed of the sensor noise (``cfg.hardware.angle_noise`` /
        ``rate_noise``): an int or a ``jax.random.key``; default 0. Unused without noise.

    Returns:
      ``Trajectory`` with T = cfg.n_steps + 1 samples (``x`` (T, n_states)).

    Raises:
      ValueError: naming the field, for invalid or inconsistent inputs.
    """
    inputs = prepare_inputs(gains, cfg, plant, model, hysteresis, x0, reference)
    return _rollout(cfg, *inputs, noise_keys(cfg, noise_key))


def check_loop(gains, cfg: SimConfig, *, x0=None, reference=None) -> None:
    """Trace one run of the loop abstractly (``jax.eval_shape``: nothing is compiled or
    run; the trace is the one ``simulate`` then compiles): the inputs, the controller's and
    the plant's contracts are checked, and a user's function that raises is named
    (``user_code.UserCodeError``), before a command writes anything.

    Raises:
      ValueError: naming the input, the contract broken, or the user's code that failed.
    """
    inputs = prepare_inputs(gains, cfg, None, None, None, x0, reference, record=False)
    jax.eval_shape(functools.partial(_rollout, cfg), *inputs, noise_keys(cfg, None))


def noise_keys(cfg: SimConfig, noise_key, n: int | None = None):
    """The per-run noise key(s) of a rollout, ``None`` when ``cfg`` draws no noise.

    Args:
      cfg: settings (``cfg.hardware.noisy`` decides).
      noise_key: ``None`` (seed 0), an int seed, or a key; for a batch, an (n,) array of
        keys (one per run) or a single seed/key from which run i gets ``fold_in(key, i)``.
      n: batch size, or ``None`` for one run.
    """
    if not cfg.hardware.noisy:
        return None
    if isinstance(noise_key, (bool, np.bool_)):
        raise ValueError(f"noise_key={noise_key!r} must be a non-negative integer or a key")
    if noise_key is None or isinstance(noise_key, (int, np.integer)):
        if isinstance(noise_key, (int, np.integer)) and not 0 <= noise_key < 2**63:
            raise ValueError(
                f"noise_key={show_value(noise_key)} must be an integer in [0, 2**63) or a key"
            )
        noise_key = jax.random.key(0 if noise_key is None else int(noise_key))
    if not jnp.issubdtype(getattr(noise_key, "dtype", None), jax.dtypes.prng_key):
        raise ValueError(f"noise_key must be an int seed or a jax.random.key, got {noise_key!r}")
    if n is None or noise_key.shape == (n,):
        if noise_key.shape != (() if n is None else (n,)):
            raise ValueError(f"noise_key has shape {noise_key.shape}; expected ()")
        return noise_key
    if noise_key.shape != ():
        raise ValueError(f"noise_key has shape {noise_key.shape}; expected () or ({n},)")
    return jax.vmap(lambda i: jax.random.fold_in(noise_key, i))(jnp.arange(n, dtype=jnp.uint32))


class HardwareState(NamedTuple):
    """Carry of the hardware effects; a field is ``None`` when its effect is off."""

    pending: ArrayLike | None
    """(2,) command computed at the previous sample, applied in this period (delay)."""
    sensor: SensorState | None
    """State of the velocity filter."""


class LoopState(NamedTuple):
    """Carry of the rollout between control periods."""

    x: ArrayLike
    """(n_states,) plant state at t_k."""
    act: object
    """The actuator's state (its ``init``'s pytree; the backlash's ``(Phi-, u-)``)."""
    u_act: ArrayLike
    """(2,) actuator output of the previous period (V), as recorded (a record, not a state:
    the actuator's own state is ``act``)."""
    u: ArrayLike
    """(2,) command applied in the previous period (V), as recorded."""
    ctrl: object
    """The controller's state (its ``init``'s pytree)."""
    status: ArrayLike
    """() int32 status (``STATUS``)."""
    t_fail: ArrayLike
    """() failure time (s), +inf while ok."""
    hw: HardwareState = HardwareState(None, None)
    """Hardware-effect states."""


Sample = NamedTuple("Sample", [(name, ArrayLike) for name in Trajectory._fields[:-2]])
Sample.__doc__ = """What one control period records: the fields of ``Trajectory`` (one sample
of each) but ``status`` and ``t_fail``; ``Trajectory`` stacks these over time."""


class PeriodInputs(NamedTuple):
    """What every run of a batch shares in the period ``[t_k, t_k+1)``.

    ``scan_periods`` computes these for a whole block of periods before it runs the
    block: batched, they are then read by every run instead of being re-derived inside
    the step's fused loops over the runs (which made the RBF layer 20-40% slower).
    """

    k: ArrayLike
    """() integer period index."""
    ref: tuple
    """``(x_d, x_d_dot, x_d_ddot)`` at t_k, each (2,)."""
    x_d_next: ArrayLike
    """(2,) x_d(t_k+1), for the output-constraint check of the new state."""
    shared: object
    """The controller's ``shared(ref, gains)`` of this period (e.g. the paper's (n_nodes,)
    RBF reference distances); ``None`` for a controller without."""


LANES = 16
"""XLA:CPU's SIMD groups: batches (``batch.padded_size``) and blocks of shared inputs
(``scan_periods``) are padded to a multiple of this many elements."""

FEATURE_BLOCK = 128
"""Most periods per block of ``scan_periods`` by default (its shared inputs are
(block, n_nodes) arrays)."""


def scan_periods(
    period,
    carry,
    inputs,
    n_periods: int,
    block: int | None = None,
    *,
    first_only: bool = False,
    remat: bool = False,
):
    """``lax.scan`` of ``period(carry, PeriodInputs) -> (carry, y)`` over k = 0..n_periods-1.

    The periods run in ``ceil(n_periods / block)`` blocks; each block first computes the
    shared inputs of its periods (``inputs(ks)``), then scans them. The last block is
    padded: ``period`` must ignore ``k >= n_periods``, whose outputs are dropped.

    Args:
      period: the body, on one run or (vmapped) on a batch.
      carry: initial carry.
      inputs: ``inputs(ks) -> PeriodInputs`` with a leading axis len(ks) (``closed_loop``).
      n_periods: number of periods.
      block: periods per block; by default the fewest blocks of at most ``FEATURE_BLOCK``
        periods, of equal size (at most one period per block is padding).
      first_only: keep only the first period's ``y`` of each block (a record decimated
        by ``block``).
      remat: put each block and each period under ``jax.checkpoint``: reverse mode then
        stores one carry per block, recomputes a block storing one carry per period, and
        recomputes each period's intermediates in its backward step.

    Returns:
      ``(carry, ys)``: ys stacked over the periods (or the blocks, with ``first_only``).
    """
    if block is None:
        block = -(-n_periods // -(-n_periods // FEATURE_BLOCK))

    # The inputs of a block are computed for a whole number of SIMD groups and cut to the
    # block: every period's value then comes from the same vector code, whatever the block
    # size (see batch.padded_size), so blocks (checkpointing, records) change no bit.
    n_inputs = -(-block // LANES) * LANES

    # Under remat, each period is checkpointed too: the backward pass of a block stores one
    # carry per period and recomputes a period's intermediates next to their cotangents
    # (XLA fuses them), instead of writing ~10^2 per-run residual arrays per period and
    # reading them back (25% less time for the tuning gradient, measured).
    body = jax.checkpoint(period, prevent_cse=False) if remat else period

    def run_block(carry, b):
        shared = jax.tree.map(lambda a: a[:block], inputs(b * block + jnp.arange(n_inputs)))
        carry, ys = jax.lax.scan(body, carry, shared)
        return carry, jax.tree.map(lambda y: y[0], ys) if first_only else ys

    if remat:
        run_block = jax.checkpoint(run_block, prevent_cse=False)
    n_blocks = -(-n_periods // block)
    carry, ys = jax.lax.scan(run_block, carry, jnp.arange(n_blocks))
    if not first_only:
        ys = jax.tree.map(lambda y: y.reshape(-1, *y.shape[2:])[:n_periods], ys)
    return carry, ys


def _leaf_types(tree):
    return [(jnp.shape(a), jnp.result_type(a)) for a in jax.tree.leaves(tree)]


def _checked_init(owner, state):
    """A controller's or actuator's ``init`` state, checked: a pytree of arrays (at trace
    time)."""
    for leaf in jax.tree.leaves(state):
        if not hasattr(leaf, "shape") or not hasattr(leaf, "dtype"):
            raise ValueError(
                f"{type(owner).__name__.lower()} {owner.name!r}: init must return a pytree of "
                f"arrays, got a leaf that is {describe_value(leaf)}"
            )
    return state


def _checked_law(controller, out, state, dtype):
    """``(u, state_next)`` of ``controller.law``'s output, checked at trace time (before any
    compilation): ``u`` (2,) of the loop's dtype, ``state_next`` of the structure, shapes
    and dtypes of ``state``. Nothing of a user's output is broadcast or cast."""
    name = controller.name
    if not isinstance(out, (tuple, list)) or len(out) not in (2, 3):
        raise ValueError(
            f"controller {name!r}: law must return (u, state_next) or (u, state_next, "
            f"signals), got {describe_value(out)}"
            + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else "")
        )
    u, state_next = out[0], out[1]
    _check_pair(f"controller {name!r}: law", "u", u, state_next, state, dtype)
    return u, state_next


def _checked_step(actuator, out, state, dtype):
    """``(u_act, state_next)`` of ``actuator.step``'s output, checked at trace time as a
    law's ``(u, state_next)`` is."""
    where = f"actuator {actuator.name!r}: step"
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise ValueError(f"{where} must return (u_act, state_next), got {describe_value(out)}")
    _check_pair(where, "u_act", out[0], out[1], state, dtype)
    return out[0], out[1]


def _check_pair(where: str, name: str, u, state_next, state, dtype) -> None:
    """``u`` a (2,) array of ``dtype``; ``state_next`` of ``state``'s structure, shapes and
    dtypes. Nothing of a user's output is broadcast or cast."""
    if not is_array(u, (2,), dtype):
        raise ValueError(
            f"{where}'s {name} must be a ({dtype.name}) array of shape (2,), the [pitch, yaw] "
            f"voltages in the loop's dtype; got {describe_value(u)}"
        )
    if jax.tree.structure(state_next) != jax.tree.structure(state) or _leaf_types(
        state_next
    ) != _leaf_types(state):
        raise ValueError(
            f"{where}'s state_next must have init's structure, shapes and dtypes "
            f"{_leaf_types(state)} ({jax.tree.structure(state)}), got "
            f"{_leaf_types(state_next)} ({jax.tree.structure(state_next)})"
        )


def _checked_signals(controller, signals, dtype) -> dict:
    """The third element of ``controller.law``'s output, checked at trace time: a mapping
    of ``"z2"`` (a (2,) array of the loop's dtype) and ``"checked"`` (a tuple of arrays of
    a floating dtype), nothing else."""
    where = f"controller {controller.name!r}: law's signals"
    if not isinstance(signals, Mapping) or not set(signals) <= {"z2", "checked"}:
        raise ValueError(
            f"{where} must be a mapping with the keys 'z2' and/or 'checked', got "
            + (
                f"keys {sorted(map(str, signals))}"
                if isinstance(signals, Mapping)
                else describe_value(signals)
            )
        )
    z2 = signals.get("z2")
    if z2 is not None and not is_array(z2, (2,), dtype):
        raise ValueError(
            f"{where}: 'z2' must be a ({dtype.name}) array of shape (2,), got {describe_value(z2)}"
        )
    checked = signals.get("checked", ())
    leaves = jax.tree.leaves(checked)
    if not isinstance(checked, (tuple, list)) or not all(
        hasattr(v, "shape") and jnp.issubdtype(jnp.result_type(v), jnp.floating) for v in leaves
    ):
        raise ValueError(
            f"{where}: 'checked' must be a tuple of floating arrays, got "
            + ", ".join(
                describe_value(v)
                for v in (leaves if isinstance(checked, (tuple, list)) else [checked])
            )
        )
    return dict(signals)


def _checked_records(controller, records, dtype) -> dict:
    """``controller.records``' output, checked at trace time: a mapping of names (not
    ``Trajectory`` fields) to scalars of the loop's dtype."""
    where = f"controller {controller.name!r}: records"
    if not isinstance(records, Mapping):
        raise ValueError(
            f"{where} must return a mapping name -> scalar, got {describe_value(records)}"
        )
    for name, value in records.items():
        if not isinstance(name, str) or name in Trajectory._fields:
            raise ValueError(
                f"{where}: name {name!r} must be a string other than a Trajectory field"
            )
        if not is_array(value, (), dtype):
            raise ValueError(
                f"{where}: {name!r} must be a ({dtype.name}) scalar array, got "
                f"{describe_value(value)}"
            )
    return dict(records)


def _checked_rhs(plant_model, x_dot, x):
    """``plant_model.rhs``'s output, checked at trace time: the state's shape and dtype."""
    if not is_array(x_dot, jnp.shape(x), jnp.result_type(x)):
        raise ValueError(
            f"plant {plant_model.name!r}: rhs must return x_dot of the state's shape and dtype "
            f"({jnp.result_type(x).name} {jnp.shape(x)}), got {describe_value(x_dot)}"
        )
    return x_dot


def closed_loop(cfg: SimConfig, gains, plant, model, hysteresis, reference, noise_key=None):
    """The closed loop as pure functions for ``lax.scan`` (through ``scan_periods``).

    Args: prepared inputs (see ``prepare_inputs``), unbatched, and the run's noise key
      (``noise_keys``; ``None`` without sensor noise).

    Returns:
      ``(init, inputs, step)``: ``init(x0) -> LoopState``; ``inputs(ks) -> PeriodInputs``
      for the periods ``ks`` (m,) (shared by every run with this ``reference``); and
      ``step(state, PeriodInputs) -> (state, Sample)`` for one period ``[t_k, t_k+1)``;
      for ``k >= cfg.n_steps`` the step records but no longer flags failures (the horizon
      has ended).
    """
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    n_steps = cfg.n_steps
    hw = cfg.hardware
    controller, plant_model, actuator = cfg.controller, cfg.plant_model, cfg.actuator
    q = output_bound(gains)
    if hw.noisy and noise_key is None:
        raise ValueError("noise_key is required when cfg.hardware draws sensor noise")
    pole = None
    if hw.velocity_cutoff is not None:
        pole = jnp.asarray(filter_coefficient(hw.velocity_cutoff, cfg.dt), dtype)
        own = get(gains, "rate_cutoff")  # the controller's own cut-off (traced)
        if own is not None:
            pole = jnp.where(own > 0, filter_coefficient(own, dt), pole)

    def init(x0) -> LoopState:
        zeros2 = jnp.zeros(2, dtype)
        hw0 = HardwareState(
            pending=zeros2 if hw.delay else None,
            sensor=None if hw.velocity_cutoff is None else SensorState(read_angles(hw, x0), zeros2),
        )
        return LoopState(
            x=x0,
            act=_checked_init(
                actuator, user_call(actuator, "init", actuator.init, hysteresis, dtype)
            ),
            u_act=zeros2,
            u=zeros2,
            ctrl=_checked_init(
                controller, user_call(controller, "init", controller.init, gains, dtype)
            ),
            status=jnp.zeros((), jnp.int32),
            t_fail=jnp.asarray(jnp.inf, dtype),
            hw=hw0,
        )

    def sample(t):
        return checked_sample(reference, t, dtype)

    def inputs(ks) -> PeriodInputs:
        ref = jax.vmap(sample)(ks.astype(dtype) * dt)
        x_d_next = jax.vmap(sample)((ks + 1).astype(dtype) * dt)[0]
        shared = None
        if controller.shared is not None:
            shared = jax.vmap(
                lambda r: user_call(controller, "shared", controller.shared, r, gains)
            )(ref)
        return PeriodInputs(k=ks, ref=ref, x_d_next=x_d_next, shared=shared)

    def control(x_meas, ref, shared, ctrl):
        """Command, recorded rate error, next controller state, values to check, records."""
        args = (x_meas, ref, ctrl, gains, model, dt)
        args = args if controller.shared is None else (*args, shared)
        out = user_call(controller, "law", controller.law, *args)
        u, ctrl_next = _checked_law(controller, out, ctrl, dtype)
        signals = _checked_signals(controller, out[2], dtype) if len(out) == 3 else {}
        z2 = signals.get("z2", x_meas[2:] - ref[1])
        checked = signals.get("checked", (u, *jax.tree.leaves(ctrl_next)))
        records = {}
        if controller.records is not None:
            records = _checked_records(
                controller, user_call(controller, "records", controller.records, ctrl), dtype
            )
        return u, z2, ctrl_next, checked, records

    def dynamics(x, u_act, t):
        """The true plant's right-hand side over the period, ``x -> x_dot``."""
        extra = (disturbance_torque(hw, t),) if hw.disturbed else ()
        return lambda s: _checked_rhs(
            plant_model, user_call(plant_model, "rhs", plant_model.rhs, s, u_act, plant, *extra), s
        )

    def actuate(act, u):
        """The actuator's output over the period and its next state."""
        out = user_call(actuator, "step", actuator.step, act, u, hysteresis, dt)
        return _checked_step(actuator, out, act, dtype)

    def step(state: LoopState, shared: PeriodInputs):
        x, act, u_act_prev, u_prev, ctrl, status, t_fail, hw_state = state
        k, ref = shared.k, shared.ref
        alive = status == 0
        t = k.astype(dtype) * dt
        x_sensed = x if plant_model.n_states == 4 else x[:4]
        x_meas, sensor_next = measure(hw, x_sensed, k, hw_state.sensor, noise_key, pole, dt)
        u, z2, ctrl_next, checked_ctrl, records = control(x_meas, ref, shared.shared, ctrl)
        z1 = x[:2] - ref[0]  # the true tracking error, whatever the sensors measure
        if cfg.u_max is not None:
            u = jnp.clip(u, -cfg.u_max, cfg.u_max)
        if hw.delay:
            u, pending_next = hw_state.pending, u
        else:
            pending_next = None
        u_act, act_next = actuate(act, u)
        x_next = rk4(dynamics(x, u_act, t), dt, cfg.n_substeps)(x)

        # W_hat_next = (1 - dt Gamma_w eta_w) W_hat + dt Gamma_w z2 O^T is finite when W_hat, z2
        # and O are (O is in (0, 1] for a finite x), so the (2, n_nodes) weights need no
        # check of their own: an element-wise test over them would double the cost of a step.
        def check(args):
            """Inside the horizon: is the new state finite, and inside the bound?"""
            x_next, u, u_act, act_next, checked_ctrl = args
            checked = (x_next, u_act, *checked_ctrl)
            finite = functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in checked])
            z1_next = x_next[:2] - shared.x_d_next
            return x_next, u, u_act, act_next, finite, finite & jnp.all(inside_bound(z1_next, q))

        def past_horizon(args):
            """The last sample (k = n_steps) is recorded; its step is never flagged."""
            x_next, u, u_act, act_next, _ = args
            true = jnp.ones((), bool)
            return x_next, u, u_act, act_next, true, true

        # A cond, not a select: besides skipping the checks after the horizon, it makes XLA
        # compute x_next, u, u_act and the actuator state once. Batched, XLA:CPU would
        # otherwise re-derive them (the control law, the RK4 step) inside every select below
        # that uses them or the masks (a third of a batched step).
        x_next, u, u_act, act_next, finite, ok = jax.lax.cond(
            k < n_steps, check, past_horizon, (x_next, u, u_act, act_next, checked_ctrl)
        )
        fails_now = alive & ~ok
        keep = alive & ok
        # The record and a frozen run keep the last *finite* command applied.
        applied = alive & jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(u_act))
        u_rec = jnp.where(applied, u, u_prev)
        u_act_rec = jnp.where(applied, u_act, u_act_prev)
        act_c = jax.tree.map(lambda a, b: jnp.where(applied, a, b), act_next, act)
        hw_next = HardwareState(pending_next, sensor_next)
        x_c, ctrl_c, hw_c = jax.tree.map(
            lambda a, b: jnp.where(keep, a, b), (x_next, ctrl_next, hw_next), (x, ctrl, hw_state)
        )
        state_next = LoopState(
            x=x_c,
            act=act_c,
            u_act=u_act_rec,
            u=u_rec,
            ctrl=ctrl_c,
            status=jnp.where(fails_now, jnp.where(finite, 1, 2), status).astype(jnp.int32),
            t_fail=jnp.where(fails_now, (k + 1).astype(dtype) * dt, t_fail),
            hw=hw_c,
        )
        sample = Sample(
            t=t,
            x=x,
            x_d=ref[0],
            z1=z1,
            z2=z2,
            u=u_rec,
            u_act=u_act_rec,
            records=records,
        )
        return state_next, sample

    return init, inputs, step


@functools.partial(jax.jit, static_argnums=0)
def _rollout(
    cfg: SimConfig, gains, plant, model, hysteresis, x0, reference, noise_key=None
) -> Trajectory:
    init, inputs, step = closed_loop(cfg, gains, plant, model, hysteresis, reference, noise_key)
    state, samples = scan_periods(step, init(x0), inputs, cfg.n_steps + 1)
    return Trajectory(*samples, status=state.status, t_fail=state.t_fail)
