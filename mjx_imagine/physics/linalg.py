"""The small linear algebra of a physics step, written out as arithmetic that XLA fuses.

A step of this 7-dof robot holds some 80 dot products of tiny matrices and vectors (rotations,
Jacobians times velocities, the solver's J^T D J over 32 constraint rows), and, at MJX's 3 Newton
iterations, 4 Cholesky factorizations of a 7 x 7 matrix and 8 triangular solves with them (the
solver loop's counted once). XLA compiles what it does not simplify of these to library calls or
GEMM kernels (LAPACK and Eigen on a CPU; cuSOLVER, cuBLAS or Triton GEMMs on a GPU), one launch each
for a batch of tiny problems, whose operands and results go through memory. Written out element by
element they are a few hundred multiply-adds per robot, which XLA can fuse with the code around them.

`unrolled(fn, kinds)` is fn with that rewrite: it traces fn to a jaxpr and evaluates it with the
primitives of those kinds replaced, inside loops, conditionals and nested calls too. The same
arithmetic, in another order: results agree to float rounding. Primitives larger than the limits
below are left as they are. The Cholesky written out is faster on a CPU and an H100; the dot
products are slower on a CPU and no faster on the H100 (benchmarks/RESULTS.md), so config.IMAGINED
writes out only the former.
"""

from __future__ import annotations

import contextlib
import math

import jax
import jax.numpy as jnp
from jax.extend import core
from jax.lax import linalg as lax_linalg

N_MAX = 16  # the largest matrix factored or solved element by element (the code grows as n^3)
DOT_MAX = 8192  # the most products per robot of one dot product written out


def _dot(lhs, rhs, *, dimension_numbers, preferred_element_type=None, **params):
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [i for i in range(lhs.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(rhs.ndim) if i not in rc and i not in rb]
    size = math.prod(lhs.shape) * math.prod(rhs.shape[i] for i in rf)
    if size > DOT_MAX or lhs.dtype != rhs.dtype or not jnp.issubdtype(lhs.dtype, jnp.floating):
        return jax.lax.dot_general_p.bind(lhs, rhs, dimension_numbers=dimension_numbers,
                                          preferred_element_type=preferred_element_type, **params)
    # (batch, lhs free, rhs free, contracted), broadcast and summed over the contracted axes: the
    # dot_general's output order is batch, lhs free, rhs free.
    nb, nc = len(lb), len(lc)
    left = jnp.transpose(lhs, (*lb, *lf, *lc))
    left = left.reshape(left.shape[:nb + len(lf)] + (1,) * len(rf) + left.shape[nb + len(lf):])
    right = jnp.transpose(rhs, (*rb, *rf, *rc))
    right = right.reshape(right.shape[:nb] + (1,) * len(lf) + right.shape[nb:])
    out = (left * right).sum(axis=tuple(range(-nc, 0))) if nc else left * right
    return out.astype(preferred_element_type or lhs.dtype)


def _cholesky(a, **params):
    """Lower L with a = L L^T (cholesky_p's contract: its input symmetric, only its lower triangle
    read; NaN where not positive definite, as the library's)."""
    n = a.shape[-1]
    if n > N_MAX:
        return lax_linalg.cholesky_p.bind(a, **params)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[..., j, j]
        for k in range(j):
            s = s - low[j][k] * low[j][k]
        low[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            t = a[..., i, j]
            for k in range(j):
                t = t - low[i][k] * low[j][k]
            low[i][j] = t / low[j][j]
    zero = jnp.zeros_like(a[..., 0, 0])
    return jnp.stack([jnp.stack([low[i][j] if j <= i else zero for j in range(n)], -1)
                      for i in range(n)], -2)


def _triangular_solve(a, b, *, left_side, lower, transpose_a, conjugate_a, unit_diagonal, **params):
    """x with op(a) x = b (left_side) or x op(a) = b, a triangular (real: conjugation is moot)."""
    m = a.shape[-1]
    if m > N_MAX or jnp.iscomplexobj(a):
        return lax_linalg.triangular_solve_p.bind(
            a, b, left_side=left_side, lower=lower, transpose_a=transpose_a, conjugate_a=conjugate_a,
            unit_diagonal=unit_diagonal, **params)
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a  # op(a)
    if not left_side:  # x t = b  <=>  t^T x^T = b^T
        t, b = jnp.swapaxes(t, -1, -2), jnp.swapaxes(b, -1, -2)
    low = (lower != transpose_a) != (not left_side)  # whether the matrix now solved is lower
    x = [None] * m
    for i in range(m) if low else reversed(range(m)):
        r = b[..., i, :]
        for k in range(i) if low else range(i + 1, m):
            r = r - t[..., i, k, None] * x[k]
        x[i] = r if unit_diagonal else r / t[..., i, i, None]
    x = jnp.stack(x, -2)
    return x if left_side else jnp.swapaxes(x, -1, -2)


# What `unrolled` can write out, by name: the factorizations with their solves, and dot products.
KINDS = {
    "cholesky": {lax_linalg.cholesky_p: _cholesky, lax_linalg.triangular_solve_p: _triangular_solve},
    "dot": {jax.lax.dot_general_p: _dot},
}


def _rewritten(closed: core.ClosedJaxpr, rules) -> core.ClosedJaxpr:
    """A sub-jaxpr (a loop's body, a branch, a nested call) with the same rewrite."""
    avals = [v.aval for v in closed.jaxpr.invars]
    args = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
    return jax.make_jaxpr(lambda *xs: _eval(closed.jaxpr, closed.consts, xs, rules))(*args)


def _uses(value, rules) -> bool:
    """Whether a parameter holds a jaxpr with a primitive that `rules` rewrites, at any depth."""
    if isinstance(value, tuple):
        return any(_uses(v, rules) for v in value)
    if isinstance(value, core.ClosedJaxpr):
        value = value.jaxpr
    if not isinstance(value, core.Jaxpr):
        return False
    return any(e.primitive in rules or any(_uses(v, rules) for v in e.params.values()) for e in value.eqns)


def _param(value, rules):
    if not _uses(value, rules):  # most loops and calls: kept as traced, not traced again
        return value
    if isinstance(value, core.ClosedJaxpr):
        return _rewritten(value, rules)
    if isinstance(value, core.Jaxpr):
        closed = _rewritten(core.ClosedJaxpr(value, ()), rules)
        if closed.consts:  # an open jaxpr takes no constants: keep the original
            return value
        return closed.jaxpr
    if isinstance(value, tuple) and value and all(isinstance(v, core.ClosedJaxpr) for v in value):
        return tuple(_rewritten(v, rules) for v in value)
    return value


def _eval(jaxpr: core.Jaxpr, consts, args, rules):
    env = {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    env.update(zip(jaxpr.constvars, consts))
    env.update(zip(jaxpr.invars, args))
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        rule = rules.get(eqn.primitive)
        if rule is not None:
            outs = [rule(*ins, **eqn.params)]
        else:
            params = {k: _param(v, rules) for k, v in eqn.params.items()}
            bind = eqn.primitive.get_bind_params(params)  # older jax: (subfuns, params)
            subfuns, bind = bind if isinstance(bind, tuple) else ((), bind)
            with getattr(eqn.ctx, "manager", contextlib.nullcontext()):
                outs = eqn.primitive.bind(*subfuns, *ins, **bind)
            if not eqn.primitive.multiple_results:
                outs = [outs]
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, core.DropVar):
                env[v] = x
    return [read(v) for v in jaxpr.outvars]


def unrolled(fn, kinds=tuple(KINDS)):
    """fn with the primitives of `kinds` (names in KINDS) written out as elementwise arithmetic
    (see the module's docstring); traced anew at each call."""
    unknown = set(kinds) - set(KINDS)
    if unknown:
        raise ValueError(f"unrolled kinds {', '.join(sorted(unknown))} must be among {', '.join(KINDS)}")
    rules = {p: rule for k in kinds for p, rule in KINDS[k].items()}

    def run(*args):
        leaves, tree = jax.tree.flatten(args)
        closed, shape = jax.make_jaxpr(lambda *xs: fn(*jax.tree.unflatten(tree, xs)),
                                       return_shape=True)(*leaves)
        out = _eval(closed.jaxpr, closed.consts, leaves, rules)
        return jax.tree.unflatten(jax.tree.structure(shape), out)

    return run
