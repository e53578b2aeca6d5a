"""Cut geometry: straight (linear) and spiral wounds from the apex to the rim.

A cut removes a wedge of opening angle ``alpha0`` from both surfaces.  At
projected radius ``r`` (distance from the z-axis) the wedge is centred on the
azimuth ``theta_c(r)`` of the cut's *bisector* (centre line) and spans
``theta_c(r) - alpha0/2 < theta < theta_c(r) + alpha0/2``, so the cut-away
area fraction of every surface of revolution is exactly ``alpha0 / 360`` for
both cut types.

Centre lines
------------
``linear``
    ``theta_c(r) = 0``: the bisector is the half-plane ``y = 0, x > 0``.

``spiral``
    A logarithmic spiral through the widest point ``(r, theta) = (R, 0)``::

        r = R exp(b theta),   b = tan(pitch),

    i.e. ``theta_c(r) = ln(r / R) / b``, where the *pitch* is the constant
    angle between the spiral's tangent and the circle ``r = const`` it crosses
    (pitch -> 90 deg gives the straight cut; smaller pitch winds more).  The
    spiral turns counter-clockwise (increasing theta) going outwards.  A log
    spiral winds infinitely often around its centre, so inside the *core*
    radius ``core * R`` the centre line is radial (straight, at the constant
    azimuth ``ln(core) / b``): the cut starts straight at the apex, and
    ``theta_c`` is continuous.  ``theta_c(R) = 0``: the cut's bisector meets
    the widest circle on the +x axis, like the linear cut's.  With R the
    widest radius of the umbrella, b = 1 (pitch 45 deg) and core 0.1 the
    centre line turns by ln(10) = 2.30 rad (132 deg) between core and rim.

Points exactly on the axis (``r < 1e-9 R``) have no azimuth; they are treated
as NOT cut for every ``alpha0`` (the apex point is kept), and
:func:`side_of_bisector` gives them +1.

All functions are numpy-vectorised and take points as an ``(n, 3)`` array.
"""

from __future__ import annotations

import numpy as np

from umbrella.model.geometry import SURFACES

CUTS = ("none", "linear", "spiral")
_AXIS_TOL = 1e-9


def _check_cut(cut: str) -> None:
    if cut not in CUTS:
        raise ValueError(f"cut must be one of {CUTS}, got {cut!r}")


def wrap_angle(a):
    """Wrap angles (radians) to the interval (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def cut_centreline(r, cut: str, pitch_deg: float = 45.0, core: float = 0.1, R: float = 1.0):
    """Azimuth ``theta_c(r)`` (radians) of the cut's bisector at projected radius r.

    Parameters
    ----------
    r : array_like
        Projected radius (distance from the z-axis), any shape.
    cut : {'none', 'linear', 'spiral'}
        'none' and 'linear' give 0 everywhere.  'spiral' gives
        ``ln(max(r, core R) / R) / tan(pitch)`` (logarithmic spiral
        ``r = R exp(tan(pitch) theta)`` through (R, 0), radial inside
        ``core * R``).
    pitch_deg : float
        Angle between the spiral's tangent and the circle, in (0, 90] degrees;
        90 gives a straight cut.
    core : float
        Radius of the straight core as a fraction of R, in (0, 1].
    R : float
        Reference (widest) radius where ``theta_c = 0``.
    """
    _check_cut(cut)
    r = np.asarray(r, dtype=float)
    if cut != "spiral":
        return np.zeros_like(r)
    if not 0.0 < pitch_deg <= 90.0:
        raise ValueError(f"pitch_deg must be in (0, 90], got {pitch_deg}")
    if not 0.0 < core <= 1.0:
        raise ValueError(f"core must be in (0, 1], got {core}")
    if not R > 0:
        raise ValueError(f"R must be > 0, got {R}")
    if pitch_deg == 90.0:
        return np.zeros_like(r)
    b = np.tan(np.deg2rad(pitch_deg))
    return np.log(np.maximum(r, core * R) / R) / b


def angular_offset(xyz, cut: str, pitch_deg: float = 45.0, core: float = 0.1, R: float = 1.0):
    """Signed angle (radians, in (-pi, pi]) from the bisector ``theta_c(r)`` to each point.

    Positive = counter-clockwise (seen from +z) of the bisector.  Points on the
    axis get 0.
    """
    xyz = np.asarray(xyz, dtype=float)
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    d = wrap_angle(az - cut_centreline(r, "linear" if cut == "none" else cut,
                                       pitch_deg, core, R))
    return np.where(r < _AXIS_TOL * R, 0.0, d)


def in_cut(xyz, cut: str, alpha0_deg: float, pitch_deg: float = 45.0, core: float = 0.1,
           R: float = 1.0):
    """Boolean mask of points in the cut-away wedge.

    A point is cut iff ``|wrap(theta - theta_c(r))| < alpha0 / 2`` (strict),
    for any ``alpha0`` in (0, 360) degrees.  ``cut='none'`` -> all False.
    Points on the axis (``r < 1e-9 R``) are never cut.
    """
    _check_cut(cut)
    xyz = np.asarray(xyz, dtype=float)
    if cut == "none":
        return np.zeros(len(xyz), dtype=bool)
    if not 0.0 < alpha0_deg < 360.0:
        raise ValueError(f"alpha0_deg must be in (0, 360), got {alpha0_deg}")
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    d = angular_offset(xyz, cut, pitch_deg, core, R)
    return (np.abs(d) < np.deg2rad(alpha0_deg) / 2.0) & (r >= _AXIS_TOL * R)


def side_of_bisector(xyz, cut: str, pitch_deg: float = 45.0, core: float = 0.1,
                     R: float = 1.0):
    """+1 for points left of (counter-clockwise from) the bisector, -1 right of it.

    Uses the sign of :func:`angular_offset`; offset 0 (on the bisector or the
    axis) and exactly pi give +1.  For ``cut='none'`` the +x half-plane
    ``y = 0`` plays the bisector.
    """
    _check_cut(cut)
    d = angular_offset(xyz, cut, pitch_deg, core, R)
    return np.where(d >= 0.0, 1, -1).astype(np.int64)


def initial_positions(mesh):
    """The mesh's initial point positions (n, 3), in point-id order."""
    pts = mesh["points"]
    return np.stack([np.asarray(pts[c], dtype=float) for c in ("x", "y", "z")], axis=1)


def cut_faces(mesh, R=None):
    """Cut-face point indices ``{surface: {+1: left, -1: right}}`` (initial positions; side
    +1 = left of :func:`side_of_bisector`): the faces the scene effects act on
    (:mod:`umbrella.model.effects`, :mod:`umbrella.model.contact`) and the metrics measure."""
    pts = mesh["points"]
    meta = mesh.get("meta", {})
    x0 = initial_positions(mesh)
    cut = meta.get("cut", "none")
    if R is None:
        R = float(meta.get("R") or np.hypot(x0[:, 0], x0[:, 1]).max())
    edge = np.asarray(pts["cut_edge"], bool) if "cut_edge" in pts else np.zeros(len(pts), bool)
    surf = np.asarray(pts["surface"])
    out = {s: {1: np.zeros(0, np.int64), -1: np.zeros(0, np.int64)} for s in SURFACES}
    if cut == "none" or not edge.any():
        return out
    side = side_of_bisector(x0, cut, float(meta.get("pitch_deg", 45.0)),
                            float(meta.get("core", 0.1)), R)
    for s in SURFACES:
        for sd in (1, -1):
            out[s][sd] = np.flatnonzero(edge & (surf == s) & (side == sd))
    return out
