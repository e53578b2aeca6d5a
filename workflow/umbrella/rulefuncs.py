"""What the rules hand to Snakemake per job: callables, and the jobs' resources.

For every job, Snakemake asks ``inspect.signature`` which arguments a params
or resources function takes (it passes only those), and it does so again on
each call: for a 4,000-relaxation dry run that was ~15,000 signatures of our
functions.  :func:`fixed_signature` computes a function's signature once and
stores it as ``__signature__``, which ``inspect.signature`` returns as it is
(Python's documented override), so the function is called with the same
arguments as before.  This module imports only the standard library.
"""

from __future__ import annotations

import inspect


def fixed_signature(func):
    """``func`` with its signature computed once (``func.__signature__``)."""
    func.__signature__ = inspect.signature(func)
    return func


# Memory (MB) and runtime (minutes) of one relaxation job at its first attempt: the
# one place for these numbers.  The rules declare them as plain values (a function
# of ``attempt`` would cost Snakemake ~8 % of a large dry run in resource
# evaluation); where jobs are retried (profiles/slurm, ``retries: 1``) its
# ``set-resources`` ask for ``base * attempt``, and tests/cluster/test_profiles.py
# checks those against this table.
JOB_RESOURCES = {
    "relax": dict(mem_mb=1000, runtime=2),
    "relax_trajectory": dict(mem_mb=1000, runtime=5),
}
