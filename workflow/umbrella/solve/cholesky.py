"""Sparse Cholesky factorisation, supernodal and multifrontal, in numpy/scipy.

The Hessian of a spring lattice is sparse with the mesh as its graph.  The
sparse LU that scipy ships (SuperLU) factorises it with level-2 BLAS and
spent 75-90 % of a Newton relaxation there; a multifrontal Cholesky does the
same elimination as dense ``dpotrf`` / ``dtrsm`` / ``dsyrk`` calls (LAPACK and
level-3 BLAS) on the fronts of the elimination tree, which is what CHOLMOD
does -- written here with numpy and scipy.linalg only, the project's stack.

Symbolic analysis (:class:`CholeskyAnalysis`), once per sparsity pattern:
the fill-reducing ordering is METIS nested dissection (pymetis; ``ordering=
"mmd"``: SuperLU's multiple minimum degree, the earlier default, 32 % more
factorisation flops at 50,000 points/surface) on the point graph (not on the
3n unknowns: the three coordinates of a point stay together); the
elimination tree and column counts come from the filled pattern of SuperLU's
factor of the point Laplacian in that order; the tree is postordered, chains with nested
structure become supernodes, and small subtrees and short chains are
amalgamated into dense fronts (a few explicit zeros for far fewer Python
calls).  A front eliminates a contiguous range of unknowns; its boundary is
the set of later unknowns coupled to them in the filled graph.

Numeric factorisation (:meth:`CholeskyAnalysis.factor`) assembles every front
from the matrix entries it owns and its children's Schur complements
(extend-add), factors the leading block with ``dpotrf`` and passes the Schur
complement up.  Only lower triangles are read, so only they are zeroed and
extended-added for the large fronts (:func:`_extend_add`).  ``dpotrf`` fails exactly when
a leading minor is not positive, so a completed factorisation *proves* the
matrix positive definite (to rounding), and an indefinite matrix is reported
(``None``) at the first front that is not -- usually after a fraction of the
work.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import depth_first_order as _dfs
from scipy.linalg.blas import dsyrk as _syrk
from scipy.linalg.blas import dtrsm as _trsm
from scipy.linalg.blas import dtrsv as _trsv
from scipy.linalg.blas import strsv as _strsv
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.sparse.linalg import splu as _splu

from umbrella.solve.compiled import kernels_for

__all__ = ["CholeskyAnalysis", "Factor", "node_graph"]

# default (leaf, relax) of CholeskyAnalysis without / with the compiled loops
AMALGAMATION = {False: (32, 16), True: (8, 4)}


def _potrf_in_place(L):
    """``dpotrf`` on the Fortran float64 block ``L`` in place (f2py's overwrite); ``info``."""
    out, info = _potrf(L, lower=1, clean=0, overwrite_a=1)
    if out is not L:  # f2py copied after all: keep the result where the factor expects it
        L[...] = out
    return info


def _trsm_in_place(L, X):
    """``X <- X L^-T`` (``dtrsm``) on the Fortran float64 block ``X`` in place."""
    out = _trsm(1.0, L, X, side=1, lower=1, trans_a=1, overwrite_b=1)
    if out is not X:
        X[...] = out


def _postorder(parent):
    """A postorder of the forest ``parent`` (-1: root); children keep their relative order.

    The reverse of a preorder that visits children (and roots) in reverse
    order: scipy's depth-first search, in C, on the forest with its nodes
    relabelled ``n - 1 - v`` under a virtual root ``n``.
    """
    n = len(parent)
    lab = n - 1 - np.arange(n)
    src = np.where(parent >= 0, lab[np.maximum(parent, 0)], n)
    G = sp.csr_matrix((np.ones(n, np.int8), (src, lab)), shape=(n + 1, n + 1))
    pre = _dfs(G, n, directed=True, return_predecessors=False)[1:]
    return (n - 1 - pre[::-1]).astype(np.int64)


def _stable_argsort(keys):
    """``np.argsort(keys, kind="stable")`` of non-negative integer keys, as a radix sort when they
    fit in 16 bits (numpy sorts those by radix: ~10x faster than merge sort on millions)."""
    if len(keys) and keys.max() < 2 ** 15:
        keys = keys.astype(np.int16)
    return np.argsort(keys, kind="stable")


def analysis_for(G, cache=None, **options):
    """``CholeskyAnalysis(G, **options)``, kept per graph in ``cache`` (a
    :class:`umbrella.solve.structure_cache.StructureCache`; built anew without one)."""
    from umbrella.solve import structure_cache

    G = sp.csr_matrix(G, dtype=bool)
    return structure_cache.get_or_build(
        cache,
        lambda: ("cholesky_analysis", G.shape, tuple(sorted(options.items())),
                 structure_cache.array_key(G.indptr, G.indices)),
        lambda: CholeskyAnalysis(G, **options))


def node_graph(A, block=3):
    """Point adjacency (CSR, boolean) of a matrix with ``block`` x ``block`` point blocks."""
    A = sp.csr_matrix(A)
    m = A.shape[0]
    if m % block:
        raise ValueError(f"matrix size {m} is not a multiple of the block size {block}")
    coo = A.tocoo()
    n = m // block
    G = sp.csr_matrix((np.ones(coo.nnz, bool), (coo.row // block, coo.col // block)), shape=(n, n))
    G = (G + G.T).tocsr()
    G.setdiag(False)
    G.eliminate_zeros()
    return G


# Fronts and child updates of at least _LOWER_MIN unknowns are zeroed and
# extended-added by their lower triangle only, in strips of _STRIP columns
# (potrf, trsm and syrk read nothing else); smaller ones whole, in one call.
_STRIP, _LOWER_MIN = 64, 256


def _zero_lower(Ff, m):
    """Zero the parent front ``Ff`` (column-major ``m x m``, flat) where it will be read."""
    if m < _LOWER_MIN:
        Ff.fill(0.0)
        return
    F = Ff.reshape((m, m), order="F")
    for j0 in range(0, m, _STRIP):
        F[j0:, j0:j0 + _STRIP] = 0.0


def _extend_add(Ff, m, loc, U):
    """Add a child's update ``U`` (column-major, lower triangle valid) into its parent front.

    ``Ff``: the parent front, column-major ``m x m`` and flat; ``loc``: the
    increasing positions of the child's boundary in it.  Only the lower
    triangle is read later, so a large update is added in column strips
    from the diagonal down -- half the scatter of the full square for a few
    more calls; a small one in one ``np.add.at`` (the fastest numpy scatter
    measured here).
    """
    nc = len(loc)
    if nc < _LOWER_MIN:
        np.add.at(Ff, (loc[:, None] * m + loc[None, :]).ravel(), U.ravel(order="F"))
        return
    UT = U.T  # row j: column j of U, contiguous
    lm = loc * m
    for j0 in range(0, nc, _STRIP):
        j1 = min(j0 + _STRIP, nc)
        np.add.at(Ff, (lm[j0:j1, None] + loc[None, j0:]).ravel(), UT[j0:j1, j0:].ravel())


ORDERINGS = ("mmd", "metis")


def metis_order(G):
    """METIS nested-dissection order of graph ``G`` (elimination position -> vertex), via pymetis."""
    import pymetis

    G = sp.csr_matrix(G)
    if G.diagonal().any():  # self-loops corrupt pymetis' memory (the process aborts): drop them
        C = G.tocoo()
        off = C.row != C.col
        G = sp.csr_matrix((C.data[off], (C.row[off], C.col[off])), shape=G.shape)
    G.sort_indices()
    perm, _iperm = pymetis.nested_dissection(pymetis.CSRAdjacency(G.indptr.astype(np.int64),
                                                                  G.indices.astype(np.int64)))
    return np.asarray(perm, dtype=np.int64)


class Factor:
    """A Cholesky factor ``P A P^T = L L^T`` stored front by front; ``solve(b)`` solves ``A x = b``.

    Its arrays go back to the analysis for the next factorisation when it is
    freed or released (:meth:`release`): views of them are valid only until then.
    """

    def __init__(self, analysis, flat11, flat21, single=None):
        self._an = analysis
        # every front's blocks, column-major, at the analysis' offsets (views: _L11, _L21);
        # given back to the analysis' pool when this factor is freed
        self._flat = (flat11, flat21)
        self._views = None
        # float32 copy of the factor: made with it by the compiled factorisation, else by the
        # first single-precision solve
        self._single = single
        self._single_blocks = None

    def _front_views(self):
        """``(L11, L21)``: every front's diagonal block (lower triangle valid) and off-diagonal
        block, as column-major views of the flat arrays (made on first use: the compiled path's
        solves never need them)."""
        if self._views is None:
            self._views = self._blocks(*self._flat)
        return self._views

    _L11 = property(lambda self: self._front_views()[0])
    _L21 = property(lambda self: self._front_views()[1])

    def __del__(self):
        if getattr(self, "_an", None) is not None:  # (not if __init__ failed)
            self.release()

    def release(self):
        """Give every block (float64 and the float32 copy) back to the analysis for its next
        factorisation; after this every solve raises.  For a factor that a newer one replaces:
        the next factorisation reuses its pages instead of mapping new ones (0.74 GB at 50,000
        points/surface, whose first touch costs ~1.5-2 s on a VM: docs/performance.md)."""
        an = self._an
        if self._flat is not None:
            an._give_back(self._flat)
        if self._single is not None:
            an._give_back(self._single)
        self._flat = self._views = self._single = self._single_blocks = None

    def _blocks(self, flat11, flat21):
        """Every front's diagonal and off-diagonal block, as column-major views of the flat arrays."""
        an = self._an
        o11, o21 = an._o11, an._o21
        return ([flat11[o11[f]:o11[f + 1]].reshape((k, k), order="F") for f, k in enumerate(an._ns)],
                [flat21[o21[f]:o21[f + 1]].reshape((m, k), order="F")
                 for f, (k, m) in enumerate(zip(an._ns, an._nb))])

    def solve(self, b, single=False):
        """``x`` with ``A x = b`` (forward then backward substitution, front by front).

        ``single=True`` does the substitutions with a float32 copy of the
        factor (made once): about a quarter faster, since a solve is bound
        by reading the factor, but only ~1e-2 accurate on the ill-conditioned
        Newton matrices -- for use as a preconditioner, where the iteration
        in double precision decides the accuracy (the PCG iteration counts
        are the same as with the double-precision factor).
        """
        fronts = self._an.fronts
        perm = self._an.perm
        kern = self._an.kernels
        if self._flat is None and (not single or self._single is None):
            raise RuntimeError("this factor was released (Factor.release): its pages belong to a newer factor")
        if single and self._single is None:
            self._single = self._an._take(np.float32)
            for a, src in zip(self._single, self._flat):
                a[...] = src
        if kern is not None:
            # all fronts in one compiled call
            flat11, flat21 = self._single if single else self._flat
            y = np.asarray(b, dtype=np.float32 if single else np.float64)[perm]
            kern.solve_packed(y, *self._an.packed_index(), flat11, flat21, kern.TRSV)
            x = np.empty(len(y))
            x[perm] = y
            return x
        if single:
            if self._single_blocks is None:
                self._single_blocks = self._blocks(*self._single)
            (L11, L21), trsv, dt = self._single_blocks, _strsv, np.float32
        else:
            L11, L21, trsv, dt = self._L11, self._L21, _trsv, np.float64
        y = np.asarray(b, dtype=dt)[perm]  # elimination order (a copy)
        # in place: the triangular solves overwrite their slice of y, the
        # updates go straight into it (this loop's calls are what a solve
        # of the many small fronts costs)
        for (lo, hi, bidx), L, X in zip(fronts, L11, L21):
            ys = trsv(L, y[lo:hi], lower=1, overwrite_x=1)
            if len(bidx):
                y[bidx] -= X @ ys
        for (lo, hi, bidx), L, X in zip(reversed(fronts), reversed(L11), reversed(L21)):
            rhs = y[lo:hi]
            if len(bidx):
                rhs -= X.T @ y[bidx]
            trsv(L, rhs, lower=1, trans=1, overwrite_x=1)
        x = np.empty(len(y))
        x[perm] = y
        return x

    @property
    def nnz(self):
        """Stored entries of L (lower triangles of the diagonal blocks + the off-diagonal blocks)."""
        ns, nb = self._an._ns, self._an._nb
        return int(np.sum(ns * (ns + 1) // 2 + ns * nb))


class CholeskyAnalysis:
    """Symbolic Cholesky analysis of one sparsity graph; :meth:`factor` does the numbers.

    ``G``: point adjacency (n x n, symmetric pattern); ``block``: unknowns
    per point (matrices are ``block*n`` square, point-major); ``leaf``:
    subtrees of the elimination tree with at most this many points become
    one dense front; ``relax``: a supernode is merged into its parent while
    the two have at most this many points together.  The defaults
    (``AMALGAMATION``) were chosen by timing on the umbrella meshes: (32, 16)
    at 2,000-16,000 points/surface with the numpy/BLAS loops, (8, 4) at
    50,000 with the compiled ones (16 % less fill, the same flops).
    ``ordering``: ``"metis"`` (nested dissection, default) or ``"mmd"``
    (minimum degree); docs/performance.md compares them.
    ``kernels``: run the symbolic analysis' loops, the factorisation and the
    solves as the compiled loops of :mod:`umbrella.solve.kernels` (True), as
    numpy/SuperLU/BLAS calls (False), or the former from
    ``compiled.KERNELS_MIN_UNKNOWNS`` unknowns on ("auto").  The fronts and the
    factor are the same either way, to the bit.
    """

    def __init__(self, G, block=3, leaf=None, relax=None, ordering="metis", kernels="auto"):
        G = sp.csr_matrix(G, dtype=bool)
        n = G.shape[0]
        if G.shape != (n, n):
            raise ValueError(f"graph must be square, got {G.shape}")
        self.n, self.block = n, block
        self.kernels = kernels_for(n * block, kernels)
        # amalgamation: fewer, larger fronts where each front costs Python calls;
        # with the compiled loops smaller fronts win (less fill: faster solves)
        dleaf, drelax = AMALGAMATION[self.kernels is not None]
        leaf = dleaf if leaf is None else leaf
        relax = drelax if relax is None else relax
        order, sizes, parent = _min_degree_tree(G, relax, leaf, ordering, self.kernels)
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        nf = len(sizes)
        children: list = [[] for _ in range(nf)]
        for f in range(nf):
            if parent[f] >= 0:
                children[parent[f]].append(f)
        # the same children as CSR (the compiled loops' form)
        self._ch_ptr = np.concatenate([[0], np.cumsum([len(c) for c in children])]).astype(np.int64)
        self._ch_idx = np.fromiter((c for cs in children for c in cs), np.int64, int(self._ch_ptr[-1]))
        # graph in elimination order: the rows of front f are a contiguous slice
        Gp = G[order][:, order].tocsr()
        k = block
        ar = np.arange(k)
        if self.kernels is not None:  # boundaries and their places in the parents, compiled
            bptr, bpts, loc, ok = self.kernels.front_boundaries(
                Gp.indptr, Gp.indices, starts, np.asarray(parent, np.int64), self._ch_ptr, self._ch_idx)
            if not ok:
                raise RuntimeError("symbolic analysis: a front's boundary is not inside its parent's front")
            bnd = [bpts[bptr[f]:bptr[f + 1]] for f in range(nf)]
            ext = (k * loc[:, None] + ar).ravel()
            extend = [ext[k * bptr[f]:k * bptr[f + 1]] if parent[f] >= 0 else None for f in range(nf)]
        else:
            bnd = _front_boundaries(Gp, starts, children)
        self.perm = (k * order[:, None] + ar).ravel()  # elimination position -> unknown
        self.owner = np.repeat(np.arange(nf), sizes)  # point position -> front
        self.children = children
        self.fronts = []  # (lo, hi, boundary positions) in unknowns
        for f in range(nf):
            self.fronts.append((int(k * starts[f]), int(k * starts[f + 1]),
                                (k * bnd[f][:, None] + ar).ravel()))
        # per front: first eliminated unknown, unknowns eliminated, boundary unknowns
        self._lo = k * starts[:-1]
        self._ns = k * np.asarray(sizes, dtype=np.int64)
        self._nb = k * np.fromiter((len(bf) for bf in bnd), np.int64, nf)
        # where each front's boundary sits inside its parent's front
        self._extend = extend if self.kernels is not None else self._extend_positions(parent)
        self._max_front = int((self._ns + self._nb).max(initial=0))
        # offsets of every front's diagonal block (ns x ns) and off-diagonal block
        # (nb x ns) in a factor's two flat arrays
        self._o11 = np.concatenate([[0], np.cumsum(self._ns * self._ns)])
        self._o21 = np.concatenate([[0], np.cumsum(self._ns * self._nb)])
        self._map_key = None
        self._packed = None
        self._plan = None
        self._pool: dict = {}  # dtype -> [a freed factor's (flat11, flat21)]

    def _extend_positions(self, parent):
        """Per front, where its boundary unknowns sit in its parent's front (None for a root)."""
        extend = [None] * len(self.fronts)
        for f, p in enumerate(parent):
            if p < 0:
                continue
            lo, hi, pb = self.fronts[p]
            b = self.fronts[f][2]
            own = b < hi
            loc = np.empty(len(b), dtype=np.int64)
            loc[own] = b[own] - lo
            loc[~own] = (hi - lo) + np.searchsorted(pb, b[~own])
            full = np.concatenate([np.arange(lo, hi), pb])
            if np.any(loc >= len(full)) or not np.array_equal(full[loc], b):
                raise RuntimeError("symbolic analysis: a front's boundary is not inside its parent's front")
            extend[f] = loc
        return extend

    def _take(self, dtype=np.float64):
        """A pair of flat arrays for a factor's blocks: a freed factor's (their pages already
        mapped: fresh ones cost up to ~0.9 s of page faults per factorisation at 50,000
        points/surface), else new ones."""
        pool = self._pool.get(np.dtype(dtype))
        if pool:
            return pool.pop()
        return np.empty(int(self._o11[-1]), dtype), np.empty(int(self._o21[-1]), dtype)

    def _give_back(self, pair):
        """Keep ``pair`` (a freed factor's flat arrays) for the next factorisation; at most one per dtype."""
        pool = self._pool.setdefault(pair[0].dtype, [])
        if not pool:
            pool.append(pair)

    def packed_index(self):
        """``(lo, ns, nb, o11, o21, ob, B)``: the fronts as the arrays :func:`umbrella.solve.kernels.solve_packed`
        takes before a factor's two flat arrays (made once)."""
        if self._packed is None:
            ob = np.concatenate([[0], np.cumsum(self._nb)])
            B = np.concatenate([f[2] for f in self.fronts] + [np.zeros(0, np.int64)]).astype(np.int64)
            self._packed = (np.asarray(self._lo, np.int64), self._ns, self._nb, self._o11, self._o21, ob, B)
        return self._packed

    def front_sizes(self):
        """``(eliminated, boundary)`` unknowns of every front."""
        return np.stack([self._ns, self._nb], axis=1)

    def flops(self):
        """Floating-point operations of one factorisation (potrf + trsm + syrk)."""
        s, b = self.front_sizes().T.astype(float)
        return float(np.sum(s ** 3 / 3 + s * s * b + s * b * b))

    # ------------------------------------------------------------- assembly map
    def _assembly_map(self, A):
        """Entries of ``A`` (CSR) that each front owns, and their flat positions in it.

        Cached for the last pattern seen; raises ``ValueError`` if an entry
        lies outside the analysed filled graph.
        """
        key = self._map_key
        if key is not None and np.array_equal(key[0], A.indptr) and np.array_equal(key[1], A.indices):
            return self._map
        ipos = np.empty(A.shape[0], dtype=np.int64)
        ipos[self.perm] = np.arange(A.shape[0])  # unknown -> elimination position
        lo, hi, size = self._lo, self._lo + self._ns, self._ns + self._nb
        if self.kernels is not None:  # the same map in one compiled pass
            ob, B = self.packed_index()[5:7]
            *m, ok = self.kernels.assembly_map(A.indptr, A.indices, ipos, self.owner, self.block,
                                               lo, hi, size, ob, B)
            if not ok:
                raise ValueError("matrix pattern is not covered by the symbolic analysis")
        else:
            m = self._numpy_map(A, ipos, lo, hi, size)
        self._map = tuple(m)
        self._map_key = (A.indptr.copy(), A.indices.copy())
        return self._map

    def _numpy_map(self, A, ipos, lo, hi, size):
        """:meth:`_assembly_map`'s ``(src, flat, bounds)`` with numpy (smaller analyses)."""
        coo = A.tocoo()
        r, c = ipos[coo.row], ipos[coo.col]
        low = r >= c  # lower triangle in elimination order
        src = np.flatnonzero(low)
        r, c = r[low], c[low]
        f = self.owner[c // self.block]  # the column is eliminated first
        lr = r - lo[f]
        # rows in a front's boundary: look them up front by front (grouped once)
        out = np.flatnonzero(r >= hi[f])
        out = out[_stable_argsort(f[out])]
        fo = f[out]
        cuts = np.flatnonzero(np.diff(fo)) + 1
        for sel in np.split(out, cuts) if len(out) else []:
            ff = f[sel[0]]
            b = self.fronts[ff][2]
            j = np.searchsorted(b, r[sel])
            if np.any(j >= len(b)) or np.any(b[np.minimum(j, len(b) - 1)] != r[sel]):
                raise ValueError("matrix pattern is not covered by the symbolic analysis")
            lr[sel] = (hi[ff] - lo[ff]) + j
        flat = (c - lo[f]) * size[f] + lr  # column-major position of (row, col)
        o = _stable_argsort(f)
        bounds = np.searchsorted(f[o], np.arange(len(self.fronts) + 1))
        return src[o], flat[o], bounds

    def covers(self, A):
        """Whether the pattern of ``A`` lies inside this analysis' filled graph."""
        try:
            self._assembly_map(sp.csr_matrix(A))
            return True
        except ValueError:
            return False

    # -------------------------------------------------------------- numeric
    def factor(self, A):
        """Cholesky factor of symmetric ``A`` (CSR/CSC, only its lower triangle is read),
        or ``None`` if ``A`` is not (numerically) positive definite."""
        A = sp.csr_matrix(A)
        m_all = self.n * self.block
        if A.shape != (m_all, m_all):
            raise ValueError(f"matrix shape {A.shape} does not match the analysis ({m_all} unknowns)")
        src, flat, bounds = self._assembly_map(A)
        data = A.data[src]
        if not np.all(np.isfinite(data)):
            return None
        if self.kernels is not None:
            return self._factor_compiled(src, flat, bounds, data)
        flat11, flat21 = self._take()
        o11, o21 = self._o11, self._o21
        updates: dict = {}
        # one workspace for every front: potrf and trsm work on copies of its
        # blocks in the factor's arrays, syrk returns a new update, so it can be reused
        work = np.zeros(self._max_front ** 2)  # stale upper triangles stay finite
        for f, (lo, hi, b) in enumerate(self.fronts):
            ns = hi - lo
            m = ns + len(b)
            Ff = work[: m * m]
            F = Ff.reshape((m, m), order="F")
            _zero_lower(Ff, m)
            Ff[flat[bounds[f]:bounds[f + 1]]] = data[bounds[f]:bounds[f + 1]]
            for ch in self.children[f]:
                U = updates.pop(ch)
                if U is not None:
                    _extend_add(Ff, m, self._extend[ch], U)
            # the factor's blocks are computed in place in its flat arrays
            L = flat11[o11[f]:o11[f + 1]].reshape((ns, ns), order="F")
            L[...] = F[:ns, :ns]
            if _potrf_in_place(L) != 0:
                self._give_back((flat11, flat21))
                return None
            if len(b):
                # L21 = F21 L11^-T; Schur complement F22 - L21 L21^T (lower triangle)
                X = flat21[o21[f]:o21[f + 1]].reshape((len(b), ns), order="F")
                X[...] = F[ns:, :ns]
                _trsm_in_place(L, X)
                updates[f] = _syrk(-1.0, X, beta=1.0, c=F[ns:, ns:], lower=1, overwrite_c=0)
            else:
                updates[f] = None
        return Factor(self, flat11, flat21)

    def _stack_plan(self):
        """The compiled path's arrays: every front's boundary positions in its parent (flat, at the
        boundary offsets), the boundary offsets, its update's offset on the update stack, the stack;
        fronts are a postorder, so a front's children are the top of the stack (checked).
        The stack is the analysis' own: one factorisation at a time per analysis (processes,
        not threads, run jobs here)."""
        if self._plan is None:
            nf = len(self.fronts)
            nb = self._nb
            ext = np.concatenate([e if e is not None else np.zeros(0, np.int64) for e in self._extend]
                                 + [np.zeros(0, np.int64)]).astype(np.int64)
            if len(ext) != int(nb.sum()):
                raise RuntimeError("symbolic analysis: a root front has a boundary")
            st_off = np.zeros(nf, np.int64)
            stack, top, size = [], 0, 0
            for f in range(nf):
                for c in reversed(self.children[f]):
                    if not stack or stack[-1] != c:
                        raise RuntimeError("symbolic analysis: fronts are not a postorder")
                    stack.pop()
                    top = st_off[c]
                st_off[f] = top
                top += int(nb[f]) ** 2
                size = max(size, top)
                stack.append(f)
            self._plan = (ext, self.packed_index()[5], st_off, np.empty(size))
        return self._plan

    def _factor_compiled(self, src, flat, bounds, data):
        """:meth:`factor` as one compiled call (:func:`umbrella.solve.kernels.factor_fronts`: the front
        assembly and the same LAPACK/BLAS calls, the updates on one stack): the numpy path's factor
        to the bit."""
        ext, ob, st_off, stack = self._stack_plan()
        flat11, flat21 = self._take()
        single = self._take(np.float32)  # the preconditioner's copy, made while each front is in cache
        work = np.zeros(self._max_front ** 2)
        kern = self.kernels
        bad = kern.factor_fronts(kern.LAPACK, work, self._ns, self._nb, flat, data, bounds, self._ch_ptr,
                                 self._ch_idx, ext, ob, stack, st_off, flat11, self._o11, flat21, self._o21,
                                 *single)
        if bad >= 0:
            self._give_back((flat11, flat21))
            self._give_back(single)
            return None
        return Factor(self, flat11, flat21, single)


def _front_boundaries(Gp, starts, children):
    """Per front, the sorted later points coupled to its points or in its children's boundaries
    (``Gp``: the point graph in elimination order; children come before their parent)."""
    bnd: list = [None] * len(children)
    for f in range(len(children)):
        lo, hi = starts[f], starts[f + 1]
        parts = [Gp.indices[Gp.indptr[lo]:Gp.indptr[hi]]] + [bnd[ch] for ch in children[f]]
        cand = np.unique(np.concatenate(parts))
        bnd[f] = cand[cand >= hi]
    return bnd


def _min_degree_tree(G, relax, leaf, ordering, kernels=None):
    """Fill-reducing ordering and supernodal elimination tree of graph ``G``.

    The ordering (``ordering``: ``"metis"`` nested dissection, or ``"mmd"``,
    SuperLU's multiple minimum degree on ``A + A^T``) is applied to the point
    graph's Laplacian + I (SPD, so no pivoting), which SuperLU factors;
    the filled pattern of that factor gives the elimination tree
    (parent of column j: first sub-diagonal entry) and the column
    counts (given ``kernels``, :func:`umbrella.solve.kernels.etree_counts` computes
    the same two from the graph for the METIS order).  The tree is postordered (same fill, every subtree a
    contiguous range); subtrees of at most ``leaf`` points become one
    front, chains with nested column structure become supernodes, and a
    supernode is merged into its parent while the two have at most
    ``relax`` points (dense fronts instead of many tiny ones).
    Returns ``(order, sizes, parent)`` with fronts in elimination order.
    """
    n = G.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    # the compiled tree and counts need no SuperLU factor (the METIS order is known first)
    from_graph = kernels is not None and ordering == "metis"
    deg = np.asarray(G.sum(axis=1)).ravel()
    M = None if from_graph else (sp.diags(deg + 1.0) - G.astype(float)).tocsc()
    if ordering == "mmd":
        lu = _splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        if not np.array_equal(lu.perm_r, lu.perm_c):
            raise RuntimeError("minimum-degree analysis pivoted off the diagonal")
        order = np.argsort(lu.perm_c)
    elif ordering == "metis":
        order = metis_order(G)
        if not from_graph:
            lu = _splu(M[order][:, order].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
            if not np.array_equal(lu.perm_r, np.arange(n)):
                raise RuntimeError("nested-dissection analysis pivoted off the diagonal")
    else:
        raise ValueError(f"ordering {ordering!r} is not accepted; accepted values: {', '.join(ORDERINGS)}")
    if from_graph:
        # the same tree and counts straight from the graph (~10x faster than SuperLU's factor)
        etree, cc = kernels.etree_counts(G.indptr, G.indices, order)
    else:
        L = lu.L.tocsc()
        L.sort_indices()  # column j: the unit diagonal first, then its sub-diagonal rows
        cc = np.diff(L.indptr) - 1  # sub-diagonal entries per column
        etree = np.where(cc > 0, L.indices[np.minimum(L.indptr[:-1] + 1, len(L.indices) - 1)], -1).astype(np.int64)
    # postorder the elimination tree (fill-equivalent): every subtree
    # becomes a contiguous range ending at its root
    post = _postorder(etree)
    new = np.empty(n, dtype=np.int64)
    new[post] = np.arange(n)
    order, cc = order[post], cc[post]
    etree = np.where(etree[post] >= 0, new[np.maximum(etree[post], 0)], -1)
    nchild = np.bincount(etree[etree >= 0], minlength=n)
    # subtrees of at most `leaf` points are eliminated as one dense front
    size = np.ones(n, dtype=np.int64)
    for v in range(n):  # children precede parents
        if etree[v] >= 0:
            size[etree[v]] += size[v]
    small = size <= leaf
    batch_root = small & ~np.where(etree >= 0, small[np.maximum(etree, 0)], False)
    j = np.arange(n - 1)
    cont = (etree[:-1] == j + 1) & (cc[:-1] == cc[1:] + 1) & (nchild[1:] == 1)
    # inside a small subtree: one front with its root
    cont |= small[:-1] & ~batch_root[:-1]
    start = np.concatenate([[0], np.flatnonzero(~cont) + 1])
    snode = np.repeat(np.arange(len(start)), np.diff(np.concatenate([start, [n]])))
    last = np.concatenate([start[1:], [n]]) - 1
    sparent = np.where(etree[last] >= 0, snode[np.maximum(etree[last], 0)], -1)
    # relaxed amalgamation: a supernode that ends where its parent starts
    # is merged into it while both together have <= relax points
    lo = start.copy()
    hi = np.concatenate([start[1:], [n]])
    alive = np.ones(len(start), bool)
    root = np.arange(len(start))
    for s_ in range(len(start)):
        p = sparent[s_]
        if p >= 0 and hi[s_] == lo[p] and (hi[p] - lo[s_]) <= relax:
            lo[p] = lo[s_]
            alive[s_] = False
            root[s_] = p
    # follow merges to the surviving front
    for s_ in range(len(start) - 1, -1, -1):
        root[s_] = root[root[s_]]
    keep = np.flatnonzero(alive)
    new_id = np.full(len(start), -1)
    new_id[keep] = np.arange(len(keep))
    par = sparent[keep]
    par = np.where(par >= 0, new_id[root[np.maximum(par, 0)]], -1)
    return order, (hi - lo)[keep], par
