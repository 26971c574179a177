"""RBF network (eqs. 16-17, Halton centres) and the barrier Lyapunov function (eq. 24)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import qmc

import heli_jax as hj
from heli_jax.rbf import halton

# ----------------------------------------------------------------------------- RBF


@pytest.mark.parametrize(("n", "dim"), [(64, 8), (100, 3), (7, 12)])
def test_halton_matches_scipy(n, dim):
    """halton(n, dim) is SciPy's unscrambled Halton sequence from index 1 (index 0, the
    origin, is skipped)."""
    want = qmc.Halton(d=dim, scramble=False).random(n + 1)[1:]
    np.testing.assert_allclose(halton(n, dim), want, rtol=0, atol=1e-15)


def test_halton_rejects_too_many_dimensions():
    with pytest.raises(ValueError, match="dim"):
        halton(4, 13)


def test_rbf_centres_fill_the_box():
    """Centres are Halton points mapped affinely to [-r, r]^dim, all distinct."""
    for r in (1.0, 0.3):
        c = hj.rbf_centres(64, 8, r)
        want = r * (2.0 * qmc.Halton(d=8, scramble=False).random(65)[1:] - 1.0)
        np.testing.assert_allclose(c, want, rtol=0, atol=1e-15)
        assert c.shape == (64, 8) and np.all(np.abs(c) < r)
        assert len(np.unique(c, axis=0)) == 64


def test_rbf_activation_matches_formula():
    """O_j(X) = exp(-|X - c_j|^2 / b^2), in (0, 1], = 1 exactly at a centre."""
    rng = np.random.default_rng(0)
    centres = hj.rbf_centres()
    for width in (2.0, 0.7):
        X = rng.uniform(-1.5, 1.5, 8)
        got = np.asarray(hj.rbf_activation(jnp.asarray(X), jnp.asarray(centres), width))
        want = np.array([np.exp(-np.sum((X - c) ** 2) / width**2) for c in centres])
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)
        assert np.all((got > 0.0) & (got <= 1.0))
    at_centre = np.asarray(hj.rbf_activation(jnp.asarray(centres[5]), jnp.asarray(centres), 2.0))
    assert at_centre[5] == 1.0
    assert np.all(np.delete(at_centre, 5) < 1.0)


def test_rbf_per_node_widths():
    """A (n_nodes,) width vector gives node j the width b_j."""
    centres = hj.rbf_centres(16, 8)
    widths = np.linspace(0.5, 3.0, 16)
    X = np.full(8, 0.1)
    got = np.asarray(hj.rbf_activation(jnp.asarray(X), jnp.asarray(centres), jnp.asarray(widths)))
    want = np.exp(-np.sum((X - centres) ** 2, axis=1) / widths**2)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


# ------------------------------------------------------------------------- barrier

Q = np.array([0.09, 0.03])


def test_barrier_gradient_inside_matches_formula():
    """Inside |z| < q the term is z / (q^2 - z^2), including close to the bound."""
    rng = np.random.default_rng(1)
    for frac in (rng.uniform(-1, 1, 2), np.array([0.999999, -0.999999]), np.zeros(2)):
        z = frac * Q
        got = np.asarray(hj.barrier_gradient(jnp.asarray(z), jnp.asarray(Q)))
        np.testing.assert_allclose(got, z / (Q**2 - z**2), rtol=1e-12, atol=0)


@pytest.mark.parametrize("z", [[0.09, 0.0], [0.2, -0.03], [-1.0, 5.0], [np.inf, np.nan]])
def test_barrier_gradient_outside_is_zero(z):
    """On or outside the bound (or non-finite) the guarded term is exactly 0."""
    z = np.asarray(z, float)
    got = np.asarray(hj.barrier_gradient(jnp.asarray(z), jnp.asarray(Q)))
    outside = ~(np.abs(z) < Q)
    assert np.all(got[outside] == 0.0)


def test_barrier_gradient_derivatives():
    """d/dz [z/(q^2-z^2)] = (q^2+z^2)/(q^2-z^2)^2 inside; finite (zero) outside, also in q."""

    def term(z, q):
        return jnp.sum(hj.barrier_gradient(z, q))

    z_in = jnp.asarray([0.05, -0.02])
    dz = np.asarray(jax.grad(term)(z_in, jnp.asarray(Q)))
    zn = np.asarray(z_in)
    np.testing.assert_allclose(dz, (Q**2 + zn**2) / (Q**2 - zn**2) ** 2, rtol=1e-12)
    dq = np.asarray(jax.grad(term, argnums=1)(z_in, jnp.asarray(Q)))
    np.testing.assert_allclose(dq, -2.0 * Q * zn / (Q**2 - zn**2) ** 2, rtol=1e-12)
    for z_out in ([0.09, 0.03], [0.5, -0.5]):
        gz, gq = jax.grad(term, argnums=(0, 1))(jnp.asarray(z_out), jnp.asarray(Q))
        assert np.all(np.asarray(gz) == 0.0) and np.all(np.asarray(gq) == 0.0)


def test_blf_matches_formula_and_is_positive():
    """V_BLF = 0.5 sum log(q^2/(q^2 - z^2)) > 0 for z != 0, = 0 at z = 0."""
    rng = np.random.default_rng(2)
    assert float(hj.blf(jnp.zeros(2), jnp.asarray(Q))) == 0.0
    for _ in range(20):
        z = rng.uniform(-1, 1, 2) * Q
        got = float(hj.blf(jnp.asarray(z), jnp.asarray(Q)))
        assert got == pytest.approx(0.5 * np.sum(np.log(Q**2 / (Q**2 - z**2))), rel=1e-12)
        assert got > 0.0


def test_blf_is_unbounded_towards_the_bound():
    """V_BLF grows without bound as |z_1| -> q_1 and is +inf on or beyond it."""
    values = [
        float(hj.blf(jnp.asarray([(1.0 - eps) * Q[0], 0.0]), jnp.asarray(Q)))
        for eps in (1e-2, 1e-4, 1e-8, 1e-12)
    ]
    assert np.all(np.diff(values) > 0) and values[-1] > 13.0  # 0.5 log(1/(2e-12)) = 13.5
    assert float(hj.blf(jnp.asarray([0.09, 0.0]), jnp.asarray(Q))) == np.inf
    assert float(hj.blf(jnp.asarray([0.0, -0.5]), jnp.asarray(Q))) == np.inf


def test_blf_gradient_is_z_over_q2_minus_z2_and_finite_outside():
    """dV_BLF/dz = z/(q^2-z^2), the term (33) uses (eq. 25); finite beyond the bound."""
    z = jnp.asarray([0.03, -0.01])
    g = np.asarray(jax.grad(hj.blf)(z, jnp.asarray(Q)))
    np.testing.assert_allclose(g, np.asarray(hj.barrier_gradient(z, jnp.asarray(Q))), rtol=1e-12)
    g_out = np.asarray(jax.grad(hj.blf)(jnp.asarray([0.2, 0.0]), jnp.asarray(Q)))
    assert np.all(np.isfinite(g_out))


def test_lemma_2():
    """Lemma 2: log(q^2/(q^2-z^2)) <= z^2/(q^2-z^2) for |z| < q, i.e. 2 V_BLF <= z . barrier."""
    rng = np.random.default_rng(4)
    uniform = rng.uniform(-1, 1, (100, 2))
    near_bound = rng.choice([-1, 1], (100, 2)) * (1 - 10.0 ** -rng.uniform(1, 12, (100, 2)))
    for frac in np.concatenate([uniform, near_bound]):
        z = frac * Q
        zj, qj = jnp.asarray(z), jnp.asarray(Q)
        lhs = 2.0 * float(hj.blf(zj, qj))
        rhs = float(jnp.sum(zj * hj.barrier_gradient(zj, qj)))
        assert lhs <= rhs * (1.0 + 1e-12) + 1e-300


def test_rbf_activation_with_a_precomputed_part_of_the_distance():
    """The leading dims of X with the squared distance over the others precomputed (the part
    of the input a batch shares) give the activations of the whole input."""
    rng = np.random.default_rng(1)
    centres = hj.rbf_centres()
    X = rng.uniform(-1.0, 1.0, 8)
    rest = hj.rbf_sq_distance(jnp.asarray(X[4:]), jnp.asarray(centres[:, 4:]))
    np.testing.assert_allclose(
        np.asarray(rest), np.sum((X[4:] - centres[:, 4:]) ** 2, axis=1), rtol=1e-14, atol=0
    )
    got = np.asarray(hj.rbf_activation(jnp.asarray(X[:4]), jnp.asarray(centres), 2.0, rest))
    want = np.exp(-np.sum((X - centres) ** 2, axis=1) / 4.0)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)
