"""Studies know their code (``heli_jax.fingerprint``): a Monte Carlo study and a tuning run
whose user plant or user controller was edited between the first run and the resume are
refused with the reason, never mixed; an edit that changes nothing computed (a comment)
resumes; the fingerprint is the same for the same code traced twice and holds no
addresses."""

from __future__ import annotations

import importlib
import re
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import heli_jax as hj
from heli_jax.fingerprint import program_fingerprint
from heli_jax.outputs import CODE_CHANGED
from heli_jax.tuning import Parametrisation, TuneConfig

PLANT = """
import jax.numpy as jnp
import heli_jax as hj

# {comment}
def rhs(x, u_act, p):
    x_dot = hj.plant_rhs(x, u_act, p)
    return x_dot.at[3].add(-{coef} * x[3])

EDITED = hj.Plant("edited", rhs, params=hj.PlantParams())
"""

# The paper's controller with its command scaled by ``coef``: a user's edit of a law.
CONTROLLER = """
import dataclasses
import heli_jax as hj

PROPOSED = hj.CONTROLLERS["proposed"]

# {comment}
def law(*args):
    out = PROPOSED.law(*args)
    return (out[0] * (1.0 - {coef}), *out[1:])

EDITED = dataclasses.replace(PROPOSED, name="edited", law=law)
"""

SOURCES = {"plant": PLANT, "controller": CONTROLLER}


@pytest.fixture(params=["plant", pytest.param("controller", marks=pytest.mark.slow)])
def edited(request, tmp_path, monkeypatch):
    """``write(coef, comment)``: (re)writes and (re)imports the module ``edited_<kind>``,
    returning a ``SimConfig(t_final=0.05)`` of its ``EDITED`` plant or controller (always
    loaded as ``edited_<kind>:EDITED``), for kind = plant and controller.

    The ``[controller]`` cases are slow; default counterparts: the same tests' ``[plant]``
    cases (the one fingerprint of the loop's program, which traces the user's law as it
    traces the user's plant)."""
    kind = request.param
    name = f"edited_{kind}"
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / f"{name}.py"

    def write(coef: float, comment: str = "the user's code") -> hj.SimConfig:
        path.write_text(SOURCES[kind].format(coef=coef, comment=comment))
        importlib.invalidate_caches()
        if name in sys.modules:
            module = importlib.reload(sys.modules[name])
        else:
            module = importlib.import_module(name)
        field = "plant_model" if kind == "plant" else "controller"
        return hj.SimConfig(t_final=0.05, **{field: module.EDITED})

    yield write
    sys.modules.pop(name, None)


def test_the_fingerprint_follows_what_is_computed_not_how_it_is_written():
    x = jnp.arange(3.0)
    table = np.array([1.0, 2.0, 3.0])

    def f(v):
        return jnp.sum(v * table) ** 2

    same = program_fingerprint(f, x)
    assert program_fingerprint(f, x) == same  # traced again
    assert program_fingerprint(lambda w: jnp.sum(w * table) ** 2, x) == same  # renamed
    assert program_fingerprint(lambda v: jnp.sum(v * table) ** 3, x) != same  # a literal
    table2 = table + np.array([0.0, 0.0, 1e-12])
    assert program_fingerprint(lambda v: jnp.sum(v * table2) ** 2, x) != same  # a constant
    assert program_fingerprint(f, x.astype(jnp.float32)) != same  # a dtype
    assert re.fullmatch("[0-9a-f]{16}", same)


def test_a_monte_carlo_study_resumed_after_its_code_was_edited_is_refused(tmp_path, edited):
    cfg = edited(0.01)
    out = tmp_path / "study"
    first = hj.monte_carlo(0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, progress=False)
    (out / "chunks" / "chunk_00001.npz").unlink()  # as if interrupted after chunk 0
    cfg = edited(0.01, comment="edited text only")
    again = hj.monte_carlo(
        0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, resume=True, progress=False
    )
    np.testing.assert_array_equal(again.summary.max_abs_z1, first.summary.max_abs_z1)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    cfg = edited(0.02)
    with pytest.raises(ValueError, match=re.escape(CODE_CHANGED)):
        hj.monte_carlo(0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, resume=True)
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_tuning_run_resumed_after_its_code_was_edited_is_refused(tmp_path, edited):
    def config(sim):
        return TuneConfig(
            sim=sim,
            parametrisation=Parametrisation(names=("k",), controller=sim.controller),
            n_train=2,
            n_validation=2,
            steps=2,
        )

    out = tmp_path / "tune"
    hj.tune(config(edited(0.01)), out_dir=out, progress=False)
    with pytest.raises(ValueError, match=re.escape(CODE_CHANGED)):
        hj.tune(config(edited(0.02)), out_dir=out, resume=True, progress=False)
    hj.tune(
        config(edited(0.01, comment="edited text only")),
        out_dir=out,
        resume=True,
        progress=False,
    )
