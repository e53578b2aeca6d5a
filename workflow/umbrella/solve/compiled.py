"""When the compiled loops of :mod:`umbrella.solve.kernels` (numba) are used: one threshold, one switch.

Importing numba costs ~0.4 s, more than its loops save on the shipped
study's ~12,000 unknowns; from ``KERNELS_MIN_UNKNOWNS`` unknowns on they win
(break-even measured at ~48,000: docs/performance.md, *Compiled loops*).
The sparse Cholesky (:mod:`umbrella.solve.cholesky`) and the spring terms
(:mod:`umbrella.model.energy`) both ask :func:`kernels_for`, so a problem uses the
compiled loops everywhere or nowhere (``CholeskyAnalysis(kernels=...)`` can
still force one analysis either way).
"""

from __future__ import annotations

import contextlib

KERNELS_MIN_UNKNOWNS = 60_000


def kernels_for(n_unknowns, use="auto"):
    """:mod:`umbrella.solve.kernels` when ``use`` is True, or "auto" and ``n_unknowns`` is at least
    :data:`KERNELS_MIN_UNKNOWNS`; else None (and numba is not imported)."""
    if use == "auto":
        use = n_unknowns >= KERNELS_MIN_UNKNOWNS
    elif not isinstance(use, bool):
        raise ValueError(f"kernels must be True, False or 'auto', got {use!r}")
    if not use:
        return None
    from umbrella.solve import kernels

    return kernels


# glibc's mallopt parameters and their defaults (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_GLIBC_DEFAULTS = ((_M_MMAP_MAX, 65536), (_M_TRIM_THRESHOLD, 128 * 1024))
_kept_depth = 0


def _glibc():
    """This process' C library if it is glibc (has ``mallopt`` and ``malloc_trim``), else None."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


@contextlib.contextmanager
def heap_kept(n_unknowns):
    """Inside it, for a problem of at least :data:`KERNELS_MIN_UNKNOWNS` unknowns on glibc, memory
    a large problem frees stays in this process' heap for its next arrays (``mallopt``:
    ``M_MMAP_MAX`` 0, no trimming) instead of going back to the kernel.

    Why: every Newton step frees and allocates its Hessians and their shifted copies (~0.1-0.2
    GB at 50,000 points/surface).  Given back, the pages cost a fault each when touched again, and
    on a VM with free page reporting they return to the host within ~1-3 s, after which a
    touch costs ~1.7-2.2 s/GB instead of ~0.15 (measured: docs/performance.md, *One float64
    factor at a time*).  On leaving, the two parameters get glibc's default values back and
    ``malloc_trim(0)`` returns the heap's free memory (glibc's sliding mmap threshold stays
    fixed where it stood: any ``mallopt`` of these ends its sliding).  Below the threshold, or
    without glibc, it does nothing.
    """
    global _kept_depth
    libc = _glibc() if n_unknowns >= KERNELS_MIN_UNKNOWNS else None
    if libc is None:
        yield
        return
    if _kept_depth == 0:
        libc.mallopt(_M_MMAP_MAX, 0)
        libc.mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1)
    _kept_depth += 1
    try:
        yield
    finally:
        _kept_depth -= 1
        if _kept_depth == 0:
            for param, value in _GLIBC_DEFAULTS:
                libc.mallopt(param, value)
            libc.malloc_trim(0)
