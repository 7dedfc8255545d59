"""linalg.unrolled: functions with their small dot products, Cholesky factorizations and triangular
solves written out agree with jax's own to float rounding, inside loops and under vmap too."""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest
from conftest import primitives

from mjx_imagine.config import UNROLLED_KINDS, Physics
from mjx_imagine.physics import linalg

CLOSE = {"rtol": 1e-4, "atol": 1e-5}


def spd(rng, n, batch=()):
    a = rng.normal(size=(*batch, n, n))
    return (a @ np.swapaxes(a, -1, -2) + n * np.eye(n)).astype(np.float32)


@pytest.mark.parametrize("n", [1, 2, 7, 16])
def test_cholesky_factor_and_solve(n):
    rng = np.random.default_rng(n)
    a, b = spd(rng, n), rng.normal(size=n).astype(np.float32)
    for lower in (False, True):
        def solve(a, b, lower=lower):
            c = jsl.cho_factor(a, lower=lower)
            return c[0], jsl.cho_solve(c, b)
        ours, theirs = linalg.unrolled(solve, ["cholesky"])(a, b), solve(a, b)
        np.testing.assert_allclose(ours[0], theirs[0], **CLOSE)  # the factor, in jax's layout
        np.testing.assert_allclose(ours[1], theirs[1], **CLOSE)
        written = primitives(linalg.unrolled(solve, ["cholesky"]), a, b)
        assert not {"cholesky", "triangular_solve"} & written.keys()


@pytest.mark.parametrize("left_side", [True, False])
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("transpose_a", [True, False])
def test_triangular_solve_every_form(left_side, lower, transpose_a):
    rng = np.random.default_rng(3)
    a = np.tril(rng.normal(size=(5, 5))) + 4 * np.eye(5)
    a = (a if lower else a.T).astype(np.float32)
    b = rng.normal(size=(5, 3) if left_side else (3, 5)).astype(np.float32)
    for unit in (False, True):
        def solve(a, b, unit=unit):
            return jax.lax.linalg.triangular_solve(a, b, left_side=left_side, lower=lower,
                                                   transpose_a=transpose_a, unit_diagonal=unit)
        np.testing.assert_allclose(linalg.unrolled(solve, ["cholesky"])(a, b), solve(a, b), **CLOSE)


def test_dot_products_of_every_shape():
    rng = np.random.default_rng(4)
    x = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    cases = [
        (lambda a, b: a @ b, x(7, 32), x(32, 7)),
        (lambda a, b: a @ b, x(32, 7), x(7)),
        (lambda a, b: a @ b, x(7), x(7)),
        (lambda a, b: jnp.einsum("nij,njk->nik", a, b), x(8, 3, 3), x(8, 3, 7)),
        (lambda a, b: jnp.einsum("ij,k->ijk", a, b), x(3, 2), x(4)),  # no contraction
    ]
    for fn, a, b in cases:
        ours = linalg.unrolled(fn, ["dot"])
        np.testing.assert_allclose(ours(a, b), fn(a, b), **CLOSE)
        assert "dot_general" not in primitives(ours, a, b)


def test_inside_loops_and_under_vmap():
    rng = np.random.default_rng(5)
    a, b = spd(rng, 7, (6,)), rng.normal(size=(6, 7)).astype(np.float32)

    def iterate(a, b):  # a few solves and products in a while loop, as MJX's solver runs them
        def body(carry):
            i, x = carry
            return i + 1, jsl.cho_solve(jsl.cho_factor(a), x) + a @ x
        return jax.lax.while_loop(lambda c: c[0] < 3, body, (0, b))[1]

    ours = jax.jit(jax.vmap(linalg.unrolled(iterate)))
    np.testing.assert_allclose(ours(a, b), jax.vmap(iterate)(a, b), rtol=1e-4, atol=1e-4)
    written = primitives(linalg.unrolled(iterate), a[0], b[0])
    assert not {"dot_general", "cholesky", "triangular_solve"} & written.keys()


def test_limits_and_failures_as_jax():
    rng = np.random.default_rng(6)
    big = spd(rng, linalg.N_MAX + 1)
    factor = lambda a: jsl.cho_factor(a)[0]  # noqa: E731
    assert "cholesky" in primitives(linalg.unrolled(factor), big)  # too large: left to the library
    np.testing.assert_array_equal(linalg.unrolled(factor)(big), factor(big))
    indefinite = np.diag([1.0, -1.0, 2.0]).astype(np.float32)
    assert np.isnan(linalg.unrolled(factor)(indefinite)).any() and np.isnan(factor(indefinite)).any()
    with pytest.raises(ValueError, match="among"):
        linalg.unrolled(factor, ["qr"])
    with pytest.raises(ValueError, match="among"):
        Physics(unrolled=("qr",))
    assert tuple(linalg.KINDS) == UNROLLED_KINDS  # the names world.py checks without importing jax
