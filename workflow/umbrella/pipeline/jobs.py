"""What the pipeline's jobs do, as functions of plain paths and dicts.

The scripts in ``workflow/scripts`` only unpack the ``snakemake`` object and
call these.  Imports are deferred so a relaxation job loads numpy, scipy and
pyarrow/pandas but never open3d or matplotlib.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
import time
import traceback

from umbrella.study.paths import mesh_prefix_of
from umbrella.study.provenance import code_hash


@contextlib.contextmanager
def open_log(path, echo=False):
    """Context giving a ``log(str)`` callable that appends timestamped lines
    (and prints them too with ``echo``, for long benchmark jobs).

    An exception inside the block is written to the log with its traceback
    and re-raised, so the job fails with the reason in its log file.
    """
    fh = open(path, "w")
    t0 = time.perf_counter()

    def log(msg):
        fh.write(f"[{time.perf_counter() - t0:9.3f}s] {msg}\n")
        fh.flush()
        if echo:
            print(msg, flush=True)

    try:
        yield log
    except BaseException as err:
        fh.write(f"ERROR: {type(err).__name__}: {err}\n")
        traceback.print_exc(file=fh)
        fh.close()
        raise
    fh.close()


# the mesh prefix of its points file; defined in umbrella.study.paths (kept here for the
# scripts that import it from umbrella.pipeline.jobs)
mesh_prefix = mesh_prefix_of

#: the columns of Snakemake's ``benchmark:`` TSV (snakemake.benchmark.BenchmarkRecord)
BENCHMARK_COLUMNS = ("s", "h:m:s", "max_rss", "max_vms", "max_uss", "max_pss", "io_in", "io_out",
                     "mean_load", "cpu_time")


def usage_of(ru):
    """What a relaxation job's benchmark records from a ``resource.struct_rusage`` (of the
    process that did the job): CPU seconds, peak RSS and block I/O in MB."""
    return dict(cpu_s=ru.ru_utime + ru.ru_stime, max_rss_mb=ru.ru_maxrss / 1024,
                io_in_mb=ru.ru_inblock * 512 / 2**20, io_out_mb=ru.ru_oublock * 512 / 2**20)


def process_age_s():
    """Seconds since this process started (``/proc/self/stat``'s start time, clock ticks
    since boot): the wall time Snakemake's ``benchmark:`` would have measured of the command."""
    import os

    with open("/proc/self/stat") as fh:
        start = int(fh.read().rsplit(")", 1)[1].split()[19])  # field 22, starttime
    return time.clock_gettime(time.CLOCK_BOOTTIME) - start / os.sysconf("SC_CLK_TCK")


def write_job_benchmark(path, wall_s, usage):
    """Write a relaxation job's benchmark TSV at ``path``, in Snakemake's ``benchmark:`` format
    (:data:`BENCHMARK_COLUMNS`), atomically.

    The relaxation command writes it itself instead of a ``benchmark:`` directive: in warm mode
    the job is a child of the warm worker, not of the command Snakemake would measure, so
    Snakemake would record the command's ~0.02 s and 15 MB.  ``wall_s``: the command's wall
    time; ``usage`` (:func:`usage_of`): the process that relaxed (the forked child, the
    command itself in-process, or a batch member's share of its batch process).  VMS, USS and
    PSS are not measured ("-", as Snakemake writes what it could not measure); ``mean_load``
    is CPU over wall time in percent, as Snakemake's."""
    from datetime import timedelta

    from umbrella.study.atomic import atomic_write_str

    hms = str(timedelta(seconds=int(wall_s)))
    values = (wall_s, hms, usage["max_rss_mb"], None, None, None, usage["io_in_mb"], usage["io_out_mb"],
              100.0 * usage["cpu_s"] / wall_s if wall_s > 0 else 0.0, usage["cpu_s"])
    cells = ["-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v) for v in values]
    atomic_write_str("\t".join(BENCHMARK_COLUMNS) + "\n" + "\t".join(cells) + "\n", path)


def relax_job(job, log, cache=None):
    """Relax the run ``job`` names (a :class:`umbrella.pipeline.jobspec.RelaxJob`, or a ``snakemake``-like
    object it is made of); write its row and final positions (and path, with ``job.frames``).
    ``cache``: the process's :class:`umbrella.solve.structure_cache.StructureCache` (a warm
    worker's or a batch's), or None."""
    import pandas as pd

    from umbrella.pipeline.jobspec import RelaxJob
    from umbrella.study.meshio import atomic_write_parquet, load_mesh_kept
    from umbrella.study.tables import row_table

    if not isinstance(job, RelaxJob):
        job = RelaxJob.of(job)
    spec = job.spec()
    mesh = load_mesh_kept(mesh_prefix(job.points), cache)  # the warm worker's copy, when it has one
    if mesh["meta"].get("cut") not in (None, spec.key["cut"]):
        raise ValueError(f"{job.points}: mesh cut {mesh['meta'].get('cut')!r} != wildcard {spec.key['cut']!r}")
    log(f"run {spec.key}: {len(mesh['points'])} points, {len(mesh['springs'])} springs")
    recorder = None
    if job.frames is not None:  # scenes with `trajectory` (rule relax_trajectory)
        from umbrella.model.effects import FrameRecorder

        recorder = FrameRecorder()
    row, res = spec.run(mesh, log=log, callback=recorder, cache=cache)
    row["config_hash"] = job.config_hash
    row["code_hash"] = code_hash()  # of the code this process imported
    log(f"{res.solver}: converged={res.success} ({res.message}); energy {res.energy:.6e}, "
        f"max|F| {res.max_force:.3e}, {res.wall_s:.2f}s; alpha ratio {row['alpha_ratio']:.4f}")
    if not res.success:
        log(f"WARNING: not converged: {res.message}")
    if row.get("cut_resolved") is False:
        log(f"WARNING: the mesh does not resolve the cut (alpha0 {spec.key['angle']:g} deg, measured "
            f"alpha_initial {row['alpha_initial']:.1f} deg, {row['n_points']} points; "
            "umbrella.study.metrics.cut_resolved): closure_class unresolved, left out of summaries, "
            "fits and phase diagrams")
    pos = pd.DataFrame({"id": mesh["points"]["id"].to_numpy(), "x": res.x[:, 0], "y": res.x[:, 1],
                        "z": res.x[:, 2]})
    atomic_write_parquet(pos, job.positions)
    if recorder is not None:
        traj = job.scene.get("trajectory", {})
        pts = mesh["points"]
        frames = recorder.table(pts["id"].to_numpy(), pts[["x", "y", "z"]].to_numpy(float), res,
                                frames=int(traj.get("frames", 40)), dt=job.relax.get("dt"))
        atomic_write_parquet(frames, job.frames)
        log(f"trajectory: {frames['frame'].nunique()} frames of {len(recorder.steps) + 1} recorded states")
    atomic_write_parquet(row_table(row), job.row)


def row_is_current(job):
    """True when every output of ``job`` (a :class:`umbrella.pipeline.jobspec.RelaxJob`) exists and its
    row is the run's, passes the table contract, and was made for the job's config hash, by
    this code (code hash) from the mesh now at its path (mesh hash): the checks
    :func:`gather_rows` makes, so a kept row is one gather accepts.  A batch job keeps such a
    member instead of relaxing it again (:func:`umbrella.pipeline.relax_cli.run_batch`)."""
    import os

    from umbrella.study.meshio import HASH_KEY
    from umbrella.study.tables import RUN_KEY, arrow_schema, row_key

    if not all(os.path.isfile(p) for p in job.outputs().values()):
        return False
    try:
        _, row = _read_run_row(job.row, arrow_schema())
        stored = _stored_hash(job.points, HASH_KEY)
    except Exception:  # noqa: BLE001 - an unreadable or foreign row is not current: relax again
        return False
    expect = dict(config_hash={job.key["scene"]: job.config_hash}, code_hash=code_hash())
    return (row_key(row) == tuple(job.key[k] for k in RUN_KEY) and not _unexpected(row, expect)
            and stored is not None and row["mesh_hash"] == stored)


def write_provenance(path, scene, config_hash, code_hash_, log=None):
    """Write a scene's provenance stamp (results/provenance/SCENE.CONFIG-CODE.json) and
    remove the scene's older stamps, so that going back to an earlier config or code
    makes its stamp new again (and reruns the scene's runs)."""
    import json

    from umbrella.study.meshio import atomic_write_str

    path = Path(path)
    atomic_write_str(json.dumps(dict(scene=scene, config_hash=config_hash, code_hash=code_hash_),
                                 sort_keys=True) + "\n", path)
    for old in path.parent.glob(f"{scene}.*.json"):
        if old != path and old.name.count(".") == 2:
            old.unlink(missing_ok=True)
            if log is not None:
                log(f"removed the older stamp {old}")
    if log is not None:
        log(f"scene {scene}: config hash {config_hash}, code hash {code_hash_}")


def gap_job(smk, log):
    """The gap profile of the run named by the wildcards, from its mesh and final positions
    (:func:`umbrella.study.run.gap_of`: the model is rebuilt for the contact engine's state)."""
    from umbrella.study.meshio import atomic_write_parquet, load_mesh
    from umbrella.study.meshio import read_positions
    from umbrella.study.run import RunSpec, gap_of, widest_radius
    from umbrella.study.tables import GAP_COLUMNS, frame_table

    wc, scene = smk.wildcards, smk.params.scene
    mesh = load_mesh(mesh_prefix(smk.input.points))
    x = read_positions(smk.input.positions, len(mesh["points"]))
    model = RunSpec.of_wildcards(wc, scene, {}, {}).model(mesh)
    profile, cols = gap_of(mesh, scene, model, x, widest_radius(mesh))
    log(f"gap profile of {dict(wc.items())}: {len(profile)} face points; "
        + ", ".join(f"{k} {v:.4g}" for k, v in cols.items()))
    atomic_write_parquet(frame_table(profile, GAP_COLUMNS), smk.output.gap)


def gather_rows(paths, out_path, expect=None):
    """Concatenate one-row run tables (same schema) into one Parquet file.

    Each file must hold exactly one row following the table contract
    (:func:`umbrella.study.tables.check_row`); a file whose path follows the run
    template (:func:`umbrella.study.config.parse_run_path`) must hold the run its path
    names, computed from the mesh now at that run's mesh path (``mesh_hash``).
    ``expect``: what the study asks for, ``{"config_hash": {scene: hash},
    "code_hash": hash}``; a row with another config hash for its scene or another
    code hash is refused (all such rows are named, see :func:`stale_rows_error`).
    Nothing is written unless every row passes.
    """
    import pyarrow as pa

    from umbrella.study.config import mesh_stem, parse_run_path
    from umbrella.study.meshio import HASH_KEY, atomic_write_parquet
    from umbrella.study.tables import RUN_KEY, arrow_schema, row_key

    want = arrow_schema()
    tables, seen, stale = [], {}, []
    for p in paths:
        t, row = _read_run_row(p, want)
        key = row_key(row)
        parsed = parse_run_path(p)
        if parsed is not None:
            root, path_key = parsed
            if key != tuple(path_key[k] for k in RUN_KEY):
                raise ValueError(f"run table {p} holds the run {dict(zip(RUN_KEY, key))} but its path "
                                 f"names {path_key}: the file was copied or moved; delete it and rerun")
            mesh = Path(root) / "meshes" / f"{mesh_stem(path_key)}.points.parquet"
            stored = _stored_hash(mesh, HASH_KEY)
            if stored is not None and row["mesh_hash"] is not None and stored != row["mesh_hash"]:
                raise ValueError(f"run table {p} was computed from a mesh with hash {row['mesh_hash']}, "
                                 f"but {mesh} now has hash {stored}: delete the row and rerun it")
        if key in seen:
            raise ValueError(f"run tables {seen[key]} and {p} hold the same run {dict(zip(RUN_KEY, key))}")
        seen[key] = p
        why = _unexpected(row, expect)
        if why:
            stale.append((p, why))
        tables.append(t.cast(want))
    if stale:
        raise ValueError(stale_rows_error(stale, len(tables)))
    table = pa.concat_tables(tables) if tables else want.empty_table()
    atomic_write_parquet(table, out_path)
    return table.num_rows


def _read_run_row(p, want):
    """``(table, row)`` of the one-row run table ``p``, checked against the schema ``want`` and
    the table contract (:func:`umbrella.study.tables.check_row`); a ValueError naming the file
    otherwise."""
    from umbrella.study.meshio import read_table
    from umbrella.study.tables import check_row

    try:
        t = read_table(p)
    except Exception as err:  # noqa: BLE001 - report which file is bad
        raise ValueError(f"run table {p} is missing or corrupt: {err}") from err
    if t.schema.names != want.names:
        raise ValueError(f"run table {p} has columns {t.schema.names}, expected {want.names} "
                         "(a row of an older version: delete it and rerun its relaxation)")
    if t.num_rows != 1:
        raise ValueError(f"run table {p} has {t.num_rows} rows, expected 1")
    row = t.to_pylist()[0]
    check_row(row, p)
    return t, row


def _unexpected(row, expect):
    """Why ``row`` was not made by what ``expect`` asks for ('' when it was)."""
    if not expect:
        return ""
    out = []
    want = (expect.get("config_hash") or {}).get(row["scene"])
    if "config_hash" in expect and row["config_hash"] != want:
        out.append(f"config_hash {row['config_hash']}, asked {want}")
    if "code_hash" in expect and row["code_hash"] != expect["code_hash"]:
        out.append(f"code_hash {row['code_hash']}, asked {expect['code_hash']}")
    return "; ".join(out)


def stale_rows_error(stale, n_rows, show=5):
    """The message naming rows made for another config or code than the study asks."""
    named = "\n".join(f"  {p} ({why})" for p, why in stale[:show])
    more = f"\n  ... and {len(stale) - show} more" if len(stale) > show else ""
    files = " ".join(str(p) for p, _ in stale[:show]) + (" ..." if len(stale) > show else "")
    return (f"{len(stale)} of {n_rows} run rows were made for another config or code than this study "
            f"asks for (runs.parquet would mix them):\n{named}{more}\nRerun them: delete them "
            f"(rm {files}) and run snakemake again, or rerun every relaxation with "
            "`snakemake --cores 2 --forcerun relax` (add this run's --configfile/--directory)")


def _stored_hash(points_path, key):
    """The content hash stored in a mesh points file's metadata (None if absent)."""
    import json

    import pyarrow.parquet as pq

    if not Path(points_path).is_file():
        return None
    meta = pq.read_schema(points_path).metadata or {}
    raw = meta.get(key.encode())
    return json.loads(raw) if raw is not None else None
