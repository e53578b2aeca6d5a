"""Parquet I/O for meshes (pandas + pyarrow only).

A cut mesh with prefix ``P`` is three files::

    P.points.parquet     id, base_id, x, y, z, surface, cut_edge   (+ meta)
    P.springs.parquet    i, j, kind
    P.triangles.parquet  a, b, c, surface

and a base (uncut) mesh is ``P.points.parquet`` (base_id, x, y, z, surface;
+ meta) and ``P.triangles.parquet``.  The ``meta`` dict is stored as
key-value metadata of the points file, one key per entry with a JSON-encoded
value.  Every file is written atomically (temporary name in the same
directory, then ``os.replace``), so a crashed job never leaves a half-written
file under the final name.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

# the atomic-write primitive (standard library only: the relaxation command's client writes
# with it too), also read from here
from umbrella.study.atomic import atomic_path, atomic_write_str  # noqa: F401

POINT_COLUMNS = ["id", "base_id", "x", "y", "z", "surface", "cut_edge"]
BASE_POINT_COLUMNS = ["base_id", "x", "y", "z", "surface"]
SPRING_COLUMNS = ["i", "j", "kind"]
TRIANGLE_COLUMNS = ["a", "b", "c", "surface"]
_RESERVED = (b"pandas", b"ARROW:schema")


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"meta value of type {type(o).__name__} is not JSON-serialisable")


def atomic_write_parquet(df, path, metadata: dict | None = None) -> None:
    """Write ``df`` (a DataFrame, index dropped, or a pyarrow Table) to ``path`` atomically.

    ``metadata`` entries are added to the file's key-value metadata with
    JSON-encoded values (read back by :func:`read_parquet_checked`).  The data
    go to a temporary file in the same directory, are flushed to disk, and
    the file is renamed over ``path`` with ``os.replace``; on any error the
    temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
    if metadata:
        kv = dict(table.schema.metadata or {})
        for k, v in metadata.items():
            key = str(k).encode()
            if key in _RESERVED:
                raise ValueError(f"metadata key {k!r} is reserved")
            kv[key] = json.dumps(v, default=_json_default).encode()
        table = table.replace_schema_metadata(kv)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())


def read_table(path, columns=None):
    """A Parquet file as a pyarrow Table, read in this thread only.

    ``pq.read_table`` (and ``pandas.read_parquet``, which calls it) goes through
    pyarrow's dataset scanner, which waits for its thread pool; when no thread
    can be started (``Failed to launch worker thread``: e.g. an address-space
    limit, ``ulimit -v``, nearly used up by the job) it waits forever -- a
    relaxation job hung there until killed.  Without threads the same read either
    succeeds or raises (``ArrowMemoryError``), so the job fails instead.
    """
    with pq.ParquetFile(path, pre_buffer=False) as fh:
        return fh.read(columns=columns, use_threads=False)


def read_parquet_checked(path, columns=None) -> tuple[pd.DataFrame, dict]:
    """Read a parquet file, returning ``(df, meta)``.

    ``meta`` holds the JSON-decoded key-value metadata (pandas/Arrow keys
    excluded).  Raises ``ValueError`` naming ``path`` if the file is missing,
    unreadable/corrupt, or lacks any of ``columns``.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    try:
        table = read_table(path)
    except Exception as e:  # pyarrow raises several types for corrupt files
        raise ValueError(f"{path}: cannot read parquet file ({type(e).__name__}: {e})") from e
    if columns is not None:
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            raise ValueError(f"{path}: missing columns {missing}; has {table.column_names}")
    meta = {}
    for k, v in (table.schema.metadata or {}).items():
        if k in _RESERVED:
            continue
        try:
            meta[k.decode()] = json.loads(v.decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: metadata key {k!r} is not JSON") from e
    return table.to_pandas(use_threads=False), meta   # no thread pool (read_table)


HASH_KEY = "content_hash"   # meta entry: content_hash() of the mesh as written


def content_hash(tables: dict, meta: dict) -> str:
    """SHA-256 (16 hex digits) of a mesh's content: every column of every part (name,
    kind and values) and every meta entry but the hash itself.  Stored in the
    points file's meta by :func:`save_mesh` / :func:`save_base` and checked by the
    loaders, so an edited mesh file (data or meta, e.g. ``R``) is refused, and
    copied into each run's row (``mesh_hash``) as the provenance of its mesh."""
    import hashlib

    h = hashlib.sha256()
    for part in sorted(tables):
        df = tables[part]
        for col in df.columns:
            v = df[col].to_numpy()
            if v.dtype.kind == "b":
                data, kind = v.astype(np.uint8).tobytes(), "b"
            elif v.dtype.kind in "iu":
                data, kind = v.astype(np.int64).tobytes(), "i"
            elif v.dtype.kind == "f":
                data, kind = v.astype(np.float64).tobytes(), "f"
            else:
                data, kind = "\0".join(map(str, v)).encode(), "s"
            h.update(f"{part}.{col}:{kind}:{len(v)}:".encode())
            h.update(data)
    rest = {k: v for k, v in (meta or {}).items() if k != HASH_KEY}
    h.update(json.dumps(rest, sort_keys=True, default=_json_default).encode())
    return h.hexdigest()[:16]


def mesh_hash(mesh: dict) -> str:
    """The content hash of a cut mesh: the one :func:`load_mesh` checked, else computed."""
    if "content_hash" in mesh:
        return mesh["content_hash"]
    cols = {"points": POINT_COLUMNS, "springs": SPRING_COLUMNS, "triangles": TRIANGLE_COLUMNS}
    return content_hash({k: mesh[k][c] for k, c in cols.items()}, mesh.get("meta", {}))


def _with_hash(tables, meta):
    return {**(meta or {}), HASH_KEY: content_hash(tables, meta)}


def _check_hash(tables, meta, path):
    """Refuse a mesh whose stored content hash does not match its content; return
    ``(meta without the hash, hash)`` (meshes written before hashes were stored get
    the computed one)."""
    got = content_hash(tables, meta)
    want = meta.get(HASH_KEY)
    if want is not None and want != got:
        raise ValueError(f"{path}: mesh content does not match its recorded hash ({want} stored, "
                         f"{got} now): the mesh files were changed after they were written; "
                         "delete them and rerun to rebuild the mesh")
    meta.pop(HASH_KEY, None)       # the loaders return it beside the meta, as written
    return meta, got


def mesh_paths(prefix, parts=("points", "springs", "triangles")) -> dict:
    """``{part: Path(f"{prefix}.{part}.parquet")}``."""
    return {p: Path(f"{prefix}.{p}.parquet") for p in parts}


def save_mesh(mesh: dict, prefix) -> None:
    """Write a cut mesh (points, springs, triangles, meta) under ``prefix``.

    The springs and triangles files are written first and the points file
    (which carries ``meta``) last, each atomically.
    """
    paths = mesh_paths(prefix)
    cols = {"springs": SPRING_COLUMNS, "triangles": TRIANGLE_COLUMNS, "points": POINT_COLUMNS}
    for part, want in cols.items():
        missing = [c for c in want if c not in mesh[part].columns]
        if missing:
            raise ValueError(f"mesh {part} lacks columns {missing}")
    tables = {part: mesh[part][want] for part, want in cols.items()}
    meta = _with_hash(tables, mesh.get("meta", {}))
    for part in cols:
        atomic_write_parquet(tables[part], paths[part], meta if part == "points" else None)


def load_mesh(prefix) -> dict:
    """Read a cut mesh written by :func:`save_mesh`: dict(points, springs, triangles, meta)."""
    paths = mesh_paths(prefix)
    points, meta = read_parquet_checked(paths["points"], POINT_COLUMNS)
    springs, _ = read_parquet_checked(paths["springs"], SPRING_COLUMNS)
    triangles, _ = read_parquet_checked(paths["triangles"], TRIANGLE_COLUMNS)
    tables = dict(points=points[POINT_COLUMNS], springs=springs[SPRING_COLUMNS],
                  triangles=triangles[TRIANGLE_COLUMNS])
    meta, digest = _check_hash(tables, meta, paths["points"])
    return dict(points=points, springs=springs, triangles=triangles, meta=meta, content_hash=digest)


def load_mesh_kept(prefix, cache=None) -> dict:
    """:func:`load_mesh`, kept in ``cache`` (a :class:`umbrella.solve.structure_cache.StructureCache`) under the
    real path and (device, inode, size, mtime) of each of its three files: a mesh
    written again (atomically, so a new inode) is read again.  The caller must not
    change the mesh it gets."""
    if cache is None:
        return load_mesh(prefix)
    paths = mesh_paths(prefix)
    try:
        key = ("mesh", os.path.realpath(paths["points"]),
               tuple((st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
                     for st in (os.stat(p) for p in paths.values())))
    except OSError:  # a missing file: load_mesh says which, as it always does
        return load_mesh(prefix)
    return cache.get_or_build(lambda: key, lambda: load_mesh(prefix))


def save_base(base: dict, prefix) -> None:
    """Write an uncut base mesh (points, triangles, meta) under ``prefix``."""
    paths = mesh_paths(prefix, ("points", "triangles"))
    tables = dict(points=base["points"][BASE_POINT_COLUMNS], triangles=base["triangles"][TRIANGLE_COLUMNS])
    atomic_write_parquet(tables["triangles"], paths["triangles"])
    atomic_write_parquet(tables["points"], paths["points"], _with_hash(tables, base.get("meta", {})))


def load_base(prefix) -> dict:
    """Read a base mesh written by :func:`save_base`: dict(points, triangles, meta)."""
    paths = mesh_paths(prefix, ("points", "triangles"))
    points, meta = read_parquet_checked(paths["points"], BASE_POINT_COLUMNS)
    triangles, _ = read_parquet_checked(paths["triangles"], TRIANGLE_COLUMNS)
    meta, digest = _check_hash(dict(points=points[BASE_POINT_COLUMNS],
                                    triangles=triangles[TRIANGLE_COLUMNS]), meta, paths["points"])
    return dict(points=points, triangles=triangles, meta=meta, content_hash=digest)


def read_positions(path, n):
    """Final positions (n, 3) in mesh point-id order."""
    pos = pd.read_parquet(path)
    x = np.full((n, 3), np.nan)
    ids = pos["id"].to_numpy(int)
    x[ids] = pos[["x", "y", "z"]].to_numpy(float)
    return x
