"""Global sensitivity (``heli_jax.sensitivity``): the pipeline on the Ishigami function
against its analytic Sobol and DGSM indices, then on the loop (the design's values are the
robustness ``simulate_batch`` gives at its points), and ``heli-jax sensitivity``'s files and
refusals."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.compilation_cache import Compilations
from heli_jax.sensitivity import dgsm_indices, sensitivity, sobol_indices
from heli_jax.worst_case import scenario_box

A, B = 7.0, 0.1
BOUNDS = [[-math.pi, math.pi]] * 3

LOOP_CFG = hj.SimConfig(t_final=0.05)
"""The loop of every study below (``heli-jax sensitivity --t-final 0.05``'s), with n = 2 and
n_gradient = 2: the box's programs are compiled once for all of them."""
N, N_GRADIENT = 2, 2


def ishigami(x):
    return jnp.sin(x[0]) + A * jnp.sin(x[1]) ** 2 + B * x[2] ** 4 * jnp.sin(x[0])


def _analytic_sobol():
    """Ishigami's indices in closed form (Sobol and Levitan 1999)."""
    pi = math.pi
    v1 = 0.5 * (1 + B * pi**4 / 5) ** 2
    v2 = A**2 / 8
    v13 = B**2 * pi**8 * 8 / 225
    total = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / total, np.array([v1 + v13, v2, v13]) / total


def _analytic_dgsm():
    """E[(df/dx_j)^2] for x uniform in [-pi, pi]^3: E cos^2 = E sin^2 = 1/2, E x^k = pi^k /
    (k + 1) for even k."""
    pi = math.pi
    nu1 = 0.5 * (1 + 2 * B * pi**4 / 5 + B**2 * pi**8 / 9)
    nu2 = A**2 / 2  # (2 a sin x cos x)^2 = a^2 sin^2 2x
    nu3 = 16 * B**2 * (pi**6 / 7) * 0.5
    return np.array([nu1, nu2, nu3])


def test_sobol_indices_of_the_ishigami_function_hold_the_analytic_values():
    s1, st = _analytic_sobol()
    found = sobol_indices(lambda x: np.asarray(jax.vmap(ishigami)(x)), BOUNDS, 4096, seed=1)
    assert len(found.values) == 4096 * 5
    assert np.all(np.abs(found.S1 - s1) <= found.S1_conf), (found.S1, s1, found.S1_conf)
    assert np.all(np.abs(found.ST - st) <= found.ST_conf), (found.ST, st, found.ST_conf)
    assert np.all(found.ST_conf < 0.05)  # intervals that say something


def test_dgsm_indices_of_the_ishigami_function_from_exact_gradients():
    value_and_grad = jax.vmap(jax.value_and_grad(ishigami))
    found = dgsm_indices(value_and_grad, BOUNDS, 16384, seed=2)
    nu = _analytic_dgsm()
    assert np.all(np.abs(found.nu - nu) <= found.nu_conf), (found.nu, nu, found.nu_conf)
    _, st = _analytic_sobol()
    assert np.all(found.bound >= st)  # the DGSM bound on the total index holds
    assert found.n_dropped == 0


def test_the_loop_indices_are_those_of_the_robustness_simulate_batch_gives():
    """Ideal loop, 0.05 s: every design value is the bound margin of ``simulate_batch`` on
    that scenario; indices and intervals for every coordinate of the box; the costs
    counted."""
    cfg = LOOP_CFG
    q = np.asarray(hj.Gains().q)
    result = sensitivity(None, cfg, hj.Uncertainty(), n=N, n_gradient=N_GRADIENT)
    box = scenario_box(hj.Uncertainty(), cfg, q, (0.0, 0.0))
    d = len(box.names)
    assert result.names == box.names and result.runs == N * (d + 2) + N_GRADIENT
    for field in ("S1", "S1_conf", "ST", "ST_conf"):
        assert getattr(result.sobol, field).shape == (d,)
    assert result.dgsm.nu.shape == (d,) and np.all(result.dgsm.nu >= 0)
    assert -1.0 <= result.spearman <= 1.0
    from SALib.sample import sobol as sample

    problem = {
        "num_vars": d,
        "names": [f"x{j}" for j in range(d)],
        "bounds": np.stack([-box.half_width, box.half_width], 1).tolist(),
    }
    design = sample.sample(problem, N, calc_second_order=False, seed=0)[:5]
    plants, hysts, x0s = jax.vmap(box.scenario)(jnp.asarray(design))
    summary = hj.simulate_batch(hj.Gains(), cfg, plant=plants, hysteresis=hysts, x0=x0s)
    margins = np.min(1 - np.asarray(summary.max_abs_z1) / q, axis=1)
    np.testing.assert_allclose(result.sobol.values[:5], margins, rtol=1e-12)


def test_a_second_study_compiles_nothing_and_gives_the_same_indices():
    """The programs of ``worst_case.box_programs``, built once per static configuration;
    the bootstrap seeded (seed 0 too), so the intervals repeat."""
    one = sensitivity(None, LOOP_CFG, n=N, n_gradient=N_GRADIENT)
    with Compilations() as second:
        two = sensitivity(None, LOOP_CFG, n=N, n_gradient=N_GRADIENT)
    assert second.lowered == 0 and second.compiled == 0
    for a, b in zip(one.sobol + one.dgsm, two.sobol + two.dgsm, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"n": 12}, "n=12 must be a power of two"),
        ({"n_gradient": 1}, "n_gradient=1 must be an integer >= 2"),
        ({"spec": "nope"}, "spec='nope' is unknown"),
    ],
)
def test_bad_input_is_refused_by_name(kwargs, says):
    with pytest.raises(ValueError, match=says):
        sensitivity(None, hj.SimConfig(t_final=0.1), **kwargs)


def test_the_sensitivity_command_writes_its_report_and_refuses_bad_input_first(tmp_path, capsys):
    from heli_jax import cli

    out = tmp_path / "sens"
    argv = ["sensitivity", "--t-final", str(LOOP_CFG.t_final), "--n", str(N)]
    argv += ["--n-gradient", str(N_GRADIENT)]
    assert cli.main([*argv, "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("most influential: ")
    names = {p.name for p in out.iterdir()}
    assert {"sensitivity.json", "report.md", "tornado.png", "metadata.json"} <= names
    doc = json.loads((out / "sensitivity.json").read_text())
    assert len(doc["indices"]) == 18 and doc["runs"] == N * 20 + N_GRADIENT
    top = max(doc["indices"], key=lambda row: row["ST"])
    assert f"| {top['name']} | {top['ST']:.3f}" in (out / "report.md").read_text()
    bad = tmp_path / "bad"
    assert cli.main(["sensitivity", "--n", "12", "--out", str(bad)]) == 2
    assert "n=12 must be a power of two" in capsys.readouterr().err and not bad.exists()
