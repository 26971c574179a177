"""experiments/falsification.py: PSY-TaLiRo's STL robustness (RTAMT) of a recorded run is
that of ``hj.SPECS["bound"]``, sign and value, for a satisfying and a violating run; the
script writes its table, results, figure and metadata, and resumes per record."""

import importlib.util
import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "falsification.py"
_spec = importlib.util.spec_from_file_location("falsification_script", SCRIPT)
fz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fz
_spec.loader.exec_module(fz)


def _quarter(summary, q, cfg):
    return hj.specs.bound_robustness(summary, 0.25 * q, cfg)


QUARTER = hj.Spec("bound_q_quarter", _quarter)


def _raw_stl(z1, t, q) -> float:
    """The bound spec on z1 in radians, ``always (|z1_p| < q_p and |z1_y| < q_y)``, through
    PSY-TaLiRo's RTAMT specification."""
    from staliro.models import Trace
    from staliro.specifications import rtamt

    formula = f"always((abs(zp) < {float(q[0]):.12f}) and (abs(zy) < {float(q[1]):.12f}))"
    trace = Trace(times=np.asarray(t).tolist(), states=np.asarray(z1).tolist())
    return rtamt.parse_discrete(formula, {"zp": 0, "zy": 1}).evaluate(trace).value


WORST_A = [-1.0, 0.3341876096557514, 0.6294760339684633, 0.8939524540770438, 0.545856395647214]
WORST_A += [-0.6240053032306345, -1.0, 0.7853361539797488, 1.0, 0.8639607647678916]
WORST_A += [-0.32879620291979333, 0.30508623640129146, -0.8672450430126195]
WORST_A += [-0.7820228679795129, -0.42225658192614796, -0.4345575873862629, 1.0]
WORST_A += [-0.43659631710647173]
"""Box coordinates of a violation of ``bound`` on problem a that the search found (seed 8
of the comparison in docs/worst_case.md): the yaw crosses the bound at t = 0.176 s and the
run is flagged and frozen; its recorded z1 (the frozen state against the moving reference)
leaves the pitch bound at 0.28 s, and ``bound`` is negative from then on."""

SHORT = 0.2
"""Horizon of the runs that stay inside the bound, or whose recorded error does (WORST_A's
before 0.28 s): over it, the script's runs of the bound spec share one compiled program,
and the replays one of ``hj.simulate``."""


@pytest.mark.parametrize(
    "xi, t_final, q_factor, satisfied, status",
    [
        (None, SHORT, 1.0, True, 0),
        pytest.param(WORST_A, 0.3, 1.0, False, 1, marks=pytest.mark.slow),
        ("theta", SHORT, 0.25, False, 0),
    ],
    ids=["satisfying", "violating", "violating-a-quarter"],
)
def test_stl_robustness_of_a_recorded_run_is_the_bound_specs(
    xi, t_final, q_factor, satisfied, status
):
    """Runs of the paper's loop (24 V): the nominal one satisfies ``bound`` over 0.2 s; a
    worst case of the search violates it over 0.3 s (flagged, status 1, and frozen); one
    that starts at half the bound violates a quarter of it. Each run is replayed with
    ``hj.simulate``; RTAMT's robustness of its z1 (normalised by the spec's bound) is the
    ``Spec``'s of the same run (the script's jitted run) and the formula's on the replayed
    trajectory, and the unnormalised formula has its sign.

    The ``violating`` case (its own horizon: two more programs) is slow; default
    counterparts: ``violating-a-quarter`` (a violated bound, its robustness through the
    same checks) and
    test_a_run_flagged_before_its_recorded_error_leaves_the_bound_counts_as_violated (the
    same worst case, flagged and frozen)."""
    cfg = hj.SimConfig(t_final=t_final, u_max=24.0)
    spec = hj.SPECS["bound"] if q_factor == 1.0 else QUARTER
    problem = fz.Problem("t", "test", hj.Gains(), cfg, spec, q_factor)
    peer = fz.Peer(problem)
    if not isinstance(xi, list):
        x = np.zeros(len(peer.box.names))
        x[peer.box.names.index("x0.theta")] = 1.0 if xi == "theta" else 0.0
        xi = x
    z, t, own, flagged, valid = peer.run(xi)
    assert valid and flagged == status
    plant, hyst, x0 = peer.box.scenario(jnp.asarray(xi))
    traj = hj.simulate(hj.Gains(), cfg, plant=plant, hysteresis=hyst, x0=x0)
    assert int(traj.status) == status
    q = np.asarray(hj.Gains().q) * q_factor
    np.testing.assert_allclose(z * q, np.asarray(traj.z1), rtol=0, atol=1e-12)
    reference = float(np.min(1.0 - np.max(np.abs(np.asarray(traj.z1)), axis=0) / q))
    stl = fz.stl_robustness(np.asarray(traj.z1) / q, np.asarray(traj.t), status)
    assert (stl > 0) == (reference > 0) == (own > 0) == satisfied
    assert stl == pytest.approx(reference, abs=1e-9)
    assert own == pytest.approx(reference, abs=1e-9)
    assert (_raw_stl(traj.z1, traj.t, q) > 0) == satisfied


def test_a_run_flagged_before_its_recorded_error_leaves_the_bound_counts_as_violated():
    """Over 0.2 s the search's worst case of problem a is flagged at 0.176 s (its next state
    left the bound) while the frozen state's recorded error stays inside it until 0.28 s:
    the formula on the recorded trace is positive, yet the run failed. Both ``hj.Spec`` and
    the script's RTAMT specification count it as at most 0 (they used to call it satisfied)."""
    cfg = hj.SimConfig(t_final=SHORT, u_max=24.0)
    peer = fz.Peer(fz.Problem("t", "test", hj.Gains(), cfg, hj.SPECS["bound"], 1.0))
    z, t, own, status, _ = peer.run(WORST_A)
    q = np.asarray(hj.Gains().q)
    recorded = float(np.min(1.0 - np.max(np.abs(z * q), axis=0) / q))
    assert status == 1 and recorded > 0  # the trace alone would say "satisfied"
    assert own == 0.0 and fz.stl_robustness(z, t, status) == 0.0


def test_a_nonfinite_run_counts_as_at_most_zero_and_a_masked_one_as_masked():
    z, t = np.zeros((3, 2)), np.arange(3) * 1e-3
    assert fz.stl_robustness(z, t) == pytest.approx(1.0)
    assert fz.stl_robustness(z, t, status=2) == 0.0
    assert fz.stl_robustness(z, t, status=1) == 0.0
    assert fz.stl_robustness(z, t, valid=False) == fz.MASKED


def test_problems_and_options_are_checked(tmp_path, capsys):
    assert fz.problem_names("a,c") == ["a", "c-lqr", "c-proposed"]
    out = tmp_path / "o"
    for argv in (["--problems", "d"], ["--methods", "grad"], ["--problem-seeds", "a=0"]):
        assert fz.main(["--out", str(out), *argv]) == 2
        assert capsys.readouterr().err.startswith("falsification: error: ")
    assert not out.exists()


PEER_ONLY = ["--t-final", str(SHORT), "--seeds", "1", "--budget-runs", "20", "--draws", "16"]
"""Over SHORT, problem b's run is the compiled program of the bound spec's runs above (the
gains are its arguments, and b's bound is the paper's q)."""


def test_the_script_writes_its_outputs_and_resumes(tmp_path):
    """PSY-TaLiRo's two optimisers on problem b, 20 runs of 0.2 s each: every
    record, the table, the results, the figure and the metadata; a rerun with --resume
    keeps the records; a started folder without it is refused."""
    out = tmp_path / "f"
    argv = ["--out", str(out), "--problems", "b", "--methods", "psy_uniform,psy_annealing"]
    argv += [*PEER_ONLY, "--quiet"]
    assert fz.main(argv) == 0
    for name in ("table.md", "results.json", "falsification.png", "metadata.json"):
        assert (out / name).exists(), name
    results = json.loads((out / "results.json").read_text())
    records = results["records"]
    assert {(r["problem"], r["method"]) for r in records} == {
        ("b", m) for m in ("psy_uniform", "psy_annealing")
    }
    for r in records:
        assert r["runs_used"] <= 20 and r["sign_disagreements"] == 0
        assert r["max_abs_difference"] < 1e-9
        assert r["lowest"] == r["history"][-1][1] == r["replayed"]
    assert results["draws_b"]["draws"] == 16
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["peer_versions"]["psy-taliro"] and meta["peer_versions"]["rtamt"]
    assert "git_revision" in meta and meta["config"]["budget_runs"] == 20
    table = (out / "table.md").read_text()
    assert "PSY-TaLiRo dual annealing" in table and "sign disagreements" in table
    before = {f.name: f.read_text() for f in (out / "runs").iterdir()}
    assert fz.main(argv) == 2  # started, no --resume
    assert fz.main([*argv, "--resume"]) == 0
    assert {f.name: f.read_text() for f in (out / "runs").iterdir()} == before


@pytest.mark.slow
def test_all_three_methods_on_every_problem(tmp_path):
    """The search beside both optimisers on a, b and c (0.1 s, 60 runs): every record, and
    the table's three checks."""
    out = tmp_path / "f"
    argv = ["--out", str(out), "--problems", "a,b,c", "--t-final", "0.1", "--seeds", "1"]
    argv += ["--budget-runs", "60", "--sample", "16", "--draws", "64", "--quiet"]
    assert fz.main(argv) == 0
    records = json.loads((out / "results.json").read_text())["records"]
    assert len(records) == 4 * 3
    table = (out / "table.md").read_text()
    assert "- (a)" in table and "- (b)" in table and "- (c)" in table
    for r in records:
        assert r["runs_used"] <= 60
