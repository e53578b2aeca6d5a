"""Surfaces of revolution for the umbrella: profiles r(z), area and arc length.

The exumbrella (``outer``) and subumbrella (``inner``) are surfaces of
revolution about the z-axis of the meridian curves r(z) printed in the
paper's Methods: a 6th-degree polynomial in ``u = -1 + c z`` for
``0 <= z < z_join`` joined to a linear apex piece that reaches r = 0 at
``z_apex``.  The polynomial is a :class:`numpy.polynomial.Polynomial` with
domain ``[0, 2/c]`` and window ``[-1, 1]`` -- exactly the object that
``Polynomial.fit`` returns -- so a user's outline fitted the paper's way and
the built-in Clytia outline are the same kind of object.

Coordinates: origin at the centre of the rim (z = 0), z up the symmetry
axis, arbitrary length units (the umbrella's widest radius is ~200).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import Polynomial

SURFACES = ("outer", "inner")

# Methods, "Geometric description of an idealised jellyfish body".
# Coefficients in increasing powers of u = -1 + c z.
CLYTIA = {
    "outer": dict(
        coef=[197.94420312, -40.21779324, -40.6028472, 4.09720864,
              4.06697313, -27.62218143, -29.34077495],
        c=0.01263424, z_join=158.3, slope=68.3247 / 3.4, z_apex=161.7),
    "inner": dict(
        coef=[179.15033476, -58.90941428, -40.98800364, 27.45021172,
              16.91461828, -30.98626065, -29.83670765],
        c=0.01594896, z_join=125.4, slope=62.7949 / 2.4, z_apex=127.8),
}


@dataclass(frozen=True)
class Profile:
    """Meridian r(z) of one surface: polynomial below ``z_join``, a line above.

    Attributes
    ----------
    poly : Polynomial
        r(z) for ``0 <= z < z_join``.
    z_join : float
        Height where the linear apex piece takes over (``inf`` for none).
    z_apex : float
        Height of the apex, where r = 0.
    slope : float
        The linear piece is ``r = slope * (z_apex - z)``.
    """

    poly: Polynomial
    z_join: float
    z_apex: float
    slope: float

    def r(self, z):
        """Radius at height z (vectorised); 0 above the apex."""
        z = np.asarray(z, dtype=float)
        lin = self.slope * (self.z_apex - z)
        out = np.where(z < self.z_join, self.poly(z), lin)
        return np.clip(out, 0.0, None)

    def drdz(self, z):
        """Derivative dr/dz (vectorised)."""
        z = np.asarray(z, dtype=float)
        return np.where(z < self.z_join, self.poly.deriv()(z), -self.slope)

    @cached_property
    def table(self):
        """Dense tabulation ``(z, r, cumulative area, arc length from apex)``.

        The area element of the surface of revolution is
        ``dA = 2 pi r sqrt(1 + r'^2) dz``; integrated with the trapezoid rule
        on 40,001 nodes (relative error < 1e-8 for these profiles), with a node
        exactly at ``z_join`` so the crease is not smeared.
        """
        zj = min(self.z_join, self.z_apex)
        z = np.unique(np.concatenate([np.linspace(0.0, zj, 30001),
                                      np.linspace(zj, self.z_apex, 10001)]))
        r = self.r(z)
        ds = np.sqrt(np.diff(z) ** 2 + np.diff(r) ** 2)
        dA = np.pi * (r[1:] + r[:-1]) * ds
        area = np.concatenate([[0.0], np.cumsum(dA)])
        s_from_rim = np.concatenate([[0.0], np.cumsum(ds)])
        arc_from_apex = s_from_rim[-1] - s_from_rim
        return z, r, area, arc_from_apex

    @property
    def area(self) -> float:
        """Total area of the surface of revolution."""
        return float(self.table[2][-1])

    def z_of_area_fraction(self, q):
        """Inverse area CDF: the height below which a fraction q of the area lies."""
        z, _, area, _ = self.table
        return np.interp(np.asarray(q) * area[-1], area, z)

    def area_fraction_below(self, zq):
        """Area CDF in z: fraction of the surface area with height < zq."""
        z, _, area, _ = self.table
        return np.interp(zq, z, area) / area[-1]

    def arc_from_apex(self, zq):
        """Meridian arc length from the apex down to height zq."""
        z, _, _, s = self.table
        return np.interp(zq, z, s)

    @property
    def r_max(self) -> float:
        """Widest radius of this surface."""
        return float(self.table[1].max())


def clytia_profile(surface: str) -> Profile:
    """The built-in Clytia hemisphaerica profile for ``surface`` ('outer' | 'inner')."""
    if surface not in CLYTIA:
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")
    p = CLYTIA[surface]
    poly = Polynomial(p["coef"], domain=[0.0, 2.0 / p["c"]], window=[-1.0, 1.0])
    return Profile(poly=poly, z_join=p["z_join"], z_apex=p["z_apex"], slope=p["slope"])


def fit_profile(r, z, degree: int = 6, apex_fraction: float = 0.0) -> Profile:
    """Fit a profile to outline points the paper's way.

    ``Polynomial.fit(z, r, degree)`` on the points with
    ``z <= (1 - apex_fraction) * z_top``, where ``z_top`` is the highest
    outline point (taken as the apex, r = 0).  With ``apex_fraction > 0`` a
    linear piece joins the polynomial at ``z_join`` to r = 0 at ``z_top``;
    with ``apex_fraction = 0`` the polynomial alone must reach r ~ 0 at
    ``z_top`` (its value there is clipped at 0).
    """
    r = np.asarray(r, dtype=float)
    z = np.asarray(z, dtype=float)
    if r.shape != z.shape or r.ndim != 1 or len(r) < degree + 2:
        raise ValueError(f"outline needs at least {degree + 2} (r, z) points per surface")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(z))):
        raise ValueError("outline contains non-finite r or z")
    if np.any(r < 0) or np.any(z < 0):
        raise ValueError("outline needs r >= 0 and z >= 0 (origin at the rim centre)")
    if not 0.0 <= apex_fraction < 1.0:
        raise ValueError(f"apex_fraction must be in [0, 1), got {apex_fraction}")
    z_top = float(z.max())
    if apex_fraction > 0:
        z_join = (1.0 - apex_fraction) * z_top
        sel = z <= z_join
        if sel.sum() < degree + 2:
            raise ValueError("too few outline points below the apex piece")
        poly = Polynomial.fit(z[sel], r[sel], degree)
        r_join = float(poly(z_join))
        if r_join <= 0:
            raise ValueError("fitted outline reaches r <= 0 below the apex piece")
        slope = r_join / (z_top - z_join)
    else:
        poly = Polynomial.fit(z, r, degree)
        z_join, slope = np.inf, 0.0
    prof = Profile(poly=poly, z_join=z_join, z_apex=z_top, slope=slope)
    if np.any(prof.r(np.linspace(0, z_top * (1 - 1e-6), 2001)) <= 0) and apex_fraction > 0:
        raise ValueError("fitted outline is not positive between rim and apex")
    return prof


def load_outline(path) -> dict[str, Profile]:
    """Read a user outline CSV with columns ``surface, r, z`` (surface in outer|inner)."""
    import csv

    pts: dict[str, list[tuple[float, float]]] = {s: [] for s in SURFACES}
    with open(path, newline="", encoding="utf-8-sig") as fh:  # utf-8-sig: a BOM is no part of 'surface'
        reader = csv.DictReader(fh)
        missing = {"surface", "r", "z"} - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"outline {path}: missing columns {sorted(missing)}; "
                             "expected surface, r, z")
        for k, row in enumerate(reader, start=2):
            if row["surface"] not in pts:
                raise ValueError(f"outline {path} line {k}: surface {row['surface']!r} "
                                 f"not in {SURFACES}")
            try:
                pts[row["surface"]].append((float(row["r"]), float(row["z"])))
            except (TypeError, ValueError):  # TypeError: a short row (missing field)
                raise ValueError(f"outline {path} line {k}: r and z must be numbers") from None
    return pts


def profiles(outline: dict | None = None) -> dict[str, Profile]:
    """Both profiles: built-in Clytia, or fitted from ``outline`` config.

    ``outline`` is ``None`` / ``{"outline": None}`` for Clytia, else the
    config's ``geometry`` mapping: ``outline`` (CSV path; ``csv`` is accepted
    as an alias), ``degree`` and ``apex_fraction``.  Errors name the file and
    the surface.
    """
    path = (outline or {}).get("outline") or (outline or {}).get("csv")
    if not path:
        return {s: clytia_profile(s) for s in SURFACES}
    pts = load_outline(path)
    out = {}
    for s in SURFACES:
        arr = np.array(pts[s], dtype=float).reshape(-1, 2)
        try:
            out[s] = fit_profile(arr[:, 0], arr[:, 1], degree=int(outline.get("degree", 6)),
                                 apex_fraction=float(outline.get("apex_fraction", 0.0)))
        except ValueError as err:
            raise ValueError(f"outline {path}, {s} surface: {err}") from None
    return out


def surface_normals(prof: Profile, xyz):
    """Outward unit normals of the surface of revolution at points ``xyz``.

    For x = (r cos t, r sin t, z) the meridian tangent is (r' cos t, r' sin t, 1),
    so n ~ (cos t, sin t, -r').  At the axis the normal is e_z.
    """
    xyz = np.asarray(xyz, dtype=float)
    rr = np.hypot(xyz[:, 0], xyz[:, 1])
    safe = np.where(rr > 0, rr, 1.0)
    c = np.where(rr > 0, xyz[:, 0] / safe, 0.0)
    s = np.where(rr > 0, xyz[:, 1] / safe, 0.0)
    d = prof.drdz(xyz[:, 2])
    n = np.stack([c, s, -d], axis=1)
    n[rr == 0] = [0.0, 0.0, 1.0]
    return n / np.linalg.norm(n, axis=1, keepdims=True)
