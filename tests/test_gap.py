"""Where the wound stays open: the gap profile along the cut, against exact cases.

An exact (conforming) cut samples both faces at the same distances from the apex, so at
the initial state the two faces' points at radius r are a chord 2 r sin(alpha0/2) apart;
a similarity scales every opening by its factor; faces rotated past each other open by a
known negative amount; faces far apart touch nowhere and faces brought within the contact
range touch everywhere.
"""

import numpy as np
import pytest

from umbrella.model import mesh as M
from umbrella.study import metrics
from umbrella.model.geometry import profiles
from umbrella.study.run import RunSpec, build_model, gap_of, strain_field, widest_radius
from umbrella.study.tables import GAP_COLUMNS, frame_table

N = 400
CONTACT = {"effects": ["contact"], "contact": {"distance": 0.0625, "stiffness": 10.0}}  # as admissible.yaml


@pytest.fixture(scope="module")
def base():
    return M.build_base_mesh(profiles(), N, seed=11, index=0, method="delaunay")


@pytest.fixture(scope="module")
def cut(base):
    memo = {}

    def get(kind="linear", angle=30.0):
        if (kind, angle) not in memo:
            memo[kind, angle] = M.apply_cut(base, kind, angle, cut_faces="exact", profiles=profiles())
        return memo[kind, angle]

    return get


def _x0(m):
    return m["points"][["x", "y", "z"]].to_numpy(float)


@pytest.mark.parametrize("kind,angle", [("linear", 30.0), ("linear", 15.0), ("spiral", 30.0)])
def test_initial_opening_of_an_exact_wedge_is_the_chord(cut, kind, angle):
    m = cut(kind, angle)
    R = m["meta"]["R"]
    prof = metrics.gap_profile(m, _x0(m))
    assert set(prof["surface"]) == {"outer", "inner"} and set(prof["side"]) == {"left", "right"}
    assert len(prof) == int(m["points"]["cut_edge"].sum()) - 2          # every face point but the apexes
    chord = 2 * prof["r"] * np.sin(np.radians(angle) / 2)
    np.testing.assert_allclose(prof["opening_initial"], chord, rtol=0, atol=1e-9 * R)
    np.testing.assert_allclose(prof["opening"], chord, rtol=0, atol=1e-9 * R)
    g = metrics.gap_metrics(prof)
    assert g["rim_gap_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert np.isnan(g["contact_fraction"]) and np.isnan(g["contact_force"])   # no contact state
    # each face stands for its polyline length from the apex to the rim
    for (s, side), sub in prof.groupby(["surface", "side"]):
        sub = sub.sort_values("s")
        x = _x0(m)[sub["id"].to_numpy()]
        apex = _x0(m)[m["points"]["surface"].eq(s).to_numpy()
                      & (np.hypot(*_x0(m)[:, :2].T) < 1e-9 * R)][0]
        poly = np.linalg.norm(np.diff(np.vstack([apex, x]), axis=0), axis=1).sum()
        assert sub["length"].sum() == pytest.approx(poly, rel=1e-12)


def test_similarity_scales_every_opening(cut):
    m = cut()
    x0 = _x0(m)
    th = 0.7
    Q = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1.0]])
    Q = Q @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    lam = 0.83
    prof = metrics.gap_profile(m, lam * x0 @ Q.T + np.array([5.0, -3.0, 40.0]))
    np.testing.assert_allclose(prof["opening"], lam * prof["opening_initial"], rtol=1e-9)
    assert metrics.gap_metrics(prof)["rim_gap_ratio"] == pytest.approx(lam, rel=1e-9)


def _rotate(x, idx, phi):
    c, s = np.cos(phi), np.sin(phi)
    y = x.copy()
    y[idx, 0], y[idx, 1] = c * x[idx, 0] - s * x[idx, 1], s * x[idx, 0] + c * x[idx, 1]
    return y


def _faces(m):
    return {s: line["faces"] for s, line in metrics.face_lines(m).items()}


def test_faces_rotated_past_each_other_have_negative_opening(cut):
    """The left face rotated by -1.5 alpha0 about the axis lies alpha0/2 beyond the right face:
    opening -2 r sin(alpha0/4) at every point (the right face's partners are the rotated points)."""
    m = cut()
    a0 = np.radians(30.0)
    left = np.concatenate([f[1] for f in _faces(m).values()])
    x = _rotate(_x0(m), left, -1.5 * a0)
    prof = metrics.gap_profile(m, x, align=False)
    np.testing.assert_allclose(prof["opening"], -2 * prof["r"] * np.sin(a0 / 4), rtol=1e-9)
    g = metrics.gap_metrics(prof)
    assert g["rim_gap_ratio"] == pytest.approx(-np.sin(a0 / 4) / np.sin(a0 / 2), rel=1e-9)


def _contact(m):
    R = widest_radius(m)
    return build_model(m, CONTACT, strain_field(CONTACT, 1.0, 1.0, 1.0), R), R


def test_contact_fraction_is_zero_where_the_faces_never_meet_and_one_where_they_touch(cut):
    m = cut()
    model, R = _contact(m)
    x0 = _x0(m)
    prof, g = gap_of(m, CONTACT, model, x0, R)
    assert g["contact_fraction"] == 0.0 and g["contact_force"] == 0.0
    assert not prof["in_contact"].any() and (prof["force"] == 0).all()
    # both faces turned towards each other until 0.3 contact ranges apart at the rim:
    # every face point is within range of the opposite wall and pushed back
    term = next(t for t in model.terms[1:])
    dhat = 0.0625 * float(np.mean(model.terms[0].lengths(x0)))
    eps = 0.3 * dhat / R
    faces = _faces(m)
    a0 = np.radians(30.0)
    x = _rotate(x0, np.concatenate([f[1] for f in faces.values()]), -(a0 - eps) / 2)
    x = _rotate(x, np.concatenate([f[-1] for f in faces.values()]), (a0 - eps) / 2)
    state = metrics.contact_state(term, x)
    prof, g = gap_of(m, CONTACT, model, x, R)
    assert prof["in_contact"].all()
    assert g["contact_fraction"] == pytest.approx(1.0, abs=1e-12)
    assert g["contact_force"] > 0
    # the load is half the summed force magnitudes (each push counted once)
    assert g["contact_force"] == pytest.approx(0.5 * np.linalg.norm(state["force"], axis=1).sum(), rel=1e-12)
    np.testing.assert_allclose(prof["opening"], 2 * prof["r"] * np.sin(eps / 2), rtol=1e-6)


def test_relaxed_row_carries_the_gap_columns_of_its_profile(cut, tmp_path):
    """A relaxation with contact writes the columns its gap profile gives, and the profile
    round-trips through the file contract (GAP_COLUMNS)."""
    m = cut()
    key = dict(lambda0=0.8, lambdaR=0.925, p=1.0, cut="linear", angle=30.0)
    row, res = RunSpec(key, CONTACT, {"solver": "newton", "force_tol": 1e-6}, {"tip_z": [0.02, 0.3]}).run(m)
    assert row["converged"]
    model, R = build_model(m, CONTACT, strain_field(CONTACT, 0.8, 0.925, 1.0), widest_radius(m)), widest_radius(m)
    prof, g = gap_of(m, CONTACT, model, res.x, R)
    for k, v in g.items():
        assert row[k] == v
    assert 0 < row["contact_fraction"] <= 1 and row["contact_force"] > 0
    base_row, _ = RunSpec(key, {}, {"solver": "newton", "force_tol": 1e-6}, {"tip_z": [0.02, 0.3]}).run(m)
    assert np.isnan(base_row["contact_fraction"]) and np.isnan(base_row["contact_force"])
    assert np.isfinite(base_row["rim_gap"])
    t = frame_table(prof, GAP_COLUMNS)
    assert t.schema.names == list(GAP_COLUMNS)
    assert t.column("in_contact").null_count == 0
    nc = frame_table(gap_of(m, {}, build_model(m, {}, strain_field({}, 1, 1, 1), R), res.x, R)[0], GAP_COLUMNS)
    assert nc.column("in_contact").null_count == nc.num_rows


def test_outputs_doc_lists_the_gap_columns():
    from pathlib import Path

    from umbrella.study.tables import markdown_table

    doc = (Path(__file__).resolve().parents[1] / "docs" / "outputs.md").read_text()
    assert markdown_table(GAP_COLUMNS) in doc


def test_gap_figure_picks_the_grid_points_nearest_the_marked_ones_and_draws_them(cut):
    """The `gap` scene figure of a contact sweep draws the grid points nearest figures.marked
    (repeats dropped) at the swept p nearest the example's, with their baseline twins; each
    panel draws the given profiles (the plotted openings are the table's)."""
    import matplotlib

    matplotlib.use("Agg")
    from umbrella.figures import scenes as SP

    sw = dict(scene="contact", cut="linear", angle=[30.0], meshes=2, p=[2.0, 0.5],
              lambda0=[0.8, 0.85], lambdaR=[0.925, 0.975])
    cfg = dict(sweeps={"s": sw}, scenes={"baseline": {}, "contact": CONTACT},
               figures=dict(marked=[[0.9, 0.975], [0.86, 0.97], [0.8, 0.925]], example=[0.825, 0.975, 1.0]),
               metrics=dict(proper_band=[-0.1, 0.1]))
    figs = [f for f in SP.scene_figures(cfg) if f["kind"] == "gap"]
    assert [f["name"] for f in figs] == ["s_gap"]
    keys = SP.gap_keys(cfg, SP._sweep_keys(cfg, "s"))
    assert [(k["lambda0"], k["lambdaR"], k["p"], k["mesh"]) for k in keys] == [
        ("0.85", "0.975", "0.5", "0"), ("0.8", "0.925", "0.5", "0")]
    inp = SP.figure_inputs(cfg, figs[0])
    assert len(inp["gaps"]) == 4 and all(p.endswith(".gap.parquet") for p in inp["gaps"])
    assert sum("/baseline/" in p for p in inp["gaps"]) == 2
    m = cut()
    prof = metrics.gap_profile(m, _x0(m))
    row = dict(alpha_ratio=1.0, contact_fraction=0.0)
    fig = SP.fig_gap_profiles([(prof, prof)], [(row, row)], ["one point"])
    ax = fig.axes[0]
    outer_left = prof[(prof["surface"] == "outer") & (prof["side"] == "left")].sort_values("s")
    drawn = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == len(outer_left)]
    assert drawn and all(np.allclose(ln.get_ydata(), outer_left["opening"]) for ln in drawn[:2])


@pytest.mark.parametrize("faces", ["exact", "jagged"])
def test_face_lines_are_the_contact_faces(base, faces):
    """metrics.face_lines (which must not import umbrella.model.effects: a baseline run loads no
    effects) finds exactly effects.cut_faces's points, less each surface's apex."""
    from umbrella.model import effects

    for kind in ("linear", "spiral"):
        m = M.apply_cut(base, kind, 30.0, cut_faces=faces, profiles=profiles())
        ref, lines = effects.cut_faces(m), metrics.face_lines(m)
        assert set(lines) == {"outer", "inner"}
        for s, line in lines.items():
            for sd in (1, -1):
                assert set(line["faces"][sd]) == set(ref[s][sd]) - {line["apex"]}
