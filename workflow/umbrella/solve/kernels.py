"""Compiled loops of large problems (numba): spring terms, symbolic analysis, factorisation, solves.

On a 50,000-points/surface lattice (~18,000 fronts, ~500,000 springs) the
numpy path's per-front Python calls and its sparse products with their
temporaries, not the arithmetic, bound much of every Newton step.  Here each
is one compiled pass (``cache=True``: compiled once per checkout into
``__pycache__``, ~25 s for every specialisation).  They are used only for
problems of at least ``compiled.KERNELS_MIN_UNKNOWNS`` unknowns
(:func:`umbrella.solve.compiled.kernels_for`), so the shipped study's small jobs
never pay numba's import (~0.4 s).

* Spring terms (:func:`spring_gradient`, :func:`spring_energy_change_terms`,
  :func:`spring_hessian_data`, :func:`spring_pattern`) for
  :class:`umbrella.model.energy.Springs`: the numpy expressions' operations in
  their order, so the same values to the bit.
* Symbolic analysis (:func:`etree_counts`, :func:`front_boundaries`,
  :func:`assembly_map`) for :class:`umbrella.solve.cholesky.CholeskyAnalysis`: the
  same integer arrays as the numpy/SuperLU path.
* Factorisation (:func:`factor_fronts`, with :func:`assemble_front`): the
  front loop, calling ``dpotrf``/``dtrsm``/``dsyrk`` through scipy's Cython
  BLAS/LAPACK addresses with the numpy path's arguments; the factor is
  bit-identical to the numpy path's.
* :func:`solve_packed`: the forward and backward substitution over all
  fronts of a factor, on its two flat arrays.  Its sums run in another order
  than BLAS's (``fastmath``: vectorised reductions; BLAS ``trsv`` for the
  large diagonal blocks), so it agrees with the BLAS loop to rounding; in
  single precision it is a preconditioner, whose accuracy PCG's
  double-precision iteration decides.

(``tests/test_kernels.py`` checks every claim of sameness.)
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import get_cython_function_address, intrinsic

_JIT = dict(cache=True, boundscheck=False, nogil=True)


@intrinsic
def _fortran_call(typingctx, addr, args):
    """Call the Fortran routine at address ``addr`` (an integer) with pointer arguments ``args``
    (a tuple of integers): the address is an argument, not a constant, so the calling function
    can be cached (numba refuses to cache a ctypes function pointer baked into the code)."""
    if not isinstance(args, types.UniTuple):
        return None

    def codegen(context, builder, signature, llargs):
        faddr, tup = llargs
        voidptr = ir.IntType(8).as_pointer()
        n = len(signature.args[1])
        fn = builder.inttoptr(faddr, ir.FunctionType(ir.VoidType(), [voidptr] * n).as_pointer())
        builder.call(fn, [builder.inttoptr(builder.extract_value(tup, k), voidptr) for k in range(n)])
        return context.get_dummy_value()

    return types.void(addr, args), codegen


# dpotrf, dtrsm, dsyrk of the LAPACK/BLAS scipy links (its f2py wrappers call the same ones)
LAPACK = np.array([get_cython_function_address("scipy.linalg.cython_lapack", "dpotrf"),
                   get_cython_function_address("scipy.linalg.cython_blas", "dtrsm"),
                   get_cython_function_address("scipy.linalg.cython_blas", "dsyrk")], np.int64)
# strsv, dtrsv: the triangular solves of the large diagonal blocks
TRSV = np.array([get_cython_function_address("scipy.linalg.cython_blas", "strsv"),
                 get_cython_function_address("scipy.linalg.cython_blas", "dtrsv")], np.int64)
# from this many unknowns on, a diagonal block's solves are BLAS calls (blocked: several times
# faster than the loops below on the ~100 largest fronts)
TRSV_MIN = 64


@numba.njit(**_JIT)
def _addr(a):
    """The address of array ``a``'s first element, as an int64."""
    return np.int64(a.ctypes.data)


@numba.njit(**_JIT)
def _alive(*arrays):
    """A use of ``arrays`` (call it last): numba frees an array after its last use, and passing
    its address to Fortran (:func:`_addr`) is none."""
    return len(arrays)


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
def _diagonal_solve(trsv, L, y, n, transpose, chars, ints):
    """``y <- L^-1 y`` (``L^-T y`` if ``transpose``) for the column-major lower triangle of ``L``
    (``n x n``): by BLAS ``trsv`` (its address) from :data:`TRSV_MIN` unknowns on, else by the
    loops above.  ``chars`` holds "L", "N", "T" and ``ints`` two int32 (n, 1) for the Fortran
    call; the caller owns both, so they live through it."""
    if n >= TRSV_MIN:
        ints[0] = n
        c, i = _addr(chars), _addr(ints)
        _fortran_call(trsv, (c, c + 2 if transpose else c + 1, c + 1, i, _addr(L), i, _addr(y), i + 4))
    elif transpose:
        _lower_t_solve(L, y, n)
    else:
        _lower_solve(L, y, n)


@numba.njit(fastmath=True, **_JIT)
def solve_packed(y, lo, ns, nb, o11, o21, ob, B, L11, L21, trsv):
    """``y <- (L L^T)^-1 y`` in elimination order, in place.

    Front ``f`` eliminates unknowns ``lo[f]:lo[f] + ns[f]``; its boundary is
    ``B[ob[f]:ob[f + 1]]`` (``nb[f]`` unknowns); its diagonal block (``ns x ns``)
    is ``L11[o11[f]:o11[f + 1]]`` and its off-diagonal block (``nb x ns``)
    ``L21[o21[f]:o21[f + 1]]``, both column-major
    (:meth:`umbrella.solve.cholesky.CholeskyAnalysis.packed_index` and a factor's
    flat arrays).  Diagonal blocks of at least :data:`TRSV_MIN` unknowns are
    solved by BLAS (``trsv``: :data:`TRSV`), the others by the loops here.
    """
    nf = lo.shape[0]
    t = np.empty(max(nb.max(), 1), y.dtype)
    ybuf = np.empty(max(ns.max(), 1), y.dtype)
    chars = np.array([76, 78, 84], np.int8)  # L, N, T
    ints = np.array([0, 1], np.int32)  # n, incx
    fn = trsv[0] if y.itemsize == 4 else trsv[1]
    for f in range(nf):
        s0, n, m = lo[f], ns[f], nb[f]
        ys = ybuf[:n]
        ys[:] = y[s0:s0 + n]
        _diagonal_solve(fn, L11[o11[f]:o11[f + 1]], ys, n, False, chars, ints)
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
        _diagonal_solve(fn, L11[o11[f]:o11[f + 1]], ys, n, True, chars, ints)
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
def factor_fronts(lapack, work, ns, nb, own, data, bounds, ch_ptr, ch_idx, ext, ob, stack, st_off,
                  flat11, o11, flat21, o21, single11, single21):
    """A whole multifrontal factorisation in one call: per front :func:`assemble_front`, then
    ``dpotrf`` on its diagonal block, ``dtrsm`` on the rows below and ``dsyrk`` into its update
    on the stack -- the numpy path's calls with the same arguments, so the same factor to the
    bit -- and a float32 copy of its blocks into ``single11``/``single21`` while they are in
    cache (a separate pass over the 0.4 GB factor cost ~0.1 s at 50,000 points/surface).
    ``lapack``: :data:`LAPACK`.  Returns -1, or the first front whose diagonal block is not
    positive definite."""
    chars = np.array([76, 82, 84, 78], np.int8)  # L, R, T, N
    c_l = _addr(chars)
    c_r, c_t, c_n = c_l + 1, c_l + 2, c_l + 3
    ints = np.zeros(3, np.int32)  # ns, nb, info
    i_s = _addr(ints)
    i_b, info = i_s + 4, i_s + 8
    one_m1 = np.array([1.0, -1.0])
    d1 = _addr(one_m1)
    dm1 = d1 + 8
    p11, p21, pst = _addr(flat11), _addr(flat21), _addr(stack)
    for f in range(ns.shape[0]):
        assemble_front(f, work, ns, nb, own, data, bounds, ch_ptr, ch_idx, ext, ob, stack, st_off,
                       flat11, o11, flat21, o21)
        ints[0], ints[1], ints[2] = ns[f], nb[f], 0
        L = p11 + 8 * o11[f]
        _fortran_call(lapack[0], (c_l, i_s, L, i_s, info))  # dpotrf('L', ns, L, ns, info)
        if ints[2] != 0:
            _alive(chars, ints, one_m1)
            return f
        if nb[f]:
            X = p21 + 8 * o21[f]
            # X <- X L^-T: dtrsm('R', 'L', 'T', 'N', nb, ns, 1, L, ns, X, nb)
            _fortran_call(lapack[1], (c_r, c_l, c_t, c_n, i_b, i_s, d1, L, i_s, X, i_b))
            # U <- U - X X^T (lower): dsyrk('L', 'N', nb, ns, -1, X, nb, 1, U, nb)
            _fortran_call(lapack[2], (c_l, c_n, i_b, i_s, dm1, X, i_b, d1, pst + 8 * st_off[f], i_b))
        for k in range(o11[f], o11[f + 1]):
            single11[k] = flat11[k]
        for k in range(o21[f], o21[f + 1]):
            single21[k] = flat21[k]
    _alive(chars, ints, one_m1)
    return -1


@numba.njit(**_JIT)
def assembly_map(indptr, indices, ipos, owner, block, lo, hi, size, ob, B):
    """``(src, flat, bounds, ok)``: the map of :meth:`umbrella.solve.cholesky.CholeskyAnalysis._assembly_map`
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


# ------------------------------------------------------------------ spring terms
# One pass over the springs instead of numpy's sparse products and temporaries
# (:class:`umbrella.model.energy.Springs` calls these from the same threshold on).
# Each does the same floating-point operations in the same order as the numpy
# expression it replaces -- ``np.linalg.norm(d, axis=1)`` sums ``(d0 d0 + d1 d1)
# + d2 d2``, ``np.einsum("ij,ij->i", a, b)`` sums ``(a0 b0 + a2 b2) + a1 b1``, a
# sparse product adds a point's springs in increasing order from 0 -- so the
# results are the numpy path's to the bit (``tests/test_kernels.py``).


@numba.njit(**_JIT)
def spring_gradient(x, i, j, rest, k, floor):
    """Gradient (n, 3) of ``sum_s k_s / 2 (|x_i - x_j| - L_s)^2``; springs no longer than
    ``floor`` have no direction and no force (:meth:`umbrella.model.energy.Springs.gradient`)."""
    g = np.zeros(x.shape)
    for s in range(i.shape[0]):
        p, q = i[s], j[s]
        d0, d1, d2 = x[p, 0] - x[q, 0], x[p, 1] - x[q, 1], x[p, 2] - x[q, 2]
        l = math.sqrt((d0 * d0 + d2 * d2) + d1 * d1)
        c = 0.0 if l <= floor[s] else k[s] * (1.0 - rest[s] / l)
        f0, f1, f2 = c * d0, c * d1, c * d2
        g[p, 0] += f0
        g[p, 1] += f1
        g[p, 2] += f2
        g[q, 0] -= f0
        g[q, 1] -= f1
        g[q, 2] -= f2
    return g


@numba.njit(**_JIT)
def spring_energy_change_terms(x0, x1, i, j, rest):
    """Per spring ``(l1 - l0)(l1 + l0 - 2 L)``, with ``l1 - l0`` from the displacement
    (:meth:`umbrella.model.energy.Springs.energy_change` sums ``k``-weighted halves of them)."""
    w = np.empty(i.shape[0])
    for s in range(i.shape[0]):
        p, q = i[s], j[s]
        a0, a1, a2 = x0[p, 0] - x0[q, 0], x0[p, 1] - x0[q, 1], x0[p, 2] - x0[q, 2]
        e0 = (x1[p, 0] - x0[p, 0]) - (x1[q, 0] - x0[q, 0])
        e1 = (x1[p, 1] - x0[p, 1]) - (x1[q, 1] - x0[q, 1])
        e2 = (x1[p, 2] - x0[p, 2]) - (x1[q, 2] - x0[q, 2])
        b0, b1, b2 = a0 + e0, a1 + e1, a2 + e2
        l0 = math.sqrt((a0 * a0 + a1 * a1) + a2 * a2)
        l1 = math.sqrt((b0 * b0 + b1 * b1) + b2 * b2)
        sm = l0 + l1
        if sm > 0:
            dl = ((e0 * (2.0 * a0 + e0) + e2 * (2.0 * a2 + e2)) + e1 * (2.0 * a1 + e1)) / sm
        else:
            dl = 0.0
        w[s] = dl * (sm - 2.0 * rest[s])
    return w


@numba.njit(**_JIT)
def spring_hessian_data(x, projected, inc_ptr, inc_other, inc_rest, inc_k, inc_floor, inc_off, diag_base,
                        row_len, data):
    """Adds to ``data`` (zeros: ``np.zeros``' pages come lazily, numba's are written at once) the CSR data of the spring Hessian on :class:`umbrella.model.energy.HessianPattern`'s pattern.

    A spring's block ``K = k[(1 - L/l) I + (L/l) n n^T]`` (transverse part
    clamped at 0 when ``projected``; 0 when ``l <= floor``) goes into its
    (ii, jj) point blocks and, negated, into (ij, ji).  Point block row by row,
    computing each spring's block once per end (the same bits either way:
    ``n -> -n`` leaves ``n n^T`` exact): point ``p``'s springs are the entries
    ``e`` in ``inc_ptr[p]:inc_ptr[p + 1]``, in increasing spring order, with
    other end ``inc_other[e]`` and rest length, stiffness and floor
    ``inc_rest[e]``, ``inc_k[e]``, ``inc_floor[e]``; its diagonal block starts
    at CSR slot ``diag_base[p]``, the block shared with ``inc_other[e]`` at
    ``inc_off[e]``, and entry ``(a, c)`` of a block lies ``3 row_len[p] a + c``
    further.  Reads and writes stay local, against the scattered writes of a
    pass in spring order (3-4x slower at 50,000 points/surface).
    """
    for p in range(inc_ptr.shape[0] - 1):
        w = 3 * row_len[p]
        dg = diag_base[p]
        xp0, xp1, xp2 = x[p, 0], x[p, 1], x[p, 2]
        for e in range(inc_ptr[p], inc_ptr[p + 1]):
            q = inc_other[e]
            d0, d1, d2 = xp0 - x[q, 0], xp1 - x[q, 1], xp2 - x[q, 2]
            l = math.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
            ks = inc_k[e]
            if l > inc_floor[e]:
                n0, n1, n2 = d0 / l, d1 / l, d2 / l
                a = 1.0 - inc_rest[e] / l
                if projected:
                    a = max(a, 0.0)
                along = ks * (1.0 - a)
            else:
                n0 = n1 = n2 = a = along = 0.0
            ka = ks * a
            b0, b1, b2 = along * n0, along * n1, along * n2
            K = ((n0 * b0 + ka, n0 * b1, n0 * b2),
                 (n1 * b0, n1 * b1 + ka, n1 * b2),
                 (n2 * b0, n2 * b1, n2 * b2 + ka))
            od = inc_off[e]
            for r in range(3):
                Kr = K[r]
                for c in range(3):
                    data[dg + w * r + c] += Kr[c]
                    data[od + w * r + c] -= Kr[c]
    return data


@numba.njit(**_JIT)
def spring_pattern(i, j, n):
    """The CSR pattern of :class:`umbrella.model.energy.HessianPattern` and its per-point arrays, in two
    passes: ``(indices, indptr, inc_ptr, inc_spring, inc_other, inc_off, diag_base, row_len)``.

    A point's block row holds the point itself and its springs' other ends, in
    increasing order; the CSR layout is numpy's build's (rows of a block row
    side by side, three entries per block), so both give the same matrix.
    """
    m = i.shape[0]
    inc_ptr = np.zeros(n + 1, np.int64)
    for s in range(m):
        inc_ptr[i[s] + 1] += 1
        inc_ptr[j[s] + 1] += 1
    for p in range(n):
        inc_ptr[p + 1] += inc_ptr[p]
    fill = inc_ptr[:n].copy()
    inc_spring = np.empty(2 * m, np.int64)
    inc_other = np.empty(2 * m, np.int64)
    for s in range(m):  # in increasing spring order per point
        for p, q in ((i[s], j[s]), (j[s], i[s])):
            e = fill[p]
            fill[p] += 1
            inc_spring[e] = s
            inc_other[e] = q
    # block rows: sorted distinct column points
    row_len = np.zeros(n, np.int64)
    cols = np.empty(2 * m + n, np.int64)
    bptr = np.zeros(n + 1, np.int64)
    for p in range(n):
        a, b = inc_ptr[p], inc_ptr[p + 1]
        c0 = bptr[p]
        if b > a:
            nbr = np.sort(np.concatenate((inc_other[a:b], np.array([p]))))
            k = 0
            for t in range(nbr.shape[0]):
                if t == 0 or nbr[t] != nbr[t - 1]:
                    cols[c0 + k] = nbr[t]
                    k += 1
            row_len[p] = k
        bptr[p + 1] = c0 + row_len[p]
    nb = bptr[n]
    indices = np.empty(9 * nb, np.int64)
    indptr = np.empty(3 * n + 1, np.int64)
    diag_base = np.full(n, -1, np.int64)
    inc_off = np.empty(2 * m, np.int64)
    for p in range(n):
        c0, L = bptr[p], row_len[p]
        for a in range(3):
            r0 = 9 * c0 + 3 * L * a
            indptr[3 * p + a] = r0
            for t in range(L):
                for c in range(3):
                    indices[r0 + 3 * t + c] = 3 * cols[c0 + t] + c
        row = cols[c0:c0 + L]
        if L:
            diag_base[p] = 9 * c0 + 3 * np.searchsorted(row, p)
        for e in range(inc_ptr[p], inc_ptr[p + 1]):
            inc_off[e] = 9 * c0 + 3 * np.searchsorted(row, inc_other[e])
    indptr[3 * n] = 9 * nb
    return indices, indptr, inc_ptr, inc_spring, inc_other, inc_off, diag_base, row_len


# ------------------------------------------------------------------ symbolic analysis


@numba.njit(**_JIT)
def etree_counts(indptr, indices, order):
    """Elimination tree and column counts of the graph (CSR, symmetric) eliminated in ``order``.

    Returns ``(parent, cc)`` in elimination positions: ``parent[j]`` the first
    sub-diagonal row of column ``j`` of the Cholesky factor (-1 for a root),
    ``cc[j]`` its number of sub-diagonal entries -- what the numpy path reads
    off SuperLU's factor of the graph's Laplacian (an M-matrix: no
    cancellation, so the filled pattern is the symbolic one).  Liu's
    algorithm with path compression for the tree, then every row's subtree
    (its entries' paths up the tree) for the counts: ``O(nnz(L))``.
    """
    n = order.shape[0]
    pos = np.empty(n, np.int64)
    for k in range(n):
        pos[order[k]] = k
    parent = np.full(n, -1, np.int64)
    anc = np.full(n, -1, np.int64)
    for k in range(n):
        v = order[k]
        for e in range(indptr[v], indptr[v + 1]):
            r = pos[indices[e]]
            while r != -1 and r < k:
                t = anc[r]
                anc[r] = k
                if t == -1:
                    parent[r] = k
                r = t
    cc = np.zeros(n, np.int64)
    mark = np.full(n, -1, np.int64)
    for k in range(n):
        mark[k] = k
        v = order[k]
        for e in range(indptr[v], indptr[v + 1]):
            r = pos[indices[e]]
            if r >= k:
                continue
            while mark[r] != k:  # L[k, r] != 0, and so on up the tree
                cc[r] += 1
                mark[r] = k
                r = parent[r]
    return parent, cc


@numba.njit(**_JIT)
def front_boundaries(indptr, indices, starts, parent, ch_ptr, ch_idx):
    """Every front's boundary and its place in the parent front, in points (elimination positions).

    Front ``f`` eliminates points ``starts[f]:starts[f + 1]`` of the graph
    ``(indptr, indices)`` (CSR, in elimination order); its boundary is the
    sorted set of later points coupled to them or in its children's
    (``ch_idx[ch_ptr[f]:ch_ptr[f + 1]]``) boundaries.  Returns ``(bptr,
    bnd, loc, ok)``: front ``f``'s boundary ``bnd[bptr[f]:bptr[f + 1]]`` and
    where each of its points sits in its parent's front (``loc``, aligned:
    position among the parent's eliminated points, then its boundary);
    ``ok`` is False when a boundary point lies outside the parent's front.
    """
    nf = starts.shape[0] - 1
    n = starts[nf]
    mark = np.full(n, -1, np.int64)
    bptr = np.zeros(nf + 1, np.int64)
    bnd = np.empty(max(n, 16), np.int64)
    tmp = np.empty(n, np.int64)
    for f in range(nf):
        lo, hi = starts[f], starts[f + 1]
        k = 0
        for e in range(indptr[lo], indptr[hi]):
            v = indices[e]
            if v >= hi and mark[v] != f:
                mark[v] = f
                tmp[k] = v
                k += 1
        for q in range(ch_ptr[f], ch_ptr[f + 1]):
            c = ch_idx[q]
            for e in range(bptr[c], bptr[c + 1]):
                v = bnd[e]
                if v >= hi and mark[v] != f:
                    mark[v] = f
                    tmp[k] = v
                    k += 1
        b0 = bptr[f]
        if b0 + k > bnd.shape[0]:
            grown = np.empty(max(2 * bnd.shape[0], b0 + k), np.int64)
            grown[:b0] = bnd[:b0]
            bnd = grown
        bnd[b0:b0 + k] = np.sort(tmp[:k])
        bptr[f + 1] = b0 + k
    loc = np.empty(bptr[nf], np.int64)
    for f in range(nf):
        p = parent[f]
        if p < 0:
            if bptr[f + 1] > bptr[f]:
                return bptr, bnd[:bptr[nf]], loc, False
            continue
        lo, hi = starts[p], starts[p + 1]
        pb = bnd[bptr[p]:bptr[p + 1]]
        for e in range(bptr[f], bptr[f + 1]):
            v = bnd[e]
            if v < lo:
                return bptr, bnd[:bptr[nf]], loc, False
            if v < hi:
                loc[e] = v - lo
            else:
                t = np.searchsorted(pb, v)
                if t >= pb.shape[0] or pb[t] != v:
                    return bptr, bnd[:bptr[nf]], loc, False
                loc[e] = hi - lo + t
    return bptr, bnd[:bptr[nf]], loc, True
