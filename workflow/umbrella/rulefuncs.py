"""Callables the rules hand to Snakemake, which calls them once per job.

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


def per_attempt(base):
    """A resource of ``base`` on a job's first attempt and ``base * attempt`` on
    its retries (twice ``base`` on the first retry): Snakemake passes ``attempt``."""

    def value(wildcards, attempt):
        return base * attempt

    return fixed_signature(value)
