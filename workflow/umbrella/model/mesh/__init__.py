"""Simulation mesh: point sampling, triangulation with defect repair, cuts, springs.

Pipeline (Methods, "Point sampling and mesh generation"):

1. :func:`sample_surface` -- points i.i.d. uniform by area on each surface of
   revolution (independent, reproducible streams per replicate from
   :func:`replicate_seeds`).
2. :func:`triangulate` -- each surface separately, by Open3D's ball pivoting
   (as in the paper) or by a Delaunay triangulation of a planar
   parametrisation.  Ball pivoting leaves holes and non-manifold spots, so
   every triangulation is checked (:func:`check_disc`) and repaired: each
   surface must be one connected, manifold, consistently oriented disc whose
   single boundary loop is the rim (:func:`repair_disc`).
3. :func:`build_base_mesh` -- both surfaces, uncut.
4. :func:`apply_cut` -- removes the points of the cut-away wedge
   (:mod:`umbrella.model.cuts`) *after* triangulation, with their triangles, and
   builds the springs: triangle edges on each surface plus cross springs from
   every point to its nearest points on the other surface.

Open3D is imported only inside :func:`triangulate`, so importing this module
(e.g. to read meshes in a relaxation job) never loads it.

Planar parametrisation
----------------------
Each surface is a topological disc with the apex at its centre.  The map
``P(x) = s(z) (cos theta, sin theta)``, with ``s`` the meridian arc length
from the apex (:meth:`Profile.arc_from_apex`), sends it smoothly and
one-to-one onto the disc ``|P| <= s(0)`` (geodesic polar coordinates about
the apex).  Counter-clockwise triangles in that plane have outward normals
(``surface_normals`` direction) on the surface.  Hole filling and the
Delaunay method work in this plane.
"""

from __future__ import annotations

from umbrella.model.mesh.topology import MeshError, assert_disc, boundary_loops, check_disc  # noqa: F401
from umbrella.model.mesh.sampling import plane_coords, replicate_seeds, sample_surface  # noqa: F401
from umbrella.model.mesh.triangulate import (  # noqa: F401
    BPA_RADII, MAX_FOLD_RINGS, METHODS, repair_disc, triangulate
)
from umbrella.model.mesh.base import RIM_Z_MAX, build_base_mesh  # noqa: F401
from umbrella.model.mesh.exact import (  # noqa: F401
    CUT_FACES, EDGE_CLEARANCE, EDGE_SPACING, EXACT_MIN_ANGLE_DEG, apply_exact_cut, face_points,
    sample_face, surface_spacing, triangle_quality
)
from umbrella.model.mesh.cut import apply_cut  # noqa: F401
