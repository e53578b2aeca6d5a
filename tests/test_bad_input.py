"""Bad input stops early with a message naming the key and what is accepted.

* every invalid config value is refused by ``umbrella.study.config.validate`` (and
  ``load``) before any job -- one test per case -- and a few of them through
  the real ``snakemake -n`` command line;
* a missing or corrupt mesh or run file fails its job with a message naming
  the file (``meshio.load_mesh``, ``jobs.gather_rows``);
* a mesh with holes or several components is refused at build time
  (``mesh.assert_disc``);
* security: no pickle, eval/exec or unsafe YAML in the package and scripts,
  no ``shell:`` rules, every output below the working directory.
"""

import copy
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from umbrella.study import config as C
from umbrella.pipeline import jobs
from umbrella.model import mesh as M
from umbrella.study import meshio as IO
from umbrella.model.geometry import clytia_profile

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))

SWEEP = {"cut": "linear", "angle": [30], "p": [1.0], "lambda0": [0.8], "lambdaR": [0.9]}


def base_cfg():
    return {"sweeps": {"s": copy.deepcopy(SWEEP)}}


def refused(cfg, *needles):
    """validate(cfg) raises ConfigError whose message contains every needle."""
    with pytest.raises(C.ConfigError) as ei:
        C.validate(cfg)
    msg = str(ei.value)
    for n in needles:
        assert n in msg, f"{n!r} not in message {msg!r}"
    return msg


def test_minimal_config_is_valid():
    cfg = C.validate(base_cfg())
    assert cfg["relax"]["solver"] == "newton" and "baseline" in cfg["scenes"]


def test_shipped_configs_are_valid():
    paper = C.load(ROOT / "config" / "config.yaml")
    C.load(ROOT / "config" / "test.yaml")
    # the flow-check overlay (no sweeps) is laid over the paper's study: same study, flow relax
    flow = C.load(ROOT / "config" / "config.yaml", C.load_yaml(ROOT / "config" / "flow_check.yaml"))
    assert flow["relax"]["path_rtol"] == 0.1
    assert {k: v for k, v in flow.items() if k != "relax"} == {k: v for k, v in paper.items() if k != "relax"}


# ----------------------------------------------------------------------------- one test per case

def _set(cfg, dotted, value):
    node = cfg
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value


# (id, dotted key to set, value, needles the message must contain)
CASES = [
    # wrong type
    ("points_str", "mesh.points_per_surface", "abc", ["mesh.points_per_surface", "integer"]),
    ("points_float", "mesh.points_per_surface", 2000.0, ["mesh.points_per_surface", "integer"]),
    ("points_bool", "mesh.points_per_surface", True, ["mesh.points_per_surface", "integer"]),
    ("meshes_float", "sweeps.s.meshes", 2.0, ["sweeps.s.meshes", "integer"]),
    ("lambda_str", "sweeps.s.lambda0", ["1e-6"], ["sweeps.s.lambda0[0]", "number"]),
    ("angle_scalar", "sweeps.s.angle", 30, ["sweeps.s.angle", "array"]),
    ("force_tol_str", "relax.force_tol", "1e-6", ["relax.force_tol", "number"]),
    ("vtu_str", "export.vtu", "yes", ["export.vtu", "boolean"]),
    ("sweeps_list", "sweeps", [1], ["sweeps", "object"]),
    ("sweep_null", "sweeps.s", None, ["sweeps.s", "object"]),
    # out of range
    ("points_small", "mesh.points_per_surface", 50, ["mesh.points_per_surface", "100"]),
    ("points_huge", "mesh.points_per_surface", 10**7, ["mesh.points_per_surface", "200000"]),
    ("cross_zero", "mesh.cross_neighbours", 0, ["mesh.cross_neighbours", "1"]),
    ("pitch_90", "mesh.spiral_pitch_deg", 90, ["mesh.spiral_pitch_deg", "90"]),
    ("core_1", "mesh.spiral_core", 1.0, ["mesh.spiral_core", "1"]),
    ("meshes_zero", "sweeps.s.meshes", 0, ["sweeps.s.meshes", "1"]),
    ("dt_zero", "relax.dt", 0.0, ["relax.dt", "0"]),
    ("force_tol_neg", "relax.force_tol", -1.0e-6, ["relax.force_tol", "0"]),
    ("max_iter_zero", "relax.max_iter", 0, ["relax.max_iter", "1"]),
    ("widest_dz", "metrics.widest_dz", 0.9, ["metrics.widest_dz", "0.5"]),
    ("tip_z_order", "metrics.tip_z", [0.3, 0.1], ["metrics.tip_z", "a < b"]),
    ("tip_z_frac", "metrics.tip_z", [0.1, 1.5], ["metrics.tip_z", "[0, 1]"]),
    ("tip_z_len", "metrics.tip_z", [0.1], ["metrics.tip_z"]),
    ("degree", "geometry.degree", 20, ["geometry.degree", "12"]),
    ("apex_fraction", "geometry.apex_fraction", 1.0, ["geometry.apex_fraction", "1"]),
    ("frames", "scenes.traj", {"effects": ["trajectory"], "trajectory": {"frames": 1}},
     ["scenes.traj.trajectory.frames", "2"]),
    ("stiffness_zero", "scenes.soft", {"stiffness": {"cross": 0.0}},
     ["scenes.soft.stiffness.cross", "0"]),
    ("nan", "sweeps.s.lambda0", [float("nan")], ["sweeps.s.lambda0[0]", "finite"]),
    ("inf", "relax.dt", float("inf"), ["relax.dt", "finite"]),
    ("unspellable_small", "sweeps.s.lambda0", [1.0e-12], ["sweeps.s.lambda0[0]", "1e-4"]),
    ("unspellable_large", "sweeps.s.lambdaR", [1.0e12], ["sweeps.s.lambdaR[0]", "1e10"]),
    ("example_len", "figures.example", [0.8, 0.9], ["figures.example", "too short"]),
    ("marked_pair", "figures.marked", [[0.8]], ["figures.marked[0]", "too short"]),
    # unknown keys
    ("unknown_top", "foo", 1, ["'foo'", "sweeps", "relax"]),
    ("unknown_relax", "relax.foo", 1, ["relax.foo", "force_tol", "solver"]),
    ("unknown_sweep_key", "sweeps.s.angles", [30], ["sweeps.s.angles", "angle", "lambda0"]),
    ("unknown_scene_key", "scenes.baseline", {"lambda_rr": 1.0}, ["scenes.baseline.lambda_rr",
                                                                   "lambda_thetatheta"]),
    ("unknown_figure", "figures.fig9", "s", ["figures.fig9", "contractile", "angles"]),
    # unknown cut / solver / effect
    ("cut", "sweeps.s.cut", "zigzag", ["sweeps.s.cut", "linear", "spiral", "none"]),
    ("cut_in_list", "sweeps.s.cut", ["linear", "zigzag"], ["sweeps.s.cut[1]", "linear", "spiral"]),
    ("solver", "relax.solver", "rk4", ["relax.solver", "newton", "overdamped"]),
    ("triangulation", "mesh.triangulation", "poisson", ["mesh.triangulation", "ball_pivoting",
                                                        "delaunay"]),
    ("effect", "scenes.baseline", {"effects": ["glue"]}, ["scenes.baseline.effects[0]", "contact",
                                                           "pin", "trajectory"]),
    # empty sweep
    ("sweeps_empty", "sweeps", {}, ["sweeps", "non-empty"]),
    ("lambda0_empty", "sweeps.s.lambda0", [], ["sweeps.s.lambda0", "non-empty"]),
    ("angle_empty", "sweeps.s.angle", [], ["sweeps.s.angle", "non-empty"]),
    ("p_empty", "sweeps.s.p", [], ["sweeps.s.p", "non-empty"]),
    ("cut_empty", "sweeps.s.cut", [], ["sweeps.s.cut"]),
    # lambda <= 0, p < 0
    ("lambda0_zero", "sweeps.s.lambda0", [0.0], ["sweeps.s.lambda0[0]", "minimum of 0"]),
    ("lambdaR_neg", "sweeps.s.lambdaR", [0.9, -1.0], ["sweeps.s.lambdaR[1]", "minimum of 0"]),
    ("scene_lambda_neg", "scenes.baseline", {"lambda_zz": -1.0}, ["scenes.baseline.lambda_zz"]),
    ("scene_lambda_part", "scenes.baseline", {"lambda_thetatheta": {"lambda0": 1.0}},
     ["scenes.baseline.lambda_thetatheta", "lambdaR"]),
    ("p_neg", "sweeps.s.p", [-0.5], ["sweeps.s.p[0]", "minimum of 0"]),
    # angle outside (0, 360)
    ("angle_zero", "sweeps.s.angle", [0], ["sweeps.s.angle[0]", "minimum of 0"]),
    ("angle_360", "sweeps.s.angle", [30, 360], ["sweeps.s.angle[1]", "360"]),
    ("angle_neg", "sweeps.s.angle", [-5], ["sweeps.s.angle[0]", "0"]),
    ("angle_big", "sweeps.s.angle", [400], ["sweeps.s.angle[0]", "360"]),
    # cross references
    ("sweep_scene", "sweeps.s.scene", "nosuch", ["sweeps.s.scene", "'nosuch'", "baseline"]),
    ("figure_sweep", "figures.contractile", "nosuch", ["figures.contractile", "'nosuch'", "s"]),
    ("figure_sweep_angles", "figures.angles", "nosuch", ["figures.angles", "'nosuch'"]),
    ("timed_range", "benchmarks.contact.timed_distances", [0.05],
     ["benchmarks.contact.timed_distances[0]", "0.05", "benchmarks.contact.distances"]),
    # names that become directories
    ("scene_name_space", "scenes.my scene", {}, ["scenes", "'my scene'", "letters, digits"]),
    ("scene_name_dotdot", "scenes.../up", {}, ["scenes", "'../up'"]),
]


@pytest.mark.parametrize("key,value,needles", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_invalid_value_is_refused(key, value, needles):
    cfg = base_cfg()
    if key.startswith("scenes."):                  # scene names may contain anything
        cfg.setdefault("scenes", {})[key.split(".", 1)[1]] = value
    else:
        _set(cfg, key, value)
    refused(cfg, *needles)


def test_sweep_required_keys():
    cfg = base_cfg()
    del cfg["sweeps"]["s"]["lambdaR"]
    refused(cfg, "lambdaR", "required")


def test_sweeps_required():
    refused({"mesh": {"points_per_surface": 100}}, "sweeps", "required")


def test_config_not_a_mapping():
    with pytest.raises(C.ConfigError, match="mapping"):
        C.validate([1, 2])


def test_load_refuses_through_configfile(tmp_path):
    """C.load (what the Snakefile calls) with a given config dict refuses it too."""
    bad = base_cfg()
    bad["sweeps"]["s"]["p"] = [-1.0]
    with pytest.raises(C.ConfigError, match=r"sweeps\.s\.p\[0\]"):
        C.load(ROOT / "config" / "config.yaml", bad)
    # --config keys laid over the shipped file
    with pytest.raises(C.ConfigError, match=r"relax\.solver.*newton, overdamped"):
        C.load(ROOT / "config" / "config.yaml", {"relax": {"solver": "rk4"}})


# ----------------------------------------------------------------------------- outline CSV

def _outline_cfg(path):
    cfg = base_cfg()
    cfg["geometry"] = {"outline": str(path)}
    return cfg


def _write_outline(path, scale=0.5, n=30):
    rows = ["surface,r,z"]
    for s in ("outer", "inner"):
        pr = clytia_profile(s)
        for z in np.linspace(0.0, pr.z_apex, n):
            rows.append(f"{s},{scale * float(pr.r(z))},{scale * z}")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_good_outline_is_used(tmp_path):
    """A valid outline passes and is what the base-mesh job's profiles() fits."""
    from umbrella.model.geometry import profiles

    cfg = C.validate(_outline_cfg(_write_outline(tmp_path / "half.csv")))
    prof = profiles(cfg["geometry"])          # exactly what scripts/base_mesh.py calls
    ref = clytia_profile("outer").r_max
    assert prof["outer"].r_max == pytest.approx(0.5 * ref, rel=0.02)


BAD_OUTLINES = {
    "missing_column": ("surface,r\nouter,1\n", "missing columns ['z']"),
    "not_a_number": ("surface,r,z\nouter,abc,1\n", "line 2: r and z must be numbers"),
    "short_row": ("surface,r,z\nouter,1\n", "line 2: r and z must be numbers"),
    "empty_file": ("", "missing columns"),
    "unknown_surface": ("surface,r,z\nmiddle,1,2\n", "surface 'middle'"),
    "too_few_points": ("surface,r,z\nouter,1,2\ninner,1,2\n", "outer surface: outline needs at least"),
    "negative_r": ("surface,r,z\n" + "".join(f"outer,{-i},{i}\ninner,{-i},{i}\n" for i in range(20)),
                   "r >= 0"),
    "binary": ("\x00\x01\x02garbage", "missing columns"),
}


@pytest.mark.parametrize("name", sorted(BAD_OUTLINES))
def test_bad_outline_csv_is_refused(tmp_path, name):
    text, needle = BAD_OUTLINES[name]
    path = tmp_path / f"{name}.csv"
    path.write_text(text)
    msg = refused(_outline_cfg(path), "geometry.outline", needle)
    assert "surface (outer|inner), r, z" in msg


def _outline_rows(path, swap=False, z_to=1.0, z_from=0.0, duplicate=False, bom=False):
    """The Clytia outline (scale 0.5) as CSV, edited the ways of issue 31."""
    rows = ["surface,r,z"]
    for s in ("outer", "inner"):
        pr = clytia_profile(s)
        label = {"outer": "inner", "inner": "outer"}[s] if swap else s
        zs = np.linspace(z_from * pr.z_apex, z_to * pr.z_apex, 30)
        for z in zs:
            rows.append(f"{label},{0.5 * float(pr.r(z))},{0.5 * z}")
        if duplicate:
            rows.append(f"{label},{0.5 * float(pr.r(zs[3])) + 1.0},{0.5 * zs[3]}")
    path.write_text(("\ufeff" if bom else "") + "\n".join(rows) + "\n", encoding="utf-8")
    return path


_OUT, _IN = clytia_profile("outer"), clytia_profile("inner")
_HALF_Z = 0.5 * 0.5 * _OUT.z_apex                    # the outer surface's half height (scale 0.5)
OUTLINE_CASES = {
    "swapped": (dict(swap=True), f"the inner surface's apex (z = {0.5 * _OUT.z_apex:g}) is above the "
                                 f"outer one's (z = {0.5 * _IN.z_apex:g})", "are the two swapped?"),
    "lower_half": (dict(z_to=0.5), f"outer surface: its highest point (z = {_HALF_Z:g}) has "
                                   f"r = {0.5 * float(_OUT.r(2 * _HALF_Z)):g}", "does not reach the apex"),
    "upper_half": (dict(z_from=0.5), f"outer surface: its lowest point is at z = {_HALF_Z:g}, 50% of its",
                   "does not start at the rim (z = 0)"),
    "duplicate_z": (dict(duplicate=True), "outer surface: z = ", "is given twice (its points 4 and 31",
                    "one radius per height"),
}


@pytest.mark.parametrize("name", sorted(OUTLINE_CASES))
def test_outline_shape_is_checked(tmp_path, name):
    """Issue 31: swapped surfaces were classed proper instead of under, the lower half alone
    gave NaN metrics or alpha_initial 139.9 deg for a 30 deg cut; duplicate heights passed."""
    edit, *needles = OUTLINE_CASES[name]
    refused(_outline_cfg(_outline_rows(tmp_path / f"{name}.csv", **edit)), "geometry.outline", *needles)


def test_inner_outside_outer_below_the_apex_is_refused(tmp_path):
    """Apexes in order, but the inner surface wider than the outer one near the rim."""
    path = _outline_rows(tmp_path / "wide.csv")
    text = path.read_text().splitlines()
    out = [text[0]] + [ln for ln in text[1:] if ln.startswith("outer")]
    for ln in text[1:]:
        if ln.startswith("inner"):
            _, r, z = ln.split(",")
            out.append(f"inner,{float(r) * 1.2},{z}")
    path.write_text("\n".join(out) + "\n")
    refused(_outline_cfg(path), "geometry.outline", "the inner surface (r = ", "is outside the outer one",
            "are the two swapped?")


def test_outline_with_bom_is_read(tmp_path):
    """A UTF-8 byte-order mark (Excel's CSV) gave "missing columns ['surface']"; it is read,
    and the fit is the one of the same file without it."""
    from umbrella.model.geometry import profiles

    plain = C.validate(_outline_cfg(_outline_rows(tmp_path / "plain.csv")))["geometry"]
    bom = C.validate(_outline_cfg(_outline_rows(tmp_path / "bom.csv", bom=True)))["geometry"]
    assert (tmp_path / "bom.csv").read_bytes()[:3] == b"\xef\xbb\xbf"
    a, b = profiles(plain), profiles(bom)
    for s in ("outer", "inner"):
        np.testing.assert_array_equal(a[s].poly.coef, b[s].poly.coef)


def test_missing_outline_file_is_refused(tmp_path):
    refused(_outline_cfg(tmp_path / "nope.csv"), "geometry.outline", "not found", "null")


# ----------------------------------------------------------------------------- snakemake -n

def snakemake_dry(tmp_path, cfg):
    cfgfile = tmp_path / "config.yaml"
    cfgfile.write_text(yaml.safe_dump(cfg))
    workdir = tmp_path / "work"
    proc = subprocess.run([SNAKEMAKE, "-n", "--cores", "1", "--directory", str(workdir),
                           "--configfile", str(cfgfile)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    written = [p for p in workdir.rglob("*") if p.is_file() and ".snakemake" not in p.parts] \
        if workdir.exists() else []
    return proc, proc.stdout + proc.stderr, written, workdir


@pytest.mark.parametrize("key,value,needles", [
    ("sweeps.s.cut", "zigzag", ["sweeps.s.cut", "linear, spiral, none"]),
    ("sweeps.s.scene", "nosuch", ["sweeps.s.scene", "'nosuch'", "baseline"]),
    ("sweeps.s.lambda0", [0.0], ["sweeps.s.lambda0[0]", "minimum of 0"]),
], ids=["unknown_cut", "unknown_scene", "lambda_zero"])
def test_snakemake_dry_run_refuses(tmp_path, key, value, needles):
    cfg = base_cfg()
    _set(cfg, key, value)
    proc, out, written, workdir = snakemake_dry(tmp_path, cfg)
    assert proc.returncode != 0, out
    assert "invalid config" in out
    for n in needles:
        assert n in out, f"{n!r} not in snakemake output:\n{out}"
    assert not (workdir / "results").exists(), written
    assert written == []


# ----------------------------------------------------------------------------- mesh / run files

@pytest.fixture(scope="module")
def saved_mesh(tmp_path_factory, small_linear30):
    prefix = tmp_path_factory.mktemp("mesh") / "mesh0"
    IO.save_mesh(small_linear30, prefix)
    return prefix


def _copy_mesh(saved, tmp_path):
    out = tmp_path / "mesh0"
    for part, p in IO.mesh_paths(saved).items():
        IO.mesh_paths(out)[part].write_bytes(p.read_bytes())
    return out


def test_load_mesh_roundtrip(saved_mesh, small_linear30):
    m = IO.load_mesh(saved_mesh)
    pd.testing.assert_frame_equal(m["springs"], small_linear30["springs"])
    assert m["meta"]["cut"] == "linear"


@pytest.mark.parametrize("part", ["points", "springs", "triangles"])
def test_load_mesh_missing_file(saved_mesh, tmp_path, part):
    prefix = _copy_mesh(saved_mesh, tmp_path)
    IO.mesh_paths(prefix)[part].unlink()
    with pytest.raises(ValueError, match=rf"mesh0\.{part}\.parquet: file not found"):
        IO.load_mesh(prefix)


@pytest.mark.parametrize("how", ["garbage", "truncated", "empty"])
def test_load_mesh_corrupt_file(saved_mesh, tmp_path, how):
    prefix = _copy_mesh(saved_mesh, tmp_path)
    p = IO.mesh_paths(prefix)["springs"]
    data = p.read_bytes()
    p.write_bytes({"garbage": b"not a parquet file at all" * 10,
                   "truncated": data[: len(data) // 2], "empty": b""}[how])
    with pytest.raises(ValueError, match=r"mesh0\.springs\.parquet: cannot read parquet file"):
        IO.load_mesh(prefix)


def test_load_mesh_missing_columns(saved_mesh, tmp_path):
    prefix = _copy_mesh(saved_mesh, tmp_path)
    p = IO.mesh_paths(prefix)["points"]
    df = pd.read_parquet(p).drop(columns=["cut_edge"])
    df.to_parquet(p)
    with pytest.raises(ValueError, match=r"points\.parquet: missing columns \['cut_edge'\]"):
        IO.load_mesh(prefix)


def test_load_base_missing(tmp_path):
    with pytest.raises(ValueError, match="file not found"):
        IO.load_base(tmp_path / "mesh0")


class _NS:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_relax_job_fails_clearly_on_corrupt_mesh(saved_mesh, tmp_path):
    """The relaxation job (what umbrella.pipeline.relax_cli runs) names the bad file; its log says why."""
    prefix = _copy_mesh(saved_mesh, tmp_path)
    IO.mesh_paths(prefix)["points"].write_bytes(b"\x00" * 100)
    smk = _NS(input=_NS(points=str(prefix) + ".points.parquet"),
              output=_NS(row=str(tmp_path / "r.row.parquet"), positions=str(tmp_path / "r.pos.parquet")),
              wildcards=_NS(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.8",
                            lambdaR="0.9", p="1"),
              params=_NS(scene={}, relax={"solver": "newton"}, metrics={}, config_hash="x"))
    log = tmp_path / "job.log"
    with pytest.raises(ValueError, match=r"mesh0\.points\.parquet: cannot read parquet file"):
        with jobs.open_log(log) as lg:
            jobs.relax_job(smk, lg)
    assert "ERROR: ValueError" in log.read_text() and "points.parquet" in log.read_text()
    assert not (tmp_path / "r.row.parquet").exists() and not (tmp_path / "r.pos.parquet").exists()


def _row_file(path, **over):
    from umbrella.study.tables import RUN_COLUMNS, row_table

    row = {k: None for k in RUN_COLUMNS}
    row.update({"scene": "baseline", "cut": "linear", "angle": 30.0, "mesh": 0, "converged": True,
                **over})
    IO.atomic_write_parquet(row_table(row), path)
    return path


def test_gather_rows_ok(tmp_path):
    paths = [_row_file(tmp_path / f"{i}.row.parquet", mesh=i) for i in range(3)]
    assert jobs.gather_rows(paths, tmp_path / "runs.parquet") == 3
    assert list(pd.read_parquet(tmp_path / "runs.parquet")["mesh"]) == [0, 1, 2]


@pytest.mark.parametrize("how", ["missing", "garbage", "truncated", "columns"])
def test_gather_rows_bad_run_file(tmp_path, how):
    good = _row_file(tmp_path / "a.row.parquet")
    bad = tmp_path / "b.row.parquet"
    if how != "missing":
        _row_file(bad)
        data = bad.read_bytes()
        if how == "garbage":
            bad.write_bytes(b"PAR1 nonsense")
        elif how == "truncated":
            bad.write_bytes(data[:-20])
        else:
            pd.DataFrame({"x": [1.0]}).to_parquet(bad)
    out = tmp_path / "runs.parquet"
    pat = r"b\.row\.parquet has columns" if how == "columns" else r"b\.row\.parquet is missing or corrupt"
    with pytest.raises(ValueError, match=pat):
        jobs.gather_rows([good, bad], out)
    assert not out.exists()


# ----------------------------------------------------------------------------- not a disc

def test_assert_disc_refuses_a_hole(square_grid):
    tri, n = square_grid(6)
    centre = 2 * 6 + 2                        # an interior vertex: drop its fan
    holed = tri[~np.any(tri == centre, axis=1)]
    with pytest.raises(M.MeshError, match=r"2 boundary loops \(want 1, the rim\)"):
        M.assert_disc(holed, n, allow_unreferenced=True, where="test grid")


def test_assert_disc_refuses_two_components(square_grid):
    tri, n = square_grid(6)
    two = np.vstack([tri, tri + n])
    with pytest.raises(M.MeshError, match=r"test grid is not a disc: 2 connected components"):
        M.assert_disc(two, 2 * n, where="test grid")


def test_assert_disc_refuses_hole_in_real_surface(small_base):
    T = small_base["triangles"]
    tri = T.loc[T["surface"] == "outer", ["a", "b", "c"]].to_numpy()
    n = int(tri.max()) + 1
    z = small_base["points"]["z"].to_numpy()[:n]
    M.assert_disc(tri, n, z)                  # the built surface is a disc
    deg = np.bincount(tri.ravel(), minlength=n)
    v = int(np.flatnonzero((z > 60) & (deg >= 5))[0])  # interior, well above the rim
    with pytest.raises(M.MeshError, match=r"2 boundary loops.*loops \(n_vertices, z_mean"):
        M.assert_disc(tri[~np.any(tri == v, axis=1)], n, z, allow_unreferenced=True)


def test_build_base_mesh_refuses_unrepaired_holes(monkeypatch):
    """build_base_mesh checks every surface it builds with assert_disc: a
    triangulation that still has a hole after repair stops the build."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import base

    real = base.triangulate

    def holed(xyz, prof, **kw):
        tri, rep = real(xyz, prof, **kw)
        deg = np.bincount(tri.ravel(), minlength=len(xyz))
        v = int(np.flatnonzero((xyz[:, 2] > 60) & (deg >= 5))[0])
        return tri[~np.any(tri == v, axis=1)], rep

    monkeypatch.setattr(base, "triangulate", holed)
    with pytest.raises(M.MeshError, match=r"outer surface \(seed 7, index 0\) is not a disc"):
        M.build_base_mesh(profiles(None), 100, 7, 0, method="delaunay")


# ----------------------------------------------------------------------------- security

PY_FILES = sorted((ROOT / "workflow" / "umbrella").rglob("*.py")) + \
    sorted((ROOT / "workflow" / "scripts").glob("*.py"))
SMK_FILES = [ROOT / "Snakefile"] + sorted((ROOT / "workflow" / "rules").glob("*.smk"))


def _code(path):
    """Source without comments (good enough for greps)."""
    return "\n".join(line.split("#", 1)[0] for line in path.read_text().splitlines())


_STRING = re.compile(r"[rbfu]*(\"\"\"[\s\S]*?\"\"\"|'\'\'[\s\S]*?'\'\'|\"[^\"\n]*\"|'[^'\n]*')")


def _code_no_strings(path):
    """Source without string literals and comments: text inside strings (docstrings, a
    benchmark's ``python -c`` snippet) is not code this process runs."""
    out = []
    for line in _STRING.sub('""', path.read_text()).splitlines():
        out.append(line.split("#", 1)[0])
    return "\n".join(out)


@pytest.mark.parametrize("pattern,what", [
    (r"\bpickle\b|\bdill\b|\bcloudpickle\b|read_pickle|to_pickle|allow_pickle\s*=\s*True", "pickle"),
    (r"(?<![\w.])eval\s*\(", "eval"),
    (r"(?<![\w.])exec\s*\(", "exec"),
    (r"yaml\.(load|unsafe_load|full_load|load_all)\s*\(|yaml\.(Unsafe|Full)?Loader", "unsafe yaml"),
    (r"os\.system|os\.popen|shell\s*=\s*True|commands\.getoutput", "shell commands"),
    (r"__import__|importlib\.import_module", "dynamic import"),
])
def test_package_and_scripts_avoid(pattern, what):
    assert PY_FILES
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in PY_FILES + SMK_FILES
            for i, line in enumerate(_code_no_strings(p).splitlines(), 1) if re.search(pattern, line)]
    assert not hits, f"{what} used:\n" + "\n".join(hits)


# what the package may use of PyYAML: the safe functions, and (config.load_yaml, which
# composes a document to find duplicate keys before constructing it) the SafeLoader
# (CSafeLoader: the same safe constructor over libyaml's parser, for the schema)
# and the node and error classes
YAML_SAFE = ("safe_load", "safe_dump", "SafeLoader", "CSafeLoader", "MappingNode", "SequenceNode",
             "ScalarNode", "YAMLError")


def test_yaml_is_read_with_safe_load_only():
    uses = [p for p in PY_FILES + SMK_FILES if "yaml." in _code_no_strings(p)]
    assert uses
    for p in uses:
        for line in _code_no_strings(p).splitlines():
            for m in re.finditer(r"yaml\.(\w+)", line):
                assert m.group(1) in YAML_SAFE, f"{p.name}: yaml.{m.group(1)}"


def test_no_shell_rules():
    """No config value can reach a shell: the only shell: rules run the relaxation command
    (common.smk's RELAX_CMD / RELAX_TRAJECTORY_CMD / RELAX_BATCH_CMD), whose every
    interpolation is quoted with Snakemake's ``:q`` (shlex.quote); no rule calls shell()."""
    for p in SMK_FILES:
        code = _code(p)
        for m in re.finditer(r"^\s*shell\s*:\s*\n\s*(\S+)", code, re.M):
            assert m.group(1) in ("RELAX_CMD", "RELAX_TRAJECTORY_CMD", "RELAX_BATCH_CMD"), \
                f"{p.name} runs shell: {m.group(1)}"
        assert "shell(" not in code, f"{p.name} calls shell()"
    common = _code(ROOT / "workflow" / "rules" / "common.smk")
    cmds = re.findall(r'^RELAX(?:_TRAJECTORY|_BATCH)?_CMD = \(?\s*f"(.*)"$', common, re.M)
    assert len(cmds) == 3, cmds
    for cmd in cmds:
        fields = re.findall(r"\{\{([^{}]*)\}\}", cmd)  # {{...}}: Snakemake's placeholders in the f-string
        assert fields and all(f.endswith(":q") for f in fields), f"unquoted placeholder in {cmd!r}"


RULE_PATHS = r"""
import json, sys
from pathlib import Path
from snakemake.api import SnakemakeApi
from snakemake.settings.types import ConfigSettings, OutputSettings, ResourceSettings
root, work = Path(sys.argv[1]), Path(sys.argv[2])
with SnakemakeApi(OutputSettings(quiet=None)) as api:
    wf = api.workflow(resource_settings=ResourceSettings(cores=1), config_settings=ConfigSettings(),
                      snakefile=root / "Snakefile", workdir=work)._workflow
    out = {r.name: [str(f) for f in list(r.output) + list(r.log)]
           + ([str(r.benchmark)] if r.benchmark else []) for r in wf.rules}
print("RULE_PATHS", json.dumps(out))
"""


def test_rule_paths_stay_under_workdir(tmp_path):
    """Every output, log and benchmark path of every rule of the shipped workflow (as
    Snakemake itself parses it) is relative and below results/."""
    proc = subprocess.run([sys.executable, "-c", RULE_PATHS, str(ROOT), str(tmp_path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RULE_PATHS ")]
    assert proc.returncode == 0 and line, proc.stderr[-3000:]
    import json

    rules = json.loads(line[0].split(" ", 1)[1])
    assert {"relax", "cut_mesh", "base_mesh", "gather_runs"} <= set(rules)
    for name, paths in rules.items():
        for path in paths:
            assert path.startswith("results/") and ".." not in path.split("/"), f"{name}: {path}"
    assert sum(map(len, rules.values())) > 20
    written = [p for p in tmp_path.rglob("*") if p.is_file() and ".snakemake" not in p.parts]
    assert written == [], "parsing the workflow wrote files"


def test_run_paths_stay_under_results():
    """Run/mesh paths derived from config values never leave results/ (scene names are
    checked; numbers go through fmt)."""
    cfg = C.load(ROOT / "config" / "config.yaml")
    for r in C.all_runs(cfg):
        stem = C.run_stem(r)
        assert ".." not in stem and not stem.startswith("/")
        assert re.fullmatch(r"[A-Za-z0-9_]+/(linear|spiral|none)_[0-9.]+/mesh[0-9]+/"
                            r"l0_[0-9.]+_lR_[0-9.]+_p_[0-9.]+", stem), stem
    assert os.path.commonpath([str(ROOT / "results"), str((ROOT / "results" / stem).resolve())]) \
        == str(ROOT / "results")
