"""When the compiled loops of :mod:`umbrella.kernels` (numba) are used: one threshold, one switch.

Importing numba costs ~0.4 s, more than its loops save on the shipped
study's ~12,000 unknowns; from ``KERNELS_MIN_UNKNOWNS`` unknowns on they win
(break-even measured at ~48,000: docs/performance.md, *Compiled loops*).
The sparse Cholesky (:mod:`umbrella.cholesky`) and the spring terms
(:mod:`umbrella.energy`) both ask :func:`kernels_for`, so a problem uses the
compiled loops everywhere or nowhere (``CholeskyAnalysis(kernels=...)`` can
still force one analysis either way).
"""

from __future__ import annotations

KERNELS_MIN_UNKNOWNS = 60_000


def kernels_for(n_unknowns, use="auto"):
    """:mod:`umbrella.kernels` when ``use`` is True, or "auto" and ``n_unknowns`` is at least
    :data:`KERNELS_MIN_UNKNOWNS`; else None (and numba is not imported)."""
    if use == "auto":
        use = n_unknowns >= KERNELS_MIN_UNKNOWNS
    elif not isinstance(use, bool):
        raise ValueError(f"kernels must be True, False or 'auto', got {use!r}")
    if not use:
        return None
    from . import kernels

    return kernels
