"""Compiled loops of the large sparse Cholesky factorisations (numba).

:mod:`umbrella.cholesky` runs its per-front work as numpy/BLAS calls from a
Python loop: on the ~6,000 fronts of a 50,000-points/surface Hessian that
loop's calls, not the arithmetic, bound two parts of every Newton step:

* the extend-add of the children's Schur complements (``np.add.at``: a
  fifth of a factorisation), and
* the single-precision triangular solves that precondition PCG (four numpy
  or BLAS calls per front and direction).

Here both are one compiled call (numba, ``cache=True``: compiled once per
machine into ``__pycache__``).  :mod:`umbrella.cholesky` imports this module
only for analyses of at least ``cholesky.KERNELS_MIN_UNKNOWNS`` unknowns, so
the shipped study's small jobs never pay numba's import (~0.4 s).

* :func:`zero_lower` and :func:`extend_add` do exactly the additions of
  ``cholesky._zero_lower`` / ``cholesky._extend_add`` on the lower triangle,
  in the same order: the factor is bit-identical to the numpy path's
  (``tests/test_kernels.py``).
* :func:`solve_packed` is the forward and backward substitution over all
  fronts of a factor, on its two flat arrays.  Its sums run in another order
  than BLAS's (``fastmath``: vectorised reductions), so it agrees with the
  BLAS loop to rounding; in single precision it is a preconditioner, whose
  accuracy PCG's double-precision iteration decides.
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = dict(cache=True, boundscheck=False, nogil=True)


@numba.njit(**_JIT)
def zero_lower(Ff, m):
    """Zero the lower triangle (diagonal included) of the column-major ``m x m`` front ``Ff`` (flat)."""
    for j in range(m):
        Ff[j * m + j:(j + 1) * m] = 0.0


@numba.njit(**_JIT)
def extend_add(Ff, m, loc, U):
    """Add the lower triangle of a child's update ``U`` into its parent front ``Ff`` (column-major
    ``m x m``, flat) at the increasing positions ``loc``: ``F[loc[i], loc[j]] += U[i, j]``, i >= j."""
    nc = loc.shape[0]
    for j in range(nc):
        cj = loc[j] * m
        for i in range(j, nc):
            Ff[cj + loc[i]] += U[i, j]


@numba.njit(fastmath=True, **_JIT)
def _forward_update(X, ys, t, n, m):
    """``t = X ys`` for the column-major ``m x n`` block ``X`` (column by column)."""
    for i in range(m):
        t[i] = 0.0
    for j in range(n):
        yj = ys[j]
        c = j * m
        for i in range(m):
            t[i] += X[c + i] * yj


@numba.njit(fastmath=True, **_JIT)
def _backward_update(X, yb, ys, n, m):
    """``ys -= X^T yb`` for the column-major ``m x n`` block ``X`` (one dot product per column)."""
    for j in range(n):
        c = j * m
        acc = X[c] * 0.0
        for i in range(m):
            acc += X[c + i] * yb[i]
        ys[j] -= acc


@numba.njit(fastmath=True, **_JIT)
def _lower_solve(L, y, n):
    """``y <- L^-1 y`` for the column-major lower triangle of ``L`` (``n x n``)."""
    for j in range(n):
        yj = y[j] / L[j * n + j]
        y[j] = yj
        c = j * n
        for i in range(j + 1, n):
            y[i] -= L[c + i] * yj


@numba.njit(fastmath=True, **_JIT)
def _lower_t_solve(L, y, n):
    """``y <- L^-T y`` for the column-major lower triangle of ``L`` (``n x n``)."""
    for j in range(n - 1, -1, -1):
        c = j * n
        acc = L[c] * 0.0
        for i in range(j + 1, n):
            acc += L[c + i] * y[i]
        y[j] = (y[j] - acc) / L[c + j]


@numba.njit(fastmath=True, **_JIT)
def solve_packed(y, lo, ns, nb, o11, o21, ob, B, L11, L21):
    """``y <- (L L^T)^-1 y`` in elimination order, in place.

    Front ``f`` eliminates unknowns ``lo[f]:lo[f] + ns[f]``; its boundary is
    ``B[ob[f]:ob[f + 1]]`` (``nb[f]`` unknowns); its diagonal block (``ns x ns``)
    is ``L11[o11[f]:o11[f + 1]]`` and its off-diagonal block (``nb x ns``)
    ``L21[o21[f]:o21[f + 1]]``, both column-major
    (:meth:`umbrella.cholesky.CholeskyAnalysis.packed_index` and a factor's
    flat arrays).
    """
    nf = lo.shape[0]
    t = np.empty(max(nb.max(), 1), y.dtype)
    ybuf = np.empty(max(ns.max(), 1), y.dtype)
    for f in range(nf):
        s0, n, m = lo[f], ns[f], nb[f]
        ys = ybuf[:n]
        ys[:] = y[s0:s0 + n]
        _lower_solve(L11[o11[f]:o11[f + 1]], ys, n)
        y[s0:s0 + n] = ys
        if m:
            _forward_update(L21[o21[f]:o21[f + 1]], ys, t, n, m)
            q = ob[f]
            for i in range(m):
                y[B[q + i]] -= t[i]
    for f in range(nf - 1, -1, -1):
        s0, n, m = lo[f], ns[f], nb[f]
        ys = ybuf[:n]
        ys[:] = y[s0:s0 + n]
        if m:
            q = ob[f]
            for i in range(m):
                t[i] = y[B[q + i]]
            _backward_update(L21[o21[f]:o21[f + 1]], t, ys, n, m)
        _lower_t_solve(L11[o11[f]:o11[f + 1]], ys, n)
        y[s0:s0 + n] = ys
