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

from umbrella.model.cuts import cut_faces, side_of_bisector  # noqa: F401 - cut_faces: the faces measured here
from umbrella.model.geometry import SURFACES
from umbrella.study.tables import UNRESOLVED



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


# ----------------------------------------------------------------------------- where the wound stays open

def face_lines(mesh, R=None):
    """The cut's two faces on each surface, ordered from the apex to the rim.

    ``{surface: dict(apex, faces={+1: idx, -1: idx}, s={+1: s0, -1: s0}, w={+1: w, -1: w})}``:
    the apex (the surface's cut-edge point nearest the axis), each face's other cut-edge
    points (side +1 = left, -1 = right of :func:`umbrella.model.cuts.side_of_bisector`, as
    :func:`umbrella.model.cuts.cut_faces`) sorted by their
    initial distance ``s0`` from the apex, and their length weights ``w`` (half the initial
    polyline length to each neighbour along the face, the apex included): a face point
    stands for ``w`` of the cut's length.  Empty dict for an uncut mesh.
    """
    x0 = mesh["points"][["x", "y", "z"]].to_numpy(float)
    r0 = np.hypot(x0[:, 0], x0[:, 1])
    out = {}
    for s, faces in cut_faces(mesh, R).items():
        both = np.concatenate([faces[1], faces[-1]])
        if not len(faces[1]) or not len(faces[-1]):
            continue
        apex = int(both[np.argmin(r0[both])])
        line = dict(apex=apex, faces={}, s={}, w={})
        for sd in (1, -1):
            F = faces[sd][faces[sd] != apex]
            s0 = np.linalg.norm(x0[F] - x0[apex], axis=1)
            order = np.argsort(s0, kind="stable")
            F, s0 = F[order], s0[order]
            seg = np.linalg.norm(np.diff(x0[np.r_[apex, F]], axis=0), axis=1)  # apex -> F[0] -> ...
            w = 0.5 * (seg + np.r_[seg[1:], 0.0])
            w[0] += 0.5 * seg[0]          # the first point also stands for the stretch from the apex
            line["faces"][sd], line["s"][sd], line["w"][sd] = F, s0, w
        out[s] = line
    return out


def _partner(x, line, sd):
    """Positions on the opposite face at the initial distances ``s0`` of face ``sd``'s points:
    linear interpolation along the opposite face's polyline (apex first), by ``s0``."""
    o = -sd
    xp = np.r_[0.0, line["s"][o]]
    P = x[np.r_[line["apex"], line["faces"][o]]]
    return np.stack([np.interp(line["s"][sd], xp, P[:, c]) for c in range(3)], axis=1)


def signed_openings(x, line, alpha0):
    """Signed opening of each face point of one surface, ``{+1: (k,), -1: (k,)}``.

    The distance from the face point to the opposite face's material point at the same
    initial distance from the apex (:func:`_partner`), negative when, seen from the apex,
    the two have passed each other (the sign of :func:`signed_angle`, as for the tip
    distances).  On the initial state of an exact wedge cut both faces are sampled at the
    same distances, so the opening at radius r is the chord ``2 r sin(alpha0 / 2)``.
    """
    c = x[line["apex"]]
    out = {}
    for sd in (1, -1):
        xf, xp = x[line["faces"][sd]], _partner(x, line, sd)
        vl, vr = (xf, xp) if sd > 0 else (xp, xf)
        sign = np.array([-1.0 if signed_angle(a - c, b - c, alpha0) < 0 else 1.0
                         for a, b in zip(vl, vr)])
        out[sd] = sign * np.linalg.norm(xf - xp, axis=1)
    return out


def gap_profile(mesh, x_final, state=None, R=None, align=True):
    """Where the wound stays open: one row per cut-face point (columns
    :data:`umbrella.study.tables.GAP_COLUMNS`), pandas.

    ``opening_initial`` / ``opening``: :func:`signed_openings` of the initial and the
    final state (the final state brought to the initial frame by :func:`rigid_frame`).
    ``state``: the contact engine's :func:`contact_state` at the final state, whose
    ``distance`` (to the opposite wall), ``in_contact`` and ``force`` (its magnitude) fill
    the last columns; without contact they are NaN / null.
    """
    import pandas as pd

    pts = mesh["points"]
    x0 = pts[["x", "y", "z"]].to_numpy(float)
    x1 = np.asarray(x_final, float)
    if align:
        x1 = rigid_frame(x1, x0)
    alpha0 = np.radians(float(mesh["meta"].get("alpha0_deg", 0.0)))
    ids = pts["id"].to_numpy() if "id" in pts else np.arange(len(pts))
    parts = []
    for s, line in face_lines(mesh, R).items():
        o0, o1 = signed_openings(x0, line, alpha0), signed_openings(x1, line, alpha0)
        for sd in (1, -1):
            F = line["faces"][sd]
            part = dict(surface=s, side="left" if sd > 0 else "right", id=ids[F],
                        r=np.hypot(x0[F, 0], x0[F, 1]), s=line["s"][sd], length=line["w"][sd],
                        opening_initial=o0[sd], opening=o1[sd])
            if state is None:
                part.update(distance=np.full(len(F), np.nan), in_contact=[None] * len(F),
                            force=np.full(len(F), np.nan))
            else:
                part.update(distance=np.asarray(state["distance"], float)[F],
                            in_contact=np.asarray(state["in_contact"], bool)[F],
                            force=np.linalg.norm(np.asarray(state["force"], float)[F], axis=1))
            parts.append(pd.DataFrame(part))
    from umbrella.study.tables import GAP_COLUMNS

    if not parts:
        return pd.DataFrame({k: [] for k in GAP_COLUMNS})
    return pd.concat(parts, ignore_index=True)[list(GAP_COLUMNS)]


def gap_metrics(profile, state=None):
    """Row columns of a :func:`gap_profile`: ``rim_gap`` (the opening at the rim: per
    surface the mean of both faces' outermost points, then the mean of the surfaces),
    ``rim_gap_ratio`` (final / initial), ``contact_fraction`` (the cut length in contact,
    by the points' length weights) and ``contact_force`` (half the sum over all points of
    the contact force's magnitude: the load carried across the wound, each pair's push
    counted once).  Contact columns NaN without a contact ``state``; all NaN uncut."""
    nan = float("nan")
    out = dict(rim_gap=nan, rim_gap_ratio=nan, contact_fraction=nan, contact_force=nan)
    if not len(profile):
        return out
    rim = profile.loc[profile.groupby(["surface", "side"])["s"].idxmax()]
    per = rim.groupby("surface")[["opening", "opening_initial"]].mean()
    out["rim_gap"] = float(per["opening"].mean())
    init = float(per["opening_initial"].mean())
    out["rim_gap_ratio"] = out["rim_gap"] / init if init != 0 else nan
    if state is not None:
        w = profile["length"].to_numpy(float)
        inc = profile["in_contact"].to_numpy(bool)
        out["contact_fraction"] = float(np.dot(w, inc) / w.sum())
        out["contact_force"] = float(0.5 * np.linalg.norm(np.asarray(state["force"], float), axis=1).sum())
    return out


def contact_state(term, x):
    """The contact engine's state at ``x`` (:func:`umbrella.model.contact.contact_state`):
    ``dict(force=(n,3) contact force on each point, in_contact=(n,) bool, distance=(n,) each
    face point's distance to the opposite wall)``."""
    from umbrella.model.contact import contact_state as state

    return state(term, x)
