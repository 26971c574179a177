"""Studies know their code (``heli_jax.fingerprint``): a Monte Carlo study and a tuning run
whose user plant was edited between the first run and the resume are refused with the
reason, never mixed; an edit that changes nothing computed (a comment) resumes; the
fingerprint is the same for the same code traced twice and holds no addresses."""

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


@pytest.fixture
def plant_module(tmp_path, monkeypatch):
    """``write(coef, comment)``: (re)writes and (re)imports the module ``edited_plant``,
    returning its ``EDITED`` plant (always loaded as ``edited_plant:EDITED``)."""
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / "edited_plant.py"

    def write(coef: float, comment: str = "a plant") -> hj.Plant:
        path.write_text(PLANT.format(coef=coef, comment=comment))
        importlib.invalidate_caches()
        if "edited_plant" in sys.modules:
            module = importlib.reload(sys.modules["edited_plant"])
        else:
            module = importlib.import_module("edited_plant")
        return module.EDITED

    yield write
    sys.modules.pop("edited_plant", None)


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


def test_a_monte_carlo_study_resumed_after_its_plant_was_edited_is_refused(tmp_path, plant_module):
    cfg = hj.SimConfig(t_final=0.05, plant_model=plant_module(0.01))
    out = tmp_path / "study"
    first = hj.monte_carlo(0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, progress=False)
    (out / "chunks" / "chunk_00001.npz").unlink()  # as if interrupted after chunk 0
    cfg = hj.SimConfig(t_final=0.05, plant_model=plant_module(0.01, comment="edited text only"))
    again = hj.monte_carlo(
        0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, resume=True, progress=False
    )
    np.testing.assert_array_equal(again.summary.max_abs_z1, first.summary.max_abs_z1)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    cfg = hj.SimConfig(t_final=0.05, plant_model=plant_module(0.02))
    with pytest.raises(ValueError, match=re.escape(CODE_CHANGED)):
        hj.monte_carlo(0, 4, hj.Gains(), cfg, chunk_size=2, out_dir=out, resume=True)
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_tuning_run_resumed_after_its_plant_was_edited_is_refused(tmp_path, plant_module):
    def config(plant):
        return TuneConfig(
            sim=hj.SimConfig(t_final=0.05, plant_model=plant),
            parametrisation=Parametrisation(names=("k",)),
            n_train=2,
            n_validation=2,
            steps=2,
        )

    out = tmp_path / "tune"
    hj.tune(config(plant_module(0.01)), out_dir=out, progress=False)
    with pytest.raises(ValueError, match=re.escape(CODE_CHANGED)):
        hj.tune(config(plant_module(0.02)), out_dir=out, resume=True, progress=False)
    hj.tune(
        config(plant_module(0.01, comment="edited text only")),
        out_dir=out,
        resume=True,
        progress=False,
    )
