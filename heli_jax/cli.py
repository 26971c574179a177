"""Command line: ``heli-jax paper``, ``simulate``, ``montecarlo`` and ``tune``.

One error boundary (``main``): every error a user can cause (bad values, unknown names,
an ``--out`` that is a file, lies under a file or cannot be written, numbers too large)
prints one line ``heli-jax: error: ...`` on stderr and exits with status 2, no traceback;
an interruption (Ctrl-C, SIGINT) prints one line and exits with status 130. Every command
checks all its input, then claims its ``--out`` folder (``outputs.claim_output``), before it
writes anything. Progress goes to stderr (``heli_jax.progress``), results to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

from heli_jax.config import PRESETS, SimConfig, preset
from heli_jax.controllers import CONTROLLERS, default_gains
from heli_jax.pytrees import get, paths, replace
from heli_jax.scripting import ArgumentParser, path_arg, run
from heli_jax.worst_case import temperature_arg

__all__ = ["main"]

_DESCRIPTION = (
    "Simulate the adaptive neural-network controller of a 2-DOF helicopter (Quanser AERO): "
    "reproduce the paper, run one configurable closed loop, Monte Carlo robustness studies "
    "and gain tuning."
)
_RESUMABLE = ("montecarlo", "tune", "falsify", "sensitivity")


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def parse_gains(items: list[str], controller: str = "proposed", base=None):
    """``["k=40,40", "b1=0.2"]`` -> ``base`` (default: the default gains of ``controller``)
    with those fields (leaf paths) replaced (a matrix field such as the LQR's ``K`` takes
    its entries row by row)."""
    gains = default_gains(controller) if base is None else base
    fields = paths(gains)
    updates = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--gain {item!r} must look like NAME=VALUE[,VALUE]")
        if name not in fields:
            raise ValueError(
                f"unknown gain {name!r} for controller {controller!r}; "
                f"choose from {', '.join(fields)}"
            )
        try:
            values = _floats(value)
        except argparse.ArgumentTypeError as err:
            raise ValueError(f"--gain {name}={value!r}: {err}") from None
        shape = np.shape(get(gains, name))
        if len(shape) == 2 and len(values) == np.prod(shape):
            updates[name] = np.reshape(values, shape)
        else:
            updates[name] = values[0] if len(values) == 1 else values
    return replace(gains, updates)


def _gains(args):
    """The gains of a command line: ``--gains FILE`` (default: the controller's default
    gains), then the ``--gain`` overrides."""
    from heli_jax.gains_io import load_gains

    controller = _controller(args)
    base = None if args.gains is None else load_gains(args.gains, controller)
    return parse_gains(args.gain, controller, base)


def _controller(args):
    """``--controller``, else the controller a ``--gains`` file names, else ``proposed``."""
    from heli_jax.gains_io import file_controller

    given = getattr(args, "controller", None)
    if given is not None:
        return given
    return "proposed" if args.gains is None else file_controller(args.gains)


_CONTROLLER_HELP = (
    f"a built-in controller ({', '.join(CONTROLLERS)}) or package.module:attribute naming a "
    "heli_jax.Controller (importable from the working directory); default: the one the "
    "--gains file names, else proposed"
)


_PLANT_HELP = (
    "the true plant: aero (default, the Quanser AERO) or package.module:attribute naming a "
    "heli_jax.Plant (importable from the working directory)"
)
_ACTUATOR_HELP = (
    "the actuators: backlash (default, the paper's hysteresis) or package.module:attribute "
    "naming a heli_jax.Actuator"
)


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="heli-jax", description=_DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    def common(p):
        p.add_argument("--out", required=True, type=path_arg, help="output folder (created)")
        p.add_argument("--t-final", type=float, default=20.0, help="horizon in s (default 20)")
        p.add_argument(
            "--dt", type=float, default=None, help="control period in s (default: the preset's)"
        )
        p.add_argument("--dtype", default="float64", choices=["float64", "float32"])
        p.add_argument(
            "--gain",
            action="append",
            default=[],
            metavar="NAME=V[,V]",
            help="override a gains field, e.g. --gain k=40,40 (repeatable)",
        )
        p.add_argument(
            "--preset",
            default="ideal",
            choices=list(PRESETS),
            help="ideal (Section IV, 1 kHz, 1 ms) or hardware (Section V: 500 Hz, 24 V, "
            "delay, encoders, estimated rates, noise, disturbance)",
        )
        p.add_argument(
            "--gains",
            type=Path,
            default=None,
            metavar="FILE",
            help="start from the gains in this JSON file (hj.save_gains / heli-jax tune)",
        )

    def loop(p):
        """The options that choose the loop's parts and its voltage limit."""
        p.add_argument("--controller", default=None, help=_CONTROLLER_HELP)
        p.add_argument("--plant", default="aero", help=_PLANT_HELP)
        p.add_argument("--actuator", default="backlash", help=_ACTUATOR_HELP)
        p.add_argument(
            "--u-max", type=float, default=None, help="voltage limit in V (default: the preset's)"
        )

    def box(p):
        """The options of a command over the uncertainty box (falsify, sensitivity)."""
        common(p)
        loop(p)
        p.add_argument(
            "--spec",
            default="bound",
            help="a specification of heli_jax.SPECS (bound, settle, voltage) or "
            "package.module:attribute naming a heli_jax.Spec (default bound)",
        )
        p.add_argument(
            "--uncertainty",
            type=float,
            default=0.2,
            help="relative level on every plant and hysteresis parameter (default 0.2)",
        )
        p.add_argument("--distribution", default="uniform", choices=["uniform", "truncnormal"])
        p.add_argument(
            "--x0-fraction",
            type=float,
            default=0.5,
            help="initial angles in x_d(0) +- fraction * q (default 0.5)",
        )

    paper = sub.add_parser(
        "paper",
        help="reproduce Fig. 2, Cases 1-3 and Fig. 8 with metrics (--preset hardware: "
        "Section V's Cases 1-2 with the hardware preset, beside the ideal loop)",
    )
    common(paper)

    sim = sub.add_parser("simulate", help="one configurable closed-loop run")
    common(sim)
    loop(sim)
    sim.add_argument(
        "--substeps", type=int, default=None, help="RK4 steps per control period (preset's)"
    )
    sim.add_argument(
        "--reference",
        default="sine",
        help="sine (default, Section IV), setpoint (--target, --t-rise) or "
        "package.module:attribute naming a heli_jax.Reference",
    )
    sim.add_argument(
        "--target",
        type=_floats,
        default=(0.2, 0.3),
        help="set-point target 'pitch,yaw' in rad (reference=setpoint)",
    )
    sim.add_argument("--t-rise", type=float, default=2.0, help="set-point move duration in s")
    sim.add_argument(
        "--x0",
        type=_floats,
        default=(0.0, 0.0, 0.0, 0.0),
        help="initial state 'theta,phi,theta_dot,phi_dot'",
    )
    sim.add_argument(
        "--scenario",
        type=path_arg,
        default=None,
        help="replay a scenario file (heli-jax falsify's worst_scenario.json): its true "
        "plant, hysteresis and initial state (not with --x0)",
    )
    mc = sub.add_parser("montecarlo", help="Monte Carlo robustness study with report and plots")
    common(mc)
    mc.add_argument("--runs", type=int, default=1024, help="number of scenarios (default 1024)")
    mc.add_argument("--seed", type=int, default=0, help="study seed (default 0)")
    loop(mc)
    mc.add_argument(
        "--uncertainty",
        type=float,
        default=0.2,
        help="relative level on every plant and hysteresis parameter (default 0.2)",
    )
    mc.add_argument(
        "--distribution", default="uniform", choices=["uniform", "normal", "truncnormal"]
    )
    mc.add_argument(
        "--x0-fraction",
        type=float,
        default=0.5,
        help="initial angles uniform in x_d(0) +- fraction * q (default 0.5)",
    )
    mc.add_argument("--chunk-size", type=int, default=None, help="runs per compiled batch")
    mc.add_argument("--resume", action="store_true", help="continue an interrupted study")
    mc.add_argument(
        "--sweep",
        type=_floats,
        default=None,
        metavar="L1,L2,...",
        help="also estimate P(violation) at these uncertainty levels",
    )
    mc.add_argument("--sweep-runs", type=int, default=None, help="runs per sweep level")
    mc.add_argument(
        "--compare",
        action="store_true",
        help="also run the paper's three controllers on the same scenarios",
    )
    mc.add_argument("--quiet", action="store_true", help="no progress lines")
    mc.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="multi-process study: jax.distributed coordinator address",
    )
    mc.add_argument("--num-processes", type=int, default=None)
    mc.add_argument("--process-id", type=int, default=None)

    fal = sub.add_parser(
        "falsify",
        help="worst-case search: the scenario inside the uncertainty box that comes closest "
        "to violating (or violates) a specification, by gradient through the simulator",
    )
    box(fal)
    fal.add_argument(
        "--budget-runs",
        type=int,
        default=2048,
        help="forward-run equivalents to spend (a reverse pass counts 7; default 2048)",
    )
    fal.add_argument("--starts", type=int, default=4, help="searches run at once (default 4)")
    fal.add_argument(
        "--sample",
        type=int,
        default=None,
        help="first sample of the box (default 8 x starts, at most budget / 4)",
    )
    fal.add_argument(
        "--learning-rate", type=float, default=1.0, help="Adam's step in box units (default 1)"
    )
    fal.add_argument(
        "--corners",
        type=float,
        default=0.5,
        help="fraction of the first sample at the box's vertices (default 0.5)",
    )
    fal.add_argument(
        "--patience",
        type=int,
        default=2,
        help="steps without progress before a start restarts from the sample (0: never; default 2)",
    )
    fal.add_argument(
        "--temperature",
        type=temperature_arg,
        default=None,
        help="the smooth surrogate's temperature for the gradient, a fraction of q "
        "(default 0: the exact robustness's gradient)",
    )
    fal.add_argument("--seed", type=int, default=0, help="the sample's seed (default 0)")
    fal.add_argument(
        "--stop-at-violation", action="store_true", help="stop at the first violation found"
    )
    fal.add_argument("--resume", action="store_true", help="continue an interrupted search")

    sens = sub.add_parser(
        "sensitivity",
        help="global sensitivity of a specification's robustness to every uncertain "
        "parameter: Sobol indices (SALib) beside gradient-based DGSM indices",
    )
    box(sens)
    sens.add_argument(
        "--n",
        type=int,
        default=256,
        help="base samples of the Saltelli design, a power of two: n (d + 2) runs (default 256)",
    )
    sens.add_argument(
        "--n-gradient", type=int, default=256, help="reverse passes of the DGSM sample (256)"
    )
    sens.add_argument("--seed", type=int, default=0, help="the designs' seed (default 0)")
    sens.add_argument("--resume", action="store_true", help="continue an interrupted study")

    tune = sub.add_parser("tune", help="robust gain tuning by gradient through the simulator")
    tune.add_argument("--config", required=True, type=Path, help="tuning TOML file")
    tune.add_argument("--out", required=True, type=path_arg, help="output folder (created)")
    tune.add_argument("--resume", action="store_true", help="continue an interrupted tuning run")
    tune.add_argument(
        "--strategy",
        default=None,
        metavar="NAME",
        help="the tuning strategy, replacing [optimiser] name (and its options, unless the "
        "same): a name in heli_jax.STRATEGIES or package.module:attribute",
    )
    tune.add_argument(
        "--steps", type=int, default=None, help="strategy steps, replacing [optimiser] steps"
    )
    tune.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def _sim_config(args) -> SimConfig:
    """The ``SimConfig`` of a ``simulate`` or ``montecarlo`` command line: the preset, with
    the options given on the line replacing its values."""
    overrides = {"dt": args.dt, "u_max": args.u_max}
    if getattr(args, "substeps", None) is not None:  # the plant step is then dt / substeps
        overrides |= {"n_substeps": args.substeps, "plant_dt": None}
    overrides = {k: v for k, v in overrides.items() if v is not None or k == "plant_dt"}
    return preset(
        args.preset,
        t_final=args.t_final,
        controller=_controller(args),
        plant_model=args.plant,
        actuator=args.actuator,
        dtype=args.dtype,
        **overrides,
    )


def _run_montecarlo(args) -> None:
    import jax

    from heli_jax.robustness import robustness_study
    from heli_jax.uncertainty import Uncertainty

    if args.coordinator is None and (args.num_processes, args.process_id) != (None, None):
        raise ValueError("--num-processes and --process-id need --coordinator HOST:PORT")
    if args.sweep is None and args.sweep_runs is not None:
        raise ValueError("--sweep-runs needs --sweep L1,L2,...")
    if args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator needs --num-processes and --process-id")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)

    cfg = _sim_config(args)
    uncertainty = Uncertainty(
        plant=args.uncertainty,
        hysteresis=args.uncertainty,
        x0_fraction=args.x0_fraction,
        distribution=args.distribution,
    )
    result = robustness_study(
        args.out,
        seed=args.seed,
        n_runs=args.runs,
        gains=_gains(args),
        cfg=cfg,
        uncertainty=uncertainty,
        chunk_size=args.chunk_size,
        sweep_levels=args.sweep,
        sweep_runs=args.sweep_runs,
        compare=args.compare,
        resume=args.resume,
        progress=not args.quiet,
    )
    if not result:
        print("this process's chunks are written; another process assembles the study")
        return
    main = result["main"]
    print(
        f"{main['n_failed']} of {main['n_runs']} runs failed (95% interval "
        f"[{main['p_fail_ci95'][0]:.3g}, {main['p_fail_ci95'][1]:.3g}]); "
        f"report: {args.out / 'report.md'}"
    )


def _run_paper(args) -> None:
    from heli_jax.paper import reproduce_hardware, reproduce_paper

    gains = _gains(args)
    if args.preset == "hardware":
        if args.dt is not None:
            raise ValueError("--dt does not apply to --preset hardware (its loop runs at 500 Hz)")
        SimConfig(t_final=args.t_final, dtype=args.dtype, **PRESETS["hardware"])  # validate
        reproduce_hardware(args.out, t_final=args.t_final, dtype=args.dtype, gains=gains)
        return
    dt = 1e-3 if args.dt is None else args.dt
    reproduce_paper(args.out, t_final=args.t_final, dt=dt, dtype=args.dtype, gains=gains)


def _run_simulate(args) -> None:
    from heli_jax.metrics import trajectory_metrics
    from heli_jax.outputs import atomic_write_text, claim_output, save_npz, write_metadata
    from heli_jax.plotting import plot_case, save_figure
    from heli_jax.progress import announce_run
    from heli_jax.protocols import load_object
    from heli_jax.reference import REFERENCES, SINE, Reference, SetpointReference
    from heli_jax.rollout import check_loop, output_bound, prepare_inputs, simulate
    from heli_jax.worst_case import load_scenario

    gains = _gains(args)
    cfg = _sim_config(args)
    if args.reference == "setpoint":  # the built-ins by their params (the recorded config)
        reference = SetpointReference(target=args.target, t_rise=args.t_rise)
    else:
        reference = load_object(args.reference, Reference, REFERENCES, "--reference")
        reference = reference.params if reference is SINE else reference
    true = {"x0": args.x0}  # the scenario: the nominal plant unless a file gives it
    if args.scenario is not None:
        if args.x0 != (0.0, 0.0, 0.0, 0.0):
            raise ValueError("--x0 does not apply with --scenario (the file holds x0)")
        s = load_scenario(args.scenario, cfg)
        true = {"plant": s.plant, "hysteresis": s.hysteresis, "x0": s.x0}
    plant, hysteresis = true.get("plant"), true.get("hysteresis")
    prepare_inputs(gains, cfg, plant, None, hysteresis, true["x0"], reference)  # before writing
    check_loop(gains, cfg, x0=true["x0"], reference=reference)  # and the user's code
    config = {"sim_config": cfg, "gains": gains, "reference": reference} | true
    claim_output(args.out, "simulate", config)
    write_metadata(args.out, config)
    announce_run("[simulate]", gains, cfg, x0=true["x0"], reference=reference)
    traj = simulate(gains, cfg, reference=reference, **true)
    save_npz(args.out / "trajectory.npz", **traj.arrays())
    metrics = trajectory_metrics(traj, t_steady=args.t_final / 2)
    atomic_write_text(args.out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    save_figure(
        plot_case(traj, output_bound(gains), f"{cfg.controller.name}, {args.reference} reference"),
        args.out / "trajectory.png",
    )
    print(
        f"status: {metrics['status_text']}; max |z1| = {metrics['max_abs_z1']} rad; "
        f"max |u| = {metrics['max_abs_u']} V; wrote {args.out}"
    )


def _box_setup(args):
    """``(gains, cfg, spec, uncertainty)`` of a command over the uncertainty box, with the
    user's code traced (``rollout.check_loop``) before anything is written."""
    from heli_jax.rollout import check_loop
    from heli_jax.specs import resolve_spec
    from heli_jax.uncertainty import Uncertainty

    gains = _gains(args)
    cfg = _sim_config(args)
    spec = resolve_spec(args.spec)
    uncertainty = Uncertainty(
        plant=args.uncertainty,
        hysteresis=args.uncertainty,
        x0_fraction=args.x0_fraction,
        distribution=args.distribution,
    )
    check_loop(gains, cfg)
    return gains, cfg, spec, uncertainty


def _run_falsify(args) -> None:
    from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
    from heli_jax.plotting import plot_worst_case, save_figure
    from heli_jax.rollout import output_bound, simulate
    from heli_jax.specs import violates
    from heli_jax.worst_case import save_scenario, worst_case

    gains, cfg, spec, uncertainty = _box_setup(args)
    search = {
        "spec": args.spec,
        "budget_runs": args.budget_runs,
        "starts": args.starts,
        "sample": args.sample,
        "learning_rate": args.learning_rate,
        "corners": args.corners,
        "patience": args.patience,
        "temperature": args.temperature,
        "seed": args.seed,
        "stop_at_violation": args.stop_at_violation,
    }
    options = {k: v for k, v in search.items() if k != "spec"}
    worst_case(gains, cfg, uncertainty, spec, **options, dry_run=True)  # every check
    config = {"sim_config": cfg, "gains": gains, "uncertainty": uncertainty.describe()}
    config |= {"search": search}
    claim_output(args.out, "falsify", config, resume=args.resume, what="search")
    found = worst_case(
        gains, cfg, uncertainty, spec, **options, out_dir=args.out, resume=args.resume
    )
    info = {"gains_file": None if args.gains is None else str(args.gains), "search": search}
    save_scenario(args.out / "worst_scenario.json", found, cfg, args.spec, info)
    rows = ["step,runs,best"] + [f"{h['step']},{h['runs']:g},{h['best']!r}" for h in found.history]
    atomic_write_text(args.out / "history.csv", "\n".join(rows) + "\n")
    s = found.scenario
    worst = simulate(gains, cfg, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0)
    nominal = simulate(gains, cfg)
    verdict = "violated" if violates(found.robustness) else "satisfied"
    title = f"{spec.name}: worst robustness {found.robustness:.4g} ({verdict}), {found.runs:g} runs"
    save_figure(
        plot_worst_case(worst, nominal, output_bound(gains), found.history, title),
        args.out / "worst_case.png",
    )
    write_metadata(args.out, config, seed=args.seed)
    print(
        f"worst robustness of {spec.name}: {found.robustness:.4g} ({verdict}) after "
        f"{found.runs:g} forward-run equivalents; scenario: {args.out / 'worst_scenario.json'}"
    )


def _run_sensitivity(args) -> None:
    from heli_jax.outputs import atomic_write_text, claim_output, write_metadata
    from heli_jax.plotting import plot_sensitivity, save_figure
    from heli_jax.sensitivity import sensitivity

    gains, cfg, spec, uncertainty = _box_setup(args)
    options = {"n": args.n, "n_gradient": args.n_gradient, "seed": args.seed}
    sensitivity(gains, cfg, uncertainty, spec, **options, dry_run=True)  # every check
    config = {"sim_config": cfg, "gains": gains, "uncertainty": uncertainty.describe()}
    config |= {"spec": args.spec, **options}
    claim_output(args.out, "sensitivity", config, resume=args.resume, what="study")
    r = sensitivity(gains, cfg, uncertainty, spec, **options, out_dir=args.out, resume=args.resume)
    rows = [
        {
            "name": name,
            "S1": r.sobol.S1[j],
            "S1_conf": r.sobol.S1_conf[j],
            "ST": r.sobol.ST[j],
            "ST_conf": r.sobol.ST_conf[j],
            "dgsm": r.dgsm.nu[j],
            "dgsm_conf": r.dgsm.nu_conf[j],
            "dgsm_bound": r.dgsm.bound[j],
        }
        for j, name in enumerate(r.names)
    ]
    doc = {
        "spec": args.spec,
        "indices": [
            {k: (v if isinstance(v, str) else float(v)) for k, v in row.items()} for row in rows
        ],
        "spearman_dgsm_sobol_total": r.spearman,
        "runs": r.runs,
        "n_outside_assumptions": r.n_outside,
        "dgsm_dropped": r.dgsm.n_dropped,
        "robustness_variance": r.dgsm.variance,
    }
    atomic_write_text(args.out / "sensitivity.json", json.dumps(doc, indent=2) + "\n")
    order = sorted(range(len(rows)), key=lambda j: -rows[j]["ST"])
    lines = [
        f"# Global sensitivity of {spec.name}'s robustness",
        "",
        f"Sobol indices from SALib's Saltelli design of {args.n} base samples "
        f"({len(r.sobol.values)} runs), 95% bootstrap intervals; DGSM indices from "
        f"{args.n_gradient} exact gradients (one reverse pass each; {r.dgsm.n_dropped} not "
        f"finite, left out). Spearman rank correlation of DGSM with the total indices: "
        f"{r.spearman:.3f}. {r.n_outside} runs of the design outside the model's assumptions "
        "(simulated as drawn).",
        "",
        "| parameter | total S_T | first order S_1 | DGSM nu | DGSM bound on S_T |",
        "|---|---|---|---|---|",
    ]
    for j in order:
        row = rows[j]
        lines.append(
            f"| {row['name']} | {row['ST']:.3f} +- {row['ST_conf']:.3f} | "
            f"{row['S1']:.3f} +- {row['S1_conf']:.3f} | {row['dgsm']:.3g} | "
            f"{row['dgsm_bound']:.3g} |"
        )
    atomic_write_text(args.out / "report.md", "\n".join(lines) + "\n")
    title = f"{spec.name}: {cfg.controller.name}, {len(r.sobol.values)} + {args.n_gradient} runs"
    save_figure(plot_sensitivity(r.names, r.sobol, r.dgsm, title), args.out / "tornado.png")
    write_metadata(args.out, config, seed=args.seed)
    top = rows[order[0]]
    print(
        f"most influential: {top['name']} (total index {top['ST']:.3f}); "
        f"report: {args.out / 'report.md'}"
    )


def _run_tune(args) -> None:
    from heli_jax.outputs import claim_output
    from heli_jax.rollout import check_loop
    from heli_jax.tuning import load_tune_config, tune, tuning_report

    config = load_tune_config(args.config)
    changes = {}
    if args.strategy is not None and args.strategy != config.optimiser:
        changes |= {"optimiser": args.strategy, "strategy_options": ()}
    if args.steps is not None:
        changes["steps"] = args.steps
    if changes:
        try:
            config = dataclasses.replace(config, **changes)
        except ValueError as err:
            option = "--strategy" if "optimiser" in str(err) else "--steps"
            raise ValueError(f"{option}: {err}") from None
    check_loop(config.initial, config.sim)  # the user's code, before anything is written
    claim_output(args.out, "tune", config, resume=args.resume)
    result = tune(config, args.out, resume=args.resume, progress=not args.quiet)
    summary = tuning_report(result, config, args.out)
    step = summary["best_step"]
    where = "the initial gains" if step < 0 else f"step {step}"
    print(
        f"validation objective {summary['initial']:.4g} -> {summary['best']:.4g} "
        f"({where}); gains: {args.out / 'gains.json'}"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``heli-jax`` command; returns the exit status (0; 2 for an error
    in the input or the file system; 130 when interrupted: ``heli_jax.scripting``)."""
    if os.getcwd() not in sys.path:  # --controller my_module:CONTROLLER from the working directory
        sys.path.insert(0, os.getcwd())
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        _parser().print_usage(sys.stderr)
        return 2
    return run("heli-jax", _main, argv, resume_hint=_resume_hint)


def _resume_hint(argv: list[str]) -> str | None:
    command = next((a for a in argv if not a.startswith("-")), None)
    return "resume with --resume" if command in _RESUMABLE else None


def _main(argv: list[str]) -> None:
    from heli_jax.outputs import check_out_dir

    args = _parser().parse_args(argv)
    check_out_dir(args.out)  # before any work
    commands = {
        "paper": _run_paper,
        "simulate": _run_simulate,
        "falsify": _run_falsify,
        "sensitivity": _run_sensitivity,
        "montecarlo": _run_montecarlo,
        "tune": _run_tune,
    }
    commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
