"""What the rules hand to Snakemake per job (callables, the jobs' resources), and how
Snakemake's own process collects its garbage (:func:`lighter_gc`).

For every job, Snakemake asks ``inspect.signature`` which arguments a params
or resources function takes (it passes only those), and it does so again on
each call: for a large dry run, several per job of our functions.
:func:`fixed_signature` computes a function's signature once and stores it as
``__signature__``, which ``inspect.signature`` returns as it is
(Python's documented override), so the function is called with the same
arguments as before.  This module imports only the standard library.
"""

from __future__ import annotations

import gc
import inspect


def fixed_signature(func):
    """``func`` with its signature computed once (``func.__signature__``)."""
    func.__signature__ = inspect.signature(func)
    return func


# Memory (MB) and runtime (minutes) of one relaxation job at its first attempt: the
# one place for these numbers.  The rules declare them as plain values (a function
# of ``attempt`` costs Snakemake a resource evaluation per job: docs/performance.md);
# where jobs are retried (profiles/slurm, ``retries: 1``) its ``set-resources`` ask for
# ``base * attempt``, and tests/cluster/test_profiles.py checks those against this table.
JOB_RESOURCES = {
    "relax": dict(mem_mb=1000, runtime=2),
    "relax_trajectory": dict(mem_mb=1000, runtime=5),
}


def lighter_gc(full_every=100):
    """Fewer full garbage collections in Snakemake's own process, from the end of the Snakefile.

    Snakemake keeps one object graph per job; each full collection walks all of them (and all
    modules and config read while parsing), a sixth of a large dry run (docs/performance.md,
    *Dry run of a large sweep*, has the measurement).  The
    objects alive when the Snakefile is parsed live as long as the process, so they are frozen
    (never walked again), and a full collection comes after ``full_every`` (Python: 10)
    collections of the middle generation; the young ones run as before, so reference cycles
    are still freed.
    """
    gc.freeze()
    young, middle, _ = gc.get_threshold()
    gc.set_threshold(young, middle, full_every)


def relax_batches(runs, size, mesh_of=None):
    """The runs cut into batches of at most ``size`` (config ``relax_batch``), the runs of one
    mesh next to each other (a batch process reads and analyses each mesh once), in a fixed
    order: ``[[run, ...], ...]``.  ``mesh_of``: a run's mesh key (default cut, angle, mesh)."""
    if size < 1:
        raise ValueError(f"relax_batch must be >= 1 to batch, got {size}")
    mesh_of = mesh_of or (lambda r: (r["cut"], float(r["angle"]), int(r["mesh"])))
    order = sorted(runs, key=lambda r: (mesh_of(r), r["scene"], float(r["lambda0"]), float(r["lambdaR"]),
                                        float(r["p"])))
    return [order[i:i + size] for i in range(0, len(order), size)]


def batch_resources(rules):
    """Resources of a batch job whose members are jobs of ``rules`` (one rule name per member):
    the largest member's memory and the sum of their runtimes (the members run one after
    another), both times the attempt, as profiles/slurm's set-resources grow a per-run job's."""
    mem = max(JOB_RESOURCES[r]["mem_mb"] for r in rules)
    runtime = sum(JOB_RESOURCES[r]["runtime"] for r in rules)

    def mem_mb(wildcards, attempt):
        return mem * attempt

    def runtime_min(wildcards, attempt):
        return runtime * attempt

    return dict(mem_mb=fixed_signature(mem_mb), runtime=fixed_signature(runtime_min))
