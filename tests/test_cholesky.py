"""The sparse Cholesky: exact against dense linear algebra, definiteness against eigenvalues,
and the Newton solver gives the same iterates with it as with SuperLU."""
import contextlib
import gc

import numpy as np
import pytest
import scipy.sparse as sp

from umbrella.solve.cholesky import CholeskyAnalysis, node_graph
from umbrella.model.energy import Model
from umbrella.solve.linalg import ShiftedFactoriser
from umbrella.solve.solvers import relax_newton


@contextlib.contextmanager
def analysis_defaults(**values):
    """``CholeskyAnalysis``'s keyword defaults set to ``values`` inside the block (the solvers
    build their analyses with the defaults)."""
    import inspect

    init = CholeskyAnalysis.__init__
    orig = init.__defaults__
    names = list(inspect.signature(init).parameters)[-len(orig):]
    init.__defaults__ = tuple(values.pop(k) if k in values else v for k, v in zip(names, orig))
    assert not values, f"not a keyword of CholeskyAnalysis: {sorted(values)}"
    try:
        yield
    finally:
        init.__defaults__ = orig


def _spring_hessian(mesh, shift=0.0, seed=0):
    """Hessian of the umbrella's springs at a randomly perturbed state (indefinite in general)."""
    from umbrella.study.run import positions, spring_term
    from umbrella.model.strain import StrainField

    x0 = positions(mesh)
    term = spring_term(mesh, StrainField.radial(0.8, 0.95, 1.0), 208.0)
    x = x0 + np.random.default_rng(seed).normal(scale=0.3, size=x0.shape)
    H = term.hessian(x)
    return (H + shift * sp.identity(H.shape[0])).tocsr(), term, x


def _random_block_spd(n, block, seed, density=0.02):
    """A random SPD matrix with a random point graph (several components when sparse)."""
    rng = np.random.default_rng(seed)
    G = sp.random(n, n, density=density, random_state=rng, format="coo")
    G = ((G + G.T) > 0).astype(float)
    B = sp.kron(G, np.ones((block, block))).tocsr()
    B.data[:] = rng.normal(size=B.nnz)
    B = B + B.T
    A = B @ B.T + sp.kron(sp.identity(n), np.eye(block)) * 0.5  # SPD, pattern of G^2
    return sp.csr_matrix(A)


@pytest.mark.parametrize("n,block,density,seed", [(1, 3, 1.0, 0), (7, 1, 0.3, 1), (60, 3, 0.05, 2),
                                                  (200, 3, 0.005, 3), (150, 2, 0.02, 4)])
def test_solve_matches_dense_on_random_spd(n, block, density, seed):
    A = _random_block_spd(n, block, seed, density)
    an = CholeskyAnalysis(node_graph(A, block), block=block)
    F = an.factor(A)
    assert F is not None
    b = np.random.default_rng(seed).normal(size=A.shape[0])
    x_ref = np.linalg.solve(A.toarray(), b)
    np.testing.assert_allclose(F.solve(b), x_ref, rtol=1e-9, atol=1e-9 * np.abs(x_ref).max())


@pytest.mark.parametrize("kernels", [False, True])
def test_single_precision_solve_is_a_float32_accurate_preconditioner(kernels):
    """``solve(single=True)`` uses a float32 copy of the factor: on a well-conditioned SPD matrix
    it agrees with the dense solution to float32 accuracy (cond * eps32), returns float64, and
    PCG preconditioned by it reaches the double-precision solution to its tolerance -- with
    the BLAS loop and with the compiled solve (umbrella.solve.kernels)."""
    from umbrella.solve.linalg import pcg

    A = _random_block_spd(120, 3, 5, 0.02)
    F = CholeskyAnalysis(node_graph(A), kernels=kernels).factor(A)
    b = np.random.default_rng(5).normal(size=A.shape[0])
    dense = A.toarray()
    x_ref = np.linalg.solve(dense, b)
    x32 = F.solve(b, single=True)
    assert x32.dtype == np.float64
    err = np.linalg.norm(x32 - x_ref) / np.linalg.norm(x_ref)
    eps32 = float(np.finfo(np.float32).eps)
    assert err <= 10 * np.linalg.cond(dense) * eps32
    assert err > 1e-12  # really computed in single precision
    st = {}
    x = pcg(A, b, lambda r: F.solve(r, single=True), rtol=1e-12, maxiter=50, stats=st)
    assert st["met"]
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10 * np.abs(x_ref).max())


def test_truncated_pcg_at_negative_curvature_returns_a_descent_direction():
    """Steihaug/truncated Newton: negative curvature along the first direction returns that
    direction, M^-1 b (a descent direction for the energy with gradient -b); later, the last
    iterate; untruncated, nothing.  Checked on diagonal matrices where every quantity is exact."""
    from umbrella.solve.linalg import pcg

    b = np.array([1.0, 0.0, 2.0])
    minv = np.array([0.5, 1.0, 0.25])
    pre = lambda r: minv * r  # noqa: E731
    A = sp.diags([-1.0, 2.0, -3.0]).tocsr()  # b^T M^-1 A M^-1 b = -0.25 - 0.75 < 0
    st = {}
    d = pcg(A, b, pre, truncate=True, stats=st)
    np.testing.assert_array_equal(d, minv * b)
    assert st == {"it": 0, "met": False, "curvature": True, "precond": False}
    assert float(b @ d) > 0  # descent: gradient -b
    assert pcg(A, b, pre, truncate=False) is None
    # curvature met at the second direction: the first CG iterate comes back
    A2 = sp.diags([4.0, 1.0, -0.5]).tocsr()
    b2 = np.array([1.0, 1.0, 1.0])
    st = {}
    d2 = pcg(A2, b2, lambda r: r, truncate=True, stats=st)
    a0 = (b2 @ b2) / (b2 @ (A2 @ b2))
    np.testing.assert_allclose(d2, a0 * b2, rtol=1e-15)
    assert st["it"] == 1 and st["curvature"]



def test_pcg_says_when_the_preconditioner_was_not_positive_definite():
    """``r.M^-1 r <= 0`` is the preconditioner's failure, not negative curvature of A: stats say so
    (the Newton solver then refactorises instead of trusting the earlier factor)."""
    from umbrella.solve.linalg import pcg

    A = sp.diags([1.0, 2.0, 3.0]).tocsr()
    b = np.ones(3)
    st = {}
    assert pcg(A, b, lambda r: -r, truncate=True, stats=st) is None
    assert st["curvature"] and st["precond"]
    st = {}
    pcg(sp.diags([-1.0, -2.0, -3.0]).tocsr(), b, lambda r: r, truncate=True, stats=st)
    assert st["curvature"] and not st["precond"]


def _spd(m, rng, extra=3):
    """A random sparse SPD matrix: a path of m unknowns, a few random couplings, diagonally dominant."""
    A = sp.diags([np.ones(m - 1), np.ones(m - 1)], [-1, 1]).tolil()
    for i, j in rng.integers(0, m, size=(extra * m, 2)):
        if i != j:
            A[i, j] = A[j, i] = rng.uniform(-1, 1)
    A = A.tocsr()
    return (A + sp.diags(np.abs(A).sum(axis=1).A1 + rng.uniform(0.5, 2.0, m))).tocsr()


def test_wall_corrected_is_two_level_symmetric_multiplicative_schwarz():
    """``wall_corrected(A, B, w)`` against its formula in dense algebra: the preconditioner is
    ``(I - E) A^-1`` with the error propagation ``E = (I - T)(I - B A)(I - T)``, ``T`` the
    A-orthogonal projection on the wall's unknowns; it is symmetric; with an exact ``B`` it is
    ``A^-1`` itself; and after a stiff change confined to the wall's block PCG needs fewer
    iterations than the earlier factor alone, which needs one per changed unknown."""
    from umbrella.solve.linalg import pcg, wall_corrected

    rng = np.random.default_rng(11)
    m = 60
    A = _spd(m, rng)
    K = _spd(m, rng)                                 # an unrelated earlier matrix
    w = np.sort(rng.choice(m, 12, replace=False))
    Kinv = np.linalg.inv(K.toarray())
    M = wall_corrected(A, lambda r: Kinv @ r, w)
    Mmat = np.stack([M(e) for e in np.eye(m)], axis=1)
    Ad = A.toarray()
    R = np.eye(m)[w]
    T = R.T @ np.linalg.solve(R @ Ad @ R.T, R @ Ad)
    E = (np.eye(m) - T) @ (np.eye(m) - Kinv @ Ad) @ (np.eye(m) - T)
    np.testing.assert_allclose(Mmat, (np.eye(m) - E) @ np.linalg.inv(Ad), atol=1e-12)
    np.testing.assert_allclose(Mmat, Mmat.T, atol=1e-12)
    Ainv = np.linalg.inv(Ad)
    exact = wall_corrected(A, lambda r: Ainv @ r, w)
    b = rng.normal(size=m)
    np.testing.assert_allclose(exact(b), Ainv @ b, rtol=1e-10)
    # the earlier factor exact for A minus a stiff change on the wall's block
    D = sp.lil_matrix((m, m))
    for i in w:
        for j in w:
            D[i, j] = 1e4 * rng.normal() if i != j else 0.0
    D = (D + D.T).tocsr()
    D = D + sp.diags(np.where(np.isin(np.arange(m), w), np.abs(D).sum(axis=1).A1 + 1e4, 0.0))
    A2 = (A + D).tocsr()
    Ainv0 = np.linalg.inv(Ad)
    its = {}
    for name, pre in (("factor", lambda r: Ainv0 @ r), ("wall", wall_corrected(A2, lambda r: Ainv0 @ r, w))):
        st = {}
        x = pcg(A2, b, pre, rtol=1e-10, maxiter=200, stats=st)
        assert x is not None and st["met"]
        its[name] = st["it"]
    # the earlier factor alone: I + A^-1 D has len(w) + 1 distinct eigenvalues, CG needs as many
    assert its["wall"] < its["factor"] <= len(w) + 2 and its["factor"] >= len(w), its
    assert wall_corrected(A, lambda r: Kinv @ r, np.zeros(0, np.int64))(b) is not None


def test_pcg_at_its_cap_applies_the_preconditioner_once_per_direction():
    """A capped PCG run uses ``maxiter`` directions: the initial residual's and ``maxiter - 1``
    more preconditioner applications (the residual after the last step needs none), and its
    iterate is the plain CG iterate: on a diagonal SPD matrix with the identity preconditioner
    it equals the independently computed ``maxiter``-step CG (Krylov) solution."""
    from umbrella.solve.linalg import pcg

    rng = np.random.default_rng(3)
    dvals = np.linspace(1.0, 50.0, 40)
    A = sp.diags(dvals).tocsr()
    b = rng.normal(size=40)
    calls = []
    st = {}
    x = pcg(A, b, lambda r: calls.append(1) or r.copy(), maxiter=3, truncate=True, stats=st)
    assert st == {"it": 3, "met": False, "curvature": False, "precond": False} and len(calls) == 3
    # CG's k-th iterate minimises the A-norm error over the Krylov space span{b, Ab, A^2 b}
    K = np.stack([b, dvals * b, dvals ** 2 * b], axis=1)
    c = np.linalg.solve(K.T @ (dvals[:, None] * K), K.T @ b)
    np.testing.assert_allclose(x, K @ c, rtol=1e-9, atol=1e-12)
    assert pcg(A, b, lambda r: r, maxiter=3) is None  # untruncated: not converged is nothing

def test_shifted_matrix_is_exact_whatever_pattern_came_before(small_linear30):
    """``shifted_free`` caches the diagonal slots of the last pattern: alternating two patterns,
    a matrix without stored diagonal, and pinned DOFs must each give exactly H + s I."""
    from umbrella.solve.linalg import hessian_diagonal, shifted_free

    _, term, x = _spring_hessian(small_linear30, seed=1)
    H1, H2 = term.hessian(x), term.hessian(1.1 * x)  # one pattern (shared arrays), other values
    assert np.shares_memory(H1.indices, H2.indices)
    grid = _random_block_spd(30, 3, 7, 0.1)
    hole = sp.csr_matrix(grid - sp.diags(grid.diagonal()))
    hole.eliminate_zeros()  # no diagonal entries stored
    for H in (H1, grid, H2, hole, H1):
        A = shifted_free(H, 0.75)
        np.testing.assert_array_equal(A.toarray(), H.toarray() + 0.75 * np.eye(H.shape[0]))
        np.testing.assert_array_equal(hessian_diagonal(H), H.diagonal())
    free = np.ones(H1.shape[0], bool)
    free[:9] = False
    A = shifted_free(H2, 0.5, free)
    np.testing.assert_array_equal(A.toarray(), (H2.toarray() + 0.5 * np.eye(H2.shape[0]))[free][:, free])
    # the Hessian itself is untouched (the shifted copy shares only its index arrays)
    np.testing.assert_array_equal(H2.toarray(), term.hessian(1.1 * x).toarray())


def test_umbrella_hessian_solve_and_fill(small_linear30):
    H, _, _ = _spring_hessian(small_linear30, shift=0.0)
    lam_min = np.linalg.eigvalsh(H.toarray())[0]
    A = (H + (abs(lam_min) + 1e-2) * sp.identity(H.shape[0])).tocsr()
    an = CholeskyAnalysis(node_graph(A))
    F = an.factor(A)
    b = np.random.default_rng(1).normal(size=A.shape[0])
    x = F.solve(b)
    assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b) * np.linalg.cond(A.toarray()) ** 0.5
    # a fill-reducing ordering: far below the dense triangle
    m = A.shape[0]
    assert F.nnz < 0.25 * m * (m + 1) / 2
    assert an.flops() > 0


def test_definiteness_decided_like_the_eigenvalues(small_linear30):
    """factor() is None exactly when the smallest eigenvalue is negative (margin 1e-6 relative)."""
    H, _, _ = _spring_hessian(small_linear30, seed=3)
    ev = np.linalg.eigvalsh(H.toarray())
    assert ev[0] < 0 < ev[-1]  # the perturbed state is not a minimum
    an = CholeskyAnalysis(node_graph(H))
    scale = ev[-1]
    for margin in (-1e-2, -1e-6, 1e-6, 1e-2, 1.0):
        A = (H + (-ev[0] + margin * scale) * sp.identity(H.shape[0])).tocsr()
        assert (an.factor(A) is not None) == (margin > 0), margin
    # the PSD-projected Hessian is positive definite after any positive shift
    _, term, x = _spring_hessian(small_linear30, seed=3)
    P = term.hessian(x, projected=True)
    assert an.factor((P + 1e-8 * scale * sp.identity(P.shape[0])).tocsr()) is not None


@pytest.mark.parametrize("kernels", [False, True])
def test_pattern_subsets_reuse_the_analysis_and_outsiders_are_refused(kernels):
    A = _random_block_spd(40, 3, 5, 0.05)
    an = CholeskyAnalysis(node_graph(A), kernels=kernels)
    # dropping off-diagonal entries (explicit zeros removed) stays inside the analysed pattern
    B = A.tolil()
    rows, cols = A.nonzero()
    off = np.flatnonzero(rows // 3 != cols // 3)[:10]
    for k in off:
        B[rows[k], cols[k]] = 0.0
        B[cols[k], rows[k]] = 0.0
    B = (B.tocsr() + 5.0 * sp.identity(A.shape[0])).tocsr()
    B.eliminate_zeros()
    assert an.covers(B)
    b = np.arange(A.shape[0], dtype=float)
    np.testing.assert_allclose(an.factor(B).solve(b), np.linalg.solve(B.toarray(), b), rtol=1e-9)
    # two separate components: no fill between them, so a coupling entry is outside
    A = sp.block_diag([A, _random_block_spd(30, 3, 7, 0.05)], format="csr")
    an = CholeskyAnalysis(node_graph(A), kernels=kernels)
    C = A.tolil()
    C[0, 3 * 45] = C[3 * 45, 0] = 1e-3
    assert not an.covers(C.tocsr())
    with pytest.raises(ValueError, match="not covered"):
        an.factor(C.tocsr())
    b = np.arange(A.shape[0], dtype=float)
    # ... and the solver's factoriser re-analyses instead of failing
    fz = ShiftedFactoriser()
    Cs = C.tocsr()
    for M in (A, Cs):
        solve, pd = fz(M.tocsr(), None, 70)
        assert pd
        np.testing.assert_allclose(solve(b.reshape(70, 3)).ravel(), np.linalg.solve(M.toarray(), b), rtol=1e-8)
    assert fz.n_analyses == 2


@pytest.mark.parametrize("kernels", [False, True])
def test_non_finite_matrix_is_not_positive_definite(kernels):
    A = _random_block_spd(20, 3, 6, 0.1)
    an = CholeskyAnalysis(node_graph(A), kernels=kernels)
    b = np.ones(A.shape[0])
    x_ref = np.linalg.solve(A.toarray(), b)
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    k = np.flatnonzero(rows != A.indices)[7]  # a stored off-diagonal entry
    for i, j, bad in [(0, 0, np.nan), (A.shape[0] - 1, A.shape[0] - 1, np.inf), (rows[k], A.indices[k], -np.inf)]:
        M = A.copy()
        M.data[(rows == i) & (M.indices == j)] = bad  # (i, j) and (j, i): the read triangle has one
        M.data[(rows == j) & (M.indices == i)] = bad
        assert np.sum(~np.isfinite(M.data)) == (1 if i == j else 2)
        assert an.factor(M) is None, (i, j, bad)
    # the analysis is unharmed: the next matrix factorises exactly
    np.testing.assert_allclose(an.factor(A).solve(b), x_ref, rtol=1e-10, atol=1e-10 * np.abs(x_ref).max())
    with pytest.raises(ValueError, match="does not match"):
        an.factor(sp.identity(6, format="csr"))
    with pytest.raises(ValueError, match="multiple of the block size"):
        node_graph(sp.identity(7))


@pytest.mark.parametrize("pin", [False, True])
def test_newton_iterates_identical_with_cholesky_and_superlu(small_linear30, pin):
    """Same equations, two exact factorisations: the same accepted steps and the same minimum."""
    from umbrella.model.effects import pin_mask
    from umbrella.study.run import build_model, positions, strain_field, widest_radius

    mesh = small_linear30
    scene = {"effects": ["pin"], "pin": {"apex_fraction": 0.25}} if pin else {}
    R = widest_radius(mesh)
    model = build_model(mesh, scene, strain_field(scene, 0.825, 0.975, 1.0), R)
    if pin:
        assert model.pinned is not None and model.pinned.sum() >= 3
        assert np.array_equal(model.pinned, pin_mask(mesh, R, apex_fraction=0.25))
    x0 = positions(mesh)
    a = relax_newton(model, x0, force_tol=1e-9, linear_solver="cholesky", reuse_factor=False)
    b = relax_newton(model, x0, force_tol=1e-9, linear_solver="superlu", reuse_factor=False)
    assert a.success and b.success
    assert a.nit == b.nit
    np.testing.assert_allclose(a.history["energy"], b.history["energy"], rtol=1e-10)
    np.testing.assert_allclose(a.x, b.x, atol=1e-7)
    if pin:
        np.testing.assert_array_equal(a.x[model.pinned], x0[model.pinned])


def test_reusing_factorisations_reaches_the_same_equilibrium_with_fewer(small_linear30):
    """Inexact Newton steps (PCG preconditioned by an earlier factor) change the path, not the minimum."""
    from umbrella.study.metrics import compute
    from umbrella.study.run import build_model, positions, strain_field, widest_radius

    mesh = small_linear30
    R = widest_radius(mesh)
    for lam in ((0.825, 0.975), (1.15, 1.05)):
        model = build_model(mesh, {}, strain_field({}, *lam, 1.0), R)
        x0 = positions(mesh)
        exact = relax_newton(model, x0, force_tol=1e-9, reuse_factor=False)
        reuse = relax_newton(model, x0, force_tol=1e-9, reuse_factor=True)
        assert exact.success and reuse.success
        assert reuse.energy == pytest.approx(exact.energy, rel=1e-10)
        n_fact = [int(r.message.split(" factorisations")[0].rsplit(" ", 1)[1]) for r in (exact, reuse)]
        assert n_fact[1] < n_fact[0]
        assert "preconditioned by an earlier factorisation" in reuse.message
        ma, mb = (compute(mesh["points"], r.x, "linear", 30.0, R=R) for r in (exact, reuse))
        for k in ("alpha_ratio", "height_ratio", "radius_rim_ratio", "d3d_ratio"):
            assert mb[k] == pytest.approx(ma[k], abs=1e-6), k


def test_unknown_linear_solver_is_refused():
    with pytest.raises(ValueError, match="linear_solver 'lu'.*cholesky, superlu"):
        relax_newton(Model(terms=[], n=0), np.zeros((0, 3)), linear_solver="lu")


def test_steps_that_go_straight_to_the_projected_hessian_assemble_only_it(small_linear30):
    """Once the true Hessian was found indefinite, a step with no earlier factor to reuse and
    no Jacobi PCG factorises the projected Hessian: it must not assemble the true one too."""
    from umbrella.study.run import build_model, positions, strain_field, widest_radius

    mesh = small_linear30
    model = build_model(mesh, {}, strain_field({}, 0.5, 0.9, 1.0), widest_radius(mesh))
    assembled, per_step = [], []
    true_hessian = model.hessian

    def counting(x, projected=False):
        assembled.append(projected)
        return true_hessian(x, projected=projected)

    def log(line):
        if line.lstrip().startswith("step "):
            per_step.append((line.split(": ", 1)[1].split("; ")[0], assembled.copy()))   # the direction's note
            assembled.clear()

    model.hessian = counting
    res = relax_newton(model, positions(mesh), force_tol=1e-6, log=log)
    assert res.success
    only = [kinds for how, kinds in per_step if how == "projected Hessian factorised"]
    assert only, "this strain was chosen to need projected-Hessian steps"
    assert all(kinds == [True] for kinds in only)
    # a step that found the true Hessian indefinite assembled both, true first
    assert all(kinds == [False, True] for how, kinds in per_step if how.startswith("true Hessian indefinite"))


def _postorder_reference(parent):
    """Recursive postorder, children (and roots) in increasing index order."""
    import sys

    kids = [[] for _ in parent]
    for v, p in enumerate(parent):
        if p >= 0:
            kids[p].append(v)
    out = []

    def visit(v):
        for c in kids[v]:
            visit(c)
        out.append(v)

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v, p in enumerate(parent):
        if p < 0:
            visit(v)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_postorder_matches_recursive_definition(seed):
    """The C depth-first postorder of an elimination forest is the recursive one (children and
    roots in index order): every subtree contiguous and ending at its root."""
    from umbrella.solve.cholesky import _postorder

    rng = np.random.default_rng(seed)
    n = 2000
    parent = np.array([int(rng.integers(v + 1, min(n, v + 40))) if v < n - 1 and rng.random() > 0.01 else -1
                       for v in range(n)])
    np.testing.assert_array_equal(_postorder(parent), _postorder_reference(parent))
    np.testing.assert_array_equal(_postorder(np.array([-1])), [0])
    np.testing.assert_array_equal(_postorder(np.array([2, 2, -1, -1])), [0, 1, 2, 3])


def test_large_fronts_strip_assembly_matches_superlu():
    """On a 90 x 90 grid of 3-vectors (fronts and child updates of several hundred unknowns,
    where the extend-add works in column strips on lower triangles only) the solve agrees
    with SuperLU's and the residual is at round-off."""
    import scipy.sparse.linalg as spla

    k = 90
    I = sp.identity(k)
    T = sp.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(k, k))
    G = sp.kron(T, I) + sp.kron(I, T)  # SPD grid operator
    rng = np.random.default_rng(7)
    Bk = rng.normal(size=(3, 3))
    A = sp.csr_matrix(sp.kron(G, Bk @ Bk.T + 3 * np.eye(3)))
    from umbrella.solve.cholesky import _LOWER_MIN

    an = CholeskyAnalysis(node_graph(A))
    sizes = an.front_sizes()
    assert _LOWER_MIN == 256 and (sizes.sum(axis=1) >= _LOWER_MIN).any()
    assert max(len(loc) for loc in an._extend if loc is not None) >= _LOWER_MIN  # strips are used
    F = an.factor(A)
    b = rng.normal(size=A.shape[0])
    x = F.solve(b)
    assert np.linalg.norm(A @ x - b) <= 1e-12 * np.linalg.norm(b)
    np.testing.assert_allclose(x, spla.spsolve(A.tocsc(), b), rtol=0, atol=1e-10 * np.abs(x).max())


@pytest.mark.parametrize("hi", [7, 30_000, 2 ** 20])
def test_stable_argsort_is_numpys_stable_argsort(hi):
    """The radix path (keys below 2^15) and the fallback give numpy's stable order, ties included."""
    from umbrella.solve.cholesky import _stable_argsort

    keys = np.random.default_rng(hi).integers(0, hi, size=50_000)
    np.testing.assert_array_equal(_stable_argsort(keys), np.argsort(keys, kind="stable"))
    assert len(_stable_argsort(np.zeros(0, dtype=np.int64))) == 0


# ----------------------------------------------------------------------------- fill-reducing ordering

@pytest.mark.parametrize("ordering", ["mmd", "metis"])
@pytest.mark.parametrize("n,block,density,seed", [(1, 3, 1.0, 0), (60, 3, 0.05, 2), (200, 3, 0.005, 3)])
def test_each_ordering_solves_exactly(ordering, n, block, density, seed):
    """Either ordering is a permutation of the points and gives the dense solution (several
    graph components included)."""
    A = _random_block_spd(n, block, seed, density)
    an = CholeskyAnalysis(node_graph(A, block), block=block, ordering=ordering)
    assert np.array_equal(np.sort(an.perm), np.arange(A.shape[0]))
    b = np.random.default_rng(seed).normal(size=A.shape[0])
    x_ref = np.linalg.solve(A.toarray(), b)
    np.testing.assert_allclose(an.factor(A).solve(b), x_ref, rtol=1e-9, atol=1e-9 * np.abs(x_ref).max())


@pytest.mark.parametrize("ordering", ["mmd", "metis"])
def test_a_graph_with_self_loops_is_analysed_as_without_them(ordering):
    """A point graph that keeps its diagonal (a matrix's pattern taken as the graph) orders and
    solves exactly as the graph without it.  (Given to pymetis as they are, self-loops corrupted
    its memory and aborted the process.)"""
    A = _random_block_spd(60, 3, 2, 0.05)
    G = node_graph(A, 3)
    looped = (G + sp.identity(G.shape[0], dtype=bool, format="csr")).tocsr()
    assert looped.diagonal().all()
    an, an_looped = (CholeskyAnalysis(g, ordering=ordering) for g in (G, looped))
    np.testing.assert_array_equal(an_looped.perm, an.perm)
    b = np.random.default_rng(0).normal(size=A.shape[0])
    np.testing.assert_allclose(an_looped.factor(A).solve(b), np.linalg.solve(A.toarray(), b), rtol=1e-9,
                               atol=1e-9)


def test_metis_fill_is_what_its_elimination_tree_says(small_linear30):
    """The factor's stored entries under METIS's order are at least the exact fill of that order
    (the filled graph's edges, counted by a dense symbolic elimination) and the amalgamated
    fronts add at most the zeros the leaf/relax settings allow; an unknown ordering is refused."""
    from umbrella.solve.cholesky import metis_order

    H, _, _ = _spring_hessian(small_linear30, shift=0.0)
    G = node_graph(H)
    order = metis_order(G)
    n = G.shape[0]
    Gp = G[order][:, order].toarray() | np.eye(n, dtype=bool)
    fill = 0
    for j in range(n):  # symbolic elimination: column j's lower pattern joins its neighbours'
        rows = np.flatnonzero(Gp[j + 1:, j]) + j + 1
        fill += len(rows) + 1
        Gp[np.ix_(rows, rows)] = True
    an = CholeskyAnalysis(G, ordering="metis")
    A = (H + 10 * abs(H).sum(axis=1).max() * sp.identity(H.shape[0])).tocsr()
    nnz_points = an.factor(A).nnz
    k = 3  # unknowns per point: a point entry is a 3 x 3 block (a diagonal one its lower triangle)
    exact = (fill - n) * k * k + n * k * (k + 1) // 2
    assert exact <= nnz_points <= 2 * exact
    with pytest.raises(ValueError, match="accepted values: mmd, metis"):
        CholeskyAnalysis(G, ordering="amd")


def test_newton_reaches_the_same_minimum_with_either_ordering(small_linear30):
    """A different elimination order changes only rounding: the same equilibrium to the force
    tolerance (energy to 1e-12 relative, every spring length to 1e-7)."""
    from umbrella.study.run import build_model, positions, strain_field, widest_radius

    model = build_model(small_linear30, {}, strain_field({}, 0.825, 0.975, 1.0), widest_radius(small_linear30))
    x0 = positions(small_linear30)
    runs = {}
    for ordering in ("mmd", "metis"):
        with analysis_defaults(ordering=ordering):
            runs[ordering] = relax_newton(model, x0, force_tol=1e-9)
    a, b = runs["mmd"], runs["metis"]
    assert a.success and b.success
    assert abs(a.energy - b.energy) <= 1e-12 * abs(a.energy)
    # the free umbrella's minimum is unique up to a rigid motion (zero modes): compare shapes
    springs = model.terms[0]
    np.testing.assert_allclose(springs.lengths(a.x), springs.lengths(b.x), rtol=1e-7)


def test_a_freed_factors_arrays_are_reused_and_a_live_ones_never():
    """The next factorisation takes a freed factor's flat arrays (their pages are mapped
    already); two live factors never share one, and each still solves exactly."""

    A = _random_block_spd(120, 3, 5, 0.02)
    an = CholeskyAnalysis(node_graph(A))
    b = np.random.default_rng(5).normal(size=A.shape[0])
    x_ref = np.linalg.solve(A.toarray(), b)
    F1 = an.factor(A)
    F2 = an.factor(2.0 * A)  # F1 alive: new arrays
    assert not np.shares_memory(F1._flat[0], F2._flat[0])
    first = F1._flat[0]
    del F1
    gc.collect()
    F3 = an.factor(A)  # takes F1's
    assert np.shares_memory(F3._flat[0], first) and not np.shares_memory(F3._flat[0], F2._flat[0])
    np.testing.assert_allclose(F3.solve(b), x_ref, rtol=1e-9, atol=1e-9 * np.abs(x_ref).max())
    np.testing.assert_allclose(F2.solve(b), x_ref / 2, rtol=1e-9, atol=1e-9 * np.abs(x_ref).max())
    # a matrix that is not positive definite gives its arrays back
    del first
    bad = A.copy()
    bad.data[:] = -bad.data
    assert an.factor(bad) is None
    assert an._pool.get(np.dtype(float)), "the failed factorisation's arrays were not given back"


@pytest.mark.parametrize("kernels", [False, True])
def test_a_released_factor_lends_its_pages_to_the_next(kernels):
    """``release``: every solve of the released factor raises instead of reading reused memory,
    the next factorisation takes its float64 and float32 pages and is the same factor, to the
    bit, as one from a new analysis (the reused pages leave no trace), and freeing the released
    factor later gives back nothing that the new one owns."""
    A = _random_block_spd(150, 3, 7, 0.02)
    b = np.random.default_rng(7).normal(size=A.shape[0])
    an = CholeskyAnalysis(node_graph(A), kernels=kernels)
    F1 = an.factor(A)
    F1.solve(b, single=True)  # makes the numpy path's float32 copy
    pages64, pages32 = F1._flat[0], F1._single[0]
    F1.release()
    for single in (False, True):
        with pytest.raises(RuntimeError, match="released"):
            F1.solve(b, single=single)
    A2 = A + sp.identity(A.shape[0], format="csr")  # same pattern, other values
    F2 = an.factor(A2)
    x32 = F2.solve(b, single=True)
    assert np.shares_memory(F2._flat[0], pages64) and np.shares_memory(F2._single[0], pages32)
    ref = CholeskyAnalysis(node_graph(A), kernels=kernels).factor(A2)
    assert np.array_equal(ref.solve(b, single=True), x32)
    for mine, new in zip(F2._flat + F2._single, ref._flat + ref._single):
        assert np.array_equal(mine, new)
    x_ref = np.linalg.solve(A2.toarray(), b)
    np.testing.assert_allclose(F2.solve(b), x_ref, rtol=1e-9, atol=1e-9 * np.abs(x_ref).max())
    del F1
    gc.collect()
    assert not an._pool.get(np.dtype(float)) and not an._pool.get(np.dtype(np.float32)), \
        "the released factor gave back pages the new factor owns"


def test_the_newton_factoriser_keeps_one_factor(small_linear30):
    """A new factorisation replaces the last factor: it takes its pages (float64 and the float32
    preconditioner copy), the old solves raise, the new ones are exact, and a factorisation that
    fails leaves no preconditioner behind (``last`` None) rather than a stale one."""
    H, _, _ = _spring_hessian(small_linear30, shift=0.0)
    A = (H + 2.0 * float(abs(H).sum(axis=1).max()) * sp.identity(H.shape[0])).tocsr()  # SPD
    n = A.shape[0] // 3
    g = np.random.default_rng(0).normal(size=(n, 3))
    x_ref = np.linalg.solve(A.toarray(), g.ravel()).reshape(n, 3)
    fz = ShiftedFactoriser()
    solve1, pd = fz(A, None, n)
    assert pd
    np.testing.assert_allclose(solve1(g), x_ref, rtol=1e-10, atol=1e-10 * np.abs(x_ref).max())
    last1 = fz.last
    assert np.isfinite(last1(g.ravel())).all()
    F1 = fz._factor
    pages64, pages32 = F1._flat[0], F1._single[0]
    solve2, pd = fz(2.0 * A, None, n)
    assert pd and F1._flat is None and F1._single is None
    np.testing.assert_allclose(solve2(g), x_ref / 2, rtol=1e-10, atol=1e-10 * np.abs(x_ref).max())
    # the float32 preconditioner of the new factor: ~float32-accurate on this well-conditioned matrix
    np.testing.assert_allclose(fz.last(g.ravel()).reshape(n, 3), x_ref / 2, rtol=0, atol=1e-4 * np.abs(x_ref).max())
    assert np.shares_memory(fz._factor._flat[0], pages64) and np.shares_memory(fz._factor._single[0], pages32)
    with pytest.raises(RuntimeError, match="released"):
        solve1(g)  # never a silently wrong answer from reused memory
    with pytest.raises(RuntimeError, match="released"):
        last1(g.ravel())
    solve3, pd = fz(-A, None, n)  # not positive definite
    assert solve3 is None and not pd and fz.last is None
    solve4, pd = fz(3.0 * A, None, n)
    assert pd
    np.testing.assert_allclose(solve4(g), x_ref / 3, rtol=1e-10, atol=1e-10 * np.abs(x_ref).max())
    np.testing.assert_allclose(fz.last(g.ravel()).reshape(n, 3), x_ref / 3, rtol=0, atol=1e-4 * np.abs(x_ref).max())


def test_gershgorin_is_the_max_absolute_row_sum_and_bounds_the_spectrum():
    """Row blocks (more than one block of 65,536 rows, empty rows, an empty matrix): the same
    number as scipy's ``abs(H).sum(axis=1).max()``, and an upper bound on every |eigenvalue|."""
    from umbrella.solve.linalg import gershgorin

    rng = np.random.default_rng(3)
    n = 150_000
    r, c = rng.integers(0, n, 600_000), rng.integers(0, n, 600_000)
    r[r % 5 == 0] = 17  # one long row, and many rows left empty
    H = sp.csr_matrix((rng.normal(size=len(r)), (r, c)), shape=(n, n))
    H = (H + H.T).tocsr()
    assert np.diff(H.indptr).min() == 0
    assert gershgorin(H) == float(abs(H).sum(axis=1).max())
    assert gershgorin(sp.csr_matrix((4, 4))) == 0.0 and gershgorin(sp.csr_matrix((0, 0))) == 0.0
    S = _random_block_spd(30, 3, 5, 0.1)
    lam = np.linalg.eigvalsh(S.toarray())
    assert gershgorin(S) >= np.abs(lam).max() * (1 - 1e-12)
    D = sp.diags([-4.0, 1.0, 0.0, 2.5]).tocsr()
    assert gershgorin(D) == 4.0
