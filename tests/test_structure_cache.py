"""The warm worker's per-mesh cache (umbrella.solve.structure_cache.StructureCache, passed down to
what builds each part): what it keeps gives the same answers, bit for bit, as building it anew,
and a mesh written again is read again."""

import numpy as np
import pytest

from umbrella.study import meshio, run
from umbrella.solve import structure_cache
from umbrella.solve.structure_cache import StructureCache


@pytest.fixture
def cache():
    return StructureCache()


def test_without_a_cache_every_part_is_built_and_no_key_computed():
    calls = []
    for _ in range(3):
        structure_cache.get_or_build(None, lambda: pytest.fail("no key is computed without a cache"),
                                     lambda: calls.append(1))
    assert len(calls) == 3


def test_builds_once_per_key_and_drops_the_least_recently_used():
    cache = StructureCache(max_bytes=2 * 800)  # two of the 800-byte values
    built = []

    def get(k):
        return cache.get_or_build(lambda: k, lambda: built.append(k) or (k, np.zeros(100)))[0]

    assert [get("a"), get("a"), get("b"), get("a")] == ["a", "a", "b", "a"]
    assert built == ["a", "b"] and cache.stats()["bytes"] == 1600
    get("c")           # evicts b (a was used last)
    get("a")
    get("b")           # built again
    assert built == ["a", "b", "c", "b"]
    assert cache.stats()["entries"] == 2 and cache.stats()["bytes"] == 1600


def test_nbytes_counts_the_arrays_a_structure_holds(small_linear30):
    """The bytes a kept mesh and analysis hold: exactly their arrays' and tables' (shared once)."""
    from umbrella.solve.cholesky import CholeskyAnalysis

    a = np.zeros(1000)
    assert structure_cache.nbytes(dict(x=a, y=[a, a[10:]], z=(1, "s"))) == 8000
    assert structure_cache.nbytes(small_linear30) >= sum(
        int(small_linear30[k].memory_usage(index=True).sum()) for k in ("points", "springs", "triangles"))
    import scipy.sparse as sp

    G = sp.random(50, 50, density=0.1, random_state=0, format="csr")
    an = CholeskyAnalysis((G + G.T + sp.identity(50)).tocsr())
    assert structure_cache.nbytes(an) >= an.perm.nbytes + an.owner.nbytes


def test_frozen_finds_what_is_kept_and_keeps_nothing_new(cache):
    cache.get_or_build(lambda: "kept", lambda: 1)
    cache.freeze()
    assert cache.get_or_build(lambda: "kept", lambda: pytest.fail("was kept")) == 1
    assert cache.get_or_build(lambda: "new", lambda: 2) == 2
    assert cache.stats()["entries"] == 1


def test_array_key_names_content_not_identity():
    a = np.arange(10, dtype=np.int64)
    assert structure_cache.array_key(a) == structure_cache.array_key(a.copy())
    assert structure_cache.array_key(a) != structure_cache.array_key(a[::-1].copy())
    assert structure_cache.array_key(a) != structure_cache.array_key(a.astype(np.int32))
    assert structure_cache.array_key(a[:5], a[5:]) != structure_cache.array_key(a[:4], a[4:])


def _relax(mesh, lam0, cache=None):
    key = dict(scene="baseline", cut="linear", angle=30.0, mesh=0, lambda0=lam0, lambdaR=0.975, p=1.0)
    return run.RunSpec(key, {}, {"solver": "newton", "force_tol": 1e-6}, {"tip_z": [0.02, 0.3]}).run(mesh, cache=cache)


def test_kept_structure_gives_bit_identical_relaxations(small_linear30):
    """Two runs of one mesh with the pattern and Cholesky analysis kept (primed first, as the
    worker does) end exactly where runs that build everything themselves end."""
    fresh = {lam: _relax(small_linear30, lam) for lam in (0.8, 0.85)}
    cache = StructureCache()
    run.prime_structure(small_linear30, {}, cache)
    primed = cache.stats()
    assert primed["builds"] == 3  # the Hessian pattern, the analysis, the "primed" mark
    kept = {lam: _relax(small_linear30, lam, cache) for lam in (0.8, 0.85)}
    after = cache.stats()
    assert after["builds"] == primed["builds"], "a run built a part the worker had kept"
    assert after["hits"] - primed["hits"] == 4  # pattern and analysis, for each run
    for lam in fresh:
        (row0, res0), (row1, res1) = fresh[lam], kept[lam]
        assert res0.success and res1.success
        np.testing.assert_array_equal(res1.x, res0.x)
        assert row1["energy"] == row0["energy"] and row1["alpha_ratio"] == row0["alpha_ratio"]


def test_a_rewritten_mesh_is_read_again(tmp_path, cache, small_linear30):
    prefix = tmp_path / "m"
    meshio.save_mesh(small_linear30, prefix)
    first = meshio.load_mesh_kept(prefix, cache)
    assert meshio.load_mesh_kept(prefix, cache) is first  # kept
    assert meshio.load_mesh_kept(prefix) is not first     # without the cache: read anew
    moved = dict(small_linear30, points=small_linear30["points"].assign(z=small_linear30["points"]["z"] + 0.01))
    meshio.save_mesh(moved, prefix)
    again = meshio.load_mesh_kept(prefix, cache)
    assert again is not first and again["content_hash"] != first["content_hash"]
    np.testing.assert_allclose(again["points"]["z"], first["points"]["z"] + 0.01)


def test_a_missing_mesh_file_is_reported_as_without_the_cache(tmp_path, cache, small_linear30):
    prefix = tmp_path / "m"
    meshio.save_mesh(small_linear30, prefix)
    meshio.mesh_paths(prefix)["springs"].unlink()
    with pytest.raises(ValueError, match="springs.parquet: file not found"):
        meshio.load_mesh_kept(prefix, cache)


def test_no_module_keeps_a_cache_of_its_own():
    """The cache is an object passed down, not a module's state: structure_cache holds no store
    (no dict of its own at module level), and a StructureCache's store is its own."""
    assert not [k for k, v in vars(structure_cache).items() if isinstance(v, dict) and not k.startswith("__")]
    a, b = StructureCache(), StructureCache()
    a.get_or_build(lambda: "k", lambda: 1)
    assert b.get_or_build(lambda: "k", lambda: 2) == 2 and a.stats()["entries"] == b.stats()["entries"] == 1

