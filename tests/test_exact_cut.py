"""Exact (conforming) cut faces: geometry, topology, quality, replicate identity, convergence."""

import re

import numpy as np
import pytest

from umbrella.model import cuts as C
from umbrella.model import mesh as M
from umbrella.study import metrics
from umbrella.model.geometry import SURFACES, profiles, surface_normals

N = 800
CASES = [("linear", 30.0), ("linear", 15.0), ("spiral", 30.0), ("spiral", 90.0), ("linear", 240.0)]


@pytest.fixture(scope="module")
def profs():
    return profiles()


@pytest.fixture(scope="module")
def base(profs):
    return M.build_base_mesh(profs, N, seed=11, index=0, method="delaunay")


@pytest.fixture(scope="module")
def meshes(base, profs):
    return {c: M.apply_cut(base, *c, cut_faces="exact", profiles=profs) for c in CASES}


def _xyz(P):
    return P[["x", "y", "z"]].to_numpy(float)


def _tris(m, s):
    T = m["triangles"]
    return T.loc[T["surface"] == s, ["a", "b", "c"]].to_numpy()


@pytest.mark.parametrize("case", CASES)
def test_cut_edge_points_lie_on_the_cut_surface(meshes, profs, case):
    cut, a = case
    m = meshes[case]
    P, R = m["points"], m["meta"]["R"]
    for s in SURFACES:
        on = (P["surface"] == s).to_numpy()
        x = _xyz(P)[on & P["cut_edge"].to_numpy()]
        r = np.hypot(x[:, 0], x[:, 1])
        # on the surface of revolution ...
        np.testing.assert_allclose(r, profs[s].r(x[:, 2]), rtol=0, atol=1e-9 * R)
        # ... and on a face theta = theta_c(r) +- alpha0/2 (apex: r = 0, z = z_apex)
        apex = r < 1e-9 * R
        assert apex.sum() == 1 and np.isclose(x[apex, 2], profs[s].z_apex)
        th = np.arctan2(x[~apex, 1], x[~apex, 0])
        tc = C.cut_centreline(r[~apex], cut, 45.0, 0.1, R)
        d = np.minimum(np.abs(C.wrap_angle(th - tc - np.radians(a) / 2)),
                       np.abs(C.wrap_angle(th - tc + np.radians(a) / 2)))
        assert np.max(d * r[~apex]) < 1e-9 * R
        # both faces reach the rim (z = 0) and the apex's first samples
        assert np.isclose(x[:, 2].min(), 0.0, atol=1e-9 * R)


@pytest.mark.parametrize("case", CASES)
def test_disc_orientation_quality_and_nothing_in_the_wedge(meshes, profs, case):
    cut, a = case
    m = meshes[case]
    P, R = m["points"], m["meta"]["R"]
    x = _xyz(P)
    for s in SURFACES:
        tri = _tris(m, s)
        c = M.check_disc(tri, len(P))
        on = (P["surface"] == s).to_numpy()
        assert c["is_disc"] and c["unreferenced"] == len(P) - on.sum()
        # outward normals (independent of the plane orientation used to build them)
        p = x[tri]
        nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert np.all(np.einsum("ij,ij->i", nrm, surface_normals(profs[s], p.mean(1))) > 0)
        q = M.triangle_quality(x, tri, profs[s])
        assert q["inverted"] == 0 and q["min_area"] > 0
        at_face = P["cut_edge"].to_numpy()[tri].any(axis=1)
        assert M.triangle_quality(x, tri[at_face])["min_angle_deg"] >= M.EXACT_MIN_ANGLE_DEG
        # no triangle inside the wedge
        assert not C.in_cut(p.mean(1), cut, a, 45.0, 0.1, R).any()
        # the boundary is the rim plus the two faces: every face point is on it, and
        # every other boundary point is near the rim
        loop = M.boundary_loops(tri, len(P))[0]
        edge = P["cut_edge"].to_numpy()
        assert set(np.flatnonzero(edge & on)) <= set(loop)
        h = M.surface_spacing(profs[s], N)
        other = [v for v in loop if not edge[v]]
        assert x[other, 2].max() <= M.RIM_Z_MAX * h
        # consecutive face points along the boundary are joined (the faces are edges)
        lp = np.asarray(loop)
        e = edge[lp] & edge[np.roll(lp, -1)]
        assert e.sum() >= edge[on].sum() - 3


@pytest.mark.parametrize("case", CASES)
def test_cross_springs_do_not_bridge_the_wedge(meshes, case):
    cut, a = case
    m = meshes[case]
    P, S, R = m["points"], m["springs"], m["meta"]["R"]
    x = _xyz(P)
    cr = S[S["kind"] == "cross"]
    i, j = cr["i"].to_numpy(), cr["j"].to_numpy()
    surf = P["surface"].to_numpy()
    assert np.all(surf[i] != surf[j])
    # straight segment sampled at 9 points: none strictly inside the wedge away from its ends
    for t in np.linspace(0.1, 0.9, 9):
        seg = (1 - t) * x[i] + t * x[j]
        side = C.side_of_bisector(x, cut, 45.0, 0.1, R)
        crossing = (side[i] != side[j]) & C.in_cut(seg, cut, a - 1e-6, 45.0, 0.1, R)
        assert not crossing.any()
    deg = np.bincount(np.r_[i, j], minlength=len(P))
    assert deg.min() >= 1


def test_cut_edge_marks_exactly_the_new_points(meshes):
    for m in meshes.values():
        P = m["points"]
        np.testing.assert_array_equal(P["cut_edge"].to_numpy(), P["base_id"].to_numpy() < 0)
        assert np.array_equal(P["id"].to_numpy(), np.arange(len(P)))


def test_replicate_identity_away_from_the_cut(base, meshes, profs):
    """The random samples kept are the base's own, bit for bit, and exactly those
    outside the wedge and >= EDGE_CLEARANCE h from its faces (checked against an
    independent, 10x finer face polyline)."""
    bp = base["points"].set_index("base_id")
    far_sets = []
    for (cut, a), m in meshes.items():
        P, R = m["points"], m["meta"]["R"]
        kept = P[P["base_id"] >= 0]
        np.testing.assert_array_equal(_xyz(kept), bp.loc[kept["base_id"], ["x", "y", "z"]].to_numpy())
        for s in SURFACES:
            bs = base["points"][base["points"]["surface"] == s]
            h = M.surface_spacing(profs[s], N)
            fine = np.vstack([M.sample_face(profs[s], cut, a, side, 0.06 * h, R=R, fine=0.01)[0]
                              for side in (1, -1)] + [[[0, 0, profs[s].z_apex]]])
            d = np.min(np.linalg.norm(_xyz(bs)[:, None, :] - fine[None], axis=2), axis=1)
            wedge = C.in_cut(_xyz(bs), cut, a, 45.0, 0.1, R)
            want = set(bs["base_id"][(d >= M.EDGE_CLEARANCE * h * 1.001) & ~wedge])
            got = set(kept["base_id"][kept["surface"] == s])
            border = set(bs["base_id"][np.abs(d - M.EDGE_CLEARANCE * h) < 0.002 * h])
            assert want - border <= got <= want | border
            far_sets.append(set(bs["base_id"][(d > 2 * h) & ~wedge]))
    # a sample far from every cut is in every mesh, with the same position
    common = set.intersection(*far_sets[0::2]) | set.intersection(*far_sets[1::2])
    for m in meshes.values():
        assert common <= set(m["points"]["base_id"]) or not common


@pytest.mark.parametrize("case", CASES)
def test_alpha_initial_is_alpha0(meshes, case):
    """The face samples of both faces sit at the same arc lengths, so the tip means are
    rotations of each other by alpha0 about the axis, and the apex is the centre."""
    cut, a = case
    m = meshes[case]
    P = m["points"]
    row = metrics.compute(P, _xyz(P), cut, a, R=m["meta"]["R"], tip_z=(0.02, 0.3))
    assert abs(row["alpha_initial"] - a) < 1e-9
    assert row["alpha_ratio"] == pytest.approx(1.0, abs=1e-12)


def test_jagged_alpha_initial_is_off_by_the_spacing(base, profs):
    """What the exact faces fix: the jagged cut's initial angle exceeds alpha0 by O(h/R)."""
    m = M.apply_cut(base, "linear", 30.0)
    P = m["points"]
    row = metrics.compute(P, _xyz(P), "linear", 30.0, R=m["meta"]["R"], tip_z=(0.02, 0.3))
    h = M.surface_spacing(profs["outer"], N)
    assert 30.0 < row["alpha_initial"] < 30.0 + np.degrees(8 * h / m["meta"]["R"])


def test_default_and_uncut_are_the_paper_construction(base, profs):
    a = M.apply_cut(base, "spiral", 30.0)
    b = M.apply_cut(base, "spiral", 30.0, cut_faces="jagged", profiles=profs)
    for k in ("points", "springs", "triangles"):
        assert a[k].equals(b[k])
    u = M.apply_cut(base, "none", 30.0, cut_faces="exact", profiles=profs)
    assert u["points"].equals(M.apply_cut(base, "none", 30.0)["points"])
    with pytest.raises(ValueError, match="cut_faces"):
        M.apply_cut(base, "linear", 30.0, cut_faces="smooth")
    with pytest.raises(ValueError, match="profiles"):
        M.apply_cut(base, "linear", 30.0, cut_faces="exact")


def test_exact_closure_converges_faster_than_jagged(profs):
    """Cheap convergence property at the paper's example point (one replicate, 600 vs
    1200 points): the exact faces' alpha ratio moves less than the jagged one's
    (measured here: exact 0.042, jagged 0.128; docs/refinement.md for the full study)."""
    from umbrella.study.run import RunSpec

    key = dict(lambda0=0.825, lambdaR=0.975, p=1.0)
    relax_cfg = dict(solver="newton", force_tol=1e-6)
    ratio = {}
    for n in (600, 1200):
        b = M.build_base_mesh(profs, n, seed=20251213, index=0, method="delaunay")
        for mode in ("jagged", "exact"):
            m = M.apply_cut(b, "linear", 30.0, cut_faces=mode, profiles=profs)
            row, res = RunSpec(key, {}, relax_cfg, dict(tip_z=(0.02, 0.3))).run(m)
            assert res.success
            ratio[mode, n] = row["alpha_ratio"]
    d_exact = abs(ratio["exact", 600] - ratio["exact", 1200])
    d_jagged = abs(ratio["jagged", 600] - ratio["jagged", 1200])
    assert d_exact < d_jagged / 2 and d_exact < 0.05


# ----------------------------------------------------------------------------- the study's tables

def _synthetic_rows():
    """alpha = -0.4 + 40/sqrt(n) +- 0.01 (two meshes), exact; jagged drifts by 0.1 per doubling."""
    import pandas as pd

    from umbrella.study import refinement as RF

    rows = []
    for n in (1000, 2000, 4000, 8000):
        for mesh, e in ((0, -0.01), (1, 0.01)):
            for mode, a in (("exact", -0.4 + 40 / np.sqrt(n)), ("jagged", -0.1 * np.log2(n / 1000))):
                rows.append(dict(point="x", cut_faces=mode, points_per_surface=n, mesh=mesh,
                                 cut="linear", angle=30.0, lambda0=0.8, lambdaR=0.9, p=1.0,
                                 alpha_initial=30.0, alpha_final=0.0, alpha_ratio=a + e,
                                 height_ratio=1.0, radius_rim_ratio=1.0, converged=True,
                                 n_points=2 * n, wall_s=1.0))
    rows.append(dict(rows[-1], mesh=2, alpha_ratio=99.0, converged=False))
    return pd.DataFrame(rows, columns=RF.ROW_COLUMNS)


def test_summarise_means_std_and_successive_differences():
    from umbrella.study import refinement as RF

    t = RF.summarise(_synthetic_rows())
    ex = t[t["cut_faces"] == "exact"].set_index("points_per_surface")
    n = np.array([1000, 2000, 4000, 8000])
    np.testing.assert_allclose(ex["alpha_ratio_mean"], -0.4 + 40 / np.sqrt(n), atol=1e-12)
    np.testing.assert_allclose(ex["alpha_ratio_std"], np.sqrt(2) * 0.01, atol=1e-12)
    np.testing.assert_allclose(ex["d_alpha_ratio"].iloc[1:], np.diff(40 / np.sqrt(n)), atol=1e-12)
    assert np.isnan(ex["d_alpha_ratio"].iloc[0])
    jg = t[t["cut_faces"] == "jagged"].set_index("points_per_surface")
    assert jg.loc[8000, "not_converged"] == 1 and jg.loc[8000, "alpha_ratio_count"] == 2
    # 40/sqrt(n) steps: 0.370, 0.262, 0.185 -> within 0.3 from 2000 on, within 0.2 from 4000;
    # jagged steps 0.1 -> within 0.2 from 1000, never within 0.05
    conv = RF.converged_from(t, tol=0.2)
    assert conv[("x", "exact")] == 4000 and conv[("x", "jagged")] == 1000
    assert RF.converged_from(t, tol=0.3)[("x", "exact")] == 2000
    assert RF.converged_from(t, tol=0.05)[("x", "jagged")] is None
    assert "### x, exact" in RF.markdown(t, 0.2)


def test_zero_crossings_interpolate_the_proper_point():
    import pandas as pd

    from umbrella.study import refinement as RF

    l0 = np.array([0.8, 0.85, 0.9])
    runs = pd.DataFrame(dict(scene="baseline", cut="linear", angle=30.0, p=1.0, lambdaR=0.975,
                             lambda0=l0, alpha_ratio=4.0 * (l0 - 0.83), converged=True))
    z = RF.zero_crossings(runs)
    assert len(z) == 1 and z["lambda0_proper"].iloc[0] == pytest.approx(0.83, abs=1e-12)
    runs["alpha_ratio"] = 1.0 + l0
    assert np.isnan(RF.zero_crossings(runs)["lambda0_proper"].iloc[0])


def test_side_by_side_phase_diagrams_show_each_studys_cell_means():
    """The refinement_compare figure draws each study's own mesh-mean alpha ratio in each cell
    (same sweep keys, same colour scale): the numbers printed in the cells are the inputs'."""
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd

    from umbrella.figures import refinement as RFIG
    from umbrella.figures.data import sweep_keys
    from umbrella.study.tables import SUMMARY_STATS

    sw = dict(scene="baseline", cut="linear", angle=[30.0], meshes=2, p=[1.0, 2.0],
              lambda0=[0.8, 0.9], lambdaR=[0.95, 1.0])
    keys = sweep_keys(sw)

    def runs(shift):
        rows = [dict(scene="baseline", cut="linear", angle=30.0, mesh=m, lambda0=l0, lambdaR=lr, p=p,
                     solver="newton", converged=True, alpha_ratio=shift + l0 - lr + 0.1 * p + (0.02 if m else -0.02))
                for m in (0, 1) for l0 in sw["lambda0"] for lr in sw["lambdaR"] for p in sw["p"]]
        df = pd.DataFrame(rows)
        for col in SUMMARY_STATS:  # the summary averages every statistic; only alpha_ratio is drawn
            df[col] = df.get(col, np.nan)
        return df

    fig = RFIG.phase_diagrams_side_by_side(runs(0.0), runs(-0.5), keys, ["1", "2"], labels=("jagged", "exact"))
    axes = [ax for ax in fig.axes if ax.texts]
    assert len(axes) == 4
    for ax, shift, p in zip(axes, (0.0, 0.0, -0.5, -0.5), (1.0, 2.0, 1.0, 2.0)):
        shown = sorted(float(t.get_text()) for t in ax.texts)
        want = sorted(round(shift + l0 - lr + 0.1 * p, 2) for l0 in sw["lambda0"] for lr in sw["lambdaR"])
        np.testing.assert_allclose(shown, want, atol=0.006)


def test_flat_spiral_failure_names_the_pitch(profs):
    """Issue 31: at pitch 5 deg exact spiral faces fail, and the error blamed the angle
    ("alpha0 = 30 deg is too narrow").  Outside the radial core the two faces (log spirals
    offset by alpha0 in azimuth) lie r alpha0 sin(pitch) apart: the message gives that width
    and names the pitch; the same cut at pitch 45 deg fits."""
    base = M.build_base_mesh(profs, 400, 20251213, 0)
    with pytest.raises(M.MeshError) as err:
        M.apply_cut(base, "spiral", 30.0, pitch_deg=5.0, cut_faces="exact", profiles=profs)
    msg = str(err.value)
    m = re.search(r"the cut is ([0-9.]+) wide across its faces there \(r ([0-9.]+) x 30 deg x "
                  r"sin\(pitch 5 deg\)\)", msg)
    assert m, msg
    width, r = float(m.group(1)), float(m.group(2))
    assert width == pytest.approx(r * np.deg2rad(30.0) * np.sin(np.deg2rad(5.0)), rel=0.05)
    assert "spiral_pitch_deg" in msg and "too narrow" not in msg
    M.apply_cut(base, "spiral", 30.0, pitch_deg=45.0, cut_faces="exact", profiles=profs)
