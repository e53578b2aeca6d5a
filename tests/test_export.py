"""Exported states (umbrella.study.export, rules export_vtu and export_trajectory), read back with meshio.

Every array is checked against something exact, never against a number the export printed:

* geometry: points are the positions file (final) or the mesh (initial), bit for bit; the
  triangles are the mesh's, the lines its cross springs;
* the residual force: its max |F| at the final state is the row's ``max_force`` (the run's
  own equilibrium residual), and a sum of central spring forces has zero net force and zero
  net torque about the origin, at any state;
* lambda_rr: the paper's law (lambdaR - lambda0)(r/R)^p + lambda0 at the initial radius;
* strain and energy: with no pre-strain the initial state is stress-free (0, 0, F = 0), and
  a uniform scaling by s gives strain s - 1 in every cell and energy k/2 (s - 1)^2 L^2 per
  spring; the cell energies sum to the row's energy; a rigid rotation changes none of them;
* the time series: one frame per recorded frame, at the frames' times, first the initial and
  last the final state; nothing half-written when a write fails;
* end to end: a tiny study with ``export: {vtu: true}`` runs both rules (STUDY, also listed
  in tests/test_documented.py's rule coverage).
"""

import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pandas as pd
import pytest
import yaml

from umbrella.study import export as X
from umbrella.study import paths
from umbrella.study.config import fmt
from umbrella.model.effects import FrameRecorder
from umbrella.study.meshio import atomic_write_parquet, load_mesh, save_mesh
from umbrella.study.run import RunSpec

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
KEY = dict(scene="baseline", cut="linear", angle=30.0, mesh=0, lambda0=0.8, lambdaR=0.95, p=2.0)
RELAX = dict(solver="newton", force_tol=1e-6)
METRICS = dict(tip_z=[0.02, 0.3])
TRAJECTORY = {"effects": ["trajectory"], "trajectory": {"frames": 8}}

#: the tiny study of test_export_rules_end_to_end: one baseline and one trajectory run
STUDY = {
    "mesh": {"points_per_surface": 200},
    "metrics": METRICS,
    "scenes": {"baseline": {}, "moving": TRAJECTORY},
    "sweeps": {
        "still": {"cut": "linear", "angle": [60], "p": [1.0], "lambda0": [0.8], "lambdaR": [0.95]},
        "path": {"scene": "moving", "cut": "linear", "angle": [60], "p": [1.0], "lambda0": [0.85],
                 "lambdaR": [0.95]},
    },
    "figures": {k: None for k in ("contractile", "extensile", "spiral", "linear15", "linear45", "angles")},
    "export": {"vtu": True},
}


def _norm(v):
    return np.sqrt((np.asarray(v) ** 2).sum(axis=1))


def _xyz(df):
    return df[["x", "y", "z"]].to_numpy(float)


def _run_files(tmp_path, mesh, scene, key, recorder=None):
    """Relax ``key`` on ``mesh`` as the relax job does; write the mesh and positions files."""
    row, res = RunSpec(key, scene, dict(RELAX), METRICS).run(mesh, callback=recorder)
    assert row["converged"], row["message"]
    prefix = tmp_path / "mesh0"
    save_mesh(mesh, prefix)
    pos = pd.DataFrame({"id": mesh["points"]["id"].to_numpy(), "x": res.x[:, 0], "y": res.x[:, 1],
                        "z": res.x[:, 2]})
    atomic_write_parquet(pos, tmp_path / "positions.parquet")
    return row, res, prefix


@pytest.fixture(scope="module")
def exported(small_linear30, tmp_path_factory):
    d = tmp_path_factory.mktemp("exp")
    row, res, prefix = _run_files(d, small_linear30, {}, KEY)
    fmax = X.export_states(prefix, d / "positions.parquet", {}, KEY, d / "i.vtu", d / "f.vtu")
    return dict(row=row, res=res, mesh=load_mesh(prefix), fmax=fmax,
                initial=meshio.read(d / "i.vtu"), final=meshio.read(d / "f.vtu"))


def _cells(m, kind):
    (block,) = [c.data for c in m.cells if c.type == kind]
    return block


def test_geometry_and_labels_are_the_mesh_and_the_run(exported):
    mesh, res = exported["mesh"], exported["res"]
    pts, sp = mesh["points"], mesh["springs"]
    x0 = _xyz(pts)
    assert np.array_equal(exported["initial"].points, x0)
    assert np.array_equal(exported["final"].points, res.x)
    cross = sp[sp["kind"] == "cross"]
    for m in (exported["initial"], exported["final"]):
        assert np.array_equal(_cells(m, "triangle"), mesh["triangles"][["a", "b", "c"]].to_numpy())
        assert np.array_equal(_cells(m, "line"), cross[["i", "j"]].to_numpy())
        pd_ = m.point_data
        assert np.array_equal(pd_["point_id"], pts["id"].to_numpy())
        assert np.array_equal(pd_["surface"], (pts["surface"] == "inner").to_numpy().astype(int))
        assert np.array_equal(pd_["cut_edge"], pts["cut_edge"].to_numpy().astype(int))
        assert pd_["cut_edge"].sum() > 0
        kind_tri, kind_line = m.cell_data["kind"]
        assert np.array_equal(kind_tri, (mesh["triangles"]["surface"] == "inner").to_numpy().astype(int))
        assert (kind_line == X.CROSS).all()
        assert set(pd_) | set(m.cell_data) == set(X.EXPORT_ARRAYS)
    assert np.array_equal(exported["final"].point_data["displacement"], res.x - x0)
    assert not exported["initial"].point_data["displacement"].any()


def test_lambda_rr_is_the_papers_law(exported):
    pts, R = exported["mesh"]["points"], exported["mesh"]["meta"]["R"]
    r = np.hypot(pts["x"], pts["y"]).to_numpy()
    want = (KEY["lambdaR"] - KEY["lambda0"]) * (r / R) ** KEY["p"] + KEY["lambda0"]
    for m in (exported["initial"], exported["final"]):
        np.testing.assert_allclose(m.point_data["lambda_rr"], want, rtol=1e-14)


def test_residual_is_the_rows_and_a_sum_of_central_forces(exported):
    row = exported["row"]
    F = exported["final"].point_data["residual_force"]
    assert _norm(F).max() == pytest.approx(row["max_force"], rel=1e-12) == exported["fmax"]
    assert row["max_force"] <= RELAX["force_tol"]
    F0 = exported["initial"].point_data["residual_force"]
    scale = _norm(F0).max()
    assert scale > 1e3 * row["max_force"]          # the pre-strained initial state is far from equilibrium
    x0 = exported["initial"].points
    np.testing.assert_allclose(F0.sum(axis=0), 0.0, atol=1e-10 * scale * len(F0))
    np.testing.assert_allclose(np.cross(x0, F0).sum(axis=0), 0.0, atol=1e-10 * scale * len(F0) * np.abs(x0).max())


def test_cell_energies_sum_to_the_rows_energy(exported):
    row = exported["row"]
    for state, want in (("initial", row["energy_initial"]), ("final", row["energy"])):
        m = exported[state]
        got = sum(e.sum() for e in m.cell_data["energy"])
        assert got == pytest.approx(want, rel=1e-12), state
        assert all((e >= 0).all() for e in m.cell_data["energy"])


def _scaled_states(mesh, tmp_path, s):
    """No pre-strain (lambda 1): the initial state is the rest state; ``s`` x0 and a rotation of it."""
    key = {**KEY, "lambda0": 1.0, "lambdaR": 1.0}
    model, field, R = X.run_model(mesh, {}, key)
    lay = X.Layout(mesh, model, field, R)
    t = 0.7
    rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    return lay, [lay.state(lay.x0), lay.state(s * lay.x0), lay.state(s * lay.x0 @ rot.T)], rot


def test_strain_and_energy_of_exact_states(small_linear30, tmp_path):
    s = 1.1
    lay, (rest, scaled, turned), rot = _scaled_states(small_linear30, tmp_path, s)
    for name in ("strain", "energy", "energy_density"):
        assert all(np.abs(v).max() < 1e-12 for v in rest.cell_data[name]), name
    assert np.abs(rest.point_data["residual_force"]).max() < 1e-10
    sp = small_linear30["springs"]
    i, j = sp["i"].to_numpy(), sp["j"].to_numpy()
    L = np.linalg.norm(lay.x0[i] - lay.x0[j], axis=1)     # rest lengths with lambda = 1
    e_spring = 0.5 * (s - 1) ** 2 * L ** 2                 # k = 1
    cross = (sp["kind"] == "cross").to_numpy()
    for m in (scaled, turned):
        for v in m.cell_data["strain"]:
            np.testing.assert_allclose(v, s - 1, rtol=1e-12)
        tri_e, line_e = m.cell_data["energy"]
        np.testing.assert_allclose(line_e, e_spring[cross], rtol=1e-12)
        assert tri_e.sum() + line_e.sum() == pytest.approx(e_spring.sum(), rel=1e-12)
        np.testing.assert_allclose(m.cell_data["energy_density"][1], 0.5 * (s - 1) ** 2 * L[cross], rtol=1e-12)
        np.testing.assert_allclose(m.cell_data["energy_density"][0] * lay.area0, tri_e, rtol=1e-12)
    for a, b in zip(scaled.cell_data.values(), turned.cell_data.values()):   # rigid motion: invariant
        for u, v in zip(a, b):
            np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(turned.point_data["residual_force"], scaled.point_data["residual_force"] @ rot.T,
                               atol=1e-10 * np.abs(scaled.point_data["residual_force"]).max())


def test_cell_strain_and_residual_of_a_perturbed_state(small_linear30):
    """No pre-strain, random displacements: each triangle's strain is the mean of its three
    edges' |x_a - x_b| / |x0_a - x0_b| - 1 (from the triangle's own corners), and the residual
    is -dE/dx: a central difference of the energy along F is -|F|^2."""
    key = {**KEY, "lambda0": 1.0, "lambdaR": 1.0}
    model, field, R = X.run_model(small_linear30, {}, key)
    lay = X.Layout(small_linear30, model, field, R)
    x = lay.x0 + np.random.default_rng(0).normal(scale=2.0, size=lay.x0.shape)
    m = lay.state(x)
    tri = small_linear30["triangles"][["a", "b", "c"]].to_numpy()
    edge = lambda y, a, b: np.linalg.norm(y[tri[:, a]] - y[tri[:, b]], axis=1)  # noqa: E731
    want = np.mean([edge(x, a, b) / edge(lay.x0, a, b) - 1 for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
    np.testing.assert_allclose(m.cell_data["strain"][0], want, rtol=1e-12, atol=1e-15)
    F = m.point_data["residual_force"]
    eps = 1e-6 / np.abs(F).max()
    slope = (model.energy(x + eps * F) - model.energy(x - eps * F)) / (2 * eps)
    assert slope == pytest.approx(-(F * F).sum(), rel=1e-6)


def test_positions_of_another_mesh_are_refused(small_linear30, tmp_path):
    _, _, prefix = _run_files(tmp_path, small_linear30, {}, KEY)
    pos = pd.read_parquet(tmp_path / "positions.parquet").iloc[:-1]
    atomic_write_parquet(pos, tmp_path / "short.parquet")
    with pytest.raises(ValueError, match="short.parquet: point ids differ"):
        X.export_states(prefix, tmp_path / "short.parquet", {}, KEY, tmp_path / "i.vtu", tmp_path / "f.vtu")
    assert not list(tmp_path.glob("*.vtu"))


@pytest.fixture(scope="module")
def series(small_linear30, tmp_path_factory):
    d = tmp_path_factory.mktemp("series")
    rec = FrameRecorder()
    key = {**KEY, "scene": "moving"}
    row, res, prefix = _run_files(d, small_linear30, TRAJECTORY, key, recorder=rec)
    pts = small_linear30["points"]
    frames = rec.table(pts["id"].to_numpy(), _xyz(pts), res, frames=TRAJECTORY["trajectory"]["frames"])
    atomic_write_parquet(frames, d / "frames.parquet")
    n = X.export_series(prefix, d / "frames.parquet", TRAJECTORY, key, d / "run.trajectory.pvd", d / "run.trajectory")
    return dict(dir=d, n=n, frames=frames, res=res, row=row, prefix=prefix, key=key)


def test_series_is_the_frames_at_their_times(series):
    frames, d = series["frames"], series["dir"]
    entries = X.read_pvd(d / "run.trajectory.pvd")
    times = frames.groupby("frame")["time"].first().to_numpy()
    assert series["n"] == len(entries) == len(times) == frames["frame"].nunique() >= 3
    assert [t for t, _ in entries] == list(times)
    assert np.all(np.diff(times) > 0)
    assert sorted(p.name for p in (d / "run.trajectory").iterdir()) == sorted(f.name for _, f in entries)
    x0 = _xyz(series_mesh(series)["points"])
    for (t, f), (_, fr) in zip(entries, frames.groupby("frame")):
        m = meshio.read(f)
        assert np.array_equal(m.points, _xyz(fr))
        np.testing.assert_array_equal(m.point_data["displacement"], _xyz(fr) - x0)
    first, last = meshio.read(entries[0][1]), meshio.read(entries[-1][1])
    assert np.array_equal(first.points, x0) and np.array_equal(last.points, series["res"].x)
    assert _norm(last.point_data["residual_force"]).max() == pytest.approx(series["row"]["max_force"], rel=1e-12)


def series_mesh(series):
    return load_mesh(series["prefix"])


def test_series_write_failure_leaves_nothing(series, tmp_path, monkeypatch):
    real, calls = meshio.write, []

    def fail_third(path, *a, **kw):
        calls.append(path)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(path, *a, **kw)

    monkeypatch.setattr(meshio, "write", fail_third)
    with pytest.raises(OSError, match="disk full"):
        X.export_series(series["prefix"], series["dir"] / "frames.parquet", TRAJECTORY, series["key"],
                        tmp_path / "r.trajectory.pvd", tmp_path / "r.trajectory")
    assert list(tmp_path.iterdir()) == []


def test_documented_ply_conversion(exported, tmp_path):
    """docs/outputs.md: `meshio convert X.final.vtu X.ply` gives the geometry and the scalar point arrays."""
    meshio.write(tmp_path / "f.vtu", exported["final"])
    cli = str(Path(sys.executable).with_name("meshio"))
    p = subprocess.run([cli, "convert", str(tmp_path / "f.vtu"), str(tmp_path / "f.ply")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    ply = meshio.read(tmp_path / "f.ply")
    assert np.array_equal(ply.points, exported["final"].points)
    assert np.array_equal(_cells(ply, "triangle"), _cells(exported["final"], "triangle"))
    assert np.array_equal(ply.point_data["cut_edge"], exported["final"].point_data["cut_edge"])


def test_outputs_md_lists_the_export_arrays():
    text = (ROOT / "docs" / "outputs.md").read_text()
    assert X.markdown_table() in text


# ----------------------------------------------------------------------------- the rules

def test_export_rules_end_to_end(tmp_path):
    """STUDY with export on: both export rules run, their files read back equal to the run's."""
    cfg = tmp_path / "study.yaml"
    cfg.write_text(yaml.safe_dump(STUDY))
    work = tmp_path / "work"
    cmd = [SNAKEMAKE, "--cores", "2", "--directory", str(work), "--configfile", str(cfg)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    runs = pd.read_parquet(work / "results" / "tables" / "runs.parquet")
    assert len(runs) == 2 and runs["converged"].all()
    for row in runs.to_dict("records"):
        key = {k: (fmt(row[k]) if isinstance(row[k], float) else str(row[k]))
               for k in ("scene", "cut", "angle", "mesh", "lambda0", "lambdaR", "p")}
        pos = pd.read_parquet(work / paths.run_file(key, "positions"))
        final = meshio.read(work / paths.export_file(key, "final"))
        initial = meshio.read(work / paths.export_file(key, "initial"))
        mesh = load_mesh(work / paths.mesh_prefix(key))
        assert np.array_equal(final.points, _xyz(pos)) and np.array_equal(initial.points, _xyz(mesh["points"]))
        assert _norm(final.point_data["residual_force"]).max() == pytest.approx(row["max_force"], rel=1e-12)
        series = work / paths.export_series_file(key)
        assert series.exists() == (row["scene"] == "moving")
        if series.exists():
            entries = X.read_pvd(series)
            frames = pd.read_parquet(work / paths.run_file(key, "frames"))
            assert len(entries) == frames["frame"].nunique()
            assert np.array_equal(meshio.read(entries[-1][1]).points, _xyz(pos))
    again = subprocess.run(cmd + ["-n", "--quiet", "rules"], cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout, again.stdout
