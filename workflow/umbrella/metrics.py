"""Closure and shape metrics (Methods: "Quantification of wound closure" and
"Quantification of mesh shape change").

All reference sets (cut centre, tip sets, rim and widest bands) are chosen
on the *initial* positions and traced by point id to the final state, as in
the paper.  Because the relaxed umbrella floats freely, the final positions
are first brought to the initial frame by removing the rigid part of their
best similarity fit to the initial state (:func:`rigid_frame`); this makes
every metric exactly invariant under rigid motions of the input, leaves a
state that did not move unchanged, and maps a uniformly scaled umbrella to
exactly ``lambda x`` so its radii scale by lambda about the original axis.  ``z_max`` is the highest initial mesh point (both surfaces).
"""

from __future__ import annotations

import numpy as np

from .cuts import side_of_bisector
from .tables import UNRESOLVED

SURFACES = ("outer", "inner")


def rigid_frame(x, ref):
    """Remove from ``x`` the rigid part of its best similarity fit to ``ref``.

    Fits ``x ~ s Q ref + t`` (Umeyama: least squares, proper rotation Q,
    scale s > 0) and returns ``Q^T (x - t)``.  A pure similarity
    ``x = s Q ref + t`` comes back as exactly ``s ref``, so ratios of radii
    about the symmetry axis are preserved; a rigid motion applied to ``x``
    changes nothing in the result.
    """
    x = np.asarray(x, float)
    ref = np.asarray(ref, float)
    mx, mr = x.mean(0), ref.mean(0)
    xc, rc = x - mx, ref - mr
    cov = xc.T @ rc / len(x)
    U, S, Vt = np.linalg.svd(cov)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    Q = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(rc * rc, axis=1)))
    t = mx - s * (Q @ mr)
    return (x - t) @ Q


def signed_angle(v_left, v_right, alpha0):
    """The paper's cut angle from xy-projected vectors, eq. (cut_angle).

    ``phi = arccos(vL.vR / |vL||vR|)``, ``C = e_z . (vL x vR)``;
    ``alpha = phi`` if C < 0, ``2 pi - phi`` if C >= 0 and alpha0 >= pi,
    ``-phi`` (over-closure) if C >= 0 and alpha0 < pi.  Radians.
    """
    vl = np.asarray(v_left, float)[:2]
    vr = np.asarray(v_right, float)[:2]
    nl, nr = np.linalg.norm(vl), np.linalg.norm(vr)
    if nl == 0 or nr == 0:
        return float("nan")
    phi = float(np.arccos(np.clip(np.dot(vl, vr) / (nl * nr), -1.0, 1.0)))
    C = vl[0] * vr[1] - vl[1] * vr[0]
    if C < 0:
        return phi
    return 2 * np.pi - phi if alpha0 >= np.pi else -phi


def _band_radius(xy, sel):
    return float(np.mean(np.hypot(xy[sel, 0], xy[sel, 1])))


def reference_sets(x0, surface, cut_edge, cut, pitch_deg, core, R, tip_z=(0.02, 0.2), widest_dz=0.03):
    """Index sets per surface chosen on the initial state.

    Returns {surface: dict(all, centre, left, right, rim, widest)} with integer
    index arrays (``centre`` a single index).  Raises ValueError naming the
    surface when a set is empty (e.g. a tip interval with no cut-edge point).
    """
    x0 = np.asarray(x0, float)
    surface = np.asarray(surface)
    cut_edge = np.asarray(cut_edge, bool)
    zmax = float(x0[:, 2].max())
    dz = widest_dz * zmax
    r0 = np.hypot(x0[:, 0], x0[:, 1])
    out = {}
    for s in SURFACES:
        on = surface == s
        idx = np.where(on)[0]
        z = x0[on, 2]
        zmin = float(z.min())
        rim = idx[z <= zmin + 2 * dz]
        zstar = float(z[np.argmax(r0[on])])
        widest = idx[np.abs(z - zstar) <= dz]
        sets = dict(all=idx, rim=rim, widest=widest)
        if cut != "none":
            edge = np.where(on & cut_edge)[0]
            if len(edge) == 0:
                raise ValueError(f"surface {s}: no cut-edge points")
            centre = edge[np.argmin(r0[edge])]
            ez = x0[edge, 2]
            tips = edge[(ez >= tip_z[0] * zmax) & (ez <= tip_z[1] * zmax)]
            side = side_of_bisector(x0[tips], cut, pitch_deg, core, R)
            left, right = tips[side > 0], tips[side < 0]
            if len(left) == 0 or len(right) == 0:
                raise ValueError(f"surface {s}: no cut-edge points on the "
                                 f"{'left' if len(left) == 0 else 'right'} side with z in "
                                 f"[{tip_z[0]}, {tip_z[1]}] z_max")
            sets.update(centre=int(centre), left=left, right=right)
        out[s] = sets
    return out


def state_metrics(x, sets, alpha0):
    """Raw metrics of one state (positions ``x`` in the reference frame).

    Per surface: height ``z_max - z_min``, mean projected radius of the rim
    and widest bands, and -- for a cut mesh -- the signed angle ``alpha``
    (radians) and signed tip distances ``d3d``, ``d2d`` (negative when
    over-closed).
    """
    out = {}
    for s, st in sets.items():
        z = x[st["all"], 2]
        m = dict(height=float(z.max() - z.min()),
                 radius_rim=_band_radius(x[:, :2], st["rim"]),
                 radius_widest=_band_radius(x[:, :2], st["widest"]))
        if "centre" in st:
            c = x[st["centre"]]
            xl = x[st["left"]].mean(0)
            xr = x[st["right"]].mean(0)
            a = signed_angle(xl - c, xr - c, alpha0)
            sign = -1.0 if a < 0 else 1.0
            m.update(alpha=a, d3d=sign * float(np.linalg.norm(xl - xr)),
                     d2d=sign * float(np.linalg.norm((xl - xr)[:2])))
        out[s] = m
    return out


def rim_stretch(x0, x1, rim, nbins=90):
    """Circumferential stretch k of the rim material (for the closure law).

    Rim-band points are binned by initial azimuth; the xy polyline through
    the bin means (in azimuth order) has length B initially and kB finally.
    """
    th = np.arctan2(x0[rim, 1], x0[rim, 0])
    # unwrap around the largest gap (the cut) so the polyline does not jump it
    order = np.argsort(th)
    ths = th[order]
    gaps = np.diff(np.concatenate([ths, [ths[0] + 2 * np.pi]]))
    start = (np.argmax(gaps) + 1) % len(ths)
    th_u = np.mod(th - ths[start], 2 * np.pi)
    edges = np.linspace(0, th_u.max() + 1e-12, nbins + 1)
    b = np.clip(np.searchsorted(edges, th_u, side="right") - 1, 0, nbins - 1)
    used = np.unique(b)
    if len(used) < 2:
        return float("nan")  # one occupied azimuth bin: no arc to measure

    def length(x):
        xy = np.stack([np.bincount(b, weights=x[rim, c], minlength=nbins)[used]
                       / np.bincount(b, minlength=nbins)[used] for c in (0, 1)], axis=1)
        return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))

    L0 = length(x0)
    return length(x1) / L0 if L0 > 0 else float("nan")


def mesh_spacing(mesh) -> float:
    """Median initial length of the surface springs (outer and inner) of a cut mesh."""
    pts, sp = mesh["points"], mesh["springs"]
    x = pts[["x", "y", "z"]].to_numpy(float)
    on = np.isin(sp["kind"].to_numpy(), SURFACES)
    i, j = sp["i"].to_numpy()[on], sp["j"].to_numpy()[on]
    return float(np.median(np.linalg.norm(x[i] - x[j], axis=1)))


RESOLUTION_FACTOR = 4.0


def angle_bound_deg(spacing, r_tip):
    """Bound on the discretisation error of a measured cut angle, degrees.

    Each tip mean lies within one spacing h of its cut face (h/r_tip radians at
    the tips' radius r_tip, each of two sides) and the centre point within h of
    the axis (moving the vertex of an angle between points at distance r_tip by
    h changes it by up to 2 h/r_tip): 4 h/r_tip in all.  Measured on the Clytia
    meshes (400-2000 points per surface, cuts 10-180 deg, linear and spiral),
    |alpha_initial - alpha0| stayed within 0.4-3.7 h/r_tip.
    """
    return float(np.degrees(RESOLUTION_FACTOR * spacing / r_tip))


def cut_resolved(alpha0_deg, alpha_initial_deg, spacing, r_tip):
    """The mesh resolves the cut: the cut, and the material it leaves (360 - alpha0),
    are both wider than :func:`angle_bound_deg`, and its measured initial angle is within
    that bound of alpha0 (a 5 deg cut at 500 points per surface measured 47.9 deg; a 350 deg
    cut at 200 points leaves 10 deg of material, a few points wide at the tips)."""
    bound = angle_bound_deg(spacing, r_tip)
    return bool(alpha0_deg > bound and 360.0 - alpha0_deg > bound
                and abs(alpha_initial_deg - alpha0_deg) <= bound)


def closure_class(alpha_ratio, proper_band=(-0.1, 0.1)):
    """'proper' if the ratio is within ``proper_band``, 'under' above, 'over' below."""
    if not np.isfinite(alpha_ratio):
        return "undefined"
    if alpha_ratio > proper_band[1]:
        return "under"
    if alpha_ratio < proper_band[0]:
        return "over"
    return "proper"


def compute(points, x_final, cut, alpha0_deg, pitch_deg=45.0, core=0.1, R=None,
            tip_z=(0.02, 0.2), widest_dz=0.03, proper_band=(-0.1, 0.1), align=True, spacing=None):
    """All metrics of a relaxation, as a flat dict of table columns.

    ``points`` is the mesh's points table (x, y, z, surface, cut_edge) in id
    order; ``x_final`` the relaxed positions (n,3).  Ratios are final/initial
    per surface, and their mean over the two surfaces (the paper's averages).
    Angles in degrees.  With the mesh ``spacing`` (:func:`mesh_spacing`) the row
    also says whether the mesh resolves the cut (``cut_resolved``).
    """
    x0 = points[["x", "y", "z"]].to_numpy(float)
    x1 = np.asarray(x_final, float)
    if x1.shape != x0.shape:
        raise ValueError(f"final positions have shape {x1.shape}, mesh has {x0.shape}")
    if not np.all(np.isfinite(x1)):
        raise ValueError("final positions contain NaN or inf")
    if align:
        x1 = rigid_frame(x1, x0)
    surface = points["surface"].to_numpy()
    if R is None:
        R = float(np.hypot(x0[:, 0], x0[:, 1]).max())
    alpha0 = np.radians(alpha0_deg)
    sets = reference_sets(x0, surface, points["cut_edge"].to_numpy(bool), cut, pitch_deg, core, R,
                          tip_z, widest_dz)
    m0, m1 = state_metrics(x0, sets, alpha0), state_metrics(x1, sets, alpha0)
    row = {}
    per = {}
    for s in SURFACES:
        per[s] = {k: m1[s][k] / m0[s][k] if m0[s][k] != 0 else float("nan") for k in m0[s]}
        for k in ("height", "radius_rim", "radius_widest"):
            row[f"{k}_ratio_{s}"] = per[s][k]
        if cut != "none":
            row[f"alpha_ratio_{s}"] = per[s]["alpha"]
            row[f"alpha_initial_{s}"] = float(np.degrees(m0[s]["alpha"]))
            row[f"alpha_final_{s}"] = float(np.degrees(m1[s]["alpha"]))
    mean = lambda k: float(np.mean([per[s][k] for s in SURFACES]))  # noqa: E731
    row.update(height_ratio=mean("height"), radius_rim_ratio=mean("radius_rim"),
               radius_widest_ratio=mean("radius_widest"))
    nan = float("nan")
    if cut != "none":
        row.update(
            alpha_initial=float(np.mean([np.degrees(m0[s]["alpha"]) for s in SURFACES])),
            alpha_final=float(np.mean([np.degrees(m1[s]["alpha"]) for s in SURFACES])),
            alpha_ratio=mean("alpha"), d3d_ratio=mean("d3d"), d2d_ratio=mean("d2d"))
    else:
        row.update(alpha_initial=nan, alpha_final=nan, alpha_ratio=nan, d3d_ratio=nan,
                   d2d_ratio=nan)
    row["closure_class"] = closure_class(row["alpha_ratio"], proper_band) if cut != "none" else "uncut"
    if spacing is not None:
        if cut == "none":
            row["cut_resolved"] = True
        else:
            tips = np.concatenate([np.r_[sets[s]["left"], sets[s]["right"]] for s in SURFACES])
            r_tip = float(np.mean(np.hypot(x0[tips, 0], x0[tips, 1])))
            row["cut_resolved"] = cut_resolved(alpha0_deg, row["alpha_initial"], spacing, r_tip)
            if not row["cut_resolved"]:     # its alpha ratio measures the mesh, not the closure
                row["closure_class"] = UNRESOLVED
    # physical meaning of the closure-law constants: c2 = rho (final rim
    # radius), c1 = k R - rho with k the rim material's circumferential stretch
    rim_r0 = float(np.mean([m0[s]["radius_rim"] for s in SURFACES]))
    rho = float(np.mean([m1[s]["radius_rim"] for s in SURFACES]))
    ks = [rim_stretch(x0, x1, sets[s]["rim"]) for s in SURFACES]
    if not np.any(np.isfinite(ks)):
        raise ValueError("rim band too small on both surfaces: rim stretch undefined")
    k = float(np.nanmean(ks))
    row.update(rim_radius_initial=rim_r0, rim_radius_final=rho, rim_stretch=k,
               c1_measured=k * rim_r0 - rho, c2_measured=rho)
    return row
