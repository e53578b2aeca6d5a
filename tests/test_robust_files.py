"""Files of issue 15: rows checked against their paths, meshes against their content
hash, unconverged and unresolved runs said so in their rows, deleted intermediates
rebuilt, and the documented recovery after ``kill -9`` (docs/robustness.md).
"""

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from umbrella.study import config as C
from umbrella.pipeline import jobs
from umbrella.study import meshio as IO
from umbrella.study import metrics as MX
from umbrella.model.mesh import apply_cut
from umbrella.study.run import RunSpec
from umbrella.study.tables import RUN_COLUMNS, UNCONVERGED, row_table, summarise

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
KEY = dict(scene="baseline", cut="linear", angle=30.0, mesh=0, lambda0=0.8, lambdaR=0.9, p=1.0)


# ----------------------------------------------------------------------------- mesh hash

def _save(mesh, tmp_path, name="mesh0"):
    prefix = tmp_path / name
    IO.save_mesh(mesh, prefix)
    return prefix


def test_mesh_hash_covers_content(tmp_path, small_linear30):
    """The stored hash is the hash of what is in the files: the mesh as built (in memory)
    and as read back hash alike, and a different mesh hashes differently."""
    loaded = IO.load_mesh(_save(small_linear30, tmp_path))
    assert IO.mesh_hash(loaded) == IO.mesh_hash(small_linear30) == loaded["content_hash"]
    assert pq.read_schema(IO.mesh_paths(tmp_path / "mesh0")["points"]).metadata[IO.HASH_KEY.encode()] \
        == f'"{loaded["content_hash"]}"'.encode()
    assert loaded["meta"] == small_linear30["meta"]
    edited = {**small_linear30, "meta": {**small_linear30["meta"], "R": 150.0}}
    assert IO.mesh_hash(edited) != IO.mesh_hash(small_linear30)
    moved = {**small_linear30, "points": small_linear30["points"].assign(z=small_linear30["points"]["z"] + 1e-9)}
    assert IO.mesh_hash(moved) != IO.mesh_hash(small_linear30)


def _rewrite_points(prefix, edit_df=None, edit_meta=None):
    """Rewrite the points file with edited data or meta (keeping the stored hash)."""
    path = IO.mesh_paths(prefix)["points"]
    df, meta = IO.read_parquet_checked(path)
    if edit_df:
        edit_df(df)
    if edit_meta:
        edit_meta(meta)
    IO.atomic_write_parquet(df, path, meta)


@pytest.mark.parametrize("what", ["meta_R", "coordinate"])
def test_edited_mesh_is_refused(tmp_path, small_linear30, what):
    """R 208 -> 150 in the metadata changed results with the same config_hash; now the
    loader (every relaxation's first step) refuses the file."""
    prefix = _save(small_linear30, tmp_path)
    if what == "meta_R":
        _rewrite_points(prefix, edit_meta=lambda m: m.update(R=150.0))
    else:
        _rewrite_points(prefix, edit_df=lambda d: d.__setitem__("x", d["x"] + np.r_[1e-9, np.zeros(len(d) - 1)]))
    with pytest.raises(ValueError, match=r"mesh0\.points\.parquet: mesh content does not match its "
                                         r"recorded hash.*delete them and rerun"):
        IO.load_mesh(prefix)


def test_edited_springs_are_refused(tmp_path, small_linear30):
    prefix = _save(small_linear30, tmp_path)
    path = IO.mesh_paths(prefix)["springs"]
    df = pd.read_parquet(path)
    IO.atomic_write_parquet(df.iloc[:-1], path)
    with pytest.raises(ValueError, match="does not match its recorded hash"):
        IO.load_mesh(prefix)


def test_mesh_without_stored_hash_loads(tmp_path, small_linear30):
    """A mesh written before hashes were stored loads and gets its computed hash."""
    prefix = _save(small_linear30, tmp_path)
    path = IO.mesh_paths(prefix)["points"]
    df, meta = IO.read_parquet_checked(path)
    IO.atomic_write_parquet(df, path, {k: v for k, v in meta.items() if k != IO.HASH_KEY})
    assert IO.load_mesh(prefix)["content_hash"] == IO.mesh_hash(small_linear30)


def test_base_mesh_hash(tmp_path, small_base):
    IO.save_base(small_base, tmp_path / "b")
    assert IO.load_base(tmp_path / "b")["content_hash"] == IO.content_hash(
        {"points": small_base["points"][IO.BASE_POINT_COLUMNS],
         "triangles": small_base["triangles"][IO.TRIANGLE_COLUMNS]}, small_base["meta"])
    path = IO.mesh_paths(tmp_path / "b", ("points",))["points"]
    df, meta = IO.read_parquet_checked(path)
    IO.atomic_write_parquet(df, path, {**meta, "R": 1.0})
    with pytest.raises(ValueError, match="does not match its recorded hash"):
        IO.load_base(tmp_path / "b")


# ----------------------------------------------------------------------------- rows

@pytest.fixture(scope="module")
def unconverged(small_linear30):
    """One Newton iteration: certainly not converged."""
    return RunSpec(KEY, {}, {"solver": "newton", "max_iter": 1}, {"tip_z": [0.02, 0.3]}).run(small_linear30)


def test_unconverged_row_has_no_class(unconverged, small_linear30):
    row, res = unconverged
    assert not res.success and row["converged"] is False
    assert row["closure_class"] == UNCONVERGED
    assert np.isfinite(row["alpha_ratio"])                 # its last state's metrics are kept
    assert row["mesh_hash"] == IO.mesh_hash(small_linear30)


def test_summary_does_not_class_unconverged_points(unconverged):
    """A point whose every row is unconverged has no statistics (so no class)."""
    row, _ = unconverged
    runs = pd.DataFrame([{**row, **KEY, "mesh": m} for m in range(2)])
    s = summarise(runs)
    assert len(s) == 1 and s.loc[0, "n"] == 2 and s.loc[0, "n_converged"] == 0
    assert np.isnan(s.loc[0, "alpha_ratio_mean"])


def _key_strings(**over):
    k = {**KEY, **over}
    return dict(scene=k["scene"], cut=k["cut"], angle=C.fmt(k["angle"]), mesh=str(k["mesh"]),
                lambda0=C.fmt(k["lambda0"]), lambdaR=C.fmt(k["lambdaR"]), p=C.fmt(k["p"]))


def _row_at(root, row_over=None, path_over=None, **cols):
    """A contract row for KEY(+row_over) written at the run path of KEY(+path_over)."""
    key = {**KEY, **(row_over or {})}
    where = row_over or {} if path_over is None else path_over
    path = Path(root) / "runs" / f"{C.run_stem(_key_strings(**where))}.row.parquet"
    row = {k: None for k in RUN_COLUMNS}
    row.update(key, **{"converged": True, "closure_class": "under", **cols})
    IO.atomic_write_parquet(row_table(row), path)
    return path


def test_gather_rows_checks_keys_against_paths(tmp_path):
    """A row copied over another run's path (mesh 1 twice, mesh 0 missing) is refused."""
    good = [_row_at(tmp_path, {"mesh": i}) for i in range(2)]
    assert jobs.gather_rows(good, tmp_path / "runs.parquet") == 2
    shutil.copy(good[1], good[0])
    with pytest.raises(ValueError, match=r"mesh0/.*row\.parquet holds the run .*'mesh': '1'.* but its "
                                         r"path names .*'mesh': '0'.*copied or moved"):
        jobs.gather_rows(good, tmp_path / "runs2.parquet")
    assert not (tmp_path / "runs2.parquet").exists()


@pytest.mark.parametrize("col,value", [("lambda0", 0.85), ("angle", 45.0), ("scene", "other"),
                                       ("p", 2.0), ("lambdaR", 0.95), ("cut", "spiral")])
def test_gather_rows_checks_every_key(tmp_path, col, value):
    p = _row_at(tmp_path, {col: value}, path_over={})
    with pytest.raises(ValueError, match="but its path names"):
        jobs.gather_rows([p], tmp_path / "runs.parquet")


def test_gather_rows_refuses_the_same_run_twice(tmp_path):
    a = _row_at(tmp_path)
    b = tmp_path / "elsewhere" / "b.row.parquet"          # not a run path: not key-checked
    b.parent.mkdir()
    shutil.copy(a, b)
    with pytest.raises(ValueError, match="hold the same run"):
        jobs.gather_rows([a, b], tmp_path / "runs.parquet")


def test_gather_rows_refuses_classed_unconverged_rows(tmp_path):
    p = _row_at(tmp_path, converged=False)
    with pytest.raises(ValueError, match=r"converged is false but closure_class is 'under'"):
        jobs.gather_rows([p], tmp_path / "runs.parquet")


def test_gather_rows_checks_the_mesh_hash(tmp_path, small_linear30):
    """A row made from another mesh than the one now at its mesh path is refused."""
    IO.save_mesh(small_linear30, tmp_path / "meshes" / "linear_30" / "mesh0")
    h = IO.mesh_hash(small_linear30)
    p = _row_at(tmp_path, mesh_hash=h)
    assert jobs.gather_rows([p], tmp_path / "runs.parquet") == 1
    p = _row_at(tmp_path, mesh_hash="0123456789abcdef")
    with pytest.raises(ValueError, match=rf"mesh with hash 0123456789abcdef, but .*mesh0\.points\.parquet "
                                         rf"now has hash {h}"):
        jobs.gather_rows([p], tmp_path / "runs.parquet")


def test_old_rows_say_what_to_do(tmp_path):
    path = tmp_path / "old.row.parquet"
    row = {k: None for k in RUN_COLUMNS if k not in ("mesh_hash", "cut_resolved")}
    import pyarrow as pa

    pq.write_table(pa.table({k: [v] for k, v in row.items()}), path)
    with pytest.raises(ValueError, match="older version: delete it and rerun"):
        jobs.gather_rows([path], tmp_path / "runs.parquet")


# ----------------------------------------------------------------------------- cut resolution

def test_angle_bound_is_the_error_budget():
    """4 h / r_tip radians: two tip means within h of their faces, the centre within h of the axis."""
    assert MX.angle_bound_deg(10.0, 200.0) == pytest.approx(np.degrees(0.2))
    assert MX.cut_resolved(30.0, 35.0, 10.0, 200.0)             # bound 11.46 deg
    assert not MX.cut_resolved(30.0, 42.0, 10.0, 200.0)         # measured too far from alpha0
    assert not MX.cut_resolved(10.0, 10.0, 10.0, 200.0)         # narrower than the bound


def _resolution(mesh, angle):
    cut = apply_cut(mesh, "linear", angle)
    row = MX.compute(cut["points"], cut["points"][["x", "y", "z"]].to_numpy(), "linear", angle,
                     R=cut["meta"]["R"], tip_z=(0.02, 0.3), spacing=MX.mesh_spacing(cut))
    return row, MX.mesh_spacing(cut)


def test_narrow_cut_is_flagged(small_base):
    """10 deg at 400 points per surface: narrower than the mesh's angle bound (~29 deg)."""
    row, h = _resolution(small_base, 10.0)
    assert MX.angle_bound_deg(h, 200.0) > 20
    assert row["cut_resolved"] is False


def test_wide_cut_is_resolved(small_base):
    row, h = _resolution(small_base, 180.0)
    assert abs(row["alpha_initial"] - 180.0) <= MX.angle_bound_deg(h, 210.0)
    assert row["cut_resolved"] is True


def test_relax_row_carries_the_flag(unconverged):
    assert unconverged[0]["cut_resolved"] in (True, False)


# ----------------------------------------------------------------------------- the real pipeline

TINY = {
    "mesh": {"points_per_surface": 400},
    "metrics": {"tip_z": [0.02, 0.3]},
    "sweeps": {"s": {"cut": "linear", "angle": [90], "p": [1.0], "lambda0": [0.8, 0.85],
                     "lambdaR": [0.9]}},
}


def _smk(work, cfgfile, *args, timeout=400):
    return subprocess.run([SNAKEMAKE, *args, "--cores", "1", "--directory", str(work), "--configfile",
                           str(cfgfile)], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _jobs(out):
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", out, re.M)}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    cfgfile = d / "tiny.yaml"
    cfgfile.write_text(yaml.safe_dump(TINY))
    work = d / "work"
    p = _smk(work, cfgfile)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    return work, cfgfile


RUN0 = "results/runs/baseline/linear_90/mesh0/l0_0.8_lR_0.9_p_1"


@pytest.mark.parametrize("deleted,rebuilt", [
    (f"{RUN0}.row.parquet", {"relax": 1, "gather_runs": 1, "summary": 1, "closure_fit": 1, "rebuild": 1}),
    (f"{RUN0}.positions.parquet", {"relax": 1, "gather_runs": 1, "rebuild": 1}),
    ("results/meshes/linear_90/mesh0.springs.parquet", {"cut_mesh": 1, "relax": 2, "gather_runs": 1,
                                                        "rebuild": 1}),
])
def test_deleted_intermediate_is_rebuilt(tiny_run, deleted, rebuilt):
    """Snakemake alone keeps runs.parquet when a row is deleted (and the runs of a
    deleted mesh); rule all lists rows, final states and meshes, so a missing one is
    rebuilt with what was made from it."""
    work, cfgfile = tiny_run
    p = _smk(work, cfgfile, "-n")
    assert p.returncode == 0 and "Nothing to be done" in p.stdout + p.stderr, (p.stdout + p.stderr)[-2000:]
    (work / deleted).unlink()
    p = _smk(work, cfgfile, "-n")
    out = p.stdout + p.stderr
    assert p.returncode == 0 and re.search(rf"Missing output files: .*{re.escape(deleted)}", out), out[-3000:]
    assert f"{deleted} is missing (1 files in all): rebuilding them" in out, out[-3000:]
    got = _jobs(out)
    assert {k: got.get(k) for k in rebuilt} == rebuilt, out[-3000:]
    p = _smk(work, cfgfile)                               # and the real run rebuilds it
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    assert (work / deleted).is_file()
    runs = pd.read_parquet(work / "results" / "tables" / "runs.parquet")
    assert sorted(runs["lambda0"]) == [0.8, 0.85] and runs["converged"].all()
    assert runs["mesh_hash"].nunique() == 1


def test_kill_9_then_unlock_and_rerun_incomplete(tmp_path):
    """The documented recovery: after kill -9 the next run stops at the lock;
    `snakemake --unlock`, then the run with --rerun-incomplete finishes the study."""
    cfgfile = tmp_path / "tiny.yaml"
    cfgfile.write_text(yaml.safe_dump(TINY))
    work = tmp_path / "work"
    # the killed Snakemake cannot remove its own temporary directory: it goes in this test's
    own_tmp = tmp_path / "tmp"
    own_tmp.mkdir(mode=0o700)
    proc = subprocess.Popen([SNAKEMAKE, "--cores", "1", "--directory", str(work), "--configfile",
                             str(cfgfile)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env={**os.environ, "TMPDIR": str(own_tmp)})
    try:
        t0 = time.monotonic()
        while not list((work / "results" / "meshes").rglob("*.points.parquet")) \
                if (work / "results" / "meshes").exists() else True:
            assert proc.poll() is None and time.monotonic() - t0 < 300
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    p = _smk(work, cfgfile)
    assert p.returncode != 0 and "cannot be locked" in p.stdout + p.stderr, (p.stdout + p.stderr)[-2000:]
    p = _smk(work, cfgfile, "--unlock")
    assert p.returncode == 0, (p.stdout + p.stderr)[-2000:]
    p = _smk(work, cfgfile, "--rerun-incomplete")
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    runs = pd.read_parquet(work / "results" / "tables" / "runs.parquet")
    assert len(runs) == 2 and runs["converged"].all()


def test_issue_case_5_deg_at_500_points():
    """The reported case: at 500 points per surface (the shipped seed, replicate 0) a 5 deg
    cut measured a larger initial angle than the 30 deg cut; it is flagged, 30 deg is not."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import build_base_mesh

    base = build_base_mesh(profiles(None), 500, 20251213, 0)
    narrow, h = _resolution(base, 5.0)
    wide, _ = _resolution(base, 30.0)
    assert narrow["alpha_initial"] > wide["alpha_initial"] - 5      # the symptom: no smaller
    assert narrow["cut_resolved"] is False and wide["cut_resolved"] is True


# ----------------------------------------------------------------------------- provenance

def _package_copy(tmp_path):
    from umbrella.study import provenance as PV

    dst = tmp_path / "pkg"
    shutil.copytree(PV.PACKAGE_DIR, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return PV, dst


def test_code_hash_is_of_content_not_mtimes(tmp_path):
    """A copy (new mtimes) hashes alike; a one-byte edit whose mtime is restored does not;
    figure and benchmark modules are not covered; the cached hash is this package's."""
    PV, pkg = _package_copy(tmp_path)
    assert PV.source_hash(pkg) == PV.source_hash() == PV.code_hash()
    assert "study/run.py" in PV.covered_files(pkg) and "solve/solvers.py" in PV.covered_files(pkg)
    assert not any(f.startswith(("figures/", "bench/")) for f in PV.covered_files(pkg))
    target = pkg / "study" / "metrics.py"
    st = target.stat()
    target.write_bytes(target.read_bytes().replace(b"import", b"import ", 1))
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert PV.source_hash(pkg) != PV.code_hash()
    target.write_bytes(target.read_bytes().replace(b"import ", b"import", 1))
    assert PV.source_hash(pkg) == PV.code_hash()
    (pkg / "figures" / "draw.py").write_text("# a figure edit\n", encoding="utf-8")
    assert PV.source_hash(pkg) == PV.code_hash()
    (pkg / "new_model_part.py").write_text("X = 1\n", encoding="utf-8")   # a new module is covered
    assert PV.source_hash(pkg) != PV.code_hash()


def test_gather_rows_refuses_rows_of_another_config_or_code(tmp_path):
    """Every row not made by what the study asks for is named (path and both hashes)."""
    ok = dict(config_hash="c" * 12, code_hash="d" * 12)
    paths = [_row_at(tmp_path, {"mesh": 0}, **ok), _row_at(tmp_path, {"mesh": 1}, **ok),
             _row_at(tmp_path, {"mesh": 2}, config_hash="e" * 12, code_hash=ok["code_hash"]),
             _row_at(tmp_path, {"mesh": 3}, config_hash=ok["config_hash"], code_hash="f" * 12)]
    expect = dict(config_hash={"baseline": ok["config_hash"]}, code_hash=ok["code_hash"])
    assert jobs.gather_rows(paths[:2], tmp_path / "runs.parquet", expect=expect) == 2
    with pytest.raises(ValueError) as err:
        jobs.gather_rows(paths, tmp_path / "runs2.parquet", expect=expect)
    msg = str(err.value)
    assert msg.startswith("2 of 4 run rows were made for another config or code")
    assert f"mesh2/l0_0.8_lR_0.9_p_1.row.parquet (config_hash {'e' * 12}, asked {'c' * 12})" in msg
    assert f"mesh3/l0_0.8_lR_0.9_p_1.row.parquet (code_hash {'f' * 12}, asked {'d' * 12})" in msg
    assert "mesh0" not in msg and "--forcerun relax" in msg
    assert not (tmp_path / "runs2.parquet").exists()
    other_scene = dict(config_hash={"other": ok["config_hash"]}, code_hash=ok["code_hash"])
    with pytest.raises(ValueError, match=r"(?s)4 of 4 run rows.*asked None"):
        jobs.gather_rows(paths, tmp_path / "runs2.parquet", expect=other_scene)


def _edit_tip_z(cfgfile, hi):
    cfg = yaml.safe_load(cfgfile.read_text())
    cfg["metrics"]["tip_z"] = [0.02, hi]
    out = cfgfile.with_name(f"tiny_{hi}.yaml")
    out.write_text(yaml.safe_dump(cfg))
    return out


@pytest.mark.parametrize("how", ["metadata_lost", "tree_copied"])
def test_config_edit_reruns_without_snakemake_metadata(tiny_run, tmp_path, how):
    """Issue 31: with .snakemake/ deleted, or results/ copied to a new directory, a config
    edit said "Nothing to be done" and runs.parquet kept the old config's rows.  The
    scene's provenance stamp is named by the config hash: a new file, so Snakemake itself
    reruns the scene's runs; going back to the first config reruns them again (its stamp
    was removed), and runs.parquet always holds the rows of the config that asked."""
    src, cfgfile = tiny_run
    work = tmp_path / "work"
    if how == "metadata_lost":                                # the same tree, mtimes kept
        shutil.copytree(src / "results", work / "results", copy_function=shutil.copy2)
    else:                                                     # cp -r: new mtimes
        shutil.copytree(src / "results", work / "results", copy_function=shutil.copy)
    first = C.run_hash(C.load(ROOT / "config" / "config.yaml", yaml.safe_load(cfgfile.read_text())),
                       "baseline")
    for cfg, hi in ((_edit_tip_z(cfgfile, 0.31), 0.31), (cfgfile, 0.3)):
        p = _smk(work, cfg, "-n")
        out = p.stdout + p.stderr
        assert p.returncode == 0 and _jobs(out).get("relax") == 2 and _jobs(out).get("gather_runs") == 1, \
            out[-3000:]
        p = _smk(work, cfg)
        assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
        shutil.rmtree(work / ".snakemake")                    # lost before the next edit
        runs = pd.read_parquet(work / "results" / "tables" / "runs.parquet")
        want = C.run_hash(C.load(ROOT / "config" / "config.yaml", yaml.safe_load(cfg.read_text())), "baseline")
        assert (want == first) == (hi == 0.3)
        assert list(runs["config_hash"]) == [want, want]
        assert runs["code_hash"].nunique() == 1
        assert [f.name for f in (work / "results" / "provenance").iterdir()] == \
            [f"baseline.{want}-{runs['code_hash'].iloc[0]}.json"]
    p = _smk(work, cfgfile, "-n")
    assert p.returncode == 0 and "Nothing to be done" in p.stdout + p.stderr, (p.stdout + p.stderr)[-2000:]


def test_row_of_another_config_is_refused(tiny_run, tmp_path):
    """A row of another config that Snakemake has no reason to rerun (written after the
    stamp: an orphaned job, a copied file) stops gather_runs, which names it; no
    runs.parquet is left, and deleting the row as told rebuilds a clean table."""
    src, cfgfile = tiny_run
    work = tmp_path / "work"
    shutil.copytree(src / "results", work / "results")
    row = work / f"{RUN0}.row.parquet"
    t = pq.read_table(row).to_pylist()[0]
    t["config_hash"] = "0" * 12
    IO.atomic_write_parquet(row_table(t), row)
    p = _smk(work, cfgfile)
    out = p.stdout + p.stderr
    assert p.returncode != 0 and f"{RUN0}.row.parquet (config_hash 000000000000, asked " in out, out[-3000:]
    assert "1 of 2 run rows were made for another config" in out
    assert not (work / "results" / "tables" / "runs.parquet").exists()
    row.unlink()
    p = _smk(work, cfgfile)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    assert pd.read_parquet(work / "results" / "tables" / "runs.parquet")["config_hash"].nunique() == 1


# ----------------------------------------------------------------------------- unresolved cuts

def test_material_left_by_a_wide_cut_must_be_resolved_too():
    """The bound applies to the wedge left as much as to the wedge cut away."""
    bound = MX.angle_bound_deg(10.0, 200.0)                      # 11.46 deg
    assert MX.cut_resolved(360.0 - 1.5 * bound, 360.0 - 1.5 * bound, 10.0, 200.0)
    assert not MX.cut_resolved(360.0 - 0.5 * bound, 360.0 - 0.5 * bound, 10.0, 200.0)
    assert MX.cut_resolved(1.5 * bound, 1.5 * bound, 10.0, 200.0)   # symmetric in the two wedges
    assert not MX.cut_resolved(0.5 * bound, 0.5 * bound, 10.0, 200.0)


def test_issue_case_350_deg_at_200_points():
    """Issue 31: a 350 deg cut at 200 points (exact faces: alpha_initial = alpha0 exactly)
    leaves 10 deg of material, 62 points, and was marked resolved; it is unresolved and has
    no closure class now, while 300 deg (60 deg left) keeps its class."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import build_base_mesh

    P = profiles(None)
    base = build_base_mesh(P, 200, 20251213, 0)
    out = {}
    for angle in (350.0, 300.0):
        cut = apply_cut(base, "linear", angle, cut_faces="exact", profiles=P)
        h = MX.mesh_spacing(cut)
        row = MX.compute(cut["points"], cut["points"][["x", "y", "z"]].to_numpy(), "linear", angle,
                         R=cut["meta"]["R"], tip_z=(0.02, 0.2), spacing=h)
        assert row["alpha_initial"] == pytest.approx(angle, abs=1e-6)  # measured = alpha0: only the
        out[angle] = (row, MX.angle_bound_deg(h, 200.0))              # material term can refuse it
    (wide, bound), (ok, _) = out[350.0], out[300.0]
    assert 360.0 - 350.0 < bound < 60.0
    assert wide["cut_resolved"] is False and wide["closure_class"] == "unresolved"
    assert ok["cut_resolved"] is True and ok["closure_class"] in ("under", "proper", "over")


def _runs_with_unresolved():
    base = {k: None for k in RUN_COLUMNS}
    rows = []
    for mesh, (cls, ratio) in enumerate([("under", 0.30), ("under", 0.50), (MX.UNRESOLVED, 0.90)]):
        rows.append({**base, **KEY, "mesh": mesh, "solver": "newton", "converged": True,
                     "closure_class": cls, "cut_resolved": cls != MX.UNRESOLVED, "alpha_ratio": ratio,
                     "alpha_initial": 30.0, "c1_measured": 1.0, "c2_measured": 2.0})
    other = {**rows[0], "angle": 90.0, "alpha_initial": 90.0, "closure_class": MX.UNRESOLVED,
             "cut_resolved": False, "alpha_ratio": 0.7}
    return pd.DataFrame(rows + [other])


def test_unresolved_rows_are_left_out_of_summaries_and_fits():
    """The unresolved row (alpha ratio 0.9) would move the mean 0.4 -> 0.567; it is left out
    and counted in n_unresolved; a point with only unresolved rows has no statistics; the
    closure fit sees only the resolved rows."""
    from umbrella.study.fit import series_points

    runs = _runs_with_unresolved()
    s = summarise(runs).set_index("angle")
    assert s.loc[30.0, "alpha_ratio_mean"] == pytest.approx(0.4)
    assert s.loc[30.0, "alpha_ratio_std"] == pytest.approx(np.std([0.3, 0.5], ddof=1))
    assert (s.loc[30.0, "n"], s.loc[30.0, "n_converged"], s.loc[30.0, "n_unresolved"]) == (3, 3, 1)
    assert np.isnan(s.loc[90.0, "alpha_ratio_mean"]) and s.loc[90.0, "n_unresolved"] == 1
    keys = [_key_strings(mesh=m) for m in range(3)] + [_key_strings(angle=90.0)]
    pts = series_points(runs, keys)
    assert sorted(pts["alpha_ratio"]) == [0.3, 0.5]


def test_unresolved_points_are_marked_in_the_figures(tmp_path):
    """Phase diagram: the mixed cell shows its resolved mean with a dagger, the all-unresolved
    cell 'unres.', and the legend says why; the closure-law panel counts what it leaves out."""
    from umbrella.figures import draw as D

    runs = _runs_with_unresolved()
    summ = summarise(runs.assign(angle=30.0, lambda0=np.where(runs["angle"] == 90.0, 0.85, 0.8)))
    fig = D.fig_heatmap(summ, "alpha_ratio", band=(-0.1, 0.1), title="t")
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "unres." in texts and any(t.endswith(D.UNRESOLVED_MARK) and t.startswith("0.4") for t in texts)
    labels = [t.get_text() for lg in fig.legends for t in lg.get_texts()]
    assert any("the mesh does not resolve the cut" in lab for lab in labels), labels
    fig.savefig(tmp_path / "phase.png", dpi=80)
    law = D.fig_closure_law(runs, None, title="t")
    assert any("2 run(s) with the cut unresolved: not shown" in t.get_text() for t in law.axes[0].texts)
    plain = D.fig_heatmap(summarise(runs[runs["closure_class"] != MX.UNRESOLVED]), "alpha_ratio", title="t")
    assert not any(D.UNRESOLVED_MARK in t.get_text() or t.get_text() == "unres." for t in plain.axes[0].texts)


def test_unresolved_cut_is_warned_in_the_job_log(tmp_path, small_base):
    """A 10 deg cut at 400 points (bound ~29 deg): the job's log says so and the row is unresolved."""
    from types import SimpleNamespace as NS

    cut = apply_cut(small_base, "linear", 10.0)
    IO.save_mesh(cut, tmp_path / "mesh0")
    out = NS(row=str(tmp_path / "r.row.parquet"), positions=str(tmp_path / "r.positions.parquet"))
    smk = NS(input=NS(points=str(tmp_path / "mesh0.points.parquet")), output=out,
             wildcards=NS(scene="baseline", cut="linear", angle="10", mesh="0", lambda0="0.9",
                          lambdaR="0.95", p="1"),
             params=NS(scene={}, relax={"solver": "newton"}, metrics={"tip_z": [0.02, 0.3]}, config_hash="x"))
    with jobs.open_log(tmp_path / "job.log") as log:
        jobs.relax_job(smk, log)
    row = pd.read_parquet(out.row).iloc[0]
    assert row["closure_class"] == "unresolved" and not row["cut_resolved"] and row["converged"]
    text = (tmp_path / "job.log").read_text()
    assert "WARNING: the mesh does not resolve the cut (alpha0 10 deg" in text
    assert "closure_class unresolved" in text


# ----------------------------------------------------------------------------- no hang near a memory limit

_LIMITED_JOB = r"""
import resource, sys
import pyarrow.dataset, pandas          # mapped before the limit; no pyarrow thread started yet
from umbrella.pipeline import jobs
from umbrella.study import meshio as IO
prefix, row, out = sys.argv[1:4]
vm = int(next(l for l in open("/proc/self/status") if l.startswith("VmSize")).split()[1]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + 4 * 2**20,) * 2)   # 4 MB left: no thread stack fits
try:
    print("ok", len(IO.load_mesh(prefix)["points"]), jobs.gather_rows([row], out))
except Exception as e:
    sys.exit(f"failed: {type(e).__name__}: {e}")
"""


def test_job_reads_fail_or_succeed_under_an_address_space_limit(tmp_path, small_linear30):
    """Issue 31: under `ulimit -v` a relax job hung in pyarrow's read_table (its dataset
    scanner waits forever for a pool thread it could not start: "Failed to launch worker
    thread"). The job's readers use no thread pool (meshio.read_table): with 4 MB of address
    space left the mesh and the row are read (with pq.read_table the same child hangs)."""
    IO.save_mesh(small_linear30, tmp_path / "mesh0")
    row = _row_at(tmp_path)
    p = subprocess.run([sys.executable, "-c", _LIMITED_JOB, str(tmp_path / "mesh0"), str(row),
                        str(tmp_path / "runs.parquet")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.split() == ["ok", str(len(small_linear30["points"])), "1"]


# ----------------------------------------------------------------------------- base meshes of every seed

@pytest.mark.parametrize("seed", [29, 61])
def test_seeds_that_had_no_base_mesh_get_a_disc(seed):
    """Issue 31: seeds 29 and 61 at 4,000 points per surface stopped the study ("ball_pivoting
    triangulation of 4000 points is not a disc: 3 misoriented edges": a hole refilled in the
    plane folded the same way each round).  The fold is removed with its neighbourhood and the
    larger hole filled; the result passes the disc and rim checks of every base mesh, drops a
    handful of points, and takes a cut."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import build_base_mesh, check_disc, triangulate, sample_surface, replicate_seeds

    P = profiles(None)
    base = build_base_mesh(P, 4000, seed, 0)                  # raises unless both are rim-bounded discs
    for s in ("outer", "inner"):
        pts = base["points"]
        t = base["triangles"][base["triangles"]["surface"] == s][["a", "b", "c"]].to_numpy()
        c = check_disc(t - int(pts.index[pts["surface"] == s][0]), int((pts["surface"] == s).sum()))
        assert c["is_disc"] and c["unreferenced"] == 0
        assert base["meta"][f"dropped_unreferenced_{s}"] <= 10
    rng = replicate_seeds(seed, 0)[1]
    _, rep = triangulate(sample_surface(P["inner"], 4000, rng), P["inner"], return_report=True)
    assert rep["fold_rings"] >= 1                              # the new step did the repair
    cut = apply_cut(base, "linear", 30.0)
    assert len(cut["points"]) > 7000


def test_meshes_that_worked_take_no_new_step():
    """The new step runs only where the rounds left a fold, so a mesh that worked before is
    built exactly as before (its report has no fold_rings)."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import replicate_seeds, sample_surface, triangulate

    P = profiles(None)
    for s, rng in zip(("outer", "inner"), replicate_seeds(20251213, 0)):
        _, rep = triangulate(sample_surface(P[s], 2000, rng), P[s], return_report=True)
        assert "fold_rings" not in rep
