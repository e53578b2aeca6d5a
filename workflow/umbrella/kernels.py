"""Compiled loops of the large sparse Cholesky factorisations (numba).

:mod:`umbrella.cholesky` runs its per-front work as numpy/BLAS calls from a
Python loop: on the ~6,000 fronts of a 50,000-points/surface Hessian that
loop's calls, not the arithmetic, bound two parts of every Newton step:

* the extend-add of the children's Schur complements (``np.add.at``: a
  fifth of a factorisation), and
* the single-precision triangular solves that precondition PCG (four numpy
  or BLAS calls per front and direction).

Here the assembly of a front (zeroing, its own entries, its children's
updates from one update stack, the copies into the factor) is one compiled
call beside its three LAPACK/BLAS calls, and a whole solve is one (numba,
``cache=True``: compiled once per checkout into ``__pycache__``).  :mod:`umbrella.cholesky` imports this module
only for analyses of at least ``cholesky.KERNELS_MIN_UNKNOWNS`` unknowns, so
the shipped study's small jobs never pay numba's import (~0.4 s).

* :func:`assemble_front` does exactly the additions of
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


@numba.njit(**_JIT)
def assemble_front(f, work, ns, nb, own, data, bounds, ch_ptr, ch_idx, ext, ob, stack, st_off,
                   flat11, o11, flat21, o21):
    """Front ``f`` of a multifrontal factorisation, up to its dense kernels, in one call.

    Zeroes the lower triangle of the column-major front ``work[:m*m]`` (``m =
    ns[f] + nb[f]``), puts the matrix entries it owns there (``work[own[k]] =
    data[k]`` for ``k`` in ``bounds[f]:bounds[f + 1]``), adds its children's
    updates from the update stack (child ``c``'s ``nb[c] x nb[c]`` lower
    triangle at ``stack[st_off[c]:]``, placed at ``ext[ob[c]:ob[c + 1]]``; the
    same additions in the same order as the numpy path's
    ``cholesky._zero_lower`` and ``cholesky._extend_add``), then copies the front's eliminated columns into the
    factor's flat arrays (diagonal block to ``flat11[o11[f]:]``, the rows below
    to ``flat21[o21[f]:]``) and the lower triangle of its trailing block into
    its own stack slot, where ``dsyrk`` turns it into the update.
    """
    n, b = ns[f], nb[f]
    m = n + b
    for j in range(m):
        work[j * m + j:(j + 1) * m] = 0.0
    for k in range(bounds[f], bounds[f + 1]):
        work[own[k]] = data[k]
    for q in range(ch_ptr[f], ch_ptr[f + 1]):
        c = ch_idx[q]
        nc = nb[c]
        u0 = st_off[c]
        e0 = ob[c]
        for j in range(nc):
            cj = ext[e0 + j] * m
            uj = u0 + j * nc
            for i in range(j, nc):
                work[cj + ext[e0 + i]] += stack[uj + i]
    a0, x0, s0 = o11[f], o21[f], st_off[f]
    for j in range(n):
        flat11[a0 + j * n:a0 + (j + 1) * n] = work[j * m:j * m + n]
        flat21[x0 + j * b:x0 + (j + 1) * b] = work[j * m + n:(j + 1) * m]
    for j in range(b):
        col = (n + j) * m + n
        stack[s0 + j * b + j:s0 + (j + 1) * b] = work[col + j:col + b]


@numba.njit(**_JIT)
def assembly_map(indptr, indices, ipos, owner, block, lo, hi, size, ob, B):
    """``(src, flat, bounds, ok)``: the map of :meth:`umbrella.cholesky.CholeskyAnalysis._assembly_map`
    (the CSR matrix's lower-triangle entries in elimination order, grouped by the front that owns
    them, each with its column-major position in that front), in two passes over the matrix.
    ``ok`` is False when an entry lies outside the analysed fronts."""
    nf = lo.shape[0]
    n = indptr.shape[0] - 1
    bounds = np.zeros(nf + 1, np.int64)
    for i in range(n):
        r = ipos[i]
        for k in range(indptr[i], indptr[i + 1]):
            c = ipos[indices[k]]
            if r >= c:
                bounds[owner[c // block] + 1] += 1
    for f in range(nf):
        bounds[f + 1] += bounds[f]
    src = np.empty(bounds[nf], np.int64)
    flat = np.empty(bounds[nf], np.int64)
    fill = bounds[:nf].copy()
    for i in range(n):
        r = ipos[i]
        for k in range(indptr[i], indptr[i + 1]):
            c = ipos[indices[k]]
            if r < c:
                continue
            f = owner[c // block]
            if r < hi[f]:
                lr = r - lo[f]
            else:  # a boundary row: its place in the front's (increasing) boundary
                a, e = ob[f], ob[f + 1]
                j = np.searchsorted(B[a:e], r)
                if j >= e - a or B[a + j] != r:
                    return src, flat, bounds, False
                lr = hi[f] - lo[f] + j
            p = fill[f]
            fill[f] += 1
            src[p] = k
            flat[p] = (c - lo[f]) * size[f] + lr
    return src, flat, bounds, True
