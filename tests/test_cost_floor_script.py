"""experiments/cost_floor.py: its lower bound is one (the partial cost of a run is at most
its per-run cost, the open-loop replay of a closed loop is that loop), its tail is the
CVaR's, its optimiser never returns a worse input than its start, and bad input is refused."""

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.objective import CostWeights, aggregate, run_cost

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "cost_floor.py"
_spec = importlib.util.spec_from_file_location("cost_floor_script", SCRIPT)
cf = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = cf
_spec.loader.exec_module(cf)

CFG = hj.SimConfig(t_final=0.2, u_max=24.0)
WEIGHTS = CostWeights(bound_margin=0.1)  # a margin the short runs reach: the peak term is live
Q = np.asarray(hj.Gains().q)
N_RUNS = 2
"""Runs of every test: the scenarios' draws are compiled for one batch size."""

partial_cost = jax.jit(cf.partial_cost, static_argnums=(2, 3))
run_costs = jax.jit(run_cost, static_argnums=(2, 3, 4))
"""The script's partial cost and the library's run cost, each one program (op by op, each
of their operations compiles on its own)."""


def _scenarios():
    scen = hj.sample_scenarios(3, np.arange(N_RUNS), hj.Uncertainty(x0_fraction=0.8), q=Q)
    return scen.plant, scen.hysteresis, scen.x0


def test_partial_cost_over_the_whole_run_is_run_costs_tracking_and_peak_terms():
    """Over the full horizon the partial cost is run_cost with the other weights at 0 (the
    batch's own accumulator); over a prefix it is at most the full run's cost. The loop has
    no voltage limit: in the saturated one a last-bit difference between the batch and the
    single-run programs can flip a saturation and the two runs part (a chaotic loop)."""
    cfg = dataclasses.replace(CFG, u_max=None)
    plant, hysteresis, x0 = _scenarios()
    only = dataclasses.replace(WEIGHTS, effort=0.0, chatter=0.0, saturation=0.0)
    # recorded every 20 periods (unused): the program of test_montecarlo's comparison
    summary, _ = hj.simulate_batch(
        hj.Gains(), cfg, plant=plant, hysteresis=hysteresis, x0=x0, record_every=20
    )
    expected = np.asarray(run_costs(summary, Q, None, cfg.t_final, only))
    full = np.asarray(run_costs(summary, Q, None, cfg.t_final, WEIGHTS))
    n_full = cfg.n_steps + 1
    for i in range(N_RUNS):
        one = jax.tree.map(lambda a, i=i: a[i], (plant, hysteresis, x0))
        traj = hj.simulate(hj.Gains(), cfg, plant=one[0], hysteresis=one[1], x0=one[2])
        cost, peak = partial_cost(traj.z1, jnp.asarray(Q), WEIGHTS, n_full)
        np.testing.assert_allclose(cost, expected[i], rtol=1e-12)
        assert 0.0 < peak <= cost  # the margin is crossed, and the peak term is a part
        prefix, _ = partial_cost(traj.z1[:100], jnp.asarray(Q), WEIGHTS, n_full)
        assert prefix <= cost <= full[i]


@pytest.mark.slow
def test_replaying_a_closed_loops_input_open_loop_reproduces_it():
    """The open-loop controller applies u_k in period k: fed the closed loop's applied
    input, the plant follows the closed loop's trajectory (to rounding).

    Slow; default counterpart: test_optimised_inputs_stay_in_the_box_and_never_above_the_start
    (its first evaluation replays the closed loop's input open loop: its partial cost is
    the closed loop's, to 1e-12)."""
    plant, hysteresis, x0 = _scenarios()
    u, z1, status = cf.baseline_inputs(hj.Gains(), CFG, (plant, hysteresis, x0))
    assert u.shape == (N_RUNS, CFG.n_steps, 2) and np.all(np.asarray(status) == 0)
    cfg_ol = dataclasses.replace(CFG, controller=cf.OPEN_LOOP)
    for i in range(N_RUNS):
        traj = hj.simulate(
            cf.InputSequence(u[i], jnp.asarray(Q)),
            cfg_ol,
            plant=jax.tree.map(lambda a, i=i: a[i], plant),
            hysteresis=jax.tree.map(lambda a, i=i: a[i], hysteresis),
            x0=x0[i],
        )
        np.testing.assert_allclose(traj.z1, z1[i], rtol=0, atol=1e-12)


def test_tail_set_is_the_cvar_tail():
    costs = np.random.default_rng(0).exponential(size=97)
    tail = cf.tail_set(costs, 0.9)
    assert len(tail) == 10
    np.testing.assert_allclose(np.mean(costs[tail]), aggregate(jnp.asarray(costs), WEIGHTS))


def test_optimised_inputs_stay_in_the_box_and_never_above_the_start():
    """A few projected Adam steps from the closed loop's input: the first evaluation, of that
    input replayed open loop, is the closed loop's partial cost; the best partial cost of
    each run is at most the start's, and the optimum of a run with a live peak term is
    lower."""
    plant, hysteresis, x0 = _scenarios()
    scen = (plant, hysteresis, x0)
    u0, z1, _ = cf.baseline_inputs(hj.Gains(), CFG, scen)
    n_full = CFG.n_steps + 1
    start, _ = partial_cost(z1, jnp.asarray(Q), WEIGHTS, n_full)
    best, best_peak, history = cf.optimise_inputs(u0, CFG, scen, Q, WEIGHTS, n_full, 20, 0.5)
    assert history.shape == (21,)
    np.testing.assert_allclose(history[0], np.mean(start), rtol=1e-12)
    assert np.all(best <= np.asarray(start) + 1e-15)
    assert np.all(best_peak <= best)
    assert np.min(np.asarray(start) - best) > 0
    assert np.all(np.diff(history) <= 0)
    # steps of 12 V take the runs across the bound: each is undone and the run's steps
    # halved, until they are short enough to improve on the start
    wild, _, wild_history = cf.optimise_inputs(u0, CFG, scen, Q, WEIGHTS, n_full, 20, 12.0)
    assert np.all(np.asarray(start) - wild > 0)
    assert np.all(np.diff(wild_history) <= 0)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--runs", "0"], "--runs=0"),
        (["--horizon", "-1"], "--horizon=-1"),
        (["--horizon", "30"], "--horizon=30"),
        (["--gains", "nopath"], "--gains 'nopath'"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, field, tmp_path, capsys):
    assert cf.main(["--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_script_end_to_end(tmp_path):
    """64 scenarios of the highdim problem, 5 steps: the floor is below every CVaR and the
    outputs are written; a rerun resumes from the chunk files with the same numbers."""
    out = tmp_path / "floor"
    argv = ["--out", str(out), "--runs", "64", "--steps", "5", "--horizon", "0.3", "--quiet"]
    assert cf.main(argv) == 0
    result = json.loads((out / "floor.json").read_text())
    assert result["n_tail"] == 7
    assert result["floor_bound"] <= min(result["cvar"].values())
    for name in ("floor.md", "floor.png", "metadata.json", "floor/chunk_0000.npz"):
        assert (out / name).exists()
    assert cf.main(argv) == 0
    assert json.loads((out / "floor.json").read_text()) == result


def test_the_adam_update_is_traced_once_per_call(caplog):
    """Its carry keeps one type from step to step: the first best costs are not weak-typed
    (they were, and the second step compiled ``update`` again)."""
    plant, hysteresis, x0 = _scenarios()
    scen = (plant, hysteresis, x0)
    u0, _, _ = cf.baseline_inputs(hj.Gains(), CFG, scen)
    with caplog.at_level("WARNING"), jax.log_compiles():
        cf.optimise_inputs(u0, CFG, scen, Q, WEIGHTS, CFG.n_steps + 1, 3, 0.5)
    traced = [
        r for r in caplog.records if "tracing" in r.getMessage() and " update " in r.getMessage()
    ]
    assert len(traced) == 1, [r.getMessage() for r in traced]
