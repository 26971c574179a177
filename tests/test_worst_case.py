"""Worst-case search (``heli_jax.worst_case``): the box against its closed form, the
robustness gradient against central differences, a search that finds a violation that the
same budget of uniform draws misses and that ``hj.simulate`` confirms (margin from the
replayed trajectory), the budget honoured, and bad input refused by name."""

from __future__ import annotations

import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.batch import summary_rollout
from heli_jax.compilation_cache import Compilations
from heli_jax.hysteresis import HysteresisParams
from heli_jax.rollout import prepare_inputs
from heli_jax.specs import SPECS, Spec
from heli_jax.worst_case import (
    _PROGRAMS,
    RESTART_TOLERANCE,
    REVERSE_COST,
    _Population,
    _restart,
    _smoothed_gradients,
    box_programs,
    first_sample,
    informative,
    scenario_box,
    worst_case,
)

Q = np.asarray(hj.Gains().q)
SAT = hj.SimConfig(t_final=2.0, u_max=24.0)


def test_the_box_is_the_support_of_the_sampler():
    unc = hj.Uncertainty(plant={"Jp": 0.1, "Ma": 0.3}, hysteresis={"k_l": 0.2}, x0_fraction=0.5)
    box = scenario_box(unc, hj.SimConfig(), Q, (0.0, 0.0))
    assert box.names == (
        "plant.Jp",
        "plant.Ma",
        "hysteresis.k_l[0]",
        "hysteresis.k_l[1]",
        "x0.theta",
        "x0.phi",
    )
    xi = jnp.array([1.0, -1.0, 0.5, -0.5, 1.0, -0.2])
    plant, hyst, x0 = box.scenario(xi)
    nominal, h = hj.PlantParams(), HysteresisParams()
    np.testing.assert_allclose(plant.Jp, nominal.Jp * 1.1, rtol=1e-15)
    np.testing.assert_allclose(plant.Ma, nominal.Ma * 0.7, rtol=1e-15)
    np.testing.assert_allclose(plant.Dp, nominal.Dp, rtol=0)
    np.testing.assert_allclose(hyst.k_l, [h.k_l * 1.1, h.k_l * 0.9], rtol=1e-15)
    np.testing.assert_allclose(hyst.p_d, [h.p_d, h.p_d], rtol=0)
    np.testing.assert_allclose(x0, [0.5 * Q[0], -0.1 * Q[1], 0.0, 0.0], rtol=1e-15)


def test_the_robustness_gradient_matches_central_differences():
    """In the loop without a voltage limit, over 1 s: the gradient of the bound margin with
    respect to three box coordinates, against central differences."""
    cfg = hj.SimConfig(t_final=1.0)
    gains, _, model, _, _, ref = prepare_inputs(
        None, cfg, None, None, None, None, None, record=False
    )
    box = scenario_box(hj.Uncertainty(), cfg, Q, (0.0, 0.0))

    def margin(xi):
        plant, hyst, x0 = box.scenario(xi)
        s = summary_rollout(cfg, gains, plant, model, hyst, x0, ref, None, checkpoint_every=32)
        return SPECS["bound"](s, jnp.asarray(Q), cfg)

    def smooth(xi):  # the search's surrogate: the peaks as log-sum-exps
        plant, hyst, x0 = box.scenario(xi)
        _, s = summary_rollout(
            cfg, gains, plant, model, hyst, x0, ref, None, checkpoint_every=32, soft_max=0.03
        )
        return SPECS["bound"](s, jnp.asarray(Q), cfg)

    xi = jnp.asarray(np.random.default_rng(0).uniform(-0.8, 0.8, len(box.names)))
    h = 1e-6
    for f in (jax.jit(margin), jax.jit(smooth)):  # one program per function, not per call
        grad = jax.jit(jax.grad(f))(xi)
        for j in (0, len(box.names) - 2, len(box.names) - 1):
            e = jnp.zeros_like(xi).at[j].set(h)
            fd = (f(xi + e) - f(xi - e)) / (2 * h)
            np.testing.assert_allclose(grad[j], fd, rtol=1e-4, atol=1e-8)


def test_the_smooth_peaks_are_the_log_sum_exp_of_the_simulated_error():
    """``summary_rollout(soft_max=T)``'s smooth peaks against NumPy's log-sum-exp of
    ``hj.simulate``'s |z1| (tau = T q_i), over the horizon and over its second half; they
    lie within ``tau log(n)`` above the exact peaks, and the exact summary beside them is
    the one without ``soft_max``, bitwise."""
    from scipy.special import logsumexp

    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    x0 = np.array([0.05, -0.02, 0.0, 0.0])
    inputs = prepare_inputs(hj.Gains(), cfg, None, None, None, x0, None, record=False)
    exact = summary_rollout(cfg, *inputs)
    traj = hj.simulate(hj.Gains(), cfg, x0=x0)
    z1, t = np.abs(np.asarray(traj.z1)), np.asarray(traj.t)
    late = t >= cfg.t_final / 2 - 1e-12
    for temperature in (0.01, 0.1):
        both, smooth = summary_rollout(cfg, *inputs, soft_max=temperature)
        tau = temperature * Q
        for field, rows in (("max_abs_z1", slice(None)), ("max_abs_z1_settled", late)):
            want = tau * logsumexp(z1[rows] / tau, axis=0)
            got, peak = np.asarray(getattr(smooth, field)), np.asarray(getattr(exact, field))
            np.testing.assert_allclose(got, want, rtol=1e-12)
            assert np.all(got >= peak) and np.all(got <= peak + tau * np.log(len(z1[rows])))
        for a, b in zip(both, exact, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="soft_max=0"):
        summary_rollout(cfg, *inputs, soft_max=0)


def test_the_search_finds_a_violation_that_sampling_misses_and_simulate_confirms(tmp_path, capsys):
    """Paper's gains, 24 V, +-20%, 2 s, through ``heli-jax falsify``: the search's budget of
    uniform draws finds no violation (their lowest margin is positive); the search finds
    one, and the scenario it writes (``worst_scenario.json``, read by ``hj.load_scenario``)
    replayed by ``hj.simulate`` has the reported robustness as its own margin, and
    ``heli-jax simulate --scenario`` replays the same run (a loop of another plant model is
    refused in one line); its history counts a reverse pass as ``REVERSE_COST`` runs within
    the budget."""
    from heli_jax import cli

    budget, out = 600, tmp_path / "fal"
    argv = ["falsify", "--t-final", "2", "--u-max", "24", "--budget-runs", str(budget)]
    argv += ["--starts", "4", "--sample", "64", "--learning-rate", "0.2", "--out", str(out)]
    argv += ["--corners", "0", "--stop-at-violation"]  # uniform: the gradient finds it
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.startswith("worst robustness of bound: ")
    assert {p.name for p in out.iterdir()} >= {
        "worst_scenario.json",
        "history.csv",
        "worst_case.png",
        "metadata.json",
    }
    rows = [r.split(",") for r in (out / "history.csv").read_text().splitlines()]
    assert rows[0] == ["step", "runs", "best"] and rows[1][:2] == ["0", "64"]
    runs = [float(r[1]) for r in rows[1:]]
    assert runs == [64 + k * 4 * REVERSE_COST for k in range(len(runs))] and runs[-1] <= budget
    best = [float(r[2]) for r in rows[1:]]
    assert best == sorted(best, reverse=True)
    box = scenario_box(hj.Uncertainty(), SAT, Q, (0.0, 0.0))
    xi = jax.random.uniform(jax.random.key(7), (budget, len(box.names)), minval=-1.0, maxval=1.0)
    plants, hysts, x0s = jax.vmap(box.scenario)(xi)
    summary = hj.simulate_batch(hj.Gains(), SAT, plant=plants, hysteresis=hysts, x0=x0s)
    sampled = np.min(1 - np.asarray(summary.max_abs_z1) / Q, axis=1)
    assert sampled.min() > 0  # the budget spent on uniform draws: no violation
    doc_name = "worst_scenario.json"
    doc = json.loads((out / doc_name).read_text())
    assert doc["robustness"] < 0 and doc["robustness"] == pytest.approx(best[-1])
    s = hj.load_scenario(out / "worst_scenario.json")
    traj = hj.simulate(hj.Gains(), SAT, plant=s.plant, hysteresis=s.hysteresis, x0=s.x0)
    margin = float(np.min(1 - np.abs(np.asarray(traj.z1)).max(axis=0) / Q))
    assert margin < 0 and int(traj.status) == 1
    np.testing.assert_allclose(doc["robustness"], margin, rtol=1e-9)
    replay = tmp_path / "replay"  # the command's replay of the file is the same run
    argv = ["simulate", "--t-final", "2", "--u-max", "24", "--scenario", str(out / doc_name)]
    assert cli.main([*argv, "--out", str(replay)]) == 0
    capsys.readouterr()
    with np.load(replay / "trajectory.npz") as saved:
        np.testing.assert_array_equal(saved["z1"], np.asarray(traj.z1))
    other = tmp_path / "other"
    argv += ["--plant", "examples.coulomb_plant:COULOMB", "--out", str(other)]
    assert cli.main(argv) == 2 and not other.exists()
    err = capsys.readouterr().err
    assert "is a scenario of the plant model 'aero'" in err and len(err.splitlines()) == 1


def test_the_search_spends_its_budget_and_stops_at_a_violation():
    """The library call: the budget honoured, the history's first entry the sample."""
    # the shapes of the command's search above (4 starts, a sample of 64): its programs
    found = worst_case(
        None,
        SAT,
        hj.Uncertainty(),
        budget_runs=130,
        starts=4,
        sample=64,
        corners=0.0,  # no vertex: the sample holds no violation, two steps are taken
        learning_rate=0.1,
        stop_at_violation=True,
    )
    assert found.runs <= 130 and found.history[-1]["runs"] == found.runs
    assert found.history[0]["runs"] == 64
    steps = len(found.history) - 1
    assert steps == 2 and found.runs == 64 + steps * 4 * REVERSE_COST
    assert found.robustness >= 0 or found.history[-1]["best"] < 0


def test_informative_gradients_are_finite_and_of_the_order_of_a_slope():
    g = np.array([[0.5, -0.3], [np.inf, 0.0], [np.nan, 1.0], [2e3, 0.0], [999.0, 0.0]])
    np.testing.assert_array_equal(informative(g), [True, False, False, False, True])


def test_the_smoothing_fallback_estimates_the_gradient_of_the_smoothed_robustness():
    """``_smoothed_gradients`` on a linear robustness ``a . xi`` (the smoothed gradient of a
    linear function is ``a``): the rows of the chaotic starts become the mean of the
    antithetic estimates, within 4 standard errors of ``a``; the other rows are kept; a
    pair with a value that is not finite is left out, and a row whose pairs all are gets
    0; the draws are those of ``(seed, step)``."""
    a = np.array([0.3, -1.2, 0.7])

    def forward(x, keys, inputs):
        values = x @ jnp.asarray(a)
        return jnp.where(x[:, 0] > 5.0, jnp.inf, values), jnp.ones(len(x), bool)

    programs = SimpleNamespace(forward=forward)
    cfg, pairs, sigma = hj.SimConfig(), 2048, 0.1
    xi = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    g = np.full((3, 3), 7.0)
    chaotic = np.array([False, True, True])
    got = _smoothed_gradients(programs, xi, g, chaotic, pairs, sigma, (3, 1), 512, cfg, None)
    np.testing.assert_array_equal(got[0], g[0])
    error = np.sqrt((np.sum(a**2) + a**2) / pairs)  # the spread of (a . eps) eps_j
    assert np.all(np.abs(got[1] - a) < 4 * error)
    np.testing.assert_array_equal(got[2], 0.0)  # every pair of row 2 is outside (inf)
    again = _smoothed_gradients(programs, xi, g, chaotic, pairs, sigma, (3, 1), 512, cfg, None)
    np.testing.assert_array_equal(got, again)
    other = _smoothed_gradients(programs, xi, g, chaotic, pairs, sigma, (3, 2), 512, cfg, None)
    assert not np.array_equal(got[1], other[1])


def test_a_second_search_compiles_nothing_and_other_gains_share_its_programs():
    """The robustness programs are built once per static configuration (``box_programs``):
    a second search compiles nothing, nor does one of other gains (arguments of the
    programs), which finds its own worst case; the unmasked programs of ``sensitivity``
    are another entry of the same builder."""
    cfg, kwargs = hj.SimConfig(t_final=0.05), {"budget_runs": 40, "starts": 2, "sample": 8}
    _PROGRAMS.clear()
    with Compilations() as first:
        one = worst_case(None, cfg, **kwargs)
    with Compilations() as second:
        two = worst_case(None, cfg, **kwargs)
        other = worst_case(hj.Gains(k=(30.0, 30.0)), cfg, **kwargs)
    assert first.lowered > 0
    assert second.lowered == 0 and second.compiled == 0
    assert one.history == two.history and other.history != one.history
    masked = box_programs(cfg, hj.Uncertainty(), SPECS["bound"], masked=True)
    assert masked is box_programs(cfg, hj.Uncertainty(), SPECS["bound"], masked=True)
    assert masked is not box_programs(cfg, hj.Uncertainty(), SPECS["bound"], masked=False)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"spec": "nope"}, "spec='nope' is unknown"),
        (
            {"spec": Spec("vec", lambda s, q, c: s.max_abs_z1)},
            "spec 'vec': robustness must return a real scalar",
        ),
        ({"budget_runs": 40, "sample": 32}, "below the first sample"),
        ({"uncertainty": hj.Uncertainty(plant=0.0, hysteresis=0.0, x0_fraction=0.0)}, "zero width"),
        (
            {"uncertainty": hj.Uncertainty(distribution="normal")},
            "a normal distribution has no box",
        ),
        ({"starts": 0}, "starts=0"),
        ({"sample": 2, "starts": 4}, "sample=2"),
        ({"corners": 1.5}, "corners=1.5"),
        ({"patience": -1}, "patience=-1"),
        ({"temperature": 0.0}, "temperature=0.0"),
    ],
)
def test_bad_input_is_refused_by_name(kwargs, says):
    with pytest.raises(ValueError, match=says):
        worst_case(None, hj.SimConfig(t_final=0.05, u_max=24.0), **kwargs)


def test_falsify_refuses_a_bad_spec_before_its_folder_and_load_scenario_a_bad_file(
    tmp_path, capsys
):
    from heli_jax import cli

    bad = tmp_path / "bad"
    assert cli.main(["falsify", "--spec", "nope", "--out", str(bad)]) == 2
    assert "spec='nope' is unknown" in capsys.readouterr().err and not bad.exists()
    (tmp_path / "h.csv").write_text("step,runs,best\n")
    (tmp_path / "m.json").write_text("{}")
    with pytest.raises(ValueError, match="h.csv' is not a readable scenario file"):
        hj.load_scenario(tmp_path / "h.csv")
    with pytest.raises(ValueError, match="m.json' is not a scenario file"):
        hj.load_scenario(tmp_path / "m.json")


def test_each_built_in_spec_is_its_formula_on_the_simulated_trajectory():
    """``bound``, ``settle`` and ``voltage`` of a run's ``Summary`` against the same formulas
    on ``hj.simulate``'s full trajectory: the peak |z1| / q over the horizon, over its second
    half (t >= t_final / 2) against a quarter of q, and the time at the 24 V limit."""
    cfg = hj.SimConfig(t_final=0.3, u_max=24.0)
    traj = hj.simulate(hj.Gains(), cfg, x0=jnp.array([0.03, -0.01, 0.0, 0.0]))
    summary = hj.simulate_batch(
        hj.Gains(),
        cfg,
        plant=jax.tree.map(lambda a: jnp.full((1,), a), hj.PlantParams()),
        hysteresis=jax.tree.map(lambda a: jnp.full((1, 2), a), HysteresisParams()),
        x0=jnp.array([[0.03, -0.01, 0.0, 0.0]]),
    )
    one = jax.tree.map(lambda a: a[0], summary)
    z1, t, u = np.abs(np.asarray(traj.z1)), np.asarray(traj.t), np.asarray(traj.u)
    late = t >= cfg.t_final / 2 - 1e-12
    want = {
        "bound": np.min(1 - z1.max(0) / Q),
        "settle": np.min(1 - z1[late].max(0) / (0.25 * Q)),
        "voltage": 0.05 - np.max(np.sum(np.abs(u[:-1]) >= 24.0, axis=0) * cfg.dt) / cfg.t_final,
    }
    assert sorted(SPECS) == sorted(want)
    for name, value in want.items():
        got = float(SPECS[name](one, jnp.asarray(Q), cfg))
        assert got == pytest.approx(value, rel=1e-12, abs=1e-15), name


def test_the_first_sample_puts_its_corners_on_vertices_and_the_rest_inside():
    w = np.array([1.0, 0.5, 2.0])
    xi = np.asarray(first_sample(3, 10, 0.5, w))
    assert xi.shape == (10, 3)
    np.testing.assert_array_equal(np.abs(xi[:5]), np.broadcast_to(w, (5, 3)))  # vertices
    assert np.all(np.abs(xi[5:]) < w) and len({tuple(r) for r in np.sign(xi[:5])}) > 1
    np.testing.assert_array_equal(xi, np.asarray(first_sample(3, 10, 0.5, w)))  # seeded
    assert not np.array_equal(xi, np.asarray(first_sample(4, 10, 0.5, w)))
    uniform = np.asarray(first_sample(3, 10, 0.0, w))
    assert np.all(np.abs(uniform) < w)
    assert np.all(np.abs(np.asarray(first_sample(3, 4, 1.0, w))) == w)


def test_a_start_without_progress_restarts_from_the_next_point_with_a_fresh_adam_state():
    """``patience`` steps whose robustness did not fall below the start's own lowest by
    ``RESTART_TOLERANCE`` move the start to the next unused point of the sample (lowest
    first) with Adam's state of a new point; a start that progressed keeps its point and
    its state; an empty queue moves nothing."""
    import optax

    opt = optax.adam(0.5)
    xi = jnp.array([[0.1, 0.2], [0.3, 0.4]])
    state = jax.vmap(opt.init)(xi)
    _, state = jax.vmap(opt.update)(jnp.ones((2, 2)), state, xi)  # one step taken
    queue = np.array([[-0.5, 0.5], [0.9, -0.9]])
    pop = _Population(np.array([0.5, 0.3]), np.array([0, 0]), queue, np.array([0.31, 0.33]), 0)
    r = np.array([0.4, 0.3 - RESTART_TOLERANCE / 2])  # start 0 fell; start 1 barely moved
    init = jax.vmap(opt.init)
    moved_xi, moved_state, after = _restart(xi, state, pop, r, 1, init)
    np.testing.assert_array_equal(np.asarray(moved_xi), [[0.1, 0.2], [-0.5, 0.5]])
    assert after.taken == 1 and list(after.stale) == [0, 0]
    np.testing.assert_allclose(after.own, [0.4, 0.31])
    fresh = opt.init(jnp.zeros(2))
    for leaf, kept, new in zip(
        jax.tree.leaves(moved_state), jax.tree.leaves(state), jax.tree.leaves(fresh), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(leaf)[0], np.asarray(kept)[0])
        np.testing.assert_array_equal(np.asarray(leaf)[1], np.asarray(new))
    waiting = _restart(xi, state, pop, r, 2, init)  # patience 2: one stale step waits
    np.testing.assert_array_equal(np.asarray(waiting[0]), np.asarray(xi))
    assert list(waiting[2].stale) == [0, 1] and waiting[2].taken == 0
    empty = pop._replace(queue=queue[:0], queue_r=np.zeros(0))
    np.testing.assert_array_equal(np.asarray(_restart(xi, state, empty, r, 1, init)[0]), xi)
    never = _restart(xi, state, pop, r, 0, init)
    np.testing.assert_array_equal(np.asarray(never[0]), np.asarray(xi))


def test_falsify_defaults_are_the_library_defaults():
    """``heli-jax falsify`` without search options runs ``hj.worst_case``'s defaults."""
    import inspect

    from heli_jax import cli

    args = cli._parser().parse_args(["falsify", "--out", "x"])
    library = inspect.signature(worst_case).parameters
    names = ("budget_runs", "starts", "sample", "corners", "learning_rate", "patience")
    for name in (*names, "temperature"):
        assert getattr(args, name) == library[name].default, name
    assert (
        cli._parser().parse_args(["falsify", "--out", "x", "--temperature", "0"]).temperature
        is None
    )
