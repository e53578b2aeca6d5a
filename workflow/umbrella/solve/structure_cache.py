"""What a relaxation computes from its mesh alone, kept across the jobs of a warm worker.

A mesh has ~20 relaxations in a study (one per λ0, λR, p).  Each of them
reads the same mesh files, builds the same Hessian pattern from the same
springs and runs the same symbolic Cholesky analysis (METIS ordering,
elimination tree, fronts) on the same graph: ~0.1 s of a 2,000-point job's
~0.7 s.  The warm worker (:mod:`umbrella.pipeline.relax_cli`) turns this cache on,
builds those three things once per mesh *before* it forks a job
(:func:`umbrella.study.run.prime_structure`), and every forked job finds them in
its inherited memory.

The cache is off everywhere else (a job run in-process, the tests, the
benchmarks, which time the analysis): :func:`get_or_build` then just calls
``build``.  Keys name the content, never an object's identity:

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

_store: OrderedDict = OrderedDict()  # key -> value
_state = {"on": False, "frozen": False, "hits": 0, "builds": 0, "bytes": 0}


def enable(on=True):
    """Turn the cache on (the warm worker) or off (and empty it)."""
    _state["on"] = bool(on)
    _state["frozen"] = False
    if not on:
        _store.clear()
        _state["bytes"] = 0


def freeze():
    """Find what is kept, keep nothing new: a forked job runs one relaxation and exits, so
    what it builds (a contact scene's own pattern) would only cost it the bookkeeping."""
    _state["frozen"] = True


def enabled():
    return _state["on"]


def stats():
    """``dict(entries, bytes, hits, builds)``: what is kept now; hits and builds since the
    process started."""
    return dict(entries=len(_store), bytes=_state["bytes"], hits=_state["hits"], builds=_state["builds"])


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


def get_or_build(key_of, build):
    """``build()``'s value, kept under the key ``key_of()`` while the cache is on (the least
    recently used go first).  Off, neither the key (a digest costs ~10 ms at 50,000 points)
    nor anything else is computed beyond ``build()``."""
    if not _state["on"]:
        return build()
    key = key_of()
    try:
        value = _store[key]
    except KeyError:
        pass
    else:
        _store.move_to_end(key)
        _state["hits"] += 1
        return value
    value = build()
    _state["builds"] += 1
    if _state["frozen"]:
        return value
    _store[key] = value
    # sizes measured anew on each build (once per mesh and kind: ~1 ms each), since what is
    # kept can grow after it was built (an analysis memoises its assembly map)
    sizes = {k: nbytes(v) for k, v in _store.items()}
    total = sum(sizes.values())
    while total > MAX_BYTES and len(_store) > 1:
        total -= sizes[_store.popitem(last=False)[0]]
    _state["bytes"] = total
    return value
