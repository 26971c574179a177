"""Property-based tests of bad input at every public entry point (hypothesis).

For each field of each entry point, generated bad values (NaN, +-inf, integers beyond a
float, non-positive values where a positive one is required, wrong types: str, bool,
list, dict, None, and wrong shapes) raise ``ValueError`` whose message names the field;
generated valid values do not raise. Every simulation reuses one tiny ``SimConfig``, so
nothing recompiles per example.
"""

import contextlib
import io
import json
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import heli_jax as hj
from heli_jax.cli import main, parse_gains
from heli_jax.rollout import prepare_inputs
from heli_jax.tuning import TuneConfig, load_tune_config

CFG = hj.SimConfig(t_final=0.002)  # two periods: every simulation below shares its compilation
N_BATCH = 3

CASES = settings(
    max_examples=25,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
"""Settings of every property (``FEW`` for the ones that run a study per example)."""

FEW = settings(CASES, max_examples=10)


def _names_field(message: str, field: str) -> bool:
    """Whether ``message`` names ``field`` (as ``field=``, ``field:`` or ``field has``...)."""
    return re.search(rf"(^|[^A-Za-z0-9_]){re.escape(field)}\b", message) is not None


def _refused(field: str, call, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as err:
        call(*args, **kwargs)
    message = str(err.value)
    assert _names_field(message, field), f"{field!r} not named in: {message}"
    return message


# ---------------------------------------------------------------- value strategies

WORDS = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789.", min_size=0, max_size=6)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
BEYOND_FLOAT = st.integers(min_value=2**1024, max_value=10**500) | st.integers(
    min_value=-(10**500), max_value=-(2**1024)
)
NOT_A_NUMBER = st.one_of(
    WORDS,
    st.booleans(),
    st.none(),
    st.dictionaries(WORDS, st.floats(allow_nan=False), max_size=2),
    st.lists(WORDS, min_size=1, max_size=3),
    st.just(np.bool_(True)),
    st.just(1.0 + 2.0j),
)
"""Values that are not numbers, for any numeric field."""

BAD_NUMBER = st.one_of(NOT_A_NUMBER, NON_FINITE, BEYOND_FLOAT)
NON_POSITIVE = st.floats(max_value=0.0, allow_nan=False, allow_infinity=False)
NEGATIVE = st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False)


def _bad_for(rule: str | None):
    """Bad values of a field with a rule: ``"positive"``, ``"non_negative"`` or none."""
    if rule == "positive":
        return BAD_NUMBER | NON_POSITIVE
    if rule == "non_negative":
        return BAD_NUMBER | NEGATIVE
    return BAD_NUMBER


def _finite(low, high):
    return st.floats(min_value=low, max_value=high, allow_nan=False, allow_infinity=False)


# ---------------------------------------------------------------- SimConfig

SIM_BAD = {
    "dt": _bad_for("positive"),
    "t_final": _bad_for("positive")
    | _finite(1e12, 1e300)  # beyond MAX_STEPS periods
    | st.integers(0, 10**6).map(lambda n: (n + 0.5) * 1e-3),  # not a multiple of dt
    "u_max": (BAD_NUMBER | NON_POSITIVE).filter(lambda v: v is not None),
    "n_substeps": st.one_of(
        st.integers(max_value=0),
        st.integers(min_value=10**6, max_value=10**400),  # beyond MAX_STEPS plant steps
        st.floats(),
        NOT_A_NUMBER,
    ),
    "plant_dt": (_bad_for("positive") | st.sampled_from([3e-4, 7e-4, 2e-3])).filter(
        lambda v: v is not None
    ),
    "dtype": st.one_of(WORDS.filter(lambda s: s not in hj.config.DTYPES), st.none(), st.integers()),
    "controller": st.sampled_from(["nope", "", "PID", "lqr2", 5, None, 1.5, ["proposed"]]),
    "plant_model": st.sampled_from(["nope", "", "AERO", 5, None, hj.PlantParams()]),
    "hardware": st.sampled_from([None, {}, "hardware", True, hj.PlantParams()]),
}


@CASES
@given(st.data())
def test_simconfig_refuses_bad_values_naming_the_field(data):
    field = data.draw(st.sampled_from(sorted(SIM_BAD)), label="field")
    value = data.draw(SIM_BAD[field], label="value")
    message = _refused(field, hj.SimConfig, **{field: value})
    assert message.startswith(f"{field}=")


@CASES
@given(
    dt=st.sampled_from([5e-4, 1e-3, 2e-3]),
    n=st.integers(1, 10**5),
    u_max=st.none() | _finite(1e-3, 1e3),
    n_substeps=st.integers(1, 8),
    dtype=st.sampled_from(hj.config.DTYPES),
    controller=st.sampled_from(sorted(hj.CONTROLLERS)),
)
def test_simconfig_accepts_valid_values(dt, n, u_max, n_substeps, dtype, controller):
    cfg = hj.SimConfig(
        t_final=n * dt,
        dt=dt,
        u_max=u_max,
        n_substeps=n_substeps,
        dtype=dtype,
        controller=controller,
    )
    assert cfg.n_steps == n


# ---------------------------------------------------------------- parameters via simulate

GAIN_RULES = {
    **dict.fromkeys(
        ("k", "K2", "Gamma_w", "Gamma_varpi", "Gamma_omega", "q", "b1", "rbf_width"), "positive"
    ),
    **dict.fromkeys(("eta_w", "eta_varpi", "eta_omega", "gamma"), "non_negative"),
}
PLANT_RULES = dict.fromkeys(("Jp", "Jy", "Ma"), "positive")
HYSTERESIS_RULES = dict.fromkeys(("k_l", "p_d"), "positive")
WRONG_SHAPES = st.sampled_from([np.ones(3), np.ones((2, 2)), [], [[1.0, 2.0], [3.0]]])


def _bad_leaf(rules: dict, field: str):
    return _bad_for(rules.get(field)) | WRONG_SHAPES


@CASES
@given(st.data())
def test_simulate_refuses_bad_gains_plant_model_hysteresis(data):
    argument, kind, rules = data.draw(
        st.sampled_from(
            [
                ("gains", hj.Gains, GAIN_RULES),
                ("plant", hj.PlantParams, PLANT_RULES),
                ("model", hj.PlantParams, PLANT_RULES),
                ("hysteresis", hj.HysteresisParams, HYSTERESIS_RULES),
            ]
        ),
        label="argument",
    )
    field = data.draw(st.sampled_from(kind._fields), label="field")
    value = data.draw(_bad_leaf(rules, field), label="value")
    params = kind()._replace(**{field: value})
    if argument == "gains":
        _refused(f"gains.{field}", hj.simulate, params, CFG)
    else:
        _refused(f"{argument}.{field}", hj.simulate, None, CFG, **{argument: params})


def _valid_gains():
    def value(field):
        if field in ("omega_hat0", "varpi_hat0"):
            return _finite(-2.0, 2.0)
        if field == "q":
            return _finite(0.01, 1.0)
        low = 0.0 if GAIN_RULES.get(field) == "non_negative" else 1e-3
        return _finite(low, 200.0)

    return st.fixed_dictionaries({f: value(f) for f in hj.Gains._fields}).map(
        lambda d: hj.Gains(**d)
    )


def _times(nominal):
    """Relative values -> absolute ones: ``lambda s: s * nominal``."""
    return lambda s: np.asarray(s, float) * nominal


def _valid_plant():
    nominal = hj.PlantParams()
    return st.fixed_dictionaries(
        {
            f: (_finite(0.1, 10.0) if f in PLANT_RULES else _finite(-3.0, 3.0)).map(
                _times(getattr(nominal, f))
            )
            for f in nominal._fields
        }
    ).map(lambda d: hj.PlantParams(**d))


@st.composite
def _valid_hysteresis(draw):
    k_v = draw(_finite(0.0, 2.5))
    return hj.HysteresisParams(
        k_l=draw(_finite(0.1, 10.0)), p_d=draw(_finite(k_v + 0.1, k_v + 5.0)), k_v=k_v
    )


@CASES
@given(
    gains=_valid_gains(),
    plant=_valid_plant(),
    model=_valid_plant(),
    hysteresis=_valid_hysteresis(),
    x0=st.tuples(_finite(-0.04, 0.04), _finite(-0.004, 0.004), _finite(-1, 1), _finite(-1, 1)),
)
def test_simulate_accepts_valid_parameters(gains, plant, model, hysteresis, x0):
    """Any valid set runs (it may leave the bound: status 1 or 2, never an exception)."""
    x0 = np.asarray(x0) * np.r_[np.asarray(gains.q) / 0.09, np.asarray(gains.q) / 0.03, 1, 1]
    traj = hj.simulate(gains, CFG, plant=plant, model=model, hysteresis=hysteresis, x0=x0)
    assert int(traj.status) in (0, 1, 2)


@CASES
@given(
    st.one_of(
        NOT_A_NUMBER.filter(lambda v: v is not None),  # None: the default, zeros
        st.sampled_from([np.zeros(3), np.zeros((2, 4)), [0.0, 0.0, math.nan, 0.0]]),
        st.sampled_from([[0.1, 0.0, 0.0, 0.0], [0.0, -0.03, 0.0, 0.0], [0.0, 0.0, math.inf, 0]]),
    )
)
def test_simulate_refuses_bad_initial_states(x0):
    _refused("x0", hj.simulate, None, CFG, x0=x0)


# ---------------------------------------------------------------- Uncertainty

UNC_BAD = {
    "plant": st.one_of(
        BAD_NUMBER.filter(lambda v: not isinstance(v, dict)),
        NEGATIVE,
        st.builds(lambda v: {"Jp": v}, BAD_NUMBER | NEGATIVE),
        st.just({"zz": 0.1}),
        st.just({"g": 0.1}),
        st.just({"Jp": hj.Dist(0.1, "cauchy")}),
        st.just({"Jp": hj.Dist(0.1, "truncnormal", 0.0)}),
    ),
    "hysteresis": st.one_of(
        BAD_NUMBER.filter(lambda v: not isinstance(v, dict)),
        NEGATIVE,
        st.builds(lambda v: {"k_l": v}, BAD_NUMBER | NEGATIVE),
        st.just({"c": 0.1}),
    ),
    "hysteresis_per_channel": st.one_of(
        WORDS, st.integers(), st.floats(), st.none(), st.lists(st.booleans(), max_size=2)
    ),
    "x0_fraction": BAD_NUMBER | NEGATIVE | _finite(1.0, 1e6),
    "x0_rate": BAD_NUMBER | NEGATIVE,
    "distribution": st.one_of(
        WORDS.filter(lambda s: s not in ("uniform", "normal", "truncnormal")),
        st.none(),
        st.integers(),
    ),
    "plant_fields": st.sampled_from([5, "Jp", [1, 2], ("Jp", None), True]),
}


@CASES
@given(st.data())
def test_uncertainty_refuses_bad_values_naming_the_field(data):
    field = data.draw(st.sampled_from(sorted(UNC_BAD)), label="field")
    value = data.draw(UNC_BAD[field], label="value")
    _refused(f"uncertainty.{field}", hj.Uncertainty, **{field: value})


UNC_VALID = dict(
    plant=_finite(0.0, 3.0),
    hysteresis=_finite(0.0, 3.0),
    hysteresis_per_channel=st.booleans(),
    x0_fraction=_finite(0.0, 0.999),
    x0_rate=_finite(0.0, 10.0),
    distribution=st.sampled_from(["uniform", "normal", "truncnormal"]),
)


@CASES
@given(**UNC_VALID)
def test_uncertainty_accepts_valid_values(**kwargs):
    spec = hj.Uncertainty(**kwargs)
    assert spec == hj.Uncertainty(**kwargs) and hash(spec) == hash(hj.Uncertainty(**kwargs))


# ---------------------------------------------------------------- simulate_batch


def _batched(kind, scale_low, scale_high):
    nominal = kind()
    return st.fixed_dictionaries(
        {
            f: st.lists(_finite(scale_low, scale_high), min_size=N_BATCH, max_size=N_BATCH).map(
                _times(getattr(nominal, f))
            )
            for f in nominal._fields
        }
    ).map(lambda d: kind(**d))


def _batch_args(plant=None, hysteresis=None):
    nominal = hj.PlantParams()
    plant = plant or hj.PlantParams(*(np.full(N_BATCH, v) for v in nominal))
    hysteresis = hysteresis or hj.HysteresisParams(
        *(np.full(N_BATCH, v) for v in hj.HysteresisParams())
    )
    return {"plant": plant, "hysteresis": hysteresis, "x0": np.zeros((N_BATCH, 4))}


@CASES
@given(st.data())
def test_simulate_batch_refuses_non_finite_or_non_numeric_draws(data):
    argument = data.draw(st.sampled_from(["plant", "hysteresis"]), label="argument")
    kind = hj.PlantParams if argument == "plant" else hj.HysteresisParams
    field = data.draw(st.sampled_from(kind._fields), label="field")
    entry = data.draw(st.integers(0, N_BATCH - 1), label="entry")

    def one_bad_entry(v):
        column = np.full(N_BATCH, float(getattr(kind(), field)))
        column[entry] = v
        return column

    value = data.draw(
        st.one_of(
            NON_FINITE.map(one_bad_entry),
            NOT_A_NUMBER,
            BEYOND_FLOAT,
            st.just(np.ones(N_BATCH + 1)),  # wrong batch size
        ),
        label="value",
    )
    args = _batch_args()
    args[argument] = args[argument]._replace(**{field: value})
    _refused(f"{argument}.{field}", hj.simulate_batch, None, CFG, **args)


@CASES
@given(plant=_batched(hj.PlantParams, -3.0, 3.0), hysteresis=_batched(hj.HysteresisParams, -3, 3))
def test_simulate_batch_runs_any_finite_draws_and_keeps_statistics_finite(plant, hysteresis):
    """Draws outside the model's assumptions (negative inertias, p_d <= k_v, k_l <= 0) are
    simulated as drawn: a run may be flagged, no statistic is NaN."""
    summary = hj.simulate_batch(None, CFG, **_batch_args(plant, hysteresis))
    for name in summary._fields:
        if name not in ("status", "t_fail"):
            assert np.all(np.isfinite(np.asarray(getattr(summary, name)))), name
    status = np.asarray(summary.status)
    np.testing.assert_array_equal(np.isfinite(np.asarray(summary.t_fail)), status != 0)


# ---------------------------------------------------------------- monte_carlo

MC_BAD = {
    "seed": st.one_of(
        st.integers(max_value=-1),
        st.integers(min_value=2**63, max_value=10**400),
        st.floats(),
        NOT_A_NUMBER,
    ),
    "n_runs": st.one_of(
        st.integers(max_value=0),
        st.integers(min_value=2**32 + 1, max_value=10**400),
        st.floats(),
        NOT_A_NUMBER,
    ),
    "chunk_size": st.one_of(
        st.integers(max_value=0), st.floats(), NOT_A_NUMBER.filter(lambda v: v is not None)
    ),
    "n_record": st.one_of(st.integers(max_value=-1), st.floats(), NOT_A_NUMBER),
    "devices": st.sampled_from([[], "cpu", [1], 5, [None], ()]),
}


@CASES
@given(st.data())
def test_monte_carlo_refuses_bad_arguments_naming_them(data):
    field = data.draw(st.sampled_from(sorted(MC_BAD)), label="field")
    value = data.draw(MC_BAD[field], label="value")
    kwargs = {"seed": 0, "n_runs": 2, "gains": hj.Gains(), "cfg": CFG, "progress": False}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "study"
        _refused(field, hj.monte_carlo, **(kwargs | {field: value, "out_dir": out}))
        assert not out.exists()


MC_VALID = dict(
    seed=st.integers(0, 2**63 - 1),
    n_runs=st.integers(1, 3),
    chunk_size=st.none() | st.integers(1, 3),
    n_record=st.integers(0, 4),
    uncertainty=st.builds(hj.Uncertainty, **UNC_VALID),
)
"""Valid ``monte_carlo`` arguments. Each distribution compiles its own sampling program
(a static argument), so an example costs seconds: one by default, five in the slow twin."""


def _accepts_valid_arguments(seed, n_runs, chunk_size, n_record, uncertainty):
    result = hj.monte_carlo(
        seed,
        n_runs,
        hj.Gains(),
        CFG,
        uncertainty,
        chunk_size,
        n_record=n_record,
        progress=False,
    )
    assert len(result.summary.status) == n_runs


@settings(FEW, max_examples=1)
@given(**MC_VALID)
def test_monte_carlo_accepts_valid_arguments(seed, n_runs, chunk_size, n_record, uncertainty):
    _accepts_valid_arguments(seed, n_runs, chunk_size, n_record, uncertainty)


@pytest.mark.slow
@settings(FEW, max_examples=5)
@given(**MC_VALID)
def test_monte_carlo_accepts_valid_arguments_more_examples(
    seed, n_runs, chunk_size, n_record, uncertainty
):
    """Slow; default counterpart: test_monte_carlo_accepts_valid_arguments (one example)."""
    _accepts_valid_arguments(seed, n_runs, chunk_size, n_record, uncertainty)


# ---------------------------------------------------------------- load_gains

JSON_BAD = st.one_of(
    WORDS,
    st.booleans(),
    st.none(),
    st.dictionaries(WORDS, st.floats(allow_nan=False), max_size=2),
    st.lists(WORDS, min_size=1, max_size=2),
    NON_FINITE,
    BEYOND_FLOAT,
    st.sampled_from([[], [1.0, 2.0, 3.0], [[1.0, 2.0], [3.0, 4.0]], [[1.0], 2.0]]),
)


def _write_json(directory, doc) -> Path:
    path = Path(directory) / "gains.json"
    path.write_text(json.dumps(doc))
    return path


@CASES
@given(st.data())
def test_load_gains_refuses_bad_values_naming_the_gain(data):
    field = data.draw(st.sampled_from(hj.Gains._fields), label="field")
    bad = JSON_BAD | (NON_POSITIVE if GAIN_RULES.get(field) == "positive" else st.nothing())
    if GAIN_RULES.get(field) == "non_negative":
        bad = bad | NEGATIVE
    value = data.draw(bad, label="value")
    with tempfile.TemporaryDirectory() as tmp:
        path = _write_json(tmp, {"controller": "proposed", "gains": {field: value}})
        _refused(field, hj.load_gains, path)


@CASES
@given(
    st.sampled_from(
        [
            ([], "gains"),
            ({"gains": [1.0]}, "gains"),
            ({"gains": {}, "controller": 5}, "controller"),
            ({"gains": {}, "controller": "nope"}, "controller"),
            ({"gains": {"zz": 1.0}}, "zz"),
            ({"gains": {}, "type": "PDGains"}, "type"),
        ]
    )
)
def test_load_gains_refuses_malformed_files(case):
    doc, field = case
    with tempfile.TemporaryDirectory() as tmp:
        _refused(field, hj.load_gains, _write_json(tmp, doc))


@CASES
@given(_valid_gains())
def test_load_gains_reads_valid_files_back(gains):
    with tempfile.TemporaryDirectory() as tmp:
        doc = {"controller": "proposed", "gains": hj.gains_io.gains_to_dict(gains)}
        loaded = hj.load_gains(_write_json(tmp, doc))
    for field in hj.Gains._fields:
        np.testing.assert_array_equal(np.asarray(getattr(loaded, field)), getattr(gains, field))


# ---------------------------------------------------------------- load_tune_config


def _toml(value) -> str:
    """A TOML value (the subset the strategies below produce)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + "}"


T_WORDS = WORDS.filter(lambda s: s != "none")
T_TABLE = st.dictionaries(st.sampled_from(["a", "b"]), st.integers(0, 3), min_size=1, max_size=2)
T_LIST = st.lists(st.integers(0, 3), max_size=3)
T_NOT_NUMBER = st.one_of(T_WORDS, st.booleans(), T_TABLE, T_LIST)
T_FLOATS = st.floats(allow_nan=True, allow_infinity=True)
T_BAD_POSITIVE = st.one_of(T_NOT_NUMBER, NON_FINITE, NON_POSITIVE)
T_BAD_NON_NEGATIVE = st.one_of(T_NOT_NUMBER, NON_FINITE, NEGATIVE)
T_BAD_POSITIVE_INT = st.one_of(T_NOT_NUMBER, st.integers(max_value=0), T_FLOATS)
T_BAD_BOOL = st.one_of(T_WORDS, st.integers(), T_FLOATS, T_TABLE, T_LIST)


def _t_bad_choice(valid):
    return st.one_of(
        st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", max_size=8).filter(
            lambda s: s not in valid and s != "none"
        ),
        st.integers(),
        T_FLOATS,
        st.booleans(),
        T_TABLE,
        T_LIST,
    )


TOML_BAD = {
    ("simulation", "t_final"): ("t_final", T_BAD_POSITIVE | st.just(0.0015) | _finite(1e12, 1e99)),
    ("simulation", "dt"): ("dt", T_BAD_POSITIVE),
    ("simulation", "u_max"): ("u_max", T_BAD_POSITIVE),
    ("simulation", "n_substeps"): ("n_substeps", T_BAD_POSITIVE_INT),
    ("simulation", "plant_dt"): ("plant_dt", T_BAD_POSITIVE | st.just(3e-4)),
    ("simulation", "dtype"): ("dtype", _t_bad_choice(("float64", "float32"))),
    ("simulation", "controller"): ("controller", _t_bad_choice(tuple(hj.CONTROLLERS))),
    ("simulation", "preset"): ("simulation.preset", _t_bad_choice(("ideal", "hardware"))),
    ("hardware", "delay"): ("hardware.delay", T_BAD_BOOL),
    ("hardware", "encoder_counts"): ("hardware.encoder_counts", T_BAD_POSITIVE_INT),
    ("hardware", "velocity_cutoff"): ("hardware.velocity_cutoff", T_BAD_POSITIVE),
    ("hardware", "angle_noise"): ("hardware.angle_noise", T_BAD_NON_NEGATIVE),
    ("hardware", "disturbance"): (
        "hardware.disturbance",
        st.one_of(T_WORDS, st.booleans(), T_TABLE, NON_FINITE, st.just([1.0]), st.just([1, 2, 3])),
    ),
    ("uncertainty", "plant"): ("uncertainty.plant", T_BAD_NON_NEGATIVE | st.just({"zz": 0.1})),
    ("uncertainty", "hysteresis"): ("uncertainty.hysteresis", T_BAD_NON_NEGATIVE),
    ("uncertainty", "x0_fraction"): ("uncertainty.x0_fraction", T_BAD_NON_NEGATIVE | st.just(1.0)),
    ("uncertainty", "x0_rate"): ("uncertainty.x0_rate", T_BAD_NON_NEGATIVE),
    ("uncertainty", "distribution"): (
        "uncertainty.distribution",
        _t_bad_choice(("uniform", "normal", "truncnormal")),
    ),
    ("uncertainty", "hysteresis_per_channel"): ("uncertainty.hysteresis_per_channel", T_BAD_BOOL),
    ("initial", "k"): ("k", st.one_of(T_WORDS, st.booleans(), T_TABLE, NON_FINITE, NON_POSITIVE)),
    ("initial", "b1"): ("b1", st.one_of(T_NOT_NUMBER, NON_FINITE, NON_POSITIVE)),
    ("tunable", "names"): (
        "tunable",
        st.one_of(st.integers(), T_WORDS, T_TABLE, st.just([]), st.just(["zz"]), st.just([1])),
    ),
    ("tunable", "positivity"): ("positivity", _t_bad_choice(("log", "softplus"))),
    ("cost", "tracking"): ("weights.tracking", T_BAD_NON_NEGATIVE),
    ("cost", "beta"): (
        "weights.beta",
        T_NOT_NUMBER | NON_FINITE | st.sampled_from([0.0, 1.0, 2.0]),
    ),
    ("cost", "aggregate"): ("weights.aggregate", _t_bad_choice(("mean", "cvar", "smooth_max"))),
    ("optimiser", "steps"): ("steps", T_BAD_POSITIVE_INT),
    ("optimiser", "name"): ("optimiser", _t_bad_choice(("adam", "sgd"))),
    ("optimiser", "learning_rate"): ("learning_rate", T_BAD_POSITIVE),
    ("optimiser", "schedule"): ("schedule", _t_bad_choice(("constant", "cosine"))),
    ("optimiser", "clip_norm"): ("clip_norm", T_BAD_POSITIVE),
    ("gradient", "mode"): ("grad_mode", _t_bad_choice(("reverse", "forward", "smoothing"))),
    ("gradient", "smoothing_sigma"): ("smoothing_sigma", T_BAD_POSITIVE),
    ("gradient", "per_run_clip"): ("per_run_clip", T_BAD_POSITIVE),
    ("gradient", "grad_group"): ("grad_group", T_BAD_POSITIVE_INT),
    ("gradient", "checkpoint_every"): (
        "checkpoint_every",
        st.one_of(T_NOT_NUMBER, st.integers(max_value=-1), T_FLOATS),
    ),
    ("scenarios", "n_train"): ("n_train", T_BAD_POSITIVE_INT),
    ("scenarios", "fresh"): ("fresh", T_BAD_BOOL),
    ("scenarios", "seed"): (
        "seed",
        st.one_of(T_NOT_NUMBER, st.integers(max_value=-1), st.integers(min_value=2**63), T_FLOATS),
    ),
    ("scenarios", "n_validation"): ("n_validation", T_BAD_POSITIVE_INT),
    ("scenarios", "validate_every"): ("validate_every", T_BAD_POSITIVE_INT),
}


@CASES
@given(st.data())
def test_load_tune_config_refuses_bad_values_naming_the_field(data):
    section, key = data.draw(st.sampled_from(sorted(TOML_BAD)), label="key")
    field, strategy = TOML_BAD[(section, key)]
    value = data.draw(strategy, label="value")
    text = f"[{section}]\n{key} = {_toml(value)}\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_text(text)
        message = _refused(field, load_tune_config, path)
    assert "c.toml" in message


@CASES
@given(
    preset=st.sampled_from([None, "ideal", "hardware"]),
    t_final=st.sampled_from([0.1, 1.0, 20.0]),
    plant=_finite(0.0, 1.0),
    x0_fraction=_finite(0.0, 0.99),
    fresh=st.booleans(),
    n_train=st.integers(1, 64),
    seed=st.integers(2, 2**62),
    steps=st.integers(1, 100),
    learning_rate=_finite(1e-4, 1.0),
    delay=st.booleans(),
    angle_noise=_finite(0.0, 1e-3),
    beta=_finite(0.01, 0.99),
    mode=st.sampled_from(["reverse", "forward", "smoothing"]),
)
def test_load_tune_config_reads_valid_files(
    preset,
    t_final,
    plant,
    x0_fraction,
    fresh,
    n_train,
    seed,
    steps,
    learning_rate,
    delay,
    angle_noise,
    beta,
    mode,
):
    simulation = {"t_final": t_final} | ({} if preset is None else {"preset": preset})
    sections = {
        "simulation": simulation,
        "hardware": {"delay": delay, "angle_noise": angle_noise},
        "uncertainty": {"plant": plant, "x0_fraction": x0_fraction},
        "scenarios": {"fresh": fresh, "n_train": n_train, "seed": seed},
        "optimiser": {"steps": steps, "learning_rate": learning_rate},
        "cost": {"beta": beta},
        "gradient": {"mode": mode},
    }
    text = "".join(
        f"[{s}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in t.items()) + "\n"
        for s, t in sections.items()
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.toml"
        path.write_text(text)
        config = load_tune_config(path)
    assert isinstance(config, TuneConfig)
    assert config.sim.t_final == t_final and config.sim.hardware.delay is delay
    assert config.fresh is fresh and config.seed == seed and config.grad_mode == mode
    assert config.uncertainty.x0_fraction == x0_fraction and config.weights.beta == beta


# ---------------------------------------------------------------- the command line


def _cli(argv) -> tuple[int, list[str]]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(argv)
    return status, err.getvalue().strip().splitlines()


CLI_BAD = {
    ("simulate", "--t-final"): (
        ("t_final", "--t-final"),
        st.sampled_from(["abc", "nan", "inf", "-1", "0", "1e12", "0.0015", "1e400"]),
    ),
    ("simulate", "--dt"): (("dt", "--dt"), st.sampled_from(["abc", "nan", "0", "-1e-3", "inf"])),
    ("simulate", "--u-max"): (("u_max", "--u-max"), st.sampled_from(["x", "nan", "0", "-24"])),
    ("simulate", "--substeps"): (
        ("n_substeps", "--substeps"),
        st.sampled_from(["1.5", "abc", "0", "-2", "100000000000", "True"]),
    ),
    ("simulate", "--x0"): (
        ("x0", "--x0"),
        st.sampled_from(["nan,0,0,0", "1,0,0,0", "0,0,0", "a,b", "0,0,inf,0", "1e400,0,0,0"]),
    ),
    ("simulate", "--gain"): (
        ("gains.k", "gains.K2", "gains.b1", "zz", "--gain"),
        st.sampled_from(["k=nan", "k=-1", "K2=0", "k=1,2,3", "b1=inf", "zz=1", "k"]),
    ),
    ("montecarlo", "--runs"): (("n_runs", "--runs"), st.sampled_from(["0", "-3", "1.5", "x"])),
    ("montecarlo", "--seed"): (
        ("seed", "--seed"),
        st.sampled_from(["-1", "99999999999999999999", "x"]),
    ),
    ("montecarlo", "--uncertainty"): (
        ("uncertainty.plant", "--uncertainty"),
        st.sampled_from(["nan", "inf", "-0.1", "x"]),
    ),
    ("montecarlo", "--x0-fraction"): (
        ("uncertainty.x0_fraction", "--x0-fraction"),
        st.sampled_from(["1.5", "nan", "-0.1", "1"]),
    ),
    ("montecarlo", "--chunk-size"): (("chunk_size", "--chunk-size"), st.sampled_from(["0", "-1"])),
}


@CASES
@given(st.data())
def test_cli_bad_options_exit_2_with_one_line_naming_them(data):
    command, option = data.draw(st.sampled_from(sorted(CLI_BAD)), label="option")
    fields, strategy = CLI_BAD[(command, option)]
    value = data.draw(strategy, label="value")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        argv = [command, "--out", str(out), "--t-final", "0.002", option, value]
        if command == "montecarlo":
            argv += ["--runs", "2", "--quiet"] if option != "--runs" else ["--quiet"]
        status, lines = _cli(argv)
        assert status == 2 and len(lines) == 1, lines
        assert any(_names_field(lines[0], f) for f in fields), lines[0]
        assert not out.exists()


@CASES
@given(
    st.sampled_from(["abc", "1,x", "", "1,,2", "--"]),
    st.sampled_from(["k", "b1", "Gamma_w"]),
)
def test_cli_non_numeric_gain_values_exit_2_with_one_line(text, name):
    with tempfile.TemporaryDirectory() as tmp:
        status, lines = _cli(["simulate", "--out", str(Path(tmp) / "o"), f"--gain={name}={text}"])
    assert status == 2 and len(lines) == 1, lines


@CASES
@given(st.data())
def test_parse_gains_then_validation_names_the_gain(data):
    """``parse_gains`` and the validation the CLI runs before writing anything."""
    field = data.draw(st.sampled_from(hj.Gains._fields), label="field")
    rule = GAIN_RULES.get(field)
    bad = st.sampled_from(["nan", "inf", "-inf", "1e400", "1,2,3"])
    if rule == "positive":
        bad = bad | NON_POSITIVE.map(repr)
    elif rule == "non_negative":
        bad = bad | NEGATIVE.map(repr)
    value = data.draw(bad, label="value")
    gains = parse_gains([f"{field}={value}"])
    _refused(f"gains.{field}", prepare_inputs, gains, CFG, None, None, None, None, None)
    name = data.draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=6))
    if name not in hj.Gains._fields:
        _refused(name, parse_gains, [f"{name}=1.0"])


@CASES
@given(_valid_gains())
def test_parse_gains_reads_valid_values(gains):
    items = [
        f"{f}={','.join(repr(float(v)) for v in np.ravel(g))}" for f, g in gains._asdict().items()
    ]
    parsed = parse_gains(items)
    prepare_inputs(parsed, CFG, None, None, None, None, None)
    for field in hj.Gains._fields:
        np.testing.assert_array_equal(
            np.ravel(getattr(parsed, field)), np.ravel(getattr(gains, field))
        )
