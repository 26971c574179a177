"""Scenario sampling: layout independence, ranges, distributions, assumption flags, validation.

The references here are plain NumPy/SciPy statements of what ``uncertainty.py``
documents: a relative draw is ``nominal * (1 + scale * xi)`` with ``xi`` uniform on
[-1, 1), standard normal, or standard normal truncated to [-bound, bound].
"""

import dataclasses

import jax
import numpy as np
import pytest
from scipy import stats

import heli_jax as hj
from heli_jax.compilation_cache import Compilations
from heli_jax.uncertainty import (
    UNCERTAIN_PLANT_FIELDS,
    Dist,
    Scenarios,
    Uncertainty,
    sample_scenarios,
)

NOMINAL_PLANT = hj.PlantParams()
NOMINAL_HYST = hj.HysteresisParams()
Q = np.array([0.09, 0.03])


def _leaves(scen: Scenarios) -> dict:
    """Every array of a Scenarios batch as NumPy, keyed by a readable name."""
    out = {"index": np.asarray(scen.index), "x0": np.asarray(scen.x0)}
    out["in_assumptions"] = np.asarray(scen.in_assumptions)
    for f, v in zip(hj.PlantParams._fields, scen.plant, strict=True):
        out[f"plant.{f}"] = np.asarray(v)
    for f, v in zip(hj.HysteresisParams._fields, scen.hysteresis, strict=True):
        out[f"hysteresis.{f}"] = np.asarray(v)
    return out


def _rel(scen: Scenarios) -> dict:
    """Relative deviation value / nominal - 1 of every uncertain plant and hysteresis field."""
    out = {}
    for f in UNCERTAIN_PLANT_FIELDS:
        out[f"plant.{f}"] = np.asarray(getattr(scen.plant, f)) / getattr(NOMINAL_PLANT, f) - 1.0
    for f in hj.HysteresisParams._fields:
        value = np.asarray(getattr(scen.hysteresis, f))
        out[f"hysteresis.{f}"] = value / getattr(NOMINAL_HYST, f) - 1.0
    return out


# ---------------------------------------------------------------- layout independence


@pytest.mark.parametrize(
    "kind", ["uniform", pytest.param("normal", marks=pytest.mark.slow), "truncnormal"]
)
def test_scenario_does_not_depend_on_the_batch_it_is_drawn_in(kind):
    """Scenario i of seed s is bitwise the same drawn in [0..9], in [3, 7] or one by one.

    Each kind compiles its draws for every batch size. ``normal`` is slow; default
    counterpart: the ``truncnormal`` case (the same keys per scenario and parameter)."""
    unc = Uncertainty(distribution=kind, x0_rate=0.4)
    full = _leaves(sample_scenarios(11, np.arange(10), unc))
    pair = _leaves(sample_scenarios(11, np.array([3, 7]), unc))
    for name, value in full.items():
        np.testing.assert_array_equal(pair[name], value[[3, 7]], err_msg=name)
    for i in (0, 3, 9):
        one = _leaves(sample_scenarios(11, [i], unc))
        for name, value in full.items():
            np.testing.assert_array_equal(one[name][0], value[i], err_msg=f"{name}[{i}]")


def test_scenario_does_not_depend_on_the_other_uncertain_parameters():
    """A parameter's draw comes from its own key: making other parameters certain (or
    changing their distribution) leaves it, and the initial state, bitwise unchanged."""
    idx = np.arange(10)
    everything = sample_scenarios(2, idx, Uncertainty(plant=0.2, hysteresis=0.2, x0_rate=0.3))
    only_jp = sample_scenarios(
        2, idx, Uncertainty(plant={"Jp": 0.2}, hysteresis={"p_d": 0.2}, x0_rate=0.3)
    )
    others_normal = sample_scenarios(
        2,
        idx,
        Uncertainty(
            plant={"Jp": 0.2, **{f: Dist(0.1, "normal") for f in ("Ma", "Kyy")}},
            hysteresis={"p_d": 0.2, "k_l": Dist(0.3, "truncnormal")},
            x0_rate=0.3,
        ),
    )
    for other in (only_jp, others_normal):
        np.testing.assert_array_equal(np.asarray(other.plant.Jp), np.asarray(everything.plant.Jp))
        np.testing.assert_array_equal(
            np.asarray(other.hysteresis.p_d), np.asarray(everything.hysteresis.p_d)
        )
        np.testing.assert_array_equal(np.asarray(other.x0), np.asarray(everything.x0))
    # the fields left certain are exactly nominal
    np.testing.assert_array_equal(np.asarray(only_jp.plant.Ma), np.full(10, NOMINAL_PLANT.Ma))
    np.testing.assert_array_equal(
        np.asarray(only_jp.hysteresis.k_v), np.full((10, 2), NOMINAL_HYST.k_v)
    )


def test_different_seeds_and_indices_differ():
    """Another seed (or another index) gives another scenario in every uncertain field."""
    unc = Uncertainty(x0_rate=0.3)
    a = _leaves(sample_scenarios(0, np.arange(10), unc))
    b = _leaves(sample_scenarios(1, np.arange(10), unc))
    c = _leaves(sample_scenarios(0, np.arange(10, 20), unc))
    uncertain = [f"plant.{f}" for f in UNCERTAIN_PLANT_FIELDS] + [
        f"hysteresis.{f}" for f in hj.HysteresisParams._fields
    ]
    for name in uncertain + ["x0"]:
        assert np.all(a[name] != b[name]), name
        assert np.all(a[name] != c[name]), name


# ---------------------------------------------------------------- ranges


def test_uniform_draws_stay_in_their_relative_range_and_fill_it():
    """Uniform draws: |value / nominal - 1| <= scale for every plant and hysteresis field
    (each with its own scale); over 400 draws the extremes come close to +-scale."""
    plant_scales = {f: 0.05 + 0.03 * j for j, f in enumerate(UNCERTAIN_PLANT_FIELDS)}
    hyst_scales = {"k_l": 0.4, "p_d": 0.1, "k_v": 0.25}
    unc = Uncertainty(plant=plant_scales, hysteresis=hyst_scales)
    rel = _rel(sample_scenarios(4, np.arange(400), unc))
    scales = {f"plant.{f}": s for f, s in plant_scales.items()}
    scales |= {f"hysteresis.{f}": s for f, s in hyst_scales.items()}
    assert set(scales) == set(rel)
    for name, r in rel.items():
        s = scales[name]
        assert np.all(np.abs(r) <= s * (1 + 1e-12)), name
        # P(max < 0.95 s) = 0.975^400 ~ 4e-5 per side: the draws do span the range
        assert r.min() < -0.95 * s and r.max() > 0.95 * s, name


def test_zero_scale_gives_the_nominal_exactly():
    """plant = hysteresis = 0 and x0_fraction = 0: every scenario is the nominal, bitwise."""
    plant = hj.PlantParams(Jp=0.03, Kyp=-0.004)
    hyst = hj.HysteresisParams(k_l=1.3, p_d=3.5, k_v=1.5)
    x_d0 = (0.1, -0.2)
    unc = Uncertainty(plant=0.0, hysteresis=0.0, x0_fraction=0.0)
    scen = sample_scenarios(9, np.arange(10), unc, plant=plant, hysteresis=hyst, x_d0=x_d0)
    for f, v in zip(hj.PlantParams._fields, scen.plant, strict=True):
        np.testing.assert_array_equal(np.asarray(v), np.full(10, getattr(plant, f)), err_msg=f)
    for f, v in zip(hj.HysteresisParams._fields, scen.hysteresis, strict=True):
        np.testing.assert_array_equal(np.asarray(v), np.full((10, 2), getattr(hyst, f)), err_msg=f)
    np.testing.assert_array_equal(np.asarray(scen.x0), np.tile([0.1, -0.2, 0.0, 0.0], (10, 1)))
    assert np.all(np.asarray(scen.in_assumptions))


@pytest.mark.parametrize("kind", ["uniform", "normal", "truncnormal"])
def test_gravity_is_never_perturbed(kind):
    """g is not an uncertain parameter: it stays exactly nominal at any level and kind, and
    naming it explicitly is refused."""
    scen = sample_scenarios(0, np.arange(400), Uncertainty(plant=0.5, distribution=kind))
    np.testing.assert_array_equal(np.asarray(scen.plant.g), np.full(400, NOMINAL_PLANT.g))
    assert "g" not in UNCERTAIN_PLANT_FIELDS
    with pytest.raises(ValueError, match="'g'"):
        Uncertainty(plant={"g": 0.1})


def test_initial_state_range():
    """Angles uniform in x_d(0) +- x0_fraction * q, rates uniform in +-x0_rate; both fill it."""
    x_d0 = np.array([0.1, -0.2])
    q = np.array([0.05, 0.02])
    unc = Uncertainty(x0_fraction=0.7, x0_rate=0.25)
    x0 = np.asarray(sample_scenarios(3, np.arange(400), unc, q=q, x_d0=x_d0).x0)
    dev = (x0[:, :2] - x_d0) / (0.7 * q)
    assert np.all(np.abs(dev) <= 1 + 1e-12)
    assert np.all(dev.min(axis=0) < -0.95) and np.all(dev.max(axis=0) > 0.95)
    rates = x0[:, 2:] / 0.25
    assert np.all(np.abs(rates) <= 1.0)
    assert np.all(rates.min(axis=0) < -0.95) and np.all(rates.max(axis=0) > 0.95)
    # pitch and yaw, angles and rates, are drawn independently
    assert abs(np.corrcoef(dev[:, 0], dev[:, 1])[0, 1]) < 4 / np.sqrt(400)
    assert abs(np.corrcoef(dev[:, 0], rates[:, 0])[0, 1]) < 4 / np.sqrt(400)
    # x0_rate = 0 (the default): rates are zero
    x0_still = np.asarray(sample_scenarios(3, np.arange(10), Uncertainty(), q=q, x_d0=x_d0).x0)
    np.testing.assert_array_equal(x0_still[:, 2:], 0.0)


def test_hysteresis_per_channel_or_shared():
    """Per-channel draws are (n, 2) with independent pitch and yaw values; shared draws are
    (n,), one set for both actuators."""
    per = sample_scenarios(0, np.arange(10), Uncertainty(hysteresis=0.3))
    shared = sample_scenarios(
        0, np.arange(10), Uncertainty(hysteresis=0.3, hysteresis_per_channel=False)
    )
    for f in hj.HysteresisParams._fields:
        p, s = np.asarray(getattr(per.hysteresis, f)), np.asarray(getattr(shared.hysteresis, f))
        assert p.shape == (10, 2) and s.shape == (10,), f
        assert np.all(p[:, 0] != p[:, 1]), f
        assert np.all(np.abs(s / getattr(NOMINAL_HYST, f) - 1) <= 0.3 * (1 + 1e-12)), f


def test_float32_draws():
    """dtype="float32" gives float32 leaves inside the same ranges. (Its random numbers are
    not the float64 ones rounded: JAX draws float32 from other bits of the same key.)"""
    unc = Uncertainty(x0_rate=0.2)
    s32 = sample_scenarios(5, np.arange(400), unc, dtype="float32")
    for name, v in _leaves(s32).items():
        if name not in ("index", "in_assumptions"):
            assert v.dtype == np.float32, name
    for name, r in _rel(s32).items():
        assert np.all(np.abs(r) <= 0.2 * (1 + 1e-6)), name
    x0 = np.asarray(s32.x0, float)
    assert np.all(np.abs(x0[:, :2]) <= 0.5 * Q * (1 + 1e-6))
    assert np.all(np.abs(x0[:, 2:]) <= 0.2 * (1 + 1e-6))


# ---------------------------------------------------------------- distributions

N_STAT = 4000


def _xi(kind, scale=0.1, bound=2.0):
    """Standardised draws xi = (value / nominal - 1) / scale of N_STAT scenarios, pooled
    over the 10 plant fields (independent keys)."""
    unc = Uncertainty(plant={f: Dist(scale, kind, bound) for f in UNCERTAIN_PLANT_FIELDS})
    rel = _rel(sample_scenarios(21, np.arange(N_STAT // 10), unc))
    return np.concatenate([rel[f"plant.{f}"] for f in UNCERTAIN_PLANT_FIELDS]) / scale


@pytest.mark.parametrize(
    ("kind", "bound", "law"),
    [
        ("uniform", 2.0, stats.uniform(-1, 2)),
        ("normal", 2.0, stats.norm()),
        ("truncnormal", 2.0, stats.truncnorm(-2.0, 2.0)),
        ("truncnormal", 1.0, stats.truncnorm(-1.0, 1.0)),
    ],
)
def test_standardised_draws_follow_their_law(kind, bound, law):
    """Sample mean and standard deviation of 4000 draws agree with the law to 4 standard
    errors, and a Kolmogorov-Smirnov test does not reject it (fixed seed: deterministic)."""
    xi = _xi(kind, bound=bound)
    n = len(xi)
    assert n == N_STAT
    mean, std = law.mean(), law.std()
    assert abs(xi.mean() - mean) < 4 * std / np.sqrt(n)
    # standard error of the sample variance: sqrt((mu4 - sigma^4) / n)
    mu4 = law.expect(lambda x: (x - mean) ** 4)
    assert abs(xi.var() - std**2) < 4 * np.sqrt((mu4 - std**4) / n)
    assert stats.kstest(xi, law.cdf).pvalue > 1e-4
    if kind == "truncnormal":
        assert np.all(np.abs(xi) <= bound * (1 + 1e-9))
        assert np.abs(xi).max() > 0.95 * bound
    if kind == "normal":
        assert np.abs(xi).max() > 3.0  # not truncated


def test_truncnormal_stays_within_the_bound_at_large_scale():
    """A truncated normal never leaves nominal * (1 +- scale * bound), hysteresis included."""
    dist = Dist(0.15, "truncnormal", 1.5)
    unc = Uncertainty(plant=dict.fromkeys(UNCERTAIN_PLANT_FIELDS, dist), hysteresis={"k_v": dist})
    rel = _rel(sample_scenarios(8, np.arange(400), unc))
    for name, r in rel.items():
        limit = 0.0 if name in ("hysteresis.k_l", "hysteresis.p_d") else 0.15 * 1.5
        assert np.all(np.abs(r) <= limit * (1 + 1e-12) + 1e-15), name


# ---------------------------------------------------------------- assumptions


def _in_assumptions_numpy(scen: Scenarios) -> np.ndarray:
    p, h = scen.plant, scen.hysteresis
    ok = (np.asarray(p.Jp) > 0) & (np.asarray(p.Jy) > 0) & (np.asarray(p.Ma) > 0)
    k_l, p_d, k_v = (np.asarray(v).reshape(len(ok), -1) for v in h)
    return ok & np.all(k_l > 0, axis=1) & np.all(p_d > k_v, axis=1) & np.all(p_d > 0, axis=1)


def test_in_assumptions_flags_slopes_p_d_not_above_k_v():
    """+-60% on p_d and k_v (nominal 3.16 and 2): some draws have p_d <= k_v on a channel and
    are flagged; the flag equals the NumPy condition of every scenario."""
    unc = Uncertainty(plant=0.0, hysteresis={"p_d": 0.6, "k_v": 0.6})
    scen = sample_scenarios(1, np.arange(400), unc)
    want = _in_assumptions_numpy(scen)
    p_d, k_v = np.asarray(scen.hysteresis.p_d), np.asarray(scen.hysteresis.k_v)
    assert np.array_equal(want, np.all(p_d > k_v, axis=1))
    assert 0 < (~want).sum() < len(want)
    np.testing.assert_array_equal(np.asarray(scen.in_assumptions), want)


def test_in_assumptions_flags_non_positive_inertia():
    """Normal draws with a 60% standard deviation make some inertias, masses or k_l negative:
    they are simulated as drawn (not clipped) and flagged."""
    unc = Uncertainty(plant=0.6, hysteresis={"k_l": 0.6}, distribution="normal")
    scen = sample_scenarios(2, np.arange(400), unc)
    assert np.any(np.asarray(scen.plant.Jp) < 0) and np.any(np.asarray(scen.hysteresis.k_l) < 0)
    want = _in_assumptions_numpy(scen)
    assert 0 < (~want).sum() < len(want)
    np.testing.assert_array_equal(np.asarray(scen.in_assumptions), want)


# ---------------------------------------------------------------- validation and hashing


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"plant": -0.1}, r"plant=-0\.1"),
        ({"plant": float("nan")}, "plant=nan"),
        ({"hysteresis": -0.2}, r"hysteresis=-0\.2"),
        ({"plant": {"Jp": -0.1}}, r"plant\.Jp.*scale"),
        ({"plant": {"Ma": Dist(float("nan"))}}, r"plant\.Ma.*scale"),
        ({"hysteresis": {"k_v": Dist(-0.5, "normal")}}, r"hysteresis\.k_v.*scale"),
        ({"plant": {"Dy": Dist(0.1, "cauchy")}}, r"plant\.Dy.*kind='cauchy'"),
        ({"distribution": "lognormal"}, "distribution='lognormal'"),
        ({"plant": {"Jz": 0.1}}, "plant.*unknown parameter 'Jz'"),
        ({"hysteresis": {"c": 0.1}}, "hysteresis.*unknown parameter 'c'"),
        ({"hysteresis": {"p_d": Dist(0.1, "truncnormal", 0.0)}}, r"hysteresis\.p_d.*bound"),
        ({"x0_fraction": 1.0}, "x0_fraction"),
        ({"x0_fraction": -0.1}, "x0_fraction"),
        ({"x0_fraction": float("nan")}, "x0_fraction"),
        ({"x0_rate": -0.5}, "x0_rate"),
        ({"x0_rate": float("nan")}, "x0_rate"),
    ],
)
def test_invalid_specification_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Uncertainty(**kwargs)


def test_uncertainty_is_hashable_and_a_usable_static_argument():
    """Equal specifications (a float level or the same per-field mapping) are equal and hash
    alike; a different one does not compare equal; jit accepts it as a static argument, and
    an equal one finds the program compiled for the first."""
    a = Uncertainty(plant=0.2)
    b = Uncertainty(plant=dict.fromkeys(UNCERTAIN_PLANT_FIELDS, 0.2))
    c = Uncertainty(plant=0.3)
    assert a == b and hash(a) == hash(b)
    assert a != c
    assert len({a, b, c}) == 2

    def draw_jp(seed, indices, uncertainty):
        return sample_scenarios(seed, indices, uncertainty).plant.Jp  # one draw: quick to compile

    draw = jax.jit(draw_jp, static_argnums=(0, 2))
    got = draw(0, np.arange(10), a)
    with Compilations() as again:
        np.testing.assert_array_equal(np.asarray(draw(0, np.arange(10), b)), np.asarray(got))
    assert again.lowered == 0
    want = sample_scenarios(0, np.arange(10), b)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want.plant.Jp), rtol=1e-15)


def test_scaled_multiplies_every_scale():
    """scaled(f) multiplies each relative scale by f and keeps kinds, bounds and the initial
    state spread; the draws are the same xi, so every relative deviation scales by f."""
    unc = Uncertainty(
        plant={"Jp": Dist(0.1, "normal"), "Ma": 0.2, "Kyy": Dist(0.05, "truncnormal", 1.5)},
        hysteresis={"p_d": 0.1, "k_l": Dist(0.2, "truncnormal", 3.0)},
        x0_fraction=0.3,
        x0_rate=0.1,
    )
    big = unc.scaled(2.5)
    assert dict(big.plant) == {
        "Jp": Dist(0.25, "normal", 2.0),
        "Ma": Dist(0.5, "uniform", 2.0),
        "Kyy": Dist(0.125, "truncnormal", 1.5),
    }
    assert dict(big.hysteresis) == {
        "p_d": Dist(0.25, "uniform", 2.0),
        "k_l": Dist(0.5, "truncnormal", 3.0),
    }
    assert (big.x0_fraction, big.x0_rate) == (0.3, 0.1)
    assert big.hysteresis_per_channel == unc.hysteresis_per_channel
    assert unc.scaled(1.0) == unc
    assert all(d.scale == 0.0 for _, d in (*unc.scaled(0.0).plant, *unc.scaled(0.0).hysteresis))

    r1 = _rel(sample_scenarios(6, np.arange(10), unc))
    r2 = _rel(sample_scenarios(6, np.arange(10), big))
    for name in r1:
        np.testing.assert_allclose(r2[name], 2.5 * r1[name], rtol=1e-9, atol=1e-15, err_msg=name)
    zero = sample_scenarios(6, np.arange(10), unc.scaled(0.0))
    np.testing.assert_array_equal(np.asarray(zero.plant.Jp), np.full(10, NOMINAL_PLANT.Jp))
    np.testing.assert_array_equal(
        np.asarray(zero.x0), np.asarray(sample_scenarios(6, np.arange(10), unc).x0)
    )


def test_dataclasses_replace_keeps_the_specification():
    """Uncertainty is a frozen dataclass: dataclasses.replace(u, field=...) is the idiomatic
    way to change one field and must keep the others (the per-field distributions included).
    Equivalently, Uncertainty(plant=u.plant) must accept the normalised form it stores."""
    unc = Uncertainty(plant={"Jp": Dist(0.1, "normal")}, hysteresis=0.3)
    changed = dataclasses.replace(unc, x0_rate=0.5)
    assert changed.x0_rate == 0.5
    assert changed.plant == unc.plant and changed.hysteresis == unc.hysteresis
    assert Uncertainty(plant=unc.plant, hysteresis=unc.hysteresis) == unc
