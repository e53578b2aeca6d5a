"""Which code made a row: a content hash of the package source (:func:`code_hash`).

The hash covers the bytes and relative paths of every ``*.py`` file of the
``umbrella`` package (this directory and its subdirectories) except those no
relaxation row depends on: the figures (``figures/``) and the self-benchmarks
(``bench/``).  Editing anything else -- the model,
the solvers, the metrics, the job code, a docstring or comment included -- gives
another hash, so rows made before the edit are recomputed (docs/robustness.md,
*Checked in the files*).  It does not cover the interpreter, numpy/scipy/pyarrow
versions, the Snakefile and rules (whose command Snakemake itself tracks), nor
the config (the row's ``config_hash``).

Content, not modification times: an edit whose mtime was restored still changes
the hash, and copying the tree (new mtimes, same bytes) does not.  The hash is
computed once per process, when this module is imported (``umbrella.pipeline.jobs``
imports it), so a long-lived process -- a warm worker forking jobs -- reports
the code it loaded, not what is on disk later.  Reading and hashing the ~0.4 MB
of source takes about a millisecond.
This module imports only the standard library.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent.parent
#: subpackages left out of the hash: no row depends on them
NOT_COVERED = ("figures", "bench")
HASH_CHARS = 12


def covered_files(root=PACKAGE_DIR):
    """The package's source files the hash covers, as sorted relative POSIX paths."""
    root = Path(root)
    out = []
    for path in root.rglob("*.py"):
        rel = path.relative_to(root)
        if rel.parts[0] in NOT_COVERED or "__pycache__" in rel.parts:
            continue
        out.append(rel.as_posix())
    return sorted(out)


def source_hash(root=PACKAGE_DIR):
    """SHA-256 (first HASH_CHARS hex digits) of the covered files' paths and bytes, read now."""
    h = hashlib.sha256()
    root = Path(root)
    for rel in covered_files(root):
        data = (root / rel).read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:HASH_CHARS]


_HASH = source_hash()   # at import: the code this process loaded


def code_hash():
    """:func:`source_hash` of this package when this process imported it."""
    return _HASH
