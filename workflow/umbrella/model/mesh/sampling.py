"""Points i.i.d. uniform by area on a surface of revolution, reproducible per replicate,
and the planar parametrisation (geodesic polar coordinates about the apex)."""

from __future__ import annotations

import numpy as np

from umbrella.model.geometry import Profile


def replicate_seeds(seed: int, index: int):
    """Two independent generators ``(outer, inner)`` for replicate ``index``.

    From ``np.random.SeedSequence([seed, index]).spawn(2)``: each replicate's
    streams are reproducible and independent of every other replicate's.
    """
    ss = np.random.SeedSequence([int(seed), int(index)])
    a, b = ss.spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def sample_surface(prof: Profile, n: int, rng: np.random.Generator):
    """``(n, 3)`` points i.i.d. uniform by area on the surface of revolution.

    z by inverse transform of the exact area CDF in z
    (``prof.z_of_area_fraction``), theta uniform on [0, 2 pi), r = r(z).
    """
    if n < 4:
        raise ValueError(f"need at least 4 points per surface, got {n}")
    u = rng.random(n)
    th = rng.random(n) * (2.0 * np.pi)
    z = prof.z_of_area_fraction(u)
    r = prof.r(z)
    return np.column_stack([r * np.cos(th), r * np.sin(th), z])


def plane_coords(prof: Profile, xyz):
    """Planar parametrisation ``s(z) (cos theta, sin theta)`` of points on ``prof``."""
    xyz = np.asarray(xyz, dtype=float)
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    s = prof.arc_from_apex(xyz[:, 2])
    safe = np.where(r > 0, r, 1.0)
    c = np.where(r > 0, xyz[:, 0] / safe, 0.0)
    d = np.where(r > 0, xyz[:, 1] / safe, 0.0)
    return np.column_stack([s * c, s * d])
