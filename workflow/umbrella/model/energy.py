"""Energy terms as pure functions of positions: energy, gradient, Hessian.

In the style of JAX-MD, a term is a small frozen object whose methods are
pure functions of the positions ``x`` (n, 3).  A :class:`Model` is a list of
terms plus an optional set of pinned points; solvers only ever call
``energy``, ``gradient``, ``hessian`` and ``energy_change`` on it, so a scene
pays only for the terms it contains.

Springs: ``E = sum_s k_s / 2 (|x_i - x_j| - L_s)^2`` (Hookean, as in
TopoSPAM).  Forces are ``F = -grad E``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from umbrella.solve import structure_cache
from umbrella.solve.compiled import kernels_for
from umbrella.solve.linalg import block_matrix, point_dofs

# Springs shorter than this (relative to their rest length, or absolutely
# when the rest length is 0) have no defined direction: their force and the
# transverse part of their Hessian are set to 0 instead of dividing by ~0.
_TINY = 1e-12


def _index_dtype(nnz):
    """The index dtype scipy picks for ``nnz`` entries: every assembled matrix then shares the
    pattern's index arrays instead of converting a copy."""
    return np.int32 if nnz < np.iinfo(np.int32).max else np.int64


def _positions(x):
    """``x`` as the C-contiguous float64 (n, 3) array the compiled loops take."""
    return np.ascontiguousarray(x, dtype=np.float64)


def _incidence(i, j, n):
    m = len(i)
    rows = np.repeat(np.arange(m), 2)
    cols = np.stack([i, j], axis=1).ravel()
    vals = np.tile([1.0, -1.0], m)
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, n))


@dataclass(frozen=True, eq=False)
class HessianPattern:
    """Fixed CSR sparsity of the 3n x 3n Hessian of a pair term.

    Each pair contributes four 3x3 blocks (ii, jj, ij, ji) = (K, K, -K, -K);
    a point's block row holds the point and its pairs' other ends, in
    increasing order.  Two builds of the same pattern, for two assemblies
    that give the same matrix to the bit (``tests/test_kernels.py``):

    * numpy (:meth:`build` without kernels): assembly is one sparse product.
      ``rowsum`` (+-1, 4 entries per row of every pair's K) sums row ``a`` of
      the pairs' blocks into row ``a`` of the Hessian's point blocks, its rows
      ordered so that the product, flattened, is the CSR data; each entry is
      summed over its pairs in increasing pair order, from 0.
    * compiled (with :mod:`umbrella.solve.kernels`): ``inc_ptr``, ``inc_spring``,
      ``inc_other``, ``inc_off``, ``diag_base`` and ``row_len`` place the
      same entries point block row by row for
      :func:`umbrella.solve.kernels.spring_hessian_data` (which documents them),
      every entry getting the same pairs' terms in the same order; built in
      one compiled pass (:func:`umbrella.solve.kernels.spring_pattern`: ~0.1 s
      against ~1 s at 50,000 points/surface).
    """

    n: int
    indices: np.ndarray
    indptr: np.ndarray
    rowsum: sp.csr_matrix | None = None  # (3 blocks, 3m): CSR data = (rowsum @ K.reshape(3m, 3)).ravel()
    inc_ptr: np.ndarray | None = None  # (n + 1,) point p's pairs: inc_spring[inc_ptr[p]:inc_ptr[p + 1]]
    inc_spring: np.ndarray | None = None  # (2m,) in increasing order per point
    inc_other: np.ndarray | None = None  # (2m,) the pair's other point
    inc_off: np.ndarray | None = None  # (2m,) CSR slot of entry (0, 0) of the block (p, other end)
    diag_base: np.ndarray | None = None  # (n,) CSR slot of entry (0, 0) of the block (p, p); -1 without pairs
    row_len: np.ndarray | None = None  # (n,) point blocks in each block row

    @classmethod
    def build(cls, i, j, n, kernels=None):
        """Pattern of the pairs ``(i, j)``, for the numpy assembly or, given :mod:`umbrella.solve.kernels`,
        the compiled one."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        m = len(i)
        if kernels is not None:
            indices, indptr, *per_point = kernels.spring_pattern(i, j, n)
            idx = _index_dtype(len(indices))
            return cls(n, indices.astype(idx), indptr.astype(idx), None, *per_point)
        # point blocks of every pair in the order ii, jj, ij, ji
        key = np.stack([i * n + i, j * n + j, i * n + j, j * n + i], axis=1).ravel()
        blocks, inv = np.unique(key, return_inverse=True)
        nb = len(blocks)
        bi, bj = blocks // n, blocks % n
        bptr = np.concatenate([[0], np.cumsum(np.bincount(bi, minlength=n))])
        per_row = np.diff(bptr)  # blocks in each block row
        t = np.arange(nb) - bptr[bi]  # position of the block in its block row
        a = np.arange(3)
        # CSR slot of entry (a, c) of block b: row 3*bi + a holds its row's blocks in column order
        slot_b = (9 * bptr[bi][:, None, None] + 3 * per_row[bi][:, None, None] * a[None, :, None]
                  + 3 * t[:, None, None] + a[None, None, :])
        idx = _index_dtype(9 * nb)
        indices = np.empty(9 * nb, dtype=idx)
        indices[slot_b.ravel()] = np.broadcast_to(3 * bj[:, None, None] + a[None, None, :], slot_b.shape).ravel()
        indptr = np.append((9 * bptr[:-1][:, None] + 3 * per_row[:, None] * a[None, :]).ravel(), 9 * nb)
        # row (a) of block b is CSR row 3 bi + a from its block's position on:
        # slot_b[b, a, 0] / 3 numbers these rows in CSR data order
        brow = slot_b[:, :, 0] // 3  # (blocks, 3)
        # column 3 s + a (row a of pair s's K) has 4 entries, row a of its ii, jj,
        # ij, ji blocks: built as CSC, transposed into CSR, whose rows come out in
        # increasing pair order
        rows = brow[inv.reshape(m, 4)].transpose(0, 2, 1).reshape(-1)  # (pair, a, block)
        sign = np.tile(np.array([1.0, 1.0, -1.0, -1.0]), 3 * m)
        ridx = _index_dtype(max(3 * nb, 12 * m))
        rowsum = sp.csc_matrix((sign, rows.astype(ridx), np.arange(0, 12 * m + 1, 4, dtype=ridx)),
                               shape=(3 * nb, 3 * m)).tocsr()
        return cls(n, indices, indptr.astype(idx), rowsum)

    def assemble(self, blocks):
        """CSR matrix from per-pair 3x3 blocks ``K`` (m,3,3): [[K,-K],[-K,K]]."""
        K = np.ascontiguousarray(blocks, dtype=float).reshape(-1, 3)
        return self.matrix((self.rowsum @ K).ravel())

    def matrix(self, data):
        """The CSR matrix with this pattern and ``data``."""
        N = 3 * self.n
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(N, N))


@dataclass(frozen=True, eq=False)
class Springs:
    """Hookean springs between points ``i`` and ``j`` with rest lengths and stiffnesses."""

    i: np.ndarray
    j: np.ndarray
    rest: np.ndarray
    k: np.ndarray
    n: int
    D: sp.csr_matrix = field(repr=False)
    #: where the Hessian pattern is kept across runs (:class:`umbrella.solve.structure_cache.StructureCache`)
    cache: object = field(default=None, repr=False, compare=False)

    @classmethod
    def create(cls, i, j, rest, k, n, cache=None):
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        rest = np.asarray(rest, dtype=float)
        k = np.broadcast_to(np.asarray(k, dtype=float), rest.shape).copy()
        if not (len(i) == len(j) == len(rest)):
            raise ValueError("springs: i, j and rest must have the same length")
        if len(i) and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) >= n):
            raise ValueError("springs: endpoint index out of range")
        if np.any(i == j):
            raise ValueError("springs: a spring connects a point to itself")
        if not (np.all(np.isfinite(rest)) and np.all(rest >= 0)):
            raise ValueError("springs: rest lengths must be finite and >= 0")
        if not (np.all(np.isfinite(k)) and np.all(k >= 0)):
            raise ValueError("springs: stiffnesses must be finite and >= 0")
        return cls(i=i, j=j, rest=rest, k=k, n=n, D=_incidence(i, j, n), cache=cache)

    @property
    def pattern(self) -> HessianPattern:
        p = self.__dict__.get("_pattern")
        if p is None:
            # the same springs in every run of a mesh: one pattern per warm worker
            kern = self._kernels
            p = structure_cache.get_or_build(
                self.cache,
                lambda: ("hessian_pattern", self.n, kern is not None, structure_cache.array_key(self.i, self.j)),
                lambda: HessianPattern.build(self.i, self.j, self.n, kern))
            object.__setattr__(self, "_pattern", p)
        return p

    @property
    def _kernels(self):
        """:mod:`umbrella.solve.kernels` for a large lattice (:func:`umbrella.solve.compiled.kernels_for`), else
        None: ``gradient``, ``energy_change`` and ``hessian`` are then one compiled pass over the
        springs, the numpy expressions' values to the bit."""
        if "_kernels_" not in self.__dict__:
            object.__setattr__(self, "_kernels_", kernels_for(3 * self.n))
        return self.__dict__["_kernels_"]

    def _per_end(self, pat):
        """Rest lengths, stiffnesses and floors in the pattern's per-point order of spring ends."""
        v = self.__dict__.get("_per_end_")
        if v is None:
            s = pat.inc_spring
            v = (self.rest[s], self.k[s], self._floor[s])
            object.__setattr__(self, "_per_end_", v)
        return v

    def lengths(self, x):
        return np.linalg.norm(self.D @ x, axis=1)

    def energy(self, x):
        d = self.lengths(x) - self.rest
        return 0.5 * float(np.dot(self.k, d * d))

    def gradient(self, x):
        if self._kernels is not None:
            return self._kernels.spring_gradient(_positions(x), self.i, self.j, self.rest, self.k, self._floor)
        dx = self.D @ x
        l = np.sqrt(np.einsum("ij,ij->i", dx, dx))
        with np.errstate(divide="ignore", invalid="ignore"):
            coef = self.k * (1.0 - self.rest / l)
        coef[l <= self._floor] = 0.0
        return self._DT @ (coef[:, None] * dx)

    @property
    def _floor(self):
        f = self.__dict__.get("_floor_")
        if f is None:
            f = _TINY * np.maximum(self.rest, 1.0)
            object.__setattr__(self, "_floor_", f)
        return f

    @property
    def _DT(self):
        t = self.__dict__.get("_DT_")
        if t is None:
            t = self.D.T.tocsr()
            object.__setattr__(self, "_DT_", t)
        return t

    def energy_change(self, x0, x1):
        """``E(x1) - E(x0)`` computed without cancellation.

        ``(l1 - L)^2 - (l0 - L)^2 = (l1 - l0)(l1 + l0 - 2L)`` with
        ``l1 - l0 = e.(2 d0 + e) / (l1 + l0)`` and ``e = D (x1 - x0)`` formed
        from the (exactly representable) displacement, so energy decreases
        far below ``eps * E`` -- those of the last Newton steps -- are
        resolved instead of drowning in the round-off of E itself.
        """
        if self._kernels is not None:
            w = self._kernels.spring_energy_change_terms(_positions(x0), _positions(x1), self.i, self.j, self.rest)
            return 0.5 * float(np.dot(self.k, w))
        d0 = self.D @ x0
        e = self.D @ (np.asarray(x1) - np.asarray(x0))
        l0 = np.linalg.norm(d0, axis=1)
        l1 = np.linalg.norm(d0 + e, axis=1)
        s = l0 + l1
        dl = np.where(s > 0, np.einsum("ij,ij->i", e, 2.0 * d0 + e) / np.where(s > 0, s, 1.0), 0.0)
        return 0.5 * float(np.dot(self.k, dl * (s - 2.0 * self.rest)))

    def hessian_blocks(self, x, projected=False, which=None):
        """Per-spring 3x3 blocks ``k[(1 - L/l) I + (L/l) n n^T]`` (of the springs ``which``: an
        index array, default all).

        ``projected=True`` clamps the transverse eigenvalue ``k(1 - L/l)`` at 0
        (compressed springs), giving a positive semi-definite block.
        """
        if which is None:
            dx, rest, k = self.D @ x, self.rest, self.k
        else:
            x = np.asarray(x, float)
            dx, rest, k = x[self.i[which]] - x[self.j[which]], self.rest[which], self.k[which]
        l = np.linalg.norm(dx, axis=1)
        ok = l > _TINY * np.maximum(rest, 1.0)
        ls = np.where(ok, l, 1.0)
        nrm = dx / ls[:, None]
        nrm[~ok] = 0.0
        a = np.where(ok, 1.0 - rest / ls, 0.0)   # transverse eigenvalue / k
        if projected:
            a = np.maximum(a, 0.0)
        # block = k [a I + (1 - a) n n^T]; for l -> 0 use k n n^T with n = 0 -> 0
        along = k * np.where(ok, 1.0 - a, 0.0)
        out = nrm[:, :, None] * (along[:, None] * nrm)[:, None, :]
        d3 = np.arange(3)
        out[:, d3, d3] += (k * a)[:, None]
        return out

    def hessian_on(self, x, points, projected=False):
        """The Hessian's block on ``points`` (sorted ids; 3m x 3m CSR, point-major), from the
        springs with an end among them only -- what a few hundred wall points cost, not the
        lattice (the Newton solver's wall steps)."""
        points = np.asarray(points, np.int64)
        loc = np.full(self.n, -1, np.int64)
        loc[points] = np.arange(len(points))
        li, lj = loc[self.i], loc[self.j]
        which = np.flatnonzero((li >= 0) | (lj >= 0))
        B = self.hessian_blocks(x, projected, which)
        li, lj = li[which], lj[which]
        both = (li >= 0) & (lj >= 0)
        # diagonal blocks at every end on the points, -B between two such ends
        rows = np.concatenate([li[li >= 0], lj[lj >= 0], li[both], lj[both]])
        cols = np.concatenate([li[li >= 0], lj[lj >= 0], lj[both], li[both]])
        vals = np.concatenate([B[li >= 0], B[lj >= 0], -B[both], -B[both]])
        return block_matrix(rows, cols, vals, len(points))

    def hessian(self, x, projected=False):
        pat = self.pattern
        if self._kernels is not None:
            return pat.matrix(self._kernels.spring_hessian_data(
                _positions(x), bool(projected), pat.inc_ptr, pat.inc_other, *self._per_end(pat), pat.inc_off,
                pat.diag_base, pat.row_len, np.zeros(len(pat.indices))))
        return pat.assemble(self.hessian_blocks(x, projected))

    def max_relative_step(self, x, d):
        """max over springs of |change of x_i - x_j| / |x_i - x_j| for a step d."""
        l = self.lengths(x)
        return float(np.max(np.linalg.norm(self.D @ d, axis=1) / np.maximum(l, _TINY))) if len(l) else 0.0


@dataclass(eq=False)
class Model:
    """Sum of energy terms, with optionally pinned (fixed) points.

    Every term provides ``energy(x)``, ``gradient(x)`` (n,3), ``hessian(x)``
    (3n x 3n sparse, a new matrix on every call: the solver adds its shift to
    it in place) and ``energy_change(x0, x1)``.  ``pinned`` is a boolean
    mask of points whose gradient is zeroed and which solvers never move.
    ``calls`` counts evaluations per term kind (used to prove that an inactive
    effect costs nothing).
    """

    terms: list
    n: int
    pinned: np.ndarray | None = None
    calls: dict = field(default_factory=dict)

    def _count(self, what):
        self.calls[what] = self.calls.get(what, 0) + 1

    @property
    def free(self):
        return None if self.pinned is None or not self.pinned.any() else ~self.pinned

    def energy(self, x):
        self._count("energy")
        return float(sum(t.energy(x) for t in self.terms))

    def gradient(self, x):
        self._count("gradient")
        g = np.zeros((self.n, 3))
        for t in self.terms:
            g += t.gradient(x)
        if self.free is not None:
            g[self.pinned] = 0.0
        return g

    def energy_change(self, x0, x1):
        self._count("energy_change")
        return float(sum(t.energy_change(x0, x1) for t in self.terms))

    def hessian(self, x, projected=False, curvature=None):
        """The sum of the terms' Hessians (``projected``: each made positive semi-definite).

        ``curvature`` (None: each term's default) goes to the terms that take it (those with
        ``curvatures``, which refuse a name they do not have): a barrier contact's 'clamped',
        'exact' or 'secant' pair curvature (:meth:`umbrella.model.contact.BarrierContact.hessian`)."""
        self._count("hessian")
        H = None
        for t in self.terms:
            h = (t.hessian(x, projected=projected, curvature=curvature)
                 if curvature is not None and hasattr(t, "curvatures")
                 else t.hessian(x, projected=projected))
            H = h if H is None else H + h
        return H

    def hessian_on(self, x, points, projected=False):
        """The sum of the terms' Hessian blocks on ``points`` (sorted ids, 3m x 3m): a term's own
        ``hessian_on`` where it has one (the springs), else its Hessian's rows and columns there."""
        points = np.asarray(points, np.int64)
        dof = point_dofs(points)
        H = None
        for t in self.terms:
            h = (t.hessian_on(x, points, projected=projected) if hasattr(t, "hessian_on")
                 else sp.csr_matrix(t.hessian(x, projected=projected))[dof][:, dof])
            H = h if H is None else H + h
        return H.tocsr()

    def max_relative_step(self, x, d):
        """Largest relative change of a spring vector under step ``d`` (0 if no springs)."""
        vals = [t.max_relative_step(x, d) for t in self.terms if hasattr(t, "max_relative_step")]
        return max(vals) if vals else 0.0

    @property
    def step_limit(self):
        """``limit(x, d)``: the largest fraction of step ``d`` from ``x`` that the terms allow
        (continuous collision detection of a barrier contact), or None when no term caps steps
        -- the solvers then run exactly as without it."""
        caps = [t.max_step for t in self.terms if hasattr(t, "max_step")]
        if not caps:
            return None
        return lambda x, d: min(float(c(x, d)) for c in caps)

    @property
    def wall_points(self):
        """Point ids (sorted) of the terms' walls -- where a barrier contact's stiff nonlinearity
        lives (:attr:`umbrella.model.contact.BarrierContact.wall_points`) -- or None when no term
        has one; the Newton solver's wall steps move them alone."""
        walls = [t.wall_points for t in self.terms if hasattr(t, "wall_points")]
        if not walls:
            return None
        return np.unique(np.concatenate([np.asarray(w, np.int64) for w in walls]))

    @property
    def wall_faces(self):
        """The face label of each of :attr:`wall_points` (a barrier contact's
        :attr:`umbrella.model.contact.BarrierContact.wall_faces`; labels of different terms kept
        apart), or None when no term has a wall."""
        walls = [(np.asarray(t.wall_points, np.int64), np.asarray(t.wall_faces, np.int64))
                 for t in self.terms if hasattr(t, "wall_points")]
        if not walls:
            return None
        pts = np.concatenate([w for w, _ in walls])
        lab = np.concatenate([2 * k + (f > 0) for k, (_, f) in enumerate(walls)])
        _, first = np.unique(pts, return_index=True)
        return lab[first]

    def wall_active(self, x):
        """Whether a term with a wall acts at ``x`` (a barrier pair within reach)."""
        return any(t.active(x) for t in self.terms if hasattr(t, "wall_points"))

    def term_names(self):
        return [type(t).__name__ for t in self.terms]
