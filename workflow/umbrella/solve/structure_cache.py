"""What a relaxation computes from its mesh alone, kept across the jobs of a warm worker.

A mesh has ~20 relaxations in a study (one per λ0, λR, p).  Each of them
reads the same mesh files, builds the same Hessian pattern from the same
springs and runs the same symbolic Cholesky analysis (METIS ordering,
elimination tree, fronts) on the same graph: ~0.1 s of a 2,000-point job's
~0.7 s.  The warm worker (:mod:`umbrella.pipeline.relax_cli`) holds a
:class:`StructureCache`, builds those three things in it once per mesh *before* it
forks a job (:func:`umbrella.study.run.prime_structure`), and every forked job finds
them in its inherited memory; a batch job holds one for its runs.  The cache is passed
down to what builds the parts (``cache=``), never reached as a global: without one
(a job run alone, the tests, the benchmarks, which time the analysis)
:func:`get_or_build` just calls ``build``.  Keys name the content, never an object's
identity:

* a mesh: its files' real path and (device, inode, size, mtime) each, so a
  rewritten mesh (the writers replace files atomically: a new inode) is read
  again;
* a pattern or analysis: a BLAKE2 digest of the index arrays it is built from.

What is kept is never changed by its users (frozen patterns, an analysis
whose only mutable part is its assembly-map memo, a mesh read-only by the
job), and a forked job's changes stay in its own copy of the memory.
Meshes above :data:`MAX_POINTS` points are not primed: their solve dwarfs
what the cache would save and their structures are large.  What is kept is
bounded by :data:`MAX_BYTES` (the arrays it holds, counted by
:func:`nbytes`); the least recently used go first.  A 2,000-point/surface
mesh keeps 17 MB (1 MB mesh tables, 11 MB Hessian pattern, 5 MB analysis
with its assembly map).
"""

from __future__ import annotations

from collections import OrderedDict
import hashlib

MAX_BYTES = 1 << 30  # ~60 meshes of the paper's size
MAX_POINTS = 20_000


class StructureCache:
    """What the runs of a process compute from their meshes alone, kept under content keys.

    A process that relaxes many runs makes one -- the warm worker (kept across the jobs it
    forks) and a batch job -- and passes it down (``cache=``) to what builds the parts:
    :func:`umbrella.study.meshio.load_mesh_kept`, :class:`umbrella.model.energy.Springs`
    (the Hessian pattern), :func:`umbrella.solve.cholesky.analysis_for` (through the
    solver's factoriser) and :func:`umbrella.study.run.prime_structure`.  Without one
    (``cache=None``, the default everywhere: a job run alone, the tests, the benchmarks,
    which time the analysis) every part is built anew.
    """

    def __init__(self, max_bytes=None):
        self.max_bytes = MAX_BYTES if max_bytes is None else int(max_bytes)
        self._store: OrderedDict = OrderedDict()  # key -> value
        self.frozen = False
        self.hits = self.builds = self.bytes = 0

    def freeze(self):
        """Find what is kept, keep nothing new: a forked job runs one relaxation and exits, so
        what it builds (a contact scene's own pattern) would only cost it the bookkeeping."""
        self.frozen = True

    def stats(self):
        """``dict(entries, bytes, hits, builds)``: what is kept now; hits and builds so far."""
        return dict(entries=len(self._store), bytes=self.bytes, hits=self.hits, builds=self.builds)

    def get_or_build(self, key_of, build):
        """``build()``'s value, kept under the key ``key_of()`` (the least recently used go
        first once what is kept exceeds ``max_bytes``)."""
        key = key_of()
        try:
            value = self._store[key]
        except KeyError:
            pass
        else:
            self._store.move_to_end(key)
            self.hits += 1
            return value
        value = build()
        self.builds += 1
        if self.frozen:
            return value
        self._store[key] = value
        # sizes measured anew on each build (once per mesh and kind: ~1 ms each), since what is
        # kept can grow after it was built (an analysis memoises its assembly map)
        sizes = {k: nbytes(v) for k, v in self._store.items()}
        total = sum(sizes.values())
        while total > self.max_bytes and len(self._store) > 1:
            total -= sizes[self._store.popitem(last=False)[0]]
        self.bytes = total
        return value


def nbytes(obj, _depth=0, _seen=None):
    """The bytes of the numpy arrays (and pandas tables) ``obj`` holds, through its
    attributes, dicts, lists and tuples (a few levels deep; shared arrays counted once)."""
    import numpy as np

    seen = set() if _seen is None else _seen
    if id(obj) in seen or _depth > 6:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes if obj.base is None else nbytes(obj.base, _depth + 1, seen)
    if hasattr(obj, "memory_usage") and hasattr(obj, "columns"):  # a pandas DataFrame
        return int(obj.memory_usage(index=True, deep=False).sum())
    if isinstance(obj, dict):
        items = obj.values()
    elif isinstance(obj, (list, tuple)):
        items = obj
    elif hasattr(obj, "__dict__"):
        items = vars(obj).values()
    else:
        return 0
    return sum(nbytes(v, _depth + 1, seen) for v in items)


def array_key(*arrays):
    """A content key of numpy arrays: their dtypes, shapes and a digest of their bytes."""
    import numpy as np

    h = hashlib.blake2b(digest_size=16)
    meta = []
    for a in arrays:
        a = np.ascontiguousarray(a)
        meta.append((a.dtype.str, a.shape))
        h.update(memoryview(a).cast("B"))
    return tuple(meta), h.hexdigest()


def get_or_build(cache, key_of, build):
    """``cache.get_or_build(key_of, build)``, or just ``build()`` without a cache (then no key
    is computed either: a digest costs ~10 ms at 50,000 points)."""
    return build() if cache is None else cache.get_or_build(key_of, build)
