"""Tests of umbrella.figures: every panel drawn from tiny synthetic tables and meshes.

No pipeline run: a synthetic two-surface umbrella (spherical caps on a polar
grid, the wedge |theta| < alpha0/2 removed) and synthetic run rows stand in
for the pipeline's files.  Checks: the colour contract (one map and range
per quantity, greyscale-readable maps), panel selection from the config,
missing values drawn as hatched cells, that every panel renders to a
non-empty PNG and PDF through the same ``render_panel`` the rules call, that
the registry alone wires a panel in, and that the DAG-time side imports
neither matplotlib nor pandas.
"""

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest

from umbrella.study import config as C
from umbrella import figures as P
from umbrella.study.meshio import atomic_write_parquet, save_mesh
from umbrella.study.tables import RUN_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
R_OUT, R_IN = 200.0, 185.0


def synthetic_mesh(alpha0=30.0, cut="linear", nr=5, nt=14):
    """Two spherical caps (outer, inner) on a polar grid without the cut wedge."""
    a0 = np.radians(alpha0) / 2
    theta = np.linspace(a0, 2 * np.pi - a0, nt)
    rows, tris, springs = [], [], []
    for s_i, (surf, Rs) in enumerate((("outer", R_OUT), ("inner", R_IN))):
        for i, f in enumerate(np.linspace(0.15, 0.95, nr)):
            for k, t in enumerate(theta):
                r = f * Rs
                rows.append(dict(x=r * np.cos(t), y=r * np.sin(t), z=np.sqrt(Rs**2 - r**2) - 0.3 * Rs,
                                 surface=surf, cut_edge=k in (0, nt - 1)))
        off = s_i * nr * nt
        for i in range(nr - 1):
            for k in range(nt - 1):
                a, b, c, d = (off + i * nt + k, off + (i + 1) * nt + k, off + (i + 1) * nt + k + 1,
                              off + i * nt + k + 1)
                tris += [(a, b, c, surf), (a, c, d, surf)]
    pts = pd.DataFrame(rows)
    pts.insert(0, "id", np.arange(len(pts)))
    pts.insert(1, "base_id", np.arange(len(pts)))
    tri = pd.DataFrame(tris, columns=["a", "b", "c", "surface"])
    for a, b, c, surf in tris:
        springs += [(min(u, v), max(u, v), surf) for u, v in ((a, b), (b, c), (c, a))]
    half = nr * nt
    springs += [(q, q + half, "cross") for q in range(half)]
    sp = pd.DataFrame(sorted(set(springs)), columns=["i", "j", "kind"])
    meta = dict(cut=cut, alpha0_deg=alpha0, R=R_OUT, pitch_deg=45.0, core=0.1)
    return dict(points=pts, springs=sp, triangles=tri, meta=meta)


def final_positions(mesh, shrink=0.92, close=0.8):
    """A deformed state: radii shrink, azimuths rotate towards closing the wedge."""
    x = P.mesh_xyz(mesh)
    r, t = np.hypot(x[:, 0], x[:, 1]), np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)
    a0 = np.radians(mesh["meta"]["alpha0_deg"]) / 2
    t = np.pi + (t - np.pi) * (np.pi - a0 * (1 - close)) / (np.pi - a0)
    return np.stack([shrink * r * np.cos(t), shrink * r * np.sin(t), x[:, 2] * 1.02], axis=1)


def run_row(key, **over):
    """One runs.parquet row with plausible synthetic values."""
    l0, lR, p = float(key["lambda0"]), float(key["lambdaR"]), float(key["p"])
    angle = float(key["angle"])
    ratio = 1.0 + 8 * (l0 - 1) + 3 * (lR - 1) - 0.05 * (p - 1) + 0.002 * int(key["mesh"]) \
        + (0.6 if angle > 60 else 0.0) + 0.1 * (angle / 30 - 1)
    row = {c: (np.nan if v[0] == "float64" else (0 if v[0] == "int64" else "")) for c, v in RUN_COLUMNS.items()}
    row.update(scene=key["scene"], cut=key["cut"], angle=angle, mesh=int(key["mesh"]), lambda0=l0,
               lambdaR=lR, p=p, solver="newton", converged=True, alpha_initial=angle * 1.3,
               alpha_ratio=ratio, alpha_ratio_wide_tips=ratio - 0.03, d3d_ratio=ratio * 0.95,
               d2d_ratio=ratio * 0.97, height_ratio=1.0 + 0.1 * abs(l0 - 1),
               radius_rim_ratio=0.5 + 0.45 * l0 + 0.05 * lR, radius_widest_ratio=0.52 + 0.43 * l0 + 0.06 * lR,
               closure_class="under" if ratio > 0.1 else ("over" if ratio < -0.1 else "proper"),
               c1_measured=15.0, c2_measured=180.0)
    row.update(over)
    return row


def tiny_config():
    grid = dict(lambda0=[0.8, 0.85, 0.9], lambdaR=[0.925, 0.975])
    cfg = dict(sweeps=dict(
        contractile=dict(cut="linear", angle=[30], meshes=2, p=[1.0, 2.0], **grid),
        extensile=dict(cut="linear", angle=[30], p=[1.0], lambda0=[1.1, 1.15, 1.2, 1.25],
                       lambdaR=[1.0, 1.05]),
        spiral=dict(cut="spiral", angle=[30], p=[1.0, 0.5], **grid),
        l15=dict(cut="linear", angle=[15], p=[1.0], **grid),
        angles=dict(cut=["linear", "spiral"], angle=[30, 90, 180], p=[2.0], lambda0=[0.875],
                    lambdaR=[0.95])),
        figures=dict(contractile="contractile", extensile="extensile", spiral="spiral",
                     linear15="l15", linear45="l15", angles="angles",
                     marked=[[0.9, 0.975], [0.85, 0.975], [0.8, 0.925]], example=[0.85, 0.975, 1.0]))
    return C.validate(cfg)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A results/ tree with every file the panels of tiny_config() read."""
    root = tmp_path_factory.mktemp("figs")
    cfg = tiny_config()
    meshes, rows = {}, []
    for key in C.all_runs(cfg):
        pre = P.mesh_stem(key)
        if pre not in meshes:
            meshes[pre] = synthetic_mesh(float(key["angle"]), key["cut"])
            save_mesh(meshes[pre], root / pre)
        m = meshes[pre]
        x = final_positions(m, close=min(1.6, 0.9 / float(key["lambda0"])))
        atomic_write_parquet(pd.DataFrame({"id": m["points"]["id"], "x": x[:, 0], "y": x[:, 1],
                                           "z": x[:, 2]}),
                             root / f"results/runs/{C.run_stem(key)}.positions.parquet")
        bad = key["cut"] == "linear" and key["angle"] == "30" and key["lambda0"] == "0.9" \
            and key["lambdaR"] == "0.925" and key["mesh"] == "0"
        rows.append(run_row(key, **(dict(converged=False, message="max_iter reached") if bad else {})))
    runs = pd.DataFrame(rows)
    (root / "results/tables").mkdir(parents=True, exist_ok=True)
    runs.to_parquet(root / "results/tables/runs.parquet")
    from umbrella.study.fit import fit_table

    fit_table(runs, C.runs_of_sweep(cfg["sweeps"]["angles"])).to_parquet(
        root / "results/tables/closure_fit.parquet")
    return root, cfg, runs


# ----------------------------------------------------------------------------- contract


GREYSCALE_READABLE = {"viridis", "cividis", "magma", "plasma", "inferno"}


def test_one_map_and_range_per_quantity():
    for name, q in P.QUANTITIES.items():
        assert q.cmap in GREYSCALE_READABLE, name
        n = q.norm()
        assert np.isclose(n(q.vmin), 0.0) and np.isclose(n(q.vmax), 1.0), name
        v = np.linspace(q.vmin, q.vmax, 11)
        assert np.all(np.diff(n(v)) > 0), f"{name}: colour not monotonic in the value"
        if q.breaks:
            assert np.allclose(n.inverse(n(v)), v), name
    # the opening ratios share one map, so the same colour is the same number everywhere
    spec = {(q.cmap, q.vmin, q.vmax, q.breaks) for k, q in P.QUANTITIES.items()
            if k in ("alpha_ratio", "d3d_ratio", "d2d_ratio", "alpha_ratio_wide_tips")}
    assert len(spec) == 1
    # the maps' luminance is monotonic (they read in greyscale)
    for name, q in P.QUANTITIES.items():
        rgb = matplotlib.colormaps[q.cmap](np.linspace(0, 1, 64))[:, :3]
        lum = rgb @ [0.2126, 0.7152, 0.0722]
        assert np.all(np.diff(lum) > -0.01), name


def test_panel_selection_follows_config():
    cfg = tiny_config()
    assert P.drawable_panels(cfg) == list(P.PANELS)
    files = P.figure_files(cfg)
    assert len(files) == 2 * len(P.PANELS) and all(f.startswith("results/figures/") for f in files)
    none = copy.deepcopy(cfg)
    for k in ("contractile", "extensile", "spiral", "linear15", "linear45", "angles"):
        none["figures"][k] = None
    assert P.drawable_panels(none) == []
    assert P.panel_inputs(none, "fig2c") == {}
    only_spiral = copy.deepcopy(cfg)
    only_spiral["sweeps"]["angles"]["cut"] = ["spiral"]
    assert not {"figS2a", "figS2b"} & set(P.drawable_panels(only_spiral))
    shipped = C.load(ROOT / "config" / "config.yaml")
    assert P.drawable_panels(shipped) == list(P.PANELS)


def test_panel_inputs_name_the_right_runs():
    cfg = tiny_config()
    ins = P.panel_inputs(cfg, "fig2c")
    assert len(ins["positions"]) == 3 * 2          # lambda0 x lambdaR, mesh 0, p = 1
    assert all("mesh0/" in f and f.endswith("_p_1.positions.parquet") for f in ins["positions"])
    assert ins["meshes"] == [f"results/meshes/linear_30/mesh0.{k}.parquet"
                             for k in ("points", "springs", "triangles")]
    assert len(P.panel_inputs(cfg, "fig2a")["meshes"]) == 6   # meshes 0 and 1
    assert len(P.panel_inputs(cfg, "fig3c")["positions"]) == 3
    assert P.panel_inputs(cfg, "fig2b")["positions"] == [
        "results/runs/baseline/linear_30/mesh0/l0_0.85_lR_0.975_p_1.positions.parquet"]
    s2 = P.panel_inputs(cfg, "figS2a")["positions"]
    assert s2 == ["results/runs/baseline/linear_30/mesh0/l0_0.875_lR_0.95_p_2.positions.parquet"]
    assert "fit" in P.panel_inputs(cfg, "fig5d")
    assert "runs" not in P.panel_inputs(cfg, "fig2a")


def test_sweep_summary_uses_only_the_sweeps_runs(workdir):
    _, cfg, runs = workdir
    keys = P.sweep_keys(cfg["sweeps"]["contractile"])
    summ = P.sweep_summary(runs, keys)
    assert len(summ) == 3 * 2 * 2
    assert (summ["n"] == 2).all()
    bad = summ[np.isclose(summ["lambda0"], 0.9) & np.isclose(summ["lambdaR"], 0.925)]
    assert (bad["n_converged"] == 1).all()           # one of two meshes did not converge
    one = P.select_runs(runs, P.grid_keys(cfg["sweeps"]["contractile"]))
    assert len(one) == 6 and (one["mesh"] == 0).all() and (one["p"] == 1.0).all()
    keys = P.grid_keys(cfg["sweeps"]["contractile"])[:2] + [dict(keys[0], lambda0="0.5")]
    got = P.rows_for(runs, keys)
    assert list(got["lambda0"]) == [float(k["lambda0"]) for k in keys]
    assert not got["converged"].iloc[-1] and np.isnan(got["alpha_ratio"].iloc[-1])


# ----------------------------------------------------------------------------- missing values


def _hatched(ax):
    return [p for p in ax.patches if p.get_hatch()]


def test_missing_values_are_hatched_not_coloured():
    df = pd.DataFrame(dict(lambda0=[0.8, 0.8, 0.9, 0.9], lambdaR=[0.9, 1.0, 0.9, 1.0],
                           alpha_ratio_mean=[0.1, np.nan, -0.3, 0.5]))
    fig = matplotlib.pyplot.figure()
    ax = fig.add_subplot()
    Z = P.draw_heatmap(ax, df.assign(converged=True), "alpha_ratio_mean", "alpha_ratio", band=(-0.1, 0.1))
    assert np.isnan(Z[0, 1]) and _hatched(ax)
    assert "n.c." not in [t.get_text() for t in ax.texts]
    matplotlib.pyplot.close(fig)

    mesh = synthetic_mesh()
    rows = pd.DataFrame([dict(lambda0=0.8, lambdaR=0.9, converged=True, alpha_ratio=0.2),
                         dict(lambda0=0.8, lambdaR=1.0, converged=False, alpha_ratio=0.3)])
    states = {(0.8, 0.9): (mesh, final_positions(mesh)), (0.8, 1.0): (mesh, final_positions(mesh))}
    fig = P.fig_state_grid(rows, states, "alpha_ratio", "top")
    cells = [a for a in fig.axes if a.get_xlabel() in ("0.9", "1")]
    assert len(cells) == 2
    nc = [a for a in cells if a.get_xlabel() == "1"][0]
    assert _hatched(nc) and "not converged" in [t.get_text() for t in nc.texts]
    assert not _hatched([a for a in cells if a.get_xlabel() == "0.9"][0])
    matplotlib.pyplot.close(fig)


def test_cut_edge_lines_follow_the_wedge():
    mesh = synthetic_mesh(alpha0=60.0)
    i, j, side = P.cut_edge_lines(mesh)
    ce = mesh["points"]["cut_edge"].to_numpy()
    assert len(i) > 0 and ce[i].all() and ce[j].all()
    y = mesh["points"]["y"].to_numpy()
    assert np.all(np.sign(y[i]) == side)              # left of the bisector = y > 0
    fin = final_positions(mesh)
    assert np.allclose(P.align(fin, P.mesh_xyz(mesh)).mean(0)[:2], fin.mean(0)[:2], atol=50)


# ----------------------------------------------------------------------------- every panel


@pytest.mark.parametrize("panel", list(P.PANELS))
def test_every_panel_renders(workdir, panel, monkeypatch):
    root, cfg, _ = workdir
    monkeypatch.chdir(root)
    monkeypatch.setattr(P.draw, "DPI", 60)  # fast; the drawing code is the same
    inputs = P.panel_inputs(cfg, panel)
    params = P.panel_params(cfg, panel)
    png, pdf = root / f"{panel}.png", root / f"{panel}.pdf"
    logged = []
    P.render_panel(panel, inputs, params, png, pdf, log=logged.append)
    assert png.stat().st_size > 3000 and pdf.stat().st_size > 2000
    assert png.read_bytes()[:4] == b"\x89PNG" and pdf.read_bytes()[:4] == b"%PDF"
    assert logged and panel in logged[-1]


# ----------------------------------------------------------------------------- the registry


def test_every_panel_has_a_caption():
    """Each registry entry's caption exists, and every panel caption belongs to an entry."""
    report = ROOT / "workflow"
    for name, panel in P.PANELS.items():
        assert panel.name == name and (report / panel.caption).is_file(), panel.caption
    captions = {p.stem for p in (report / "report").glob("fig*.rst")}
    assert captions == set(P.PANELS), captions ^ set(P.PANELS)


def test_a_new_panel_is_one_registry_entry(workdir, monkeypatch):
    """docs/extending.md's first worked example: one Panel entry (an existing draw
    function for another quantity) gives the panel its files, inputs, params and
    drawing; nothing else is edited."""
    root, cfg, _ = workdir
    monkeypatch.chdir(root)
    monkeypatch.setattr(P.draw, "DPI", 60)
    new = P.Panel("figS3a", "contractile", "Figure S3", "S3a height for each p",
                  P.panels.heatmaps("height_ratio"))
    monkeypatch.setitem(P.PANELS, "figS3a", new)
    assert P.drawable_panels(cfg)[-1] == "figS3a"
    assert P.figure_files(cfg)[-2:] == ["results/figures/figS3a.png", "results/figures/figS3a.pdf"]
    assert P.panel_inputs(cfg, "figS3a") == {"runs": "results/tables/runs.parquet"}
    params = P.panel_params(cfg, "figS3a")
    assert params["sweep"] == "contractile" and params["ps"] == ["1", "2"]
    assert params["sweep_keys"] == P.sweep_keys(cfg["sweeps"]["contractile"])
    assert new.caption == "report/figS3a.rst"
    P.render_panel("figS3a", P.panel_inputs(cfg, "figS3a"), params, root / "s3a.png", root / "s3a.pdf",
                   log=lambda m: None)
    assert (root / "s3a.png").read_bytes()[:4] == b"\x89PNG"
    # a condition on the sweep (Panel.when) removes it again
    monkeypatch.setitem(P.PANELS, "figS3a", dataclasses.replace(new, when=lambda sw: len(sw["p"]) > 2))
    assert "figS3a" not in P.drawable_panels(cfg)
    with pytest.raises(ValueError, match="unknown panel 'figS9z'; accepted: fig2a"):
        P.panel_inputs(cfg, "figS9z")


def test_dag_side_is_cheap():
    """What the rules call at DAG time (figure_files, panel_inputs, panel_params, the
    scene figures' selection, the figure registry's outputs) imports neither matplotlib nor pandas."""
    code = ("import sys\n"
            "from umbrella.study import config as C\n"
            "from umbrella import figures as P\n"
            "from umbrella.figures import registry as FIG, scenes as SP\n"
            "cfg = C.load('config/config.yaml')\n"
            "files = P.figure_files(cfg)\n"
            "[(P.panel_inputs(cfg, p), P.panel_params(cfg, p)) for p in P.PANELS]\n"
            "[(SP.figure_inputs(cfg, f), SP.figure_params(cfg, f)) for f in SP.scene_figures(cfg)]\n"
            "[FIG.report_outputs(f.name, cfg, lambda p, **kw: p) for f in FIG.figures(cfg)]\n"
            "print(len(files), sorted(m for m in ('matplotlib', 'pandas') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(2 * len(P.PANELS)), "[]"], out


def test_view_limits_enclose_the_states():
    """top: square, centred on the axis; other views: every point inside, y margin
    pad x the larger extent; margin='span' adds pad x the larger extent to x too."""
    rng = np.random.default_rng(1)
    states = [rng.normal(size=(50, 3)) * [3.0, 2.0, 1.0] + [0.5, 1.0, 4.0] for _ in range(2)]
    (x0, x1), (y0, y1) = P.view_limits(states, "top", pad=0.1)
    assert x0 == y0 == -x1 and x1 == y1
    assert x1 == pytest.approx(1.1 * max(np.abs(s[:, :2]).max() for s in states))
    uv = np.concatenate([s[:, 1:] for s in states])
    lo, hi = uv.min(0), uv.max(0)
    span = (hi - lo).max()
    for margin, xpad in (("scaled", 0.1 * (hi - lo)[0] / 2), ("span", 0.1 * span)):
        (x0, x1), (y0, y1) = P.view_limits(states, "side", pad=0.1, margin=margin)
        assert (x0, x1) == pytest.approx((lo[0] - xpad, hi[0] + xpad))
        assert (y0, y1) == pytest.approx((lo[1] - 0.1 * span, hi[1] + 0.1 * span))


def _doc_blocks(section):
    import re

    doc = (ROOT / "docs" / "extending.md").read_text()
    start = doc.index(section)
    end = doc.find("\n### ", start + 1)
    return re.findall(r"```python\n(.*?)```", doc[start:end if end > 0 else None], re.S)


def test_docs_worked_examples_draw(workdir, monkeypatch):
    """The code of docs/extending.md's two worked examples, as written there, adds
    panels that are drawn (against the synthetic results tree)."""
    root, cfg, _ = workdir
    monkeypatch.chdir(root)
    monkeypatch.setattr(P.draw, "DPI", 60)
    (entry1,) = _doc_blocks("### Worked example 1")
    fig_code, panel_code = _doc_blocks("### Worked example 2")
    ns = dict(vars(P.draw))
    exec(fig_code, ns)                                   # the new function of plots/draw.py
    monkeypatch.setattr(P.draw, "fig_alpha_lines", ns["fig_alpha_lines"], raising=False)
    draw_code, entry2 = panel_code.split("    # in PANELS:\n")
    ns = dict(vars(P.panels))
    exec(draw_code, ns)                                  # the new draw function of plots/panels.py
    for entry in (entry1, entry2):
        panel = eval(entry.strip().rstrip(","), ns)
        monkeypatch.setitem(P.PANELS, panel.name, panel)
        png = root / f"{panel.name}.png"
        P.render_panel(panel.name, P.panel_inputs(cfg, panel.name), P.panel_params(cfg, panel.name),
                       png, root / f"{panel.name}.pdf", log=lambda m: None)
        assert png.read_bytes()[:4] == b"\x89PNG" and panel.name in P.drawable_panels(cfg)
