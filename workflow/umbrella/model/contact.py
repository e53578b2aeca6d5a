"""Barrier contact of the cut faces: Incremental Potential Contact (IPC).

Imported only by a scene with the ``contact`` effect and ``contact.method:
barrier`` (the default; :func:`umbrella.model.effects.contact_term`), so no other
scene imports ``ipctk`` or pays for anything here.

The wall
--------
Each side of a cut (left +1 / right -1 of the bisector,
:func:`umbrella.model.cuts.cut_faces`) is a real surface, the *wall*: the strip of
triangles between that side's cut-edge curve on the outer surface and its
curve on the inner surface (both ordered from the apex down, by decreasing z,
the parameter of a surface of revolution's profile; the two curves are
zipped into triangles by the shorter diagonal).  Both surfaces' apex points
lie on both walls (there the two faces are joined by material).

The barrier
-----------
Every point of one wall (the face points of that side, both surfaces) is
kept away from the *opposite* wall's triangles, and the walls' edges from
each other, by the IPC barrier of :mod:`ipctk` (IPC Toolkit 1.6.1) on the
squared distance ``d^2`` of each point--triangle and edge--edge pair closer
than ``dhat``::

    E = kappa / ell^2 * sum_pairs b(d^2, dhat^2),
    b(s, shat) = -(s - shat)^2 ln(s / shat)   for 0 < s < shat, else 0,

``dhat = distance * ell`` (``ell`` the mean initial spring length),
``kappa = stiffness`` (dimensionless: the springs have stiffness 1).  ``b``
is C2 at ``dhat`` and grows without bound as ``d -> 0``; pairs of the same
wall, and pairs with an apex point, never interact.  Edge--edge pairs are
mollified near parallel edges (IPC's mollifier).  The energy depends on
distances only: it is exactly invariant under rigid motions.  The solvers get
its Hessian with each pair's block clamped to positive semi-definite (projected
Newton on the contact, as IPC does); :meth:`BarrierContact.exact_hessian` is
the exact one, and ``hessian(curvature="secant")`` the one the Newton solver takes
after a CCD-capped step (each pair's curvature the secant of the barrier's force
over the next halving of its gap).

Continuous collision detection
------------------------------
:meth:`BarrierContact.max_step` is the largest fraction ``t`` of a step
``d`` for which the straight path ``x + s d, 0 <= s <= t`` is collision free
(ipctk's Tight-Inclusion CCD, conservative: it stops short of the time of
impact; run in units of ``ell``, so how close it lets a pair come does not depend
on the mesh's units).  The solvers begin their line search at ``t``, so no accepted
iterate -- not only the last -- has a face point on the wrong side of the
opposite wall, and the barrier energy stays finite.  A point's distance to
the opposite wall is then set by the balance of the barrier with the
springs: it shrinks like ``dhat^4`` as ``dhat -> 0``, and the answer tends to
that of hard contact (docs/benchmarks.md *Contact convergence*).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from umbrella.model.cuts import cut_faces, initial_positions
from umbrella.model.geometry import SURFACES
from umbrella.solve.linalg import point_dofs

_APEX_TOL = 1e-9  # apex: projected radius below this fraction of R (the cut's axis)
SECANT_RATIO = 2.0  # BarrierContact.hessian(curvature="secant"): the secant over the next halving of a gap
CCD_TOLERANCE = 1e-4       # Tight-Inclusion CCD: tolerance of the (conservative) time of impact
CCD_MAX_ITERATIONS = 10_000  # and its iteration cap (conservative when hit)
RESERVE_WIDTH = 3.0        # BarrierContact.pair_graph: pairs within this many spring lengths in (r, z)


def _zip_strip(a, b, xa, xb):
    """Triangles between two ordered curves ``a`` and ``b`` (point ids; positions xa, xb)."""
    tri = []
    i = j = 0
    while i < len(a) - 1 or j < len(b) - 1:
        adv_a = j == len(b) - 1 or (i < len(a) - 1 and
                                    np.linalg.norm(xa[i + 1] - xb[j]) <= np.linalg.norm(xa[i] - xb[j + 1]))
        if adv_a:
            tri.append((a[i], a[i + 1], b[j]))
            i += 1
        else:
            tri.append((a[i], b[j + 1], b[j]))
            j += 1
    return tri


def walls(mesh, R=None):
    """The two walls of a cut: ``(vertices, side, triangles)``.

    ``vertices`` full-mesh ids of the wall points (face points and apexes),
    ``side`` (+1, -1, or 0 for an apex) per vertex, ``triangles`` (t,3)
    full-mesh ids, ``tside`` (t,) their side.  Empty arrays when the mesh has no
    cut face.
    """

    x0 = initial_positions(mesh)
    faces = cut_faces(mesh, R)
    surf = np.asarray(mesh["points"]["surface"])
    r0 = np.hypot(x0[:, 0], x0[:, 1])
    if R is None:
        R = float(mesh.get("meta", {}).get("R") or r0.max())
    apex = {}
    curves = {}
    for s in SURFACES:
        pts = np.concatenate([faces[s][1], faces[s][-1]])
        ax = pts[r0[pts] < _APEX_TOL * R]
        if len(ax) == 0:   # no point on the axis: the apex is the face point nearest to it
            on = np.flatnonzero(surf == s)
            ax = on[np.argmin(r0[on])][None] if len(on) else ax
        apex[s] = ax[:1]
        for sd in (1, -1):
            F = np.setdiff1d(faces[s][sd], apex[s])
            curves[s, sd] = np.concatenate([apex[s], F[np.argsort(-x0[F, 2], kind="stable")]])
    tris, tside = [], []
    for sd in (1, -1):
        a, b = curves["outer", sd], curves["inner", sd]
        if len(a) < 2 or len(b) < 2:
            continue
        t = _zip_strip(a, b, x0[a], x0[b])
        tris += t
        tside += [sd] * len(t)
    tri = np.asarray(tris, np.int64).reshape(-1, 3)
    verts = np.unique(tri) if len(tri) else np.zeros(0, np.int64)
    side = np.zeros(len(verts), np.int64)
    for sd in (1, -1):
        for s in SURFACES:
            side[np.isin(verts, curves[s, sd][1:])] = sd
    return verts, side, tri, np.asarray(tside, np.int64)


def point_triangle_distance(p, a, b, c):
    """Euclidean distance of points ``p`` to triangles ``(a, b, c)`` (all (m,3), vectorised).

    Closest-point regions of Ericson, *Real-Time Collision Detection* 5.1.5;
    an independent check of ipctk's distances in the tests.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom                      # interior
        q = a + v[:, None] * ab + w[:, None] * ac
        cases = [
            ((d1 <= 0) & (d2 <= 0), a),                                              # vertex a
            ((d3 >= 0) & (d4 <= d3), b),                                             # vertex b
            ((d6 >= 0) & (d5 <= d6), c),                                             # vertex c
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + (d1 / (d1 - d3))[:, None] * ab),  # edge ab
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + (d2 / (d2 - d6))[:, None] * ac),  # edge ac
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
             b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)),          # edge bc
        ]
    done = np.zeros(len(p), bool)
    out = q.copy()
    for m, val in cases:
        m = m & ~done
        out[m] = val[m]
        done |= m
    return np.linalg.norm(p - out, axis=1)


class Walls:
    """The two walls of a cut (:func:`walls`): full-mesh ids ``verts`` with their ``side``,
    triangles ``tri`` (full-mesh ids) with theirs, ``tside``; ``n`` points in the mesh."""

    def __init__(self, verts, side, tri, tside, n):
        self.verts, self.side = np.asarray(verts, np.int64), np.asarray(side, np.int64)
        self.tri, self.tside, self.n = np.asarray(tri, np.int64).reshape(-1, 3), np.asarray(tside, np.int64), int(n)

    @classmethod
    def of(cls, mesh, R=None):
        return cls(*walls(mesh, R), len(mesh["points"]))

    def distances(self, x):
        """Distance of each full-mesh point to the opposite wall (n,): inf off the walls and for
        the apex points (which belong to both)."""
        x = np.asarray(x, float)
        out = np.full(self.n, np.inf)
        for sd in (1, -1):
            P = self.verts[self.side == sd]
            T = self.tri[self.tside == -sd]
            if not len(P) or not len(T):
                continue
            pi = np.repeat(P, len(T))
            ti = np.tile(np.arange(len(T)), len(P))
            dist = point_triangle_distance(x[pi], x[T[ti, 0]], x[T[ti, 1]], x[T[ti, 2]])
            out[P] = dist.reshape(len(P), len(T)).min(axis=1)
        return out


class BarrierContact:
    """IPC barrier between the two walls of a cut, with CCD step capping (module docstring).

    ``walls`` (:class:`Walls`): the collision vertices are its points
    (``faces``/``edges`` in their numbering); ``dhat`` the activation
    distance, ``kappa`` the barrier stiffness, ``ell`` the length unit.
    """

    def __init__(self, walls, x0, dhat, kappa, ell):
        import ipctk

        ipctk.set_num_threads(1)   # one thread per job (the pipeline's budget), same sums every run
        self._ipc = ipctk
        self.walls = walls
        # Tight-Inclusion CCD with an iteration cap: a query that hits it returns its
        # (conservative) lower bound on the time of impact instead of refining for seconds
        self.ccd = ipctk.TightInclusionCCD(CCD_TOLERANCE, CCD_MAX_ITERATIONS)
        # a bounding-volume hierarchy: a hash grid (ipctk's default) sized by the average swept
        # box hangs on the first long Newton steps, whose boxes span the whole umbrella; sweep
        # and prune finds the same pairs, its CCD calls ~40 % slower (2,000 points, 2026-12-24)
        self.broad = ipctk.LBVH()
        self.n, self.dhat, self.kappa, self.ell = walls.n, float(dhat), float(kappa), float(ell)
        self.stiffness, self.delta = self.kappa, self.dhat
        # The faces meet at the apex, where the material joins them: wall triangles there, and
        # wherever a point is closer than dhat to the opposite wall in the initial mesh (within
        # ~2 dhat of the apex), take no part -- removed until the initial state has no active
        # pair, so a cut whose faces never come within dhat relaxes exactly as without contact.
        V0 = np.asarray(x0, float)
        keep = ~np.isin(walls.tri, walls.verts[walls.side == 0]).any(axis=1)
        for _ in range(len(keep) + 1):
            self._build(walls, keep, V0)
            if not self.n_pairs:
                break
            c = ipctk.NormalCollisions()
            c.build(self.mesh, self._V(V0), self.dhat, 0.0, self.broad)
            near = {int(self.verts[v]) for k in range(len(c))
                    for v in c[k].vertex_ids(self.mesh.edges, self.mesh.faces) if v >= 0}
            if not near:
                break
            keep &= ~np.isin(walls.tri, list(near)).any(axis=1)
        self.removed = int((~keep).sum())   # wall triangles left out near the apex
        self._rz = np.stack([np.hypot(V0[self.verts, 0], V0[self.verts, 1]), V0[self.verts, 2]], axis=1)
        self.potential = ipctk.BarrierPotential(self.dhat, self.kappa / self.ell ** 2)
        self._secant = None   # the potential of hessian(curvature="secant"), built on first use
        self._cache = []
        if self.n_pairs and ipctk.has_intersections(self.mesh, self._V(V0)):
            raise ValueError("contact: the walls of the cut faces intersect in the initial mesh")
        d0 = self.distances(x0)
        if np.any(d0[np.isfinite(d0)] <= 0):
            raise ValueError("contact: a face point lies on the opposite wall in the initial mesh")

    def _build(self, walls, keep, x0):
        """The ipctk collision mesh of the kept wall triangles (their vertices; pairs within one
        wall filtered out by a compiled filter -- a python one would need the GIL inside
        ipctk's threads)."""
        ipctk = self._ipc
        tri = walls.tri[keep]
        self.verts = np.unique(tri)
        self.side = walls.side[np.searchsorted(walls.verts, self.verts)]
        local = np.full(self.n, -1, np.int64)
        local[self.verts] = np.arange(len(self.verts))
        self.faces = local[tri].astype(np.int32).reshape(-1, 3)
        self._cache = []
        if not len(tri):
            self.mesh, self.edges = None, np.zeros((0, 2), np.int32)
            return
        e = np.sort(np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]], self.faces[:, [2, 0]]]), axis=1)
        self.edges = np.unique(e, axis=0).astype(np.int32).reshape(-1, 2)
        self.mesh = ipctk.CollisionMesh(self._V(x0), np.asfortranarray(self.edges), np.asfortranarray(self.faces))
        self.mesh.can_collide = ipctk.make_vertex_patches_filter(np.where(self.side > 0, 1, 2).astype(np.int32))

    @property
    def n_pairs(self) -> int:
        return len(self.faces)

    @property
    def wall_points(self):
        """Full-mesh ids of the points the barrier acts on (the kept walls' points; none without
        a wall): the Newton solver's wall steps (:func:`umbrella.solve.solvers.relax_newton`)."""
        return self.verts if self.n_pairs else np.zeros(0, np.int64)

    @property
    def wall_faces(self):
        """Which face of the cut each of :attr:`wall_points` is on (-1 or 1): the barrier's pairs
        join points of opposite faces (:func:`umbrella.solve.linalg.without_couplings`)."""
        return self.side if self.n_pairs else np.zeros(0, np.int64)

    def active(self, x):
        """Whether a pair is within ``dhat`` at ``x`` (the barrier acts; its collision set is cached)."""
        return bool(self.n_pairs) and len(self._collisions(x)[1]) > 0

    # -- collision set of a state (kept for the last few states) ------------------
    def _V(self, x):
        return np.asfortranarray(np.asarray(x, float)[self.verts])

    def _collisions(self, x):
        return self._state(x)[:2]

    def _state(self, x):
        """``(V, collisions, memo)`` of state ``x``, kept for the last three states (``memo``: a
        dict of what was computed there, e.g. the energy, which every line-search try
        ``energy_change(x0, x1)`` needs again at ``x0``)."""
        V = self._V(x)
        for entry in self._cache:
            if np.array_equal(entry[0], V):
                return entry
        c = self._ipc.NormalCollisions()
        c.build(self.mesh, V, self.dhat, 0.0, self.broad)
        entry = (V, c, {})
        self._cache = [entry] + self._cache[:2]
        return entry

    # -- energy ---------------------------------------------------------------
    def energy(self, x):
        if not self.n_pairs:
            return 0.0
        V, c, memo = self._state(x)
        if "energy" not in memo:
            if len(c) and c.compute_minimum_distance(self.mesh, V) <= 0.0:
                memo["energy"] = float("inf")
            else:
                memo["energy"] = float(self.potential(c, self.mesh, V))
        return memo["energy"]

    def energy_change(self, x0, x1):
        return self.energy(x1) - self.energy(x0)

    def gradient(self, x):
        g = np.zeros((self.n, 3))
        if not self.n_pairs:
            return g
        V, c = self._collisions(x)
        if len(c):
            g[self.verts] = np.asarray(self.potential.gradient(c, self.mesh, V)).reshape(-1, 3)
        return g

    curvatures = ("clamped", "exact", "secant")   # what hessian(curvature=...) takes

    def hessian(self, x, projected=False, curvature="clamped"):
        """The matrix the Newton solver takes for the barrier (3n x 3n).

        ``curvature``:

        * ``"clamped"`` (default, whatever ``projected`` says): the Hessian with each pair's
          block clamped to positive semi-definite (projected Newton on the contact, as in IPC:
          the exact Hessian is indefinite near edge-edge and point-edge contact, which would
          send every step to the fully projected Hessian);
        * ``"exact"``: ipctk's exact Hessian (:meth:`exact_hessian`), for the last steps, where
          the clamped blocks converge only linearly;
        * ``"secant"``: each pair's curvature along its distance gradient is not the barrier's
          second derivative at its squared distance ``s`` but the secant slope of the barrier's
          first derivative between ``s`` and ``s / SECANT_RATIO**2`` (the gap halved), blocks
          clamped.  The barrier's force grows convexly as a gap closes, so the secant exceeds
          the tangent: the Newton model sees the wall stiffen over the approach, and a step
          aims a closing pair at the wall instead of through it.  The solver uses it after a
          step the CCD capped (:func:`umbrella.solve.solvers.relax_newton`); the gradient is
          the energy's own, so the minimum is the same.
        """
        ipc = self._ipc
        if curvature == "exact":
            return self._hessian(x, ipc.PSDProjectionMethod.NONE)
        if curvature == "secant":
            return self._hessian(x, ipc.PSDProjectionMethod.CLAMP, self._secant_potential())
        if curvature != "clamped":
            raise ValueError(f"contact: curvature must be one of {self.curvatures}, got {curvature!r}")
        return self._hessian(x, ipc.PSDProjectionMethod.CLAMP)

    def exact_hessian(self, x):
        """ipctk's exact Hessian of the barrier energy (3n x 3n)."""
        return self.hessian(x, curvature="exact")

    def _secant_potential(self):
        if self._secant is None:
            # the python barrier object is kept with its potential: ipctk holds only its C++ part
            barrier = _secant_barrier(self._ipc, SECANT_RATIO)
            self._secant = (barrier, self._ipc.BarrierPotential(barrier, self.dhat, self.kappa / self.ell ** 2))
        return self._secant[1]

    def _hessian(self, x, how, potential=None):
        N3 = 3 * self.n
        if not self.n_pairs:
            return sp.csr_matrix((N3, N3))
        V, c = self._collisions(x)
        if not len(c):
            return sp.csr_matrix((N3, N3))
        Hc = (potential or self.potential).hessian(c, self.mesh, V, how).tocoo()
        dof = point_dofs(self.verts)
        return sp.csr_matrix((Hc.data, (dof[Hc.row], dof[Hc.col])), shape=(N3, N3))

    def hessian_on(self, x, points, projected=False):
        """The clamped Hessian's block on ``points`` (sorted ids, 3m x 3m; ``projected`` changes
        nothing: the pair blocks are clamped either way): ipctk's own matrix on the wall's points
        when ``points`` are they (the Newton solver's wall steps), else the full one's block."""
        points = np.asarray(points, np.int64)
        m3 = 3 * len(points)
        if not self.n_pairs or not np.array_equal(points, self.verts):
            dof = point_dofs(points)
            return self.hessian(x)[dof][:, dof]
        V, c = self._collisions(x)
        if not len(c):
            return sp.csr_matrix((m3, m3))
        return sp.csr_matrix(self.potential.hessian(c, self.mesh, V, self._ipc.PSDProjectionMethod.CLAMP))

    def pair_graph(self, width=None):
        """The pairs of points the barrier's Hessian is expected to couple (n x n boolean CSR):
        every two points of the kept walls whose initial meridional positions ``(r, z)`` lie
        within ``width`` mean spring lengths (default :data:`RESERVE_WIDTH`) of each other --
        the two faces of a cut close by turning about the axis, so a point meets the opposite
        wall near its own ``(r, z)``; ``width=inf``: all of them.  The Newton solver's
        re-analysis reserves it, so the Cholesky's pattern stays fixed as pairs come and go
        (:class:`umbrella.solve.linalg.ShiftedFactoriser`; a pair outside it costs one more analysis,
        not a wrong answer)."""
        w = (RESERVE_WIDTH if width is None else width) * self.ell
        v = self.verts
        i, j = np.triu_indices(len(v))
        near = np.hypot(*(self._rz[i] - self._rz[j]).T) <= w
        r, c = v[i[near]], v[j[near]]
        G = sp.csr_matrix((np.ones(len(r), bool), (r, c)), shape=(self.n, self.n))
        return (G + G.T).tocsr()

    # -- continuous collision detection ------------------------------------------
    def max_step(self, x, d):
        """Largest fraction ``t`` in [0, 1] of the step ``d`` whose straight path is collision
        free (conservative; 1 when nothing is hit).

        The CCD runs in units of ``ell``.  ipctk's Tight-Inclusion CCD stops each pair at a
        separation of at least ``min(0.2 x its initial distance, 1e-4)``, that 1e-4 in the
        coordinates' own units (an ipctk constant).  In the mesh's units (R ~ 208, ell ~ 18 at
        2,000 points per surface) that let a capped step press a pair to ~5e-6 ell, 30x closer
        than its equilibrium gap at d̂ 1/32, and ~5 Newton steps then went into backing it out
        (each only doubles a gap).  In units of ``ell`` the floor is 1e-4 ell, whatever the
        mesh's units."""
        if not self.n_pairs:
            return 1.0
        V0 = np.asfortranarray(self._V(x) / self.ell)
        V1 = np.asfortranarray(V0 + np.asarray(d, float)[self.verts] / self.ell)
        return float(self._ipc.compute_collision_free_stepsize(self.mesh, V0, V1, 0.0, self.broad, self.ccd))

    # -- diagnostics ------------------------------------------------------------------
    def distances(self, x):
        """Distance of each full-mesh point to the opposite wall (:meth:`Walls.distances`)."""
        return self.walls.distances(x)


def _secant_barrier(ipctk, ratio):
    """IPC's clamped log barrier whose second derivative at ``s`` is the secant slope of its first
    derivative between ``s`` and ``s / ratio**2`` (value and first derivative its own)."""

    class SecantBarrier(ipctk.Barrier):
        def __init__(self):
            super().__init__()
            self.base, self.r = ipctk.ClampedLogBarrier(), 1.0 / ratio ** 2

        def __call__(self, s, shat):
            return self.base(s, shat)

        def first_derivative(self, s, shat):
            return self.base.first_derivative(s, shat)

        def second_derivative(self, s, shat):
            st = s * self.r
            return (self.base.first_derivative(s, shat) - self.base.first_derivative(st, shat)) / (s - st)

        def units(self, shat):
            return self.base.units(shat)

    return SecantBarrier()


def contact_state(term, x):
    """What the contact does at state ``x`` (for outputs and figures).

    ``term``: the contact term of a model (:class:`BarrierContact`, or the
    penalty :class:`umbrella.model.effects.Contact`); ``x`` (n,3) positions.
    Returns a dict of

    * ``force`` (n,3) float: the contact force on each point, minus the
      gradient of the contact energy (0 on points the contact does not touch);
    * ``in_contact`` (n,) bool: the point is closer than the activation
      distance ``dhat`` (penalty: its range ``delta``) to the opposite wall;
    * ``distance`` (n,) float: each face point's distance to the opposite wall
      (the strip between the opposite face's outer and inner cut-edge curves),
      inf for points off the faces and for the apex points.

    The distance is measured the same way for both methods (the walls of
    :func:`walls`), so the two can be compared.
    """
    x = np.asarray(x, float)
    force = -np.asarray(term.gradient(x), float)
    wall = term.walls if isinstance(term, BarrierContact) else getattr(term, "walls", None)
    if wall is None:
        raise ValueError("contact_state: the penalty term has no walls (build it with contact_term)")
    dist = wall.distances(x)
    reach = term.dhat if isinstance(term, BarrierContact) else term.delta
    return dict(force=force, in_contact=dist < reach, distance=dist)


def barrier_term(mesh, springs_term, distance=0.03125, stiffness=1.0, R=None):
    """The :class:`BarrierContact` of a cut mesh: ``dhat = distance * ell``, ``kappa = stiffness``."""

    if not distance > 0 or not stiffness > 0:
        raise ValueError(f"contact: distance and stiffness must be > 0, got {distance}, {stiffness}")
    x0 = initial_positions(mesh)
    ell = float(np.mean(springs_term.lengths(x0))) if len(springs_term.i) else 1.0
    return BarrierContact(Walls.of(mesh, R), x0, float(distance) * ell, float(stiffness), ell)
