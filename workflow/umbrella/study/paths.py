"""The one definition of where runs and meshes live under ``results/``.

Rules use the ``{wildcard}`` templates (``run_output("row")``); modules use
the functions of a run key or mesh key (dicts of the formatted strings that
:func:`umbrella.study.config.runs_of_sweep` makes; extra keys are ignored).  This
module imports nothing, so the Snakefile and the relaxation job's client
(:mod:`umbrella.pipeline.relax_cli`) can use it for free.

    results/meshes/base/mesh{mesh}.{part}.parquet             uncut base mesh
    results/meshes/{cut}_{angle}/mesh{mesh}.{part}.parquet    cut mesh
    results/runs/<RUN>.{row,positions,frames}.parquet         one relaxation
    results/runs/<RUN>.{initial,final}.vtu                     its states for ParaView (export)
    results/runs/<RUN>.trajectory.pvd, <RUN>.trajectory/       its relaxation path (export)
    results/provenance/{scene}.{config_hash}-{code_hash}.json what a scene's runs were asked with
    results/runs/<RUN>.gap.parquet                            its gap profile (rule gap_profile)
    results/logs/runs/<RUN>.log, results/benchmarks/jobs/runs/<RUN>.tsv
"""

from __future__ import annotations

import re

RESULTS = "results"
#: a run below results/runs/ (and below logs/runs/, benchmarks/jobs/runs/)
RUN = "{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}"
#: a cut mesh below results/meshes/
MESH = "{cut}_{angle}/mesh{mesh}"
#: an uncut base mesh below results/meshes/
BASE_MESH = "base/mesh{mesh}"
MESH_PARTS = ("points", "springs", "triangles")
POINTS_SUFFIX = ".points.parquet"
#: what a scene's runs were asked with, below results/provenance/: the run's config
#: hash and the code hash (umbrella.study.provenance), so a changed config or code is a new
#: file that every run of the scene depends on
PROVENANCE = "{scene}.{stamp}"


# ----------------------------------------------------------------------------- rule templates

def run_output(kind):
    """Template of a run's output file: kind row, positions or frames."""
    return f"{RESULTS}/runs/{RUN}.{kind}.parquet"


def export_output(state):
    """Template of a run's exported state (state initial or final) as a VTU file."""
    return f"{RESULTS}/runs/{RUN}.{state}.vtu"


def export_series():
    """Template of a run's relaxation path as a ParaView time series (PVD) ..."""
    return f"{RESULTS}/runs/{RUN}.trajectory.pvd"


def export_series_dir():
    """... and of the directory beside it that holds its frames (one VTU per frame)."""
    return f"{RESULTS}/runs/{RUN}.trajectory"


#: the gap profile of a run (umbrella.study.metrics.gap_profile): a run output kind of its own rule
GAP = "gap"


def gap_output():
    """Template of a run's gap-profile file (rule ``gap_profile``)."""
    return run_output(GAP)


def run_log(section="runs"):
    """Template of a run's log (section runs; export and export_trajectory for the exports)."""
    return f"{RESULTS}/logs/{section}/{RUN}.log"


def run_benchmark():
    """Template of a run job's benchmark TSV (Snakemake's ``benchmark:`` format; the relaxation
    command writes it itself: :func:`umbrella.pipeline.jobs.write_job_benchmark`)."""
    return f"{RESULTS}/benchmarks/jobs/runs/{RUN}.tsv"


def provenance_output():
    """Template of a scene's provenance stamp (wildcards scene, stamp)."""
    return f"{RESULTS}/provenance/{PROVENANCE}.json"


def mesh_output(part, base=False):
    """Template of a mesh file (part points, springs, triangles)."""
    return f"{RESULTS}/meshes/{BASE_MESH if base else MESH}.{part}.parquet"


# ----------------------------------------------------------------------------- keys -> paths

def run_stem(key):
    """Path stem of a run below results/runs/."""
    return RUN.format(**key)


def run_file(key, kind):
    """results/runs/... file of run ``key`` (kind row, positions or frames)."""
    return f"{RESULTS}/runs/{run_stem(key)}.{kind}.parquet"


def export_file(key, state):
    """results/runs/... exported state of run ``key`` (state initial or final; .vtu)."""
    return export_output(state).format(**key)


def export_series_file(key):
    """results/runs/... relaxation path of run ``key`` (.trajectory.pvd)."""
    return export_series().format(**key)


def run_log_file(key, section="runs"):
    """results/logs/... log of run ``key``."""
    return run_log(section).format(**key)


def run_benchmark_file(key):
    """results/benchmarks/jobs/runs/... benchmark TSV of run ``key``."""
    return run_benchmark().format(**key)


def provenance_file(scene, config_hash, code_hash):
    """results/provenance/... stamp of a scene's runs asked with these hashes."""
    return provenance_output().format(scene=scene, stamp=f"{config_hash}-{code_hash}")


def mesh_prefix(key):
    """Prefix of the cut mesh of run or mesh ``key`` (``{cut, angle, mesh}``)."""
    return f"{RESULTS}/meshes/{MESH.format(**key)}"


def mesh_files(key, parts=MESH_PARTS):
    """``{part: path}`` of the cut mesh of ``key``."""
    pre = mesh_prefix(key)
    return {part: f"{pre}.{part}.parquet" for part in parts}


def mesh_prefix_of(points_path) -> str:
    """The mesh prefix of its points file (``P.points.parquet`` -> ``P``)."""
    points_path = str(points_path)
    if not points_path.endswith(POINTS_SUFFIX):
        raise ValueError(f"mesh points file must end with {POINTS_SUFFIX}: {points_path}")
    return points_path[: -len(POINTS_SUFFIX)]


_RUN_RE = None


def parse_run_file(path):
    """``(key, kind)`` of a results/runs/... file: the inverse of :func:`run_file`.

    ``key`` holds the seven wildcards as strings; a path of another shape is a
    ValueError naming it.
    """
    global _RUN_RE
    if _RUN_RE is None:
        pat = re.escape(f"{RESULTS}/runs/{RUN}.") + r"(?P<kind>[a-z]+)\.parquet"
        for name in ("scene", "cut", "angle", "mesh", "lambda0", "lambdaR", "p"):
            pat = pat.replace(re.escape("{" + name + "}"), f"(?P<{name}>[^/]+?)", 1)
        _RUN_RE = re.compile(r"(?:.*/)?" + pat)
    m = _RUN_RE.fullmatch(str(path))
    if m is None:
        raise ValueError(f"not a run file (expected {RESULTS}/runs/{RUN}.KIND.parquet): {path}")
    key = m.groupdict()
    return key, key.pop("kind")
