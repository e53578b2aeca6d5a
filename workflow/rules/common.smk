# Input functions and the run/mesh lists derived from the validated config.
# (Only definitions here: snakemake --lint wants defs and rules apart.)
# Path templates: umbrella.paths (the one definition, also used by the modules).

import json
import shlex
import sys
import tempfile

from snakemake.settings.types import DeploymentMethod
from umbrella import paths as PATHS
from umbrella.relax_cli import ENV as RELAX_WORKER_ENV, Worker as RelaxWorker
from umbrella.rulefuncs import JOB_RESOURCES, fixed_signature, lighter_gc

RUNS = C.all_runs(config)
MESHES = C.all_meshes(config, RUNS)
N_REPLICATES = C.max_replicates(config)
# a run's cut mesh, as input templates of the run's own wildcards (cut, angle, mesh):
# plain patterns, not an input function, which Snakemake would call (and inspect)
# for every job.  All three parts, though one declared file would plan ~7 % faster
# (docs/performance.md): a storage plugin stages only declared inputs.
MESH_INPUT = {part: PATHS.mesh_output(part) for part in PATHS.MESH_PARTS}


wildcard_constraints:
    scene=r"[A-Za-z0-9_]+",
    cut=r"linear|spiral|none",
    angle=C.NUMBER_RE,
    mesh=r"[0-9]+",
    lambda0=C.NUMBER_RE,
    lambdaR=C.NUMBER_RE,
    p=C.NUMBER_RE,


# the relaxation command: the workflow's interpreter, or the conda env's with --sdm conda
PYTHON = "python" if DeploymentMethod.CONDA in workflow.deployment_settings.deployment_method else shlex.quote(sys.executable)
# (few fields: formatting the command is paid per job, also in a dry run; the row
# file names the run, its mesh, positions and log follow from umbrella.paths)
RELAX_CMD = f"{PYTHON} -m umbrella.relax_cli {{params.job:q}} {{output.row:q}}"
# relax_trajectory: the same command, also writing the relaxation path
RELAX_TRAJECTORY_CMD = f"{RELAX_CMD} {{output.frames:q}}"
SYSTEM_TMPDIR = tempfile.gettempdir()
_RELAX_WORKERS = []
RELAX_RULES = ("relax", "relax_trajectory")  # the rules that run RELAX_CMD


def relax_worker_start():
    """onstart (Snakefile): this run's warm worker for RELAX_CMD (umbrella.relax_cli.Worker),
    its address put into the environment the jobs inherit.  Only where the jobs run on this
    host in this interpreter: local execution, no conda or container deployment."""
    import os

    methods = workflow.deployment_settings.deployment_method
    if (os.environ.get("UMBRELLA_WARM", "1") == "0" or not workflow.local_exec or workflow.touch
            or DeploymentMethod.CONDA in methods or DeploymentMethod.APPTAINER in methods):
        return
    try:  # no relaxation to run (tables, figures only): no worker
        if not any(job.rule.name in RELAX_RULES for job in workflow.dag.needrun_jobs()):
            return
    except AttributeError:  # another Snakemake's DAG: start one
        pass
    worker = RelaxWorker(warn=logger.warning)
    try:
        os.environ.update(worker.start())
    except (OSError, ValueError) as err:
        logger.warning(f"umbrella: no warm relax worker ({err}); relaxations run in-process")
        return
    _RELAX_WORKERS.append(worker)


def relax_worker_stop():
    """onsuccess / onerror (Snakefile): the worker and its jobs stopped, its directory removed."""
    import os

    while _RELAX_WORKERS:
        _RELAX_WORKERS.pop().stop()
    os.environ.pop(RELAX_WORKER_ENV, None)
_RELAX_PARAMS = {}


@fixed_signature  # called for every relaxation job (umbrella.rulefuncs)
def relax_params(wc):
    """The relaxation job's parameters as one JSON argument (computed once per scene)."""
    if wc.scene not in _RELAX_PARAMS:
        _RELAX_PARAMS[wc.scene] = json.dumps(
            dict(scene=config["scenes"][wc.scene], relax=config["relax"], metrics=config["metrics"],
                 config_hash=C.run_hash(config, wc.scene)),
            sort_keys=True,
        )
    return _RELAX_PARAMS[wc.scene]


def run_files(kind, runs=None):
    """Output paths of the given runs ('row' or 'positions')."""
    return [PATHS.run_file(r, kind) for r in (RUNS if runs is None else runs)]


def sweep_runs(name):
    return C.runs_of_sweep(config["sweeps"][name])


def export_targets():
    if not config["export"]["ply"]:
        return []
    return [f"results/export/{PATHS.run_stem(r)}.{s}.ply" for r in RUNS for s in ("initial", "final")]


def figure_targets():
    """Every figure panel (PNG and PDF) the config's `figures` section can draw
    (the panel registry, umbrella.plots.panels; imports no matplotlib)."""
    from umbrella.plots import figure_files

    return figure_files(config)


def scene_targets():
    """Scene figures under results/figures/scenes/ (umbrella.scene_plots; see scenes.smk)."""
    from umbrella import scene_plots as SP

    # SCENE_FIGURES: scenes.smk's list (rule all asks after every include)
    return [path for fig in SCENE_FIGURES for path in SP.figure_outputs(fig)]
