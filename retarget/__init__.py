"""retarget: content-aware image retargeting with conformal maps of regular polygon meshes.

The public API; see the README for a tour. Points are complex ``x + iy`` in pixel units,
y down; images are ``(rows, cols[, channels])`` arrays. Functions named like their
module (``energy``, ``render``) are not re-exported here, so that ``retarget.energy`` and
``retarget.render`` stay the modules.
"""

import os as _os

# The renderer's numba kernels (OpenMP threads) and OpenCV (its own pthread pool) take
# turns on the same cores. OpenMP's default of spinning after a parallel region keeps
# those cores busy while the cv2.remap that follows runs (1 MP: 5.8 -> 3.4 ms median with
# passive waiting), so wait passively unless the caller chose a policy. libgomp reads it
# when numba first loads it, at the first render, after this import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from retarget.constraints import (
    Constraints,
    fixed_boundary,
    point_constraints,
    sliding_boundary,
    stretched_boundary,
    vertex_constraints,
)
from retarget.coordinates import (
    FAMILIES,
    barycentric_coordinates,
    gamma_coordinates,
    regular_polygon,
    signed_area,
)
from retarget.element import (
    conformal_matrix,
    deform_polygon,
    polygon_conformal_matrix,
    spectral_matrix,
    spectrum,
)
from retarget.energy import conformal_energy_matrix, face_distortion
from retarget.importance import face_weights, importance_map
from retarget.interactive import Retargeter
from retarget.invert import InversionResult, invert_barycentric
from retarget.mesh import MESH_KINDS, Mesh, locate, mesh_with_vertex_count, regular_mesh
from retarget.pipeline import RetargetResult, retarget
from retarget.render import RenderResult, draw_mesh
from retarget.solve import ConformalSolver, solve_conformal

__all__ = [
    "FAMILIES",
    "MESH_KINDS",
    "ConformalSolver",
    "Constraints",
    "InversionResult",
    "Mesh",
    "RenderResult",
    "RetargetResult",
    "Retargeter",
    "barycentric_coordinates",
    "conformal_energy_matrix",
    "conformal_matrix",
    "deform_polygon",
    "draw_mesh",
    "face_distortion",
    "face_weights",
    "fixed_boundary",
    "gamma_coordinates",
    "importance_map",
    "invert_barycentric",
    "locate",
    "mesh_with_vertex_count",
    "point_constraints",
    "polygon_conformal_matrix",
    "regular_mesh",
    "regular_polygon",
    "retarget",
    "signed_area",
    "sliding_boundary",
    "solve_conformal",
    "spectral_matrix",
    "spectrum",
    "stretched_boundary",
    "vertex_constraints",
]
__version__ = "0.1.0"
