"""The parts of Snakemake's ``workflow`` object this workflow reads beyond its documented API.

Everything else the Snakefile and the rules use is Snakemake's public language (``config``,
``rule``, ``onstart``/``onsuccess``/``onerror``, ``workflow.basedir``).  These few readings
of the ``workflow`` object have no documented promise, so they live here, one function each,
and ``tests/test_smk_internals.py`` checks what each returns under a real ``snakemake`` run of
the installed version (and fails on another version until someone re-checks them):

* :func:`config_sources`: the ``--configfile`` files and the ``--config`` values, as given.
  Snakemake has merged both into ``config`` already, keeping the last of duplicate YAML keys
  and nested ``--config`` values as strings; :func:`umbrella.study.config.load` reads them again
  strictly (docs/robustness.md).
* :func:`deploys_with`: whether ``--software-deployment-method`` names a method (the rules'
  ``conda:`` env exists for ``--lint`` only; common.smk refuses conda).
* :func:`runs_jobs_here`: the jobs run on this host, for real (no cluster executor, no
  ``--touch``): only then does the run start its warm relax worker.
* :func:`planned_rules`: the rule names of the jobs this run will execute (from ``onstart``).

This module imports nothing of Snakemake at import time.
"""

from __future__ import annotations

#: the Snakemake version whose meanings the test checked
VERIFIED_VERSION = "9.27.1"


def config_sources(workflow):
    """``(files, overrides)``: the ``--configfile`` paths in the order given, and the
    ``--config`` key/value pairs (values as Snakemake parsed them)."""
    return list(workflow.overwrite_configfiles or []), dict(workflow.config_settings.config or {})


def deploys_with(workflow, method):
    """True when ``--software-deployment-method`` (``--sdm``) includes ``method``
    (``"conda"``, ``"apptainer"``, ``"env-modules"``)."""
    from snakemake.settings.types import DeploymentMethod

    return DeploymentMethod.parse_choice(method) in workflow.deployment_settings.deployment_method


def runs_jobs_here(workflow):
    """True when this Snakemake process runs its jobs on this host itself (the local executor,
    not ``--touch``)."""
    return bool(workflow.local_exec) and not workflow.touch


def planned_rules(workflow):
    """The rule names of the jobs this run is going to execute (in ``onstart``: after the DAG
    is built); ``None`` where this Snakemake has no such list."""
    try:
        return {job.rule.name for job in workflow.dag.needrun_jobs()}
    except AttributeError:
        return None
