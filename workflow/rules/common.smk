# Input functions and the run/mesh lists derived from the validated config.
# (Only definitions here: snakemake --lint wants defs and rules apart.)
# Path templates: umbrella.study.paths (the one definition, also used by the modules).

import json
import shlex
import sys
import tempfile

from umbrella.study import paths as PATHS
from umbrella.study.provenance import code_hash
from umbrella.pipeline.relax_cli import ENV as RELAX_WORKER_ENV, Worker as RelaxWorker
from umbrella.pipeline.rulefuncs import (
    JOB_RESOURCES,
    batch_resources,
    fixed_signature,
    lighter_gc,
    relax_batches,
)

RUNS = C.all_runs(config)
MESHES = C.all_meshes(config, RUNS)
N_REPLICATES = C.max_replicates(config)
# a run's cut mesh, as input templates of the run's own wildcards (cut, angle, mesh):
# plain patterns, not an input function, which Snakemake would call (and inspect)
# for every job.  All three parts, though one declared file would plan a little faster
# (docs/performance.md): a storage plugin stages only declared inputs.
MESH_INPUT = {part: PATHS.mesh_output(part) for part in PATHS.MESH_PARTS}
# what each scene's runs are asked with (written by tables.smk's provenance job): a stamp
# named by the scene's config hash and the package's code hash, an input of each of its
# runs and a target of `all`, so that a changed config or code reruns the scene's runs by
# Snakemake's own rules (a new, missing file), even with .snakemake/ lost or results/
# copied elsewhere (docs/robustness.md)
CODE_HASH = code_hash()
CONFIG_HASHES = {
    scene: C.run_hash(config, scene)
    for scene in dict.fromkeys(r["scene"] for r in RUNS)
}
PROVENANCE_FILES = {
    s: PATHS.provenance_file(s, h, CODE_HASH) for s, h in CONFIG_HASHES.items()
}
REBUILD_FLAG = "results/tables/rebuild.flag"


wildcard_constraints:
    scene=r"[A-Za-z0-9_]+",
    cut=r"linear|spiral|none",
    angle=C.NUMBER_RE,
    mesh=r"[0-9]+",
    lambda0=C.NUMBER_RE,
    lambdaR=C.NUMBER_RE,
    p=C.NUMBER_RE,


# the relaxation command runs the workflow's own interpreter (setup.sh's .venv).  The rules'
# `conda:` file is there for `snakemake --lint` only: it does not install this package, so
# `--sdm conda` would run jobs that cannot import it; refused here, before any job.
if SMK.deploys_with(workflow, "conda"):
    raise WorkflowError(
        "--software-deployment-method conda is not supported: workflow/envs/umbrella.yaml "
        "exists for `snakemake --lint` only; install with `bash setup.sh` and run without --sdm"
    )
PYTHON = shlex.quote(sys.executable)
# (few fields: formatting the command is paid per job, also in a dry run; the row
# file names the run, its mesh, positions and log follow from umbrella.study.paths)
RELAX_CMD = f"{PYTHON} -m umbrella.pipeline.relax_cli {{params.job:q}} {{output.row:q}}"
# relax_trajectory: the same command, also writing the relaxation path
RELAX_TRAJECTORY_CMD = f"{RELAX_CMD} {{output.frames:q}}"
# a batch of runs in one process (config relax_batch; umbrella.pipeline.relax_cli.run_batch)
RELAX_BATCH_CMD = f"{PYTHON} -m umbrella.pipeline.relax_cli --batch {{log:q}} {{params.job:q}} {{params.rows:q}}"
SYSTEM_TMPDIR = tempfile.gettempdir()
_RELAX_WORKERS = []
RELAX_RULES = ("relax", "relax_trajectory")  # the rules that run RELAX_CMD


def relax_worker_start():
    """onstart (Snakefile): this run's warm worker for RELAX_CMD (umbrella.pipeline.relax_cli.Worker),
    its address put into the environment the jobs inherit.  Only where the jobs run on this
    host in this interpreter: local execution, no conda or container deployment."""
    import os

    if (
        os.environ.get("UMBRELLA_WARM", "1") == "0"
        or not SMK.runs_jobs_here(workflow)
        or SMK.deploys_with(workflow, "conda")
        or SMK.deploys_with(workflow, "apptainer")
    ):
        return
    planned = SMK.planned_rules(workflow)  # None: unknown, start one
    if planned is not None and not planned & set(RELAX_RULES):
        return  # no relaxation to run (tables, figures only): no worker
    worker = RelaxWorker(warn=logger.warning)
    try:
        os.environ.update(worker.start())
    except (OSError, ValueError) as err:
        logger.warning(
            f"umbrella: no warm relax worker ({err}); relaxations run in-process"
        )
        return
    _RELAX_WORKERS.append(worker)


def relax_worker_stop():
    """onsuccess / onerror (Snakefile): the worker and its jobs stopped, its directory removed."""
    import os

    while _RELAX_WORKERS:
        _RELAX_WORKERS.pop().stop()
    os.environ.pop(RELAX_WORKER_ENV, None)


_RELAX_PARAMS = {}


@fixed_signature  # called for every relaxation job (umbrella.pipeline.rulefuncs)
def relax_params(wc):
    """The relaxation job's parameters as one JSON argument (computed once per scene)."""
    if wc.scene not in _RELAX_PARAMS:
        _RELAX_PARAMS[wc.scene] = json.dumps(
            dict(
                scene=config["scenes"][wc.scene],
                relax=config["relax"],
                metrics=config["metrics"],
                config_hash=CONFIG_HASHES[wc.scene],
            ),
            sort_keys=True,
        )
    return _RELAX_PARAMS[wc.scene]


def relax_batch_rules():
    """Config `relax_batch` N >= 1: the relaxations as batch jobs of N runs each (the rules
    `relax_batch_<i>` of relax.smk; umbrella.pipeline.relax_cli.run_batch), one dict per batch with
    the rule's name, input, output, log, benchmark, resources and params; [] for N = 0 (one
    job per run: rules relax, relax_trajectory).  The batch rules name their files, so
    Snakemake prefers them to the wildcard rules.  Outputs are flagged `update`: Snakemake
    leaves a member's files in place when it reruns a batch, so the batch keeps members whose
    rows are current instead of relaxing them again (docs/cluster.md, *Resuming*)."""
    from umbrella.figures import scenes as SP

    if not config["relax_batch"]:
        return []
    moving = set(SP.trajectory_scenes(config))
    # the study's runs and those only a scene figure compares with (its baseline runs)
    runs = {PATHS.run_stem(r): r for r in RUNS}
    for fig in SP.scene_figures(config):
        for row in SP.figure_inputs(config, fig)["rows"]:
            key = PATHS.parse_run_file(row)[0]
            runs.setdefault(PATHS.run_stem(key), key)
    out = []
    for i, members in enumerate(
        relax_batches(list(runs.values()), config["relax_batch"])
    ):
        name = f"relax_batch_{i}"
        scenes = sorted({r["scene"] for r in members})
        params = {
            s: dict(
                scene=config["scenes"][s],
                relax=config["relax"],
                metrics=config["metrics"],
                config_hash=CONFIG_HASHES[s],
                frames=s in moving,
            )
            for s in scenes
        }
        kinds = lambda r: (
            ("row", "positions", "frames")
            if r["scene"] in moving
            else ("row", "positions")
        )
        rows = run_files("row", members)
        out.append(
            dict(
                name=name,
                input=list(
                    dict.fromkeys(
                        [f for r in members for f in PATHS.mesh_files(r).values()]
                        + [PROVENANCE_FILES[s] for s in scenes]
                    )
                ),
                output=[
                    update(PATHS.run_file(r, k)) for r in members for k in kinds(r)
                ],
                log=f"results/logs/batches/{name}.log",
                benchmark=f"results/benchmarks/jobs/batches/{name}.tsv",
                resources=batch_resources(
                    [
                        "relax_trajectory" if r["scene"] in moving else "relax"
                        for r in members
                    ]
                ),
                params=dict(
                    job=json.dumps(params, sort_keys=True),
                    rows=list(rows),
                ),
            )
        )
    return out


@fixed_signature  # called for every relaxation job
def provenance_input(wc):
    """The provenance stamp of the job's scene."""
    return PROVENANCE_FILES[wc.scene]


# a run's inputs: its cut mesh and its scene's provenance stamp
RUN_INPUT = {**MESH_INPUT, "provenance": provenance_input}


def run_files(kind, runs=None):
    """Output paths of the given runs ('row' or 'positions')."""
    return [PATHS.run_file(r, kind) for r in (RUNS if runs is None else runs)]


def sweep_runs(name):
    return C.runs_of_sweep(config["sweeps"][name])


_MISSING = []


def missing_files():
    """Files of the study that were made once and are gone: rows (when runs.parquet exists),
    the final states of existing rows and the cut meshes (when runs.parquet exists).
    Snakemake alone keeps runs.parquet (and what was made from it) when one of them is
    deleted; they become the inputs of a target (the rebuild job, tables.smk), so they
    are rebuilt with everything made from them.  Stat calls only, once per invocation.
    """
    import os

    if not _MISSING:
        table = os.path.exists("results/tables/runs.parquet")
        out = []
        for row, pos in zip(run_files("row"), run_files("positions")):
            if os.path.exists(row):
                if not os.path.exists(pos):
                    out.append(pos)
            elif table:
                out.append(row)
        if table:
            for cut, angle, mesh in MESHES:
                out += [
                    f
                    for f in PATHS.mesh_files(
                        dict(cut=cut, angle=angle, mesh=mesh)
                    ).values()
                    if not os.path.exists(f)
                ]
        if out:
            logger.warning(
                f"{out[0]} is missing ({len(out)} files in all): rebuilding them and "
                "what was made from them"
            )
        _MISSING.append(out)
    return _MISSING[0]


def rebuild_target(wc):
    """The rebuild job's flag when files of the study are missing (an input of `all`)."""
    return [REBUILD_FLAG] if missing_files() else []


def export_targets():
    """Config `export: {vtu: true}`: every run's initial and final state as VTU, and the
    relaxation path of every trajectory scene's run as a PVD series (workflow/rules/export.smk).
    """
    if not config["export"]["vtu"]:
        return []
    from umbrella.figures import scenes as SP

    moving = set(SP.trajectory_scenes(config))
    return [PATHS.export_file(r, s) for r in RUNS for s in ("initial", "final")] + [
        PATHS.export_series_file(r) for r in RUNS if r["scene"] in moving
    ]


def figure_targets():
    """Every figure panel (PNG and PDF) the config's `figures` section can draw
    (the figure registry, umbrella.figures.registry; imports no matplotlib)."""
    from umbrella.figures import registry as FIG

    return FIG.files(config, kind="panel", target="all")


def scene_targets():
    """Scene figures under results/figures/scenes/ (the figure registry; see scenes.smk)."""
    from umbrella.figures import registry as FIG

    return FIG.files(config, kind="scene", target="all")
