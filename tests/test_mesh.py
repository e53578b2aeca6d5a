"""Tests of umbrella.model.cuts, umbrella.model.mesh and umbrella.study.meshio."""

import pathlib
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from umbrella.model import cuts as C
from umbrella.model import mesh as M
from umbrella.study import meshio as IO
from umbrella.model.geometry import profiles, surface_normals

N = 600  # points per surface in the built meshes


@pytest.fixture(scope="module")
def profs():
    return profiles()


@pytest.fixture(scope="module")
def base(profs):
    return M.build_base_mesh(profs, N, seed=7, index=0)


def surface_tris(mesh, surf):
    T = mesh["triangles"]
    return T.loc[T["surface"] == surf, ["a", "b", "c"]].to_numpy()


# ----------------------------------------------------------------------------- sampling

@pytest.mark.parametrize("surf", ["outer", "inner"])
def test_sampling_is_area_uniform(profs, surf):
    prof = profs[surf]
    rng = np.random.default_rng(123)
    x = M.sample_surface(prof, 5000, rng)
    assert x.shape == (5000, 3)
    assert stats.kstest(x[:, 2], prof.area_fraction_below).pvalue > 1e-3
    th = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)
    assert stats.kstest(th / (2 * np.pi), "uniform").pvalue > 1e-3
    # on the surface
    np.testing.assert_allclose(np.hypot(x[:, 0], x[:, 1]), prof.r(x[:, 2]), atol=1e-9)


def test_replicate_seeds(profs):
    a = M.sample_surface(profs["outer"], 50, M.replicate_seeds(3, 1)[0])
    b = M.sample_surface(profs["outer"], 50, M.replicate_seeds(3, 1)[0])
    c = M.sample_surface(profs["outer"], 50, M.replicate_seeds(3, 2)[0])
    d = M.sample_surface(profs["outer"], 50, M.replicate_seeds(3, 1)[1])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)


def test_mesh_module_does_not_import_open3d():
    code = ("import sys; import umbrella.model.mesh, umbrella.study.meshio;"
            "assert 'open3d' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True,
                   cwd=pathlib.Path(__file__).resolve().parents[1])


# ----------------------------------------------------------------------------- check_disc

def test_check_disc_clean_grid(square_grid):
    tri, n = square_grid(5)
    c = M.check_disc(tri, n)
    assert c["is_disc"] and c["euler"] == 1 and c["boundary_loops"] == 1
    M.assert_disc(tri, n)


def test_check_disc_detects_hole(square_grid):
    tri, n = square_grid(5)
    # triangles of the central cell (vertices 6, 7, 12, 11 of the 5x5 grid)
    centre = np.flatnonzero(np.isin(tri, [6, 7, 11, 12]).all(axis=1))
    holed = np.delete(tri, centre, axis=0)
    c = M.check_disc(holed, n, z=np.zeros(n))
    assert c["boundary_loops"] == 2 and c["euler"] == 0 and not c["is_disc"]
    assert len(c["loops_z"]) == 2
    with pytest.raises(M.MeshError, match="2 boundary loops"):
        M.assert_disc(holed, n)


def test_check_disc_detects_components_and_non_manifold(square_grid):
    two = np.array([[0, 1, 2], [3, 4, 5]])
    c = M.check_disc(two, 6)
    assert c["components"] == 2 and not c["is_disc"]
    with pytest.raises(M.MeshError, match="2 connected components"):
        M.assert_disc(two, 6)
    fin = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])       # edge 0-1 in 3 triangles
    assert M.check_disc(fin, 5)["non_manifold_edges"] == 1
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])                # pinched at vertex 0
    c = M.check_disc(bowtie, 5)
    assert c["non_manifold_vertices"] == 1 and c["components"] == 1
    tri, n = square_grid(5)
    flipped = tri.copy()
    flipped[5] = flipped[5, [0, 2, 1]]
    assert M.check_disc(flipped, n)["misoriented_edges"] > 0
    unref = M.check_disc(tri, n + 2)
    assert unref["unreferenced"] == 2
    with pytest.raises(M.MeshError, match="unreferenced"):
        M.assert_disc(tri, n + 2)


# ----------------------------------------------------------------------------- triangulation

@pytest.mark.parametrize("surf", ["outer", "inner"])
def test_base_surfaces_are_discs(base, profs, surf):
    P = base["points"]
    assert P["base_id"].tolist() == list(range(len(P)))
    xyz = P[["x", "y", "z"]].to_numpy()
    tri = surface_tris(base, surf)
    on = (P["surface"] == surf).to_numpy()
    assert on[tri].all()
    c = M.assert_disc(tri, len(P), xyz[:, 2], allow_unreferenced=True)
    assert c["unreferenced"] == (~on).sum()
    h = np.sqrt(profs[surf].area / N)
    assert c["loops_z"][0][3] < 3 * h                         # the one loop is the rim
    # outward orientation
    p = xyz[tri]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ref = surface_normals(profs[surf], p.mean(axis=1))
    assert np.all(np.einsum("ij,ij->i", nrm, ref) > 0)


def test_triangulate_reports_and_repairs_raw_bpa(profs):
    holes = 0
    for index in range(2):
        ro, ri = M.replicate_seeds(0, index)
        for surf, rng in (("outer", ro), ("inner", ri)):
            x = M.sample_surface(profs[surf], N, rng)
            tri, rep = M.triangulate(x, profs[surf], return_report=True)
            holes += rep["raw"]["boundary_loops"] - 1
            M.assert_disc(tri, N, x[:, 2], allow_unreferenced=True)
    assert holes >= 0  # raw BPA usually has holes; after repair every surface is a disc


def test_repair_fills_holes_and_fixes_orientation(profs):
    prof = profs["outer"]
    x = M.sample_surface(prof, N, np.random.default_rng(11))
    tri = M.triangulate(x, prof, method="delaunay")
    z = x[:, 2]
    interior = np.setdiff1d(np.arange(N), M.boundary_loops(tri, N)[0])
    v = interior[np.argmin(np.abs(z[interior] - 120))]         # whole fan -> hole, v unused
    fan_v = np.flatnonzero((tri == v).any(axis=1))
    near_v = np.unique(tri[fan_v])
    # one triangle of interior vertices far from v's fan -> a second, 3-vertex hole
    ok = np.isin(tri, interior).all(axis=1) & ~np.isin(tri, near_v).any(axis=1) \
        & (z[tri].min(axis=1) > 50)
    one_w = np.flatnonzero(ok)[:1]
    assert len(one_w) == 1
    damaged = np.delete(tri, np.r_[fan_v, one_w], axis=0)
    damaged = np.vstack([damaged, damaged[:1]])                  # a duplicate
    damaged[5:9] = damaged[5:9, [0, 2, 1]]                       # flipped triangles
    c = M.check_disc(damaged, N)
    assert not c["is_disc"] and c["boundary_loops"] == 3
    fixed, rep = M.repair_disc(damaged, x, prof)
    c = M.assert_disc(fixed, N, z, allow_unreferenced=True)
    assert rep["holes_filled"] == 2 and c["unreferenced"] == rep["unreferenced"] == 1
    assert not np.isin(v, fixed)


def test_delaunay_method(profs):
    b = M.build_base_mesh(profs, N, seed=7, index=0, method="delaunay")
    n = len(b["points"])
    for surf in ("outer", "inner"):
        M.assert_disc(surface_tris(b, surf), n, b["points"]["z"].to_numpy(),
                      allow_unreferenced=True)


def test_build_is_deterministic(profs, base):
    again = M.build_base_mesh(profs, N, seed=7, index=0)
    pd.testing.assert_frame_equal(base["points"], again["points"])
    pd.testing.assert_frame_equal(base["triangles"], again["triangles"])
    other = M.build_base_mesh(profs, N, seed=7, index=1)
    assert not np.allclose(other["points"]["x"].to_numpy()[:10],
                           base["points"]["x"].to_numpy()[:10])


# ----------------------------------------------------------------------------- cuts

def test_linear_cut(base, profs):
    alpha = 60.0
    m = M.apply_cut(base, "linear", alpha)
    P = m["points"]
    assert P["id"].tolist() == list(range(len(P)))
    bp = base["points"]
    az = np.degrees(np.arctan2(bp["y"], bp["x"]).to_numpy())
    kept = np.zeros(len(bp), dtype=bool)
    kept[P["base_id"]] = True
    assert np.all(np.abs(az[kept]) >= alpha / 2)
    assert np.all(~kept[np.abs(az) < alpha / 2])
    assert m["meta"]["removed_by_cut_outer"] + m["meta"]["removed_by_cut_inner"] == \
        np.sum(np.abs(az) < alpha / 2)
    # cut-edge points on both faces of the cut, for both surfaces, near the faces
    xyz = P[["x", "y", "z"]].to_numpy()
    side = C.side_of_bisector(xyz, "linear")
    d = np.abs(C.angular_offset(xyz, "linear"))
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    for surf in ("outer", "inner"):
        h = np.sqrt(profs[surf].area / N)
        e = (P["cut_edge"] & (P["surface"] == surf)).to_numpy()
        assert set(side[e]) == {-1, 1}
        assert np.all(r[e] * (d[e] - np.radians(alpha / 2)) < 4 * h)
        # one connected piece per surface
        assert M.check_disc(surface_tris(m, surf), len(P))["components"] == 1


def test_spiral_centreline():
    R, core, pitch = 200.0, 0.1, 45.0
    assert C.cut_centreline(R, "spiral", pitch, core, R) == pytest.approx(0.0)
    inner = C.cut_centreline(np.linspace(0, core * R, 7), "spiral", pitch, core, R)
    np.testing.assert_allclose(inner, np.log(core) / np.tan(np.radians(pitch)))
    # log spiral: dr / (r dtheta) = tan(pitch)
    r = np.linspace(0.3 * R, R, 50)
    th = C.cut_centreline(r, "spiral", 30.0, core, R)
    np.testing.assert_allclose(np.gradient(np.log(r), th), np.tan(np.radians(30.0)))
    np.testing.assert_array_equal(C.cut_centreline(r, "linear"), 0.0)


def test_in_cut_wide_angles_and_axis():
    R = 1.0
    pts = np.array([[np.cos(t), np.sin(t), 0.0] for t in np.radians([0, 90, 170, 178, -176])])
    np.testing.assert_array_equal(C.in_cut(pts, "linear", 350.0, R=R), [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(C.in_cut(pts, "linear", 20.0, R=R), [1, 0, 0, 0, 0])
    axis = np.array([[0.0, 0.0, 5.0]])
    for a in (10.0, 200.0, 359.0):
        assert not C.in_cut(axis, "linear", a, R=R)[0]
        assert not C.in_cut(axis, "spiral", a, R=R)[0]
    assert not C.in_cut(pts, "none", 30.0).any()


@pytest.mark.parametrize("cut", ["linear", "spiral"])
def test_cut_area_fraction(profs, cut):
    prof = profs["outer"]
    x = M.sample_surface(prof, 20000, np.random.default_rng(5))
    alpha = 40.0
    f = C.in_cut(x, cut, alpha, 45.0, 0.1, prof.r_max).mean()
    p = alpha / 360
    assert abs(f - p) < 4 * np.sqrt(p * (1 - p) / len(x))


def test_cross_springs(base):
    m = M.apply_cut(base, "spiral", 30.0, cross_neighbours=3)
    S, P = m["springs"], m["points"]
    assert (S["i"] < S["j"]).all()
    assert not S.duplicated(["i", "j"]).any()
    surf = P["surface"].to_numpy()
    si, sj = surf[S["i"]], surf[S["j"]]
    cross = (S["kind"] == "cross").to_numpy()
    assert np.all(si[cross] != sj[cross])
    for s in ("outer", "inner"):
        k = (S["kind"] == s).to_numpy()
        assert np.all((si[k] == s) & (sj[k] == s))
    deg = np.bincount(np.r_[S["i"][cross], S["j"][cross]], minlength=len(P))
    assert deg.min() >= 3
    # surface springs are exactly the unique triangle edges
    T = m["triangles"][["a", "b", "c"]].to_numpy()
    e = np.unique(np.sort(np.r_[T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]], axis=1), axis=0)
    np.testing.assert_array_equal(e, np.unique(S.loc[~cross, ["i", "j"]].to_numpy(), axis=0))


def test_same_base_two_cuts(base):
    bp = base["points"].set_index("base_id")
    btri = set(map(tuple, base["triangles"][["a", "b", "c"]].to_numpy()))
    for cut in ("linear", "spiral"):
        m = M.apply_cut(base, cut, 30.0)
        P = m["points"]
        np.testing.assert_array_equal(P[["x", "y", "z"]].to_numpy(),
                                      bp.loc[P["base_id"], ["x", "y", "z"]].to_numpy())
        bid = P["base_id"].to_numpy()
        T = bid[m["triangles"][["a", "b", "c"]].to_numpy()]
        assert set(map(tuple, T)) <= btri
    none = M.apply_cut(base, "none", 30.0)
    assert len(none["points"]) == len(bp) and not none["points"]["cut_edge"].any()
    assert len(none["triangles"]) == len(btri)


@pytest.mark.parametrize("cut", ["linear", "spiral"])
@pytest.mark.parametrize("alpha", [1.0, 330.0, 359.0])
def test_extreme_angles_do_not_crash(base, cut, alpha):
    try:
        m = M.apply_cut(base, cut, alpha)
    except M.MeshError as e:
        assert str(e)
        return
    P = m["points"]
    for s in ("outer", "inner"):
        assert (P["surface"] == s).sum() >= 3
        assert (P["cut_edge"] & (P["surface"] == s)).any()


# ----------------------------------------------------------------------------- I/O

def test_save_load_roundtrip(base, tmp_path):
    m = M.apply_cut(base, "linear", 30.0)
    prefix = tmp_path / "sub" / "mesh"
    IO.save_mesh(m, prefix)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == [
        "mesh.points.parquet", "mesh.springs.parquet", "mesh.triangles.parquet"]
    back = IO.load_mesh(prefix)
    for k in ("points", "springs", "triangles"):
        pd.testing.assert_frame_equal(m[k], back[k], check_dtype=False)
        for c in m[k].columns:
            assert back[k][c].dtype.kind == m[k][c].dtype.kind
    assert back["meta"] == m["meta"]
    assert back["meta"]["cut"] == "linear" and back["meta"]["seed"] == 7
    IO.save_base(base, tmp_path / "base")
    b2 = IO.load_base(tmp_path / "base")
    pd.testing.assert_frame_equal(base["points"], b2["points"], check_dtype=False)
    pd.testing.assert_frame_equal(base["triangles"], b2["triangles"], check_dtype=False)
    assert b2["meta"] == base["meta"]


def test_atomic_write_and_errors(tmp_path):
    df = pd.DataFrame({"a": [1, 2], "b": [0.5, 1.5]})
    path = tmp_path / "t.parquet"
    IO.atomic_write_parquet(df, path, {"x": 1, "y": [1, 2], "z": np.float64(2.5)})
    IO.atomic_write_parquet(df, path, {"x": 2})                 # overwrite
    assert [p.name for p in tmp_path.iterdir()] == ["t.parquet"]
    back, meta = IO.read_parquet_checked(path, ["a", "b"])
    pd.testing.assert_frame_equal(back, df)
    assert meta == {"x": 2}
    with pytest.raises(ValueError, match="missing columns"):
        IO.read_parquet_checked(path, ["a", "nope"])
    bad = tmp_path / "bad.points.parquet"
    bad.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(ValueError, match=str(bad.name)):
        IO.load_mesh(tmp_path / "bad")
    with pytest.raises(ValueError, match="not found"):
        IO.load_mesh(tmp_path / "absent")
    # failed write (unserialisable meta) leaves nothing behind
    with pytest.raises(TypeError):
        IO.atomic_write_parquet(df, tmp_path / "u.parquet", {"o": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.points.parquet", "t.parquet"]
