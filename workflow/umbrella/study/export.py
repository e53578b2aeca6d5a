"""A run's states as VTK files that ParaView opens, with the data attached (``meshio``).

Config ``export: {vtu: true}`` writes, next to each run's row and positions
(:mod:`umbrella.study.paths`)::

    results/runs/<RUN>.initial.vtu       the pre-strained initial state (the cut mesh)
    results/runs/<RUN>.final.vtu         the relaxed state
    results/runs/<RUN>.trajectory.pvd    scenes with ``trajectory``: the relaxation path,
    results/runs/<RUN>.trajectory/       one VTU per frame (ParaView plays the PVD as one animation)

Each state is an unstructured grid of the run's points with two cell blocks:
both surfaces' triangles and the cross springs as lines.  The arrays are
:data:`EXPORT_ARRAYS` (name -> (where, unit, meaning), the one definition;
docs/outputs.md shows :func:`markdown_table`).  The residual force is
recomputed at each state from the same model the run relaxed
(:func:`umbrella.study.run.build_model` with the run's scene and strain), so the
final state's max |F| is the row's ``max_force``.

PLY is not written: it carries no cell data, and meshio writes no vector
arrays to it; ``meshio convert X.final.vtu X.ply`` (or .obj, .stl) makes one
from the VTU (geometry and the scalar point arrays).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

#: every exported array: name -> (where: point | cell, unit, meaning)
EXPORT_ARRAYS = {
    "point_id": ("point", "", "`id` of the point in the mesh and positions tables"),
    "surface": ("point", "", "0 exumbrella (outer), 1 subumbrella (inner)"),
    "cut_edge": ("point", "", "1 on a cut face (a cut-edge point of the mesh), else 0"),
    "lambda_rr": ("point", "", "radial pre-strain lambda_rr(r) = (lambdaR - lambda0)(r/R)^p + lambda0 "
                               "at the point's initial radius r"),
    "displacement": ("point", "length", "x - x_initial (3 components; 0 in the initial state)"),
    "residual_force": ("point", "force", "F = -dE/dx of the run's model (springs and the scene's effects) "
                                         "at this state, 0 at pinned points (the final state's largest "
                                         "norm is the row's `max_force`)"),
    "kind": ("cell", "", "0 exumbrella triangle, 1 subumbrella triangle, 2 cross spring (line)"),
    "strain": ("cell", "", "elastic strain l/L - 1 against the pre-strained rest length L: the spring's "
                           "(lines), the mean of the three edge springs' (triangles)"),
    "energy": ("cell", "energy", "spring energy k/2 (l - L)^2: the spring's (lines); each edge "
                                 "spring's shared equally among the triangles on that edge (triangles); "
                                 "sums to the springs' total energy"),
    "energy_density": ("cell", "energy/length^2, energy/length", "`energy` per initial area (triangles), "
                                                                 "per initial length (lines)"),
}
SURFACES = ("outer", "inner")
CROSS = 2  # `kind` of a cross-spring line
STATES = ("initial", "final")


def markdown_table(arrays=None):
    """docs/outputs.md rendering of :data:`EXPORT_ARRAYS`."""
    lines = ["| array | on | unit | meaning |", "|---|---|---|---|"]
    for name, (where, unit, meaning) in (arrays or EXPORT_ARRAYS).items():
        lines.append(f"| `{name}` | {where} | {unit} | {meaning} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the run's model

def run_model(mesh, scene, key):
    """``(model, field, R)`` of run ``key`` (lambda0, lambdaR, p) in ``scene``: what
    :meth:`umbrella.study.run.RunSpec.run` builds, so residuals are the run's own."""
    from umbrella.study.run import RunSpec, widest_radius

    spec = RunSpec(key, scene)
    return spec.model(mesh), spec.field(), widest_radius(mesh)


def run_key(wildcards):
    """The strain parameters of a run from its path wildcards (strings)."""
    return {k: float(getattr(wildcards, k)) for k in ("lambda0", "lambdaR", "p")}


def _springs(model):
    from umbrella.model.energy import Springs

    sp = [t for t in model.terms if isinstance(t, Springs)]
    if len(sp) != 1:
        raise ValueError(f"model has {len(sp)} spring terms, expected 1")
    return sp[0]


def _edge_springs(tri, springs, surface_springs):
    """(m, 3) index of the spring on each triangle edge (ab, bc, ca); a ValueError if
    an edge has no surface spring."""
    i, j = springs.i[surface_springs], springs.j[surface_springs]
    n = springs.n
    keys = np.minimum(i, j) * n + np.maximum(i, j)
    order = np.argsort(keys)
    edges = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)  # (m, 3, 2)
    ek = edges.min(axis=2) * n + edges.max(axis=2)
    pos = np.searchsorted(keys[order], ek)
    pos = np.minimum(pos, len(order) - 1)
    found = keys[order][pos] == ek
    if not found.all():
        t, e = np.argwhere(~found)[0]
        raise ValueError(f"triangle {t} edge {tuple(edges[t, e])} has no surface spring")
    return surface_springs[order[pos]]


class Layout:
    """What does not change between states of one run: cells, point and cell labels,
    and the reference measures (initial triangle areas, cross-spring lengths)."""

    def __init__(self, mesh, model, field, R):
        pts = mesh["points"]
        self.model, self.springs = model, _springs(model)
        self.x0 = np.stack([pts[c].to_numpy(float) for c in ("x", "y", "z")], axis=1)
        self.ids = pts["id"].to_numpy(np.int64)
        surf = pts["surface"].to_numpy()
        bad = set(np.unique(surf)) - set(SURFACES)
        if bad:
            raise ValueError(f"points table has unknown surfaces {sorted(bad)}; accepted: {SURFACES}")
        tris = mesh["triangles"]
        self.tri = tris[["a", "b", "c"]].to_numpy(np.int64)
        tri_kind = (tris["surface"].to_numpy() == "inner").astype(np.int64)
        kind = mesh["springs"]["kind"].to_numpy()
        self.cross = np.flatnonzero(kind == "cross")
        self.tri_springs = _edge_springs(self.tri, self.springs, np.flatnonzero(kind != "cross"))
        # each surface spring's energy is shared by the triangles on its edge
        self.share = 1.0 / np.bincount(self.tri_springs.ravel(), minlength=len(kind))[self.tri_springs]
        d = self.x0[self.tri]
        self.area0 = 0.5 * np.linalg.norm(np.cross(d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]), axis=1)
        self.length0 = self.springs.lengths(self.x0)[self.cross]
        self.cells = [("triangle", self.tri), ("line", np.stack([self.springs.i[self.cross],
                                                               self.springs.j[self.cross]], axis=1))]
        self.point_labels = {
            "point_id": self.ids,
            "surface": (surf == "inner").astype(np.int64),
            "cut_edge": pts["cut_edge"].to_numpy(bool).astype(np.int64),
            "lambda_rr": field.rr(np.hypot(self.x0[:, 0], self.x0[:, 1]), R),
        }
        self.kind = [tri_kind, np.full(len(self.cross), CROSS, np.int64)]

    def state(self, x):
        """The state ``x`` (n, 3) as a ``meshio.Mesh`` carrying every array of EXPORT_ARRAYS."""
        import meshio

        x = np.asarray(x, dtype=float)
        if x.shape != self.x0.shape:
            raise ValueError(f"state has shape {x.shape}, the mesh {self.x0.shape}")
        sp = self.springs
        length = sp.lengths(x)
        strain = length / sp.rest - 1.0
        energy = 0.5 * sp.k * (length - sp.rest) ** 2
        tri_energy = (energy[self.tri_springs] * self.share).sum(axis=1)
        cross_energy = energy[self.cross]
        point_data = dict(self.point_labels, displacement=x - self.x0,
                          residual_force=-self.model.gradient(x))
        cell_data = {
            "kind": self.kind,
            "strain": [strain[self.tri_springs].mean(axis=1), strain[self.cross]],
            "energy": [tri_energy, cross_energy],
            "energy_density": [tri_energy / self.area0, cross_energy / self.length0],
        }
        assert set(point_data) | set(cell_data) == set(EXPORT_ARRAYS)
        return meshio.Mesh(x, self.cells, point_data=point_data, cell_data=cell_data)


# ----------------------------------------------------------------------------- files

def write_vtu(state, path):
    """Write a ``meshio.Mesh`` as VTU (binary, compressed), atomically."""
    import meshio

    from umbrella.study.meshio import atomic_path

    with atomic_path(path) as tmp:
        meshio.write(tmp, state, file_format="vtu")


def write_pvd(entries, path):
    """Write a ParaView collection (PVD) of ``[(time, file relative to the PVD)]``, atomically:
    ParaView plays it as one animation."""
    import xml.etree.ElementTree as ET

    from umbrella.study.meshio import atomic_path

    root = ET.Element("VTKFile", type="Collection", version="0.1")
    coll = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), part="0", file=str(f))
    ET.indent(root)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)


def read_pvd(path):
    """``[(time, Path of the frame)]`` of a PVD file, in its order."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    sets = ET.parse(path).getroot().iter("DataSet")
    return [(float(d.get("timestep")), path.parent / d.get("file")) for d in sets]


def _positions_of(table, ids, what):
    got = table["id"].to_numpy(np.int64)
    if not np.array_equal(got, ids):
        raise ValueError(f"{what}: point ids differ from the mesh's ({len(got)} against {len(ids)} points)")
    return table[["x", "y", "z"]].to_numpy(float)


def _layout(mesh_prefix, scene, key):
    """The run's mesh and model from its mesh prefix, scene (config) and key
    (lambda0, lambdaR, p)."""
    from umbrella.study.meshio import load_mesh

    mesh = load_mesh(mesh_prefix)
    model, field, R = run_model(mesh, scene, key)
    return Layout(mesh, model, field, R)


def export_states(mesh_prefix, positions_path, scene, key, initial_path, final_path):
    """Write the initial and final state of one run as VTU; returns the final max |F|."""
    from umbrella.study.meshio import read_parquet_checked

    lay = _layout(mesh_prefix, scene, key)
    pos, _ = read_parquet_checked(positions_path, ["id", "x", "y", "z"])
    final = lay.state(_positions_of(pos, lay.ids, positions_path))
    write_vtu(lay.state(lay.x0), initial_path)
    write_vtu(final, final_path)
    return float(np.sqrt((final.point_data["residual_force"] ** 2).sum(axis=1).max()))


def export_series(mesh_prefix, frames_path, scene, key, pvd_path, frames_dir):
    """Write a run's relaxation path (its ``frames`` table) as one VTU per frame in
    ``frames_dir`` and the PVD that plays them (time: the frames' ``time``); the
    directory is built under a temporary name and renamed, the PVD written last.
    Returns the number of frames."""
    from umbrella.study.meshio import read_parquet_checked

    lay = _layout(mesh_prefix, scene, key)
    frames, _ = read_parquet_checked(frames_path, ["frame", "time", "id", "x", "y", "z"])
    frames_dir = Path(frames_dir)
    frames_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{frames_dir.name}.", dir=frames_dir.parent))
    entries = []
    try:
        for k, (_, fr) in enumerate(frames.groupby("frame", sort=True)):
            name = f"frame_{k:04d}.vtu"
            state = lay.state(_positions_of(fr, lay.ids, f"{frames_path} frame {k}"))
            write_vtu(state, tmp / name)
            entries.append((float(fr["time"].iloc[0]), f"{frames_dir.name}/{name}"))
        times = [t for t, _ in entries]
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"{frames_path}: frame times {times} do not increase")
        os.chmod(tmp, 0o777 & ~_umask())
        if frames_dir.exists():
            shutil.rmtree(frames_dir)
        os.replace(tmp, frames_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    write_pvd(entries, pvd_path)
    return len(entries)


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m
