"""Linear algebra of the implicit steps: the shifted free-DOF matrix and its solvers.

Every linear solve of a :func:`umbrella.solve.solvers.relax_newton` step works on
one matrix, ``H + shift I`` restricted to the free (unpinned) degrees of
freedom (:func:`shifted_free`), and returns ``solve(rhs (n,3)) -> (n,3)`` or
None (failed, not finite):

* :class:`ShiftedFactoriser` -- sparse Cholesky (:mod:`umbrella.solve.cholesky`,
  default) or SuperLU; says whether the matrix is positive definite;
* :func:`cg_solver` -- preconditioned conjugate gradients (:func:`pcg`),
  Jacobi or preconditioned by an earlier factorisation.

Timing hook.  The solver and these wrappers report their phases to a
``timer`` (default :data:`NO_TIMER`, which does nothing): ``timer.phase(name)``
is a context manager around one call of a phase ('assembly', 'analysis',
'factorisation', 'triangular_solve', 'cg', 'line_search', 'gradient',
'energy', 'wall': a contact wall's own steps, their line searches excepted); ``timer.factored(nnz)`` is told of every factorisation that
succeeded, ``nnz`` a callable giving its stored entries (evaluated only by
timers that want it).  :class:`umbrella.bench.timing.PhaseTimer` is one.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

PHASES = ("assembly", "analysis", "factorisation", "triangular_solve", "cg", "line_search", "gradient", "energy",
          "wall")


class NoTimer:
    """The default timer: every phase is a no-op context manager."""

    _null = contextlib.nullcontext()

    def phase(self, name):
        return self._null

    def factored(self, nnz):
        pass


NO_TIMER = NoTimer()


def _timed_calls(fn, timer, phase):
    """``fn`` with every call inside ``timer.phase(phase)`` (``fn`` itself when nothing times)."""
    if timer is NO_TIMER:
        return fn

    def call(*a, **k):
        with timer.phase(phase):
            return fn(*a, **k)

    return call


def free_index(n, pinned):
    """Boolean mask over the 3n DOFs of the points not ``pinned``, or None when none is pinned."""
    if pinned is None or not np.any(pinned):
        return None
    return np.repeat(~np.asarray(pinned, bool), 3)


def on_free_dofs(solve_free, free, n):
    """Lift a solver of free-DOF vectors to (n,3) arrays (pinned DOFs stay 0)."""

    def solve(rhs):
        r = np.asarray(rhs, float).ravel()
        out = solve_free(r if free is None else r[free])
        if out is None:
            return None
        if free is None:
            return out.reshape(n, 3)
        d = np.zeros(3 * n)
        d[free] = out
        return d.reshape(n, 3)

    return solve


def shifted_free(H, shift, free=None, overwrite=False):
    """``H + shift I`` restricted to the free DOFs (``free``: boolean over 3n, or None), as CSR.

    The shift goes in place on a copy when every diagonal entry is stored
    (the Hessian patterns store them), else through a sparse sum;
    ``overwrite=True`` (a Hessian assembled for this step alone) adds it to
    ``H``'s own values instead of a copy of them (at 50,000 points/surface
    the copy was 0.03 s of every step).  Every linear solve of a step
    (Jacobi PCG, PCG with an earlier factor, a factorisation) works on this
    one matrix.
    """
    H = sp.csr_matrix(H)
    N = H.shape[0]
    slots = _diagonal_slots(H)
    if slots is not None:
        # new values on the same (shared, read-only) index arrays
        A = sp.csr_matrix((H.data if overwrite else H.data.copy(), H.indices, H.indptr), shape=H.shape)
        A.data[slots] += shift
    else:
        A = (H + shift * sp.identity(N, format="csr")).tocsr()
    return A if free is None else A[free][:, free].tocsr()


_SLOTS: list = [None, None, None]  # key and index arrays of the last pattern seen, its diagonal slots


def _memory_key(*arrays):
    return tuple((a.__array_interface__["data"][0], a.shape, a.strides, a.dtype.str) for a in arrays)


def _diagonal_slots(H):
    """Positions of the diagonal entries in ``H.data`` (CSR), or None if one is not stored.

    Cached for the last pattern, keyed by the memory of its index arrays:
    the Hessian patterns share them between assemblies, and the cache holds
    them, so that memory cannot be reused for another pattern meanwhile.
    """
    key = _memory_key(H.indices, H.indptr)
    if _SLOTS[0] == key:
        return _SLOTS[2]
    N = H.shape[0]
    rows = np.repeat(np.arange(N, dtype=H.indices.dtype), np.diff(H.indptr))
    on_diag = np.flatnonzero(H.indices == rows)
    slots = on_diag if len(on_diag) == N and H.has_canonical_format else None
    _SLOTS[:] = [key, (H.indices, H.indptr), slots]
    return slots


def hessian_diagonal(H):
    """Diagonal of CSR ``H`` (through the cached diagonal slots when they exist)."""
    H = sp.csr_matrix(H)
    slots = _diagonal_slots(H)
    return H.data[slots] if slots is not None else H.diagonal()


def diagonal_scale(H):
    """Mean |diagonal| of ``H`` (1 if it is 0): the scale of the rigid-body shift floor."""
    return float(np.mean(np.abs(hessian_diagonal(H)))) or 1.0


def _finite_or_none(solve):
    """``solve`` returning None instead of a result with a NaN or inf."""

    def checked(r):
        out = solve(r)
        return out if np.all(np.isfinite(out)) else None

    return checked


def splu_symmetric(A):
    """SuperLU of ``A`` (CSC) in symmetric mode without pivoting, minimum-degree ordering on A + A^T.

    ``P A P^T = L U`` with ``U``'s diagonal the pivots of ``L D L^T``.
    Raises RuntimeError on an exactly singular pivot.
    """
    return spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))


def positive_pivots(lu):
    """Whether a :func:`splu_symmetric` factor proves its matrix positive definite: no pivoting
    off the diagonal and every pivot > 0."""
    return bool(np.all(lu.U.diagonal() > 0)) and np.array_equal(lu.perm_r, lu.perm_c)


def spd_splu(A):
    """:func:`splu_symmetric` of ``A`` (CSC) when it proves ``A`` positive definite, else None
    (an exactly singular pivot included)."""
    try:
        lu = splu_symmetric(A)
    except RuntimeError:  # exactly singular pivot
        return None
    return lu if positive_pivots(lu) else None


def point_dofs(points, block=3):
    """The unknowns of ``points`` in a point-major vector of ``block`` per point (point p: block*p ...)."""
    return (block * np.asarray(points, np.int64)[:, None] + np.arange(block)[None]).ravel()


def block_matrix(rows, cols, blocks, n_points, block=3):
    """The ``(block n_points)``-square CSR matrix summing ``block x block`` matrices ``blocks``
    (shape ``(..., block, block)``) at point rows ``rows`` and columns ``cols`` (integer arrays
    broadcasting to ``blocks.shape[:-2]``; point p's unknowns are block*p ...); duplicates add."""
    blocks = np.asarray(blocks, float)
    a = np.arange(block)
    r = block * np.asarray(rows, np.int64)[..., None, None] + a[:, None]
    c = block * np.asarray(cols, np.int64)[..., None, None] + a[None, :]
    r, c = np.broadcast_arrays(r, c)
    N = block * int(n_points)
    return sp.coo_matrix((blocks.ravel(), (r.ravel(), c.ravel())), shape=(N, N)).tocsr()


LINEAR_SOLVERS = ("cholesky", "superlu")


class ShiftedFactoriser:
    """Factorises ``H + shift I`` on the free DOFs (:func:`shifted_free`) and says whether it is
    positive definite.

    ``method='cholesky'`` (default): the multifrontal sparse Cholesky of
    :mod:`umbrella.solve.cholesky`; its symbolic analysis is done on the first
    call and kept for every later matrix with a pattern inside it (the
    Hessian's pattern is fixed by the springs and contact pairs), so each
    Newton step pays only the numeric factorisation.  A completed
    factorisation proves positive definiteness; a failed one stops at the
    first non-positive front.
    ``method='superlu'``: scipy's SuperLU in symmetric mode without pivoting
    (``P A P^T = L U``, ``U``'s diagonal the pivots of ``L D L^T``: all
    positive proves positive definiteness), the solver used before the
    Cholesky; kept for comparison in the benchmarks.
    Calling it on the shifted free-DOF matrix returns ``(solve,
    positive_definite)`` with ``solve(rhs (n,3)) -> (n,3)`` or ``None``.
    ``reserve``: a callable giving a boolean point graph (free-DOF points x
    points) that a *re*-analysis -- a matrix whose pattern left the analysed
    one -- adds to the new pattern, so that later patterns stay inside it (a
    barrier contact's pairs, which come and go between the walls' points:
    one re-analysis when the first pairs appear instead of one at every new
    pair).  The first analysis never uses it: a model whose pattern never
    changes factorises exactly as without it.  After a reserving analysis every
    matrix is factorised stored on the reserved pattern (:meth:`_padded`), so its
    entries are mapped to the fronts once, not at every new pair.
    """

    def __init__(self, method="cholesky", timer=NO_TIMER, reserve=None, cache=None):
        if method not in LINEAR_SOLVERS:
            raise ValueError(f"unknown linear_solver {method!r}; accepted: {', '.join(LINEAR_SOLVERS)}")
        self.method = method
        self.timer = timer
        self.cache = cache  # where analyses are kept across runs (structure_cache), or None
        self.reserve = reserve
        self.analysis = None
        self.n_analyses = 0
        self.last = None  # free-DOF preconditioner of the last factorisation if it was positive definite (Cholesky: single precision)
        self._factor = None  # the Cholesky factor behind ``last``
        self._pattern = None  # the reserved pattern every later matrix is padded to (_Pattern), once one was

    def __call__(self, A, free, n):
        timer = self.timer
        if self.method == "superlu":
            solve, pd, raw = _superlu_shifted(A.tocsc(), free, n, timer)
            if pd:
                self.last = raw
            return solve, pd
        from umbrella.solve.cholesky import analysis_for, node_graph

        if self._factor is not None:
            # a new factorisation replaces the last one (a failed one is followed at once by the
            # projected Hessian's): it takes the old factor's pages, float64 and float32, and
            # until it succeeds there is no preconditioner to reuse
            self._factor.release()
            self._factor = self.last = None
        try:
            if self.analysis is None:
                raise ValueError("no analysis yet")
            with timer.phase("factorisation"):
                F = self.analysis.factor(self._padded(A))
        except ValueError:  # first call, or a pattern outside the analysed one
            graph = node_graph(A)
            if self.analysis is not None and self.reserve is not None:
                graph = (graph + self.reserve()).tocsr()   # the pairs to come stay inside
                graph.setdiag(False)
                graph.eliminate_zeros()
                self._pattern = _Pattern(graph)
            with timer.phase("analysis"):
                self.analysis = analysis_for(graph, cache=self.cache)
            self.n_analyses += 1
            with timer.phase("factorisation"):
                F = self.analysis.factor(self._padded(A))
        if F is None:
            return None, False
        timer.factored(lambda: F.nnz)
        self._factor = F
        self.last = _finite_or_none(lambda r: F.solve(r, single=True))
        return on_free_dofs(_finite_or_none(_timed_calls(F.solve, timer, "triangular_solve")), free, n), True

    def _padded(self, A):
        """``A`` stored on the reserved pattern (explicit zeros where it has no entry), so that
        every matrix of a contact solve has one pattern and the analysis maps its entries to the
        fronts once: :meth:`umbrella.solve.cholesky.CholeskyAnalysis.factor` recomputes that map
        for every new pattern, and the pairs change at nearly every factorisation of a contact
        solve (12 ms against 24 ms for the numeric factorisation at 2,000 points per surface, 60
        against 150 ms at 8,000; the embedding costs 1-3 ms and 3-11 ms).  ``A`` itself
        without a reserved pattern; the pattern grows by a pair outside it.  Values unchanged:
        the factor is bit for bit that of ``A``."""
        if self._pattern is None:
            return A
        P = self._pattern.embed(A)
        if P is None:  # a pair outside the reserve: the pattern grows by it (the analysis may still cover it)
            from umbrella.solve.cholesky import node_graph

            self._pattern = _Pattern(self._pattern.graph + node_graph(A))
            P = self._pattern.embed(A)
        return P


class _Pattern:
    """A point graph's pattern of full ``3 x 3`` blocks (diagonal blocks included) as CSR, and
    the embedding of a matrix whose pattern lies inside it."""

    def __init__(self, graph, block=3):
        self.graph = sp.csr_matrix(graph, dtype=bool)
        G = self.graph + sp.identity(graph.shape[0], dtype=bool, format="csr")
        P = sp.kron(G, np.ones((block, block), bool), format="csr")
        P.sort_indices()
        # each entry's position + 1, as values: an elementwise product with a matrix of ones on
        # another pattern reads off where that pattern's entries lie in this one
        self.place = sp.csr_matrix((np.arange(1.0, P.nnz + 1), P.indices, P.indptr), shape=P.shape)
        self._last = None  # the last embedded pattern (indptr, indices) and its entries' places
        self._data = None  # the values buffer of the embeddings

    def embed(self, A):
        """``A`` (CSR, this shape) with its values on this pattern (explicit zeros where ``A`` has
        no entry), or None if one of its entries lies outside it.  The result's values live in
        one buffer that the next embedding overwrites: it is for one factorisation."""
        A = sp.csr_matrix(A)
        if A.shape != self.place.shape:
            raise ValueError(f"matrix shape {A.shape} does not match the pattern's {self.place.shape}")
        if not A.has_canonical_format:   # sorted, one entry per place (what the product returns)
            A = A.copy()                 # (its index arrays may be a shared, read-only pattern's)
            A.sum_duplicates()
        last = self._last
        if last is not None and np.array_equal(last[0], A.indptr) and np.array_equal(last[1], A.indices):
            pos = last[2]
        else:
            ones = sp.csr_matrix((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape)
            at = ones.multiply(self.place).tocsr()
            if at.nnz != A.nnz:
                return None
            pos = at.data.astype(np.int64) - 1
            self._last = (A.indptr.copy(), A.indices.copy(), pos)
        # one buffer for every embedding (the padded matrix only lives for one factorisation): a
        # new one each time costs its page faults again (~10 ms at 8,000 points per surface)
        if self._data is None:
            self._data = np.zeros(self.place.nnz)
        else:
            self._data.fill(0.0)
        self._data[pos] = A.data
        return sp.csr_matrix((self._data, self.place.indices, self.place.indptr), shape=A.shape, copy=False)


def _superlu_shifted(A, free, n, timer=NO_TIMER):
    try:
        with timer.phase("factorisation"):
            lu = splu_symmetric(A)
    except RuntimeError:  # exactly singular pivot
        return None, False, None
    timer.factored(lambda: int(lu.L.nnz + lu.U.nnz))
    pd = positive_pivots(lu)
    raw = _finite_or_none(lu.solve)
    solve = _finite_or_none(_timed_calls(lu.solve, timer, "triangular_solve"))
    return on_free_dofs(solve, free, n), pd, raw


def gershgorin(H):
    """Upper bound on the largest eigenvalue of symmetric ``H`` (max abs row sum)."""
    if not H.shape[0]:
        return 0.0
    H = sp.csr_matrix(H)
    # abs(H).sum(axis=1)'s row sums (scipy: reduceat over the non-empty rows), a block of rows
    # at a time: abs(H) copies all of H (76 MB at 50,000 points/surface, new memory each call)
    ptr = H.indptr
    rows = np.flatnonzero(np.diff(ptr))
    best = 0.0
    for r in np.array_split(rows, max(1, len(rows) // 65536)) if len(rows) else ():
        lo = ptr[r[0]]
        best = max(best, float(np.add.reduceat(np.abs(H.data[lo:ptr[r[-1] + 1]]), ptr[r] - lo).max()))
    return best


def pcg(A, b, precond, rtol=1e-7, maxiter=200, truncate=False, stats=None):
    """Preconditioned conjugate gradients for SPD ``A``; ``precond(r) ~ A^-1 r``.

    Returns None on negative curvature (A not positive definite along a
    search direction), a failed preconditioner, or when ``maxiter`` is
    reached, so the caller falls back to a fresh factorisation.  With
    ``truncate=True`` negative curvature or ``maxiter`` return the last
    iterate instead (Steihaug: every CG iterate from 0 is a descent direction
    for ``b = -g``); negative curvature at the first direction returns that
    direction, ``M^-1 b``.  ``stats`` (a dict) receives the
    iteration count ``it``, whether the tolerance was met (``met``) and
    whether negative curvature stopped it (``curvature``; ``precond`` when it
    was the preconditioner's, ``r.M^-1 r <= 0``).
    """
    stats = {} if stats is None else stats
    stats.update(it=0, met=False, curvature=False, precond=False)
    x = np.zeros_like(b)
    r = b.copy()
    z = precond(r)
    if z is None:
        return None
    p = z.copy()
    rz = float(r @ z)
    bnorm = float(np.linalg.norm(b)) or 1.0
    for k in range(maxiter):
        Ap = A @ p
        pAp = float(p @ Ap)
        if not pAp > 0 or not rz > 0:
            stats["curvature"] = True
            stats["precond"] = not rz > 0   # the preconditioner, not A, was not positive definite
            if truncate and not k and rz > 0:
                # negative curvature along the first direction: the
                # preconditioned steepest-descent direction M^-1 b
                # (truncated Newton, Nocedal & Wright Alg. 7.1)
                return p.copy()
            return x if truncate and k else None
        a = rz / pAp
        x += a * p
        r_old = r.copy()
        r -= a * Ap
        stats["it"] = k + 1
        if np.linalg.norm(r) <= rtol * bnorm:
            stats["met"] = True
            return x
        if k == maxiter - 1:
            break  # no next direction needed: skip its preconditioner solve
        z = precond(r)
        if z is None:
            return None
        rz_new = float(r @ z)
        # Polak-Ribiere beta ("flexible" PCG): equal to Fletcher-Reeves'
        # rz_new / rz for a fixed preconditioner, and robust when it varies
        # slightly from call to call -- as a single-precision one does
        beta = float((r - r_old) @ z) / rz
        p = z + beta * p
        rz = rz_new
    return x if truncate else None


def wall_corrected(A, precond, dofs):
    """``precond`` (an earlier factorisation's solve) corrected by an exact solve of ``A``'s block
    on ``dofs`` (a barrier contact's wall): ``z = A_ww^-1 r_w``, then ``z += precond(r - A z)``,
    then ``z_w += A_ww^-1 (r - A z)_w`` -- symmetric multiplicative Schwarz, two levels.

    The contact pairs that appear or stiffen between factorisations are all in the wall's block,
    where the earlier factor knows nothing of them: PCG needed about one iteration per new stiff
    pair and ran into its cap, so every other step of a closing wound refactorised.  With the
    wall's block solved exactly (a sparse LU of a few hundred points per PCG solve) it converges
    in 3-7.  The result is symmetric; it is positive definite while the earlier factor is not
    softer than half the new matrix away from the wall (the Hessian changes little there between
    steps) -- a failure shows as ``r.z <= 0`` in :func:`pcg`, which then reports ``precond``.
    Returns ``precond`` itself when the block is not positive definite (or ``dofs`` is empty)."""
    if not len(dofs):
        return precond
    rows = sp.csr_matrix(A)[dofs]   # A is symmetric: its wall columns are rows.T
    lu = spd_splu(rows[:, dofs].tocsc())
    if lu is None:
        return precond
    cols = rows.T

    def corrected(r):
        zw = lu.solve(r[dofs])
        z = precond(r - cols @ zw)
        if z is None:
            return None
        z[dofs] += zw
        z[dofs] += lu.solve(r[dofs] - rows @ z)
        return z

    return corrected


def without_couplings(A, dofs, labels):
    """``A`` (symmetric CSR) without its entries between two of ``dofs`` whose ``labels`` differ:
    a barrier contact's pairs across the cut, between the points of one face and the wall of
    the other (``labels``: each wall DOF's face).  No spring joins the two faces of a cut, so
    what is left is the springs' Hessian with each face's own barrier blocks, on the springs'
    pattern: a factorisation of it needs no new symbolic analysis, and with the wall's block
    solved exactly (:func:`wall_corrected`) it preconditions ``A`` itself (PCG, 1-7 iterations
    at 2,000-8,000 points per surface; docs/benchmarks.md *Factor without the pairs*).
    Only rows and columns in ``dofs`` change; ``A`` itself is left as it is."""
    A = sp.csr_matrix(A)
    N = A.shape[0]
    dofs = np.asarray(dofs, np.int64)
    on = np.zeros(N, bool)
    on[dofs] = True
    lab = np.zeros(N, np.int64)
    lab[dofs] = labels
    lens = np.diff(A.indptr)[dofs]
    rows = np.repeat(dofs, lens)    # the entries of the rows in dofs: their rows and positions
    pos = np.repeat(A.indptr[dofs] - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
    cols = A.indices[pos]
    across = on[cols] & (lab[cols] != lab[rows])
    if not across.any():
        return A
    keep = np.ones(A.nnz, bool)
    keep[pos[across]] = False
    indptr = A.indptr.copy()
    indptr[1:] -= np.cumsum(np.bincount(rows[across], minlength=N))
    return sp.csr_matrix((A.data[keep], A.indices[keep], indptr), shape=A.shape)


def cg_solver(A, free, n, precond=None, maxiter=200, timer=NO_TIMER, **pcg_kw):
    """A ``solve`` like :class:`ShiftedFactoriser`'s, by PCG (:func:`pcg`; ``pcg_kw`` passed on).

    ``A`` is the shifted free-DOF matrix (:func:`shifted_free`); ``precond``
    acts on free-DOF vectors (default Jacobi).  Used for the
    well-conditioned early flow steps, and with an earlier step's Cholesky
    factor as preconditioner for the next systems (``reuse_factor``).
    Each call is one 'cg' phase of ``timer``.
    """
    if precond is None:
        dinv = 1.0 / A.diagonal()
        precond = lambda r: dinv * r  # noqa: E731

    run = _timed_calls(pcg, timer, "cg")
    return on_free_dofs(lambda r: run(A, r, precond, maxiter=maxiter, **pcg_kw), free, n)
