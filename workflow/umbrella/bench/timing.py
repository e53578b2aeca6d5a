"""Clocks and timers of the benchmarks (CPU seconds, one thread).

The machines these run on are shared, so wall time depends on what else
runs.  Solver times are therefore the process's CPU time (:data:`CLOCK`,
``time.process_time``; every benchmark job runs on one thread), which
contention hardly changes; the wall time of whole solves is reported next
to it, with the machine's current speed (:func:`machine_speed`).  Phases of
a Newton solve are timed through the solver's own hook
(``relax_newton(..., timer=PhaseTimer())``), nothing is patched.  Also the
benchmarks' Markdown tables (:func:`md_table`).
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from umbrella.solve.linalg import PHASES

CLOCK = time.process_time


def timed(fn, *a, **k):
    """``(result, cpu_s, wall_s)`` of one call."""
    w0, c0 = time.perf_counter(), CLOCK()
    r = fn(*a, **k)
    return r, CLOCK() - c0, time.perf_counter() - w0


class PhaseTimer:
    """CPU seconds and calls per phase of :func:`umbrella.solve.solvers.relax_newton`.

    A ``timer`` for the solver's hook (:mod:`umbrella.solve.linalg`): 'assembly'
    (Hessian), 'analysis' (the Cholesky's symbolic analysis, once per run),
    'factorisation' (Cholesky or SuperLU, failed ones included),
    'triangular_solve' (a factor's solve outside CG), 'cg' (each PCG solve,
    its preconditioner's solves included), 'line_search' (energy changes),
    'gradient', 'energy'.  The phases do not nest; 'other' is the rest of a
    solve (shifted-matrix build, Gershgorin bound, bookkeeping).  ``fill``
    lists the stored entries of every successful factorisation.
    """

    PHASES = PHASES

    def __init__(self):
        self.t = dict.fromkeys(self.PHASES, 0.0)
        self.n = dict.fromkeys(self.PHASES, 0)
        self.fill = []

    @contextlib.contextmanager
    def phase(self, name):
        t0 = CLOCK()
        try:
            yield
        finally:
            self.t[name] += CLOCK() - t0
            self.n[name] += 1

    def factored(self, nnz):
        self.fill.append(int(nnz()))


def rss_mb():
    """Current resident set size (MB)."""
    try:
        import psutil

        return psutil.Process().memory_info().rss / 2**20
    except ImportError:  # pragma: no cover
        return math.nan


def peak_rss_mb():
    """Peak resident set size of this process so far (MB; Linux ru_maxrss is in kB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def machine_speed(n=1000, mb=200, repeats=3):
    """What this machine delivers right now, beside a timing that depends on it.

    ``dgemm_gflops``: one-thread ``n x n`` double matrix product (the
    factorisation's dense kernels are of this kind); ``copy_gbs``: a
    ``mb``-MB array copy, read + write (the triangular solves and the
    assembly are bound by memory); ``call_us``: one small in-place numpy
    update, the unit of the per-front loops (the solves of the many small
    fronts are bound by these calls).  Best of ``repeats``.  On a shared
    virtual machine all three move by 10-50 % within an hour, and the large
    solves with them: compare solve times only together with these.
    ``fresh_s_per_gb``: the first fill of a new ``mb``-MB array (once): the
    price of new memory, which on a VM ranges from ~0.15 s/GB (pages the
    guest holds) to ~2 s/GB (pages the host must supply) and moves a 50,000
    points/surface solve, with its ~2 GB, by seconds.
    """
    from scipy.linalg.blas import dgemm

    a = np.asfortranarray(np.random.default_rng(0).random((n, n)))
    w = time.perf_counter()
    src = np.ones(mb * 2 ** 20 // 8)
    fresh = time.perf_counter() - w
    dst = np.empty_like(src)
    y, v, calls = np.zeros(64), np.ones(8), 2000
    t_mm, t_cp, t_call = [], [], []
    for _ in range(repeats):
        w0 = time.perf_counter()
        dgemm(1.0, a, a)
        w1 = time.perf_counter()
        np.copyto(dst, src)
        w2 = time.perf_counter()
        for _ in range(calls):
            y[8:16] -= v
        w3 = time.perf_counter()
        t_mm.append(w1 - w0)
        t_cp.append(w2 - w1)
        t_call.append(w3 - w2)
    return {"dgemm_gflops": 2.0 * n ** 3 / min(t_mm) / 1e9, "copy_gbs": 2.0 * src.nbytes / min(t_cp) / 1e9,
            "call_us": 1e6 * min(t_call) / calls, "fresh_s_per_gb": fresh / (src.nbytes / 1e9)}


def md_table(df, cols=None, floatfmt="{:.3g}"):
    """A small Markdown table (no tabulate dependency); column names may be any labels
    (a transposed table's are its old row numbers)."""
    cols = list(df.columns if cols is None else cols)

    def f(v):
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else floatfmt.format(v)
        return str(v)

    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(f(r[c]) for c in cols) + " |" for _, r in df.iterrows()]
    return "\n".join(lines)
