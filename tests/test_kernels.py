"""The compiled loops of large problems (umbrella.solve.kernels): the same factor and the same spring
gradient, Hessian and energy change as the numpy path to the bit, substitutions exact against
dense algebra, numba imported only for large problems, and Newton reaching the same equilibrium
with them."""
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from umbrella.solve import cholesky, compiled
from umbrella.solve.cholesky import CholeskyAnalysis, node_graph
from umbrella.solve.solvers import relax_newton
from test_cholesky import _random_block_spd, _spring_hessian, analysis_defaults


def _grid_matrix(k=90, seed=7):
    """A k x k grid of 3-vectors: fronts and child updates of several hundred unknowns
    (the numpy path's column strips are used)."""
    I = sp.identity(k)
    T = sp.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(k, k))
    G = sp.kron(T, I) + sp.kron(I, T)
    B = np.random.default_rng(seed).normal(size=(3, 3))
    return sp.csr_matrix(sp.kron(G, B @ B.T + 3 * np.eye(3)))


def _factor_pair(A, block=3, leaf=32, relax=16):
    """Factors of ``A`` without and with the compiled loops, on the same fronts."""
    G = node_graph(A, block)
    off = CholeskyAnalysis(G, block=block, leaf=leaf, relax=relax, kernels=False)
    on = CholeskyAnalysis(G, block=block, leaf=leaf, relax=relax, kernels=True)
    assert off.kernels is None and on.kernels is not None
    _assert_same_analysis(off, on)
    return off.factor(A), on.factor(A)


def _assert_same_analysis(off, on):
    """The compiled symbolic analysis (tree and counts from the graph, boundaries and their
    places in the parents) gives the numpy/SuperLU path's fronts exactly."""
    assert np.array_equal(off.perm, on.perm) and off.children == on.children
    assert len(off.fronts) == len(on.fronts)
    for (lo0, hi0, b0), (lo1, hi1, b1), e0, e1 in zip(off.fronts, on.fronts, off._extend, on._extend):
        assert (lo0, hi0) == (lo1, hi1) and np.array_equal(b0, b1)
        assert (e0 is None and e1 is None) or np.array_equal(e0, e1)


def test_the_compiled_analysis_of_a_forest_is_the_numpy_one():
    """Disconnected components (several roots) and a graph with self-loops."""
    A = sp.block_diag([_random_block_spd(60, 3, s, 0.05) for s in range(3)]).tocsr()
    G = node_graph(A)
    for graph in (G, G + sp.identity(G.shape[0], dtype=bool, format="csr")):
        off, on = (CholeskyAnalysis(graph, leaf=8, relax=4, kernels=k) for k in (False, True))
        assert sum(p < 0 for p in _parents(on)) >= 3
        _assert_same_analysis(off, on)


def _parents(an):
    parent = [-1] * len(an.fronts)
    for p, cs in enumerate(an.children):
        for c in cs:
            parent[c] = p
    return parent


def _matrices(small_linear30):
    H, _, _ = _spring_hessian(small_linear30, shift=5.0)
    return [_random_block_spd(150, 2, 4, 0.02), _random_block_spd(200, 3, 3, 0.005), _grid_matrix(), H]


def test_compiled_extend_add_gives_the_numpy_paths_factor_to_the_bit(small_linear30):
    """Every stored entry of L (lower triangles of the diagonal blocks, the off-diagonal
    blocks) is bit-identical: the same additions in the same order."""
    for A, (leaf, relax) in zip(_matrices(small_linear30) * 2, [(32, 16)] * 4 + [(8, 4)] * 4):
        block = 2 if A.shape[0] == 300 else 3
        F0, F1 = _factor_pair(A, block, leaf, relax)
        assert F0 is not None and F1 is not None
        assert all(np.array_equal(np.tril(a), np.tril(b)) for a, b in zip(F0._L11, F1._L11))
        assert all(np.array_equal(a, b) for a, b in zip(F0._L21, F1._L21))
        # the preconditioner's float32 copy, made during the factorisation, is numpy's conversion
        assert all(np.array_equal(s, a.astype(np.float32)) for s, a in zip(F1._single, F1._flat))


def test_compiled_assembly_map_is_the_numpy_one(small_linear30):
    """Which entries each front owns and where they go: the same arrays from the compiled pass."""
    for A in _matrices(small_linear30):
        block = 2 if A.shape[0] == 300 else 3
        G = node_graph(A, block)
        maps = [CholeskyAnalysis(G, block=block, leaf=8, relax=4, kernels=k)._assembly_map(A) for k in (False, True)]
        assert all(np.array_equal(a, b) for a, b in zip(*maps))


def test_an_indefinite_matrix_is_refused_on_either_path(small_linear30):
    H, _, _ = _spring_hessian(small_linear30)  # perturbed state: indefinite
    assert np.linalg.eigvalsh(H.toarray()).min() < 0
    F0, F1 = _factor_pair(H)
    assert F0 is None and F1 is None


def test_packed_substitutions_are_exact_in_double_precision(small_linear30):
    """The compiled forward/backward substitution on the float64 factor solves
    ``A x = b`` to round-off against SuperLU's solve (checks its algorithm, not just its
    single-precision accuracy), on both its paths: loops for the small diagonal blocks, BLAS
    ``trsv`` from ``kernels.TRSV_MIN`` unknowns on."""
    import scipy.sparse.linalg as spla

    from umbrella.solve import kernels

    sizes = []
    for A in _matrices(small_linear30):
        block = 2 if A.shape[0] == 300 else 3
        _, F = _factor_pair(A, block)
        sizes.append(F._an._ns)
        b = np.random.default_rng(1).normal(size=A.shape[0])
        y = b[F._an.perm]
        kernels.solve_packed(y, *F._an.packed_index(), *F._flat, kernels.TRSV)
        x = np.empty_like(y)
        x[F._an.perm] = y
        assert np.linalg.norm(A @ x - b) <= 1e-12 * np.linalg.norm(b)
        x_ref = spla.spsolve(A.tocsc(), b)
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9 * np.abs(x_ref).max())
    sizes = np.concatenate(sizes)
    assert (sizes >= kernels.TRSV_MIN).any() and (sizes < kernels.TRSV_MIN).any()


def test_kernels_are_used_from_the_threshold_on_and_numba_is_not_imported_below_it():
    code = (
        "import sys, numpy as np\n"
        "from umbrella.solve import cholesky as ch\n"
        "from test_cholesky import _random_block_spd\n"
        "A = _random_block_spd(100, 3, 0, 0.03)\n"
        "an = ch.CholeskyAnalysis(ch.node_graph(A))\n"
        "an.factor(A).solve(np.ones(A.shape[0]), single=True)\n"
        "assert an.kernels is None and 'numba' not in sys.modules, 'numba imported below the threshold'\n"
        "from umbrella.model.energy import Springs\n"
        "s = Springs.create([0, 1], [1, 2], [1.0, 1.0], 1.0, 3)\n"
        "x = np.eye(3)\n"
        "s.gradient(x), s.hessian(x), s.energy_change(x, 2 * x)\n"
        "assert s._kernels is None and 'numba' not in sys.modules, 'springs imported numba'\n"
        "from umbrella.solve import compiled\n"
        "compiled.KERNELS_MIN_UNKNOWNS = A.shape[0]\n"
        "assert ch.CholeskyAnalysis(ch.node_graph(A)).kernels is not None\n"
        "assert 'numba' in sys.modules\n")
    import os

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.dirname(__file__), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr


def test_a_bad_kernels_value_is_refused_by_name():
    with pytest.raises(ValueError, match="kernels must be True, False or 'auto', got 'yes'"):
        CholeskyAnalysis(node_graph(_random_block_spd(10, 3, 0, 0.3)), kernels="yes")


def test_newton_reaches_the_same_minimum_with_the_compiled_loops(small_linear30):
    """The solves are the same to rounding: the same equilibrium to the force tolerance
    (energy to 1e-12 relative, every spring length to 1e-7)."""
    from umbrella.study.run import build_model, positions, strain_field, widest_radius

    model = build_model(small_linear30, {}, strain_field({}, 0.825, 0.975, 1.0), widest_radius(small_linear30))
    x0 = positions(small_linear30)
    runs = {}
    for use in (False, True):
        with analysis_defaults(kernels=use):
            runs[use] = relax_newton(model, x0, force_tol=1e-9)
    a, b = runs[False], runs[True]
    assert a.success and b.success
    assert abs(a.energy - b.energy) <= 1e-12 * abs(a.energy)
    springs = model.terms[0]
    np.testing.assert_allclose(springs.lengths(a.x), springs.lengths(b.x), rtol=1e-7)


def test_the_shipped_study_runs_without_the_kernels():
    """The paper's config (points per surface x 2 surfaces x 3 unknowns, with room for the cut's
    extra points) stays below the threshold: its jobs never import numba."""
    from pathlib import Path

    import yaml

    cfg = yaml.safe_load((Path(__file__).parents[1] / "config" / "config.yaml").read_text())
    assert 2 * 3 * 1.5 * cfg["mesh"]["points_per_surface"] < compiled.KERNELS_MIN_UNKNOWNS


def _springs_pair(monkeypatch, i, j, rest, k, n):
    """The same springs without and with the compiled loops (the threshold is the only switch)."""
    from umbrella.model.energy import Springs

    off = Springs.create(i, j, rest, k, n)
    assert off._kernels is None  # decided (and kept) on first use
    monkeypatch.setattr(compiled, "KERNELS_MIN_UNKNOWNS", 0)
    on = Springs.create(i, j, rest, k, n)
    assert off._kernels is None and on._kernels is not None
    return off, on


def _lattice_springs(mesh, seed=3):
    """A mesh's springs at random rest lengths and stiffnesses, with duplicated and zero-length
    springs added (the floor's branch and a point block shared by two springs)."""
    rng = np.random.default_rng(seed)
    i = mesh["springs"]["i"].to_numpy(np.int64)
    j = mesh["springs"]["j"].to_numpy(np.int64)
    i = np.concatenate([i, i[:5], [0]])
    j = np.concatenate([j, j[:5], [1]])
    x = mesh["points"][["x", "y", "z"]].to_numpy(float).copy()
    x[1] = x[0]  # the last spring has length 0
    rest = rng.uniform(0.5, 1.5, len(i)) * np.linalg.norm(x[i] - x[j], axis=1).mean()
    rest[-1] = 0.0
    return i, j, rest, rng.uniform(0.5, 2.0, len(i)), x


@pytest.mark.parametrize("stretch", [1.0, 0.6, 1.4])  # compressed springs make projected differ
def test_spring_terms_are_the_numpy_ones_to_the_bit(small_linear30, monkeypatch, stretch):
    i, j, rest, k, x = _lattice_springs(small_linear30)
    off, on = _springs_pair(monkeypatch, i, j, rest * stretch, k, len(x))
    rng = np.random.default_rng(4)
    y = x + 0.01 * rng.normal(size=x.shape)
    y[1] = y[0]
    z = y + 1e-5 * rng.normal(size=x.shape)
    assert np.array_equal(off.gradient(y), on.gradient(y))
    assert off.energy_change(y, z) == on.energy_change(y, z)
    for projected in (False, True):
        a, b = off.hessian(y, projected), on.hessian(y, projected)
        assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
        assert np.array_equal(a.data, b.data)
    # and both are right: the Hessian is the gradient's derivative (central differences; away
    # from points 0 and 1, whose zero-length spring has by design no direction and no stiffness)
    d = rng.normal(size=x.shape)
    eps = 1e-6
    fd = (on.gradient(y + eps * d) - on.gradient(y - eps * d))[2:] / (2 * eps)
    Hd = (on.hessian(y) @ d.ravel()).reshape(-1, 3)[2:]
    np.testing.assert_allclose(Hd, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


def test_the_spring_patterns_of_both_builds_are_the_same(small_linear30, monkeypatch):
    i, j, rest, k, x = _lattice_springs(small_linear30)
    off, on = _springs_pair(monkeypatch, i, j, rest, k, len(x))
    a, b = off.pattern, on.pattern
    assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
    assert a.indices.dtype == b.indices.dtype and a.indptr.dtype == b.indptr.dtype


def test_heap_kept_keeps_freed_memory_in_the_process_only_for_large_problems(monkeypatch):
    """``compiled.heap_kept``: inside it (large problem, glibc) a freed 64-MB array stays in the
    heap as free bytes (glibc's ``mallinfo2``); outside it, and for a small problem, glibc unmaps
    it; nested uses hold until the outermost ends."""
    import ctypes

    from umbrella.solve import compiled

    libc = compiled._glibc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        pytest.skip("not glibc >= 2.33")

    class Mallinfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
                     "fordblks", "keepcost")]

    libc.mallinfo2.restype = Mallinfo2

    def freed_bytes_kept():
        a = np.ones(8 * 2 ** 20)  # 64 MB
        before = libc.mallinfo2().fordblks
        del a
        return libc.mallinfo2().fordblks - before

    big = compiled.KERNELS_MIN_UNKNOWNS
    assert freed_bytes_kept() < 2 ** 20  # default: mmapped, unmapped when freed
    with compiled.heap_kept(big - 1):
        assert freed_bytes_kept() < 2 ** 20
    with compiled.heap_kept(big):
        with compiled.heap_kept(big):  # nested: the outer one still holds after the inner one
            pass
        assert freed_bytes_kept() >= 64 * 2 ** 20
    assert freed_bytes_kept() < 2 ** 20  # the defaults are back
