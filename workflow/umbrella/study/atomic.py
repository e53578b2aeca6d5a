"""Writing a file so that no reader ever sees half of it: the one primitive behind every
output of the workflow (standard library only, so that the lightest process -- the
relaxation command's client -- writes with it too)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import tempfile


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    The one primitive behind every output of the workflow (tables, meshes,
    figures, text): the data go to ``.<name>.<random><suffix>`` in the same
    directory and are moved into place with ``os.replace`` only when the
    block finished, so an interrupted or failing job never leaves a
    half-written file under the final name (and never leaves the temporary).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_str(text: str, path) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
