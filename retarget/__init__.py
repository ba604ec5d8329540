"""retarget: content-aware image retargeting with conformal maps of regular polygon meshes.

The public API; see the README for a tour. Points are complex ``x + iy`` in pixel units,
y down; images are ``(rows, cols[, channels])`` arrays. Functions named like their
module (``energy``, ``render``) are not re-exported here, so that ``retarget.energy`` and
``retarget.render`` stay the modules.
"""

import os as _os
from importlib import import_module as _import_module
from importlib.util import find_spec as _find_spec

# The renderer's numba kernels (OpenMP threads) and OpenCV (its own pthread pool) take
# turns on the same cores. OpenMP's default of spinning after a parallel region keeps
# those cores busy while the cv2.remap that follows runs (1 MP: 5.8 -> 3.4 ms median with
# passive waiting), so wait passively unless the caller chose a policy. libgomp reads it
# when numba first loads it, at the first render, after this import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

#: Where each public name lives; imported on first use (PEP 562), as scikit-image does,
#: so that ``import retarget.cli`` (a batch's parent process, the service's settings)
#: does not pay for scipy and the whole library before it needs them.
_LOCATIONS = {
    "Constraints": "constraints",
    "fixed_boundary": "constraints",
    "point_constraints": "constraints",
    "sliding_boundary": "constraints",
    "stretched_boundary": "constraints",
    "vertex_constraints": "constraints",
    "FAMILIES": "coordinates",
    "barycentric_coordinates": "coordinates",
    "gamma_coordinates": "coordinates",
    "regular_polygon": "coordinates",
    "signed_area": "coordinates",
    "conformal_matrix": "element",
    "deform_polygon": "element",
    "polygon_conformal_matrix": "element",
    "spectral_matrix": "element",
    "spectrum": "element",
    "conformal_energy_matrix": "energy",
    "face_distortion": "energy",
    "face_rotations": "energy",
    "rotation_energy_matrix": "energy",
    "face_weights": "importance",
    "importance_map": "importance",
    "Retargeter": "interactive",
    "InversionResult": "invert",
    "invert_barycentric": "invert",
    "MESH_KINDS": "mesh",
    "Mesh": "mesh",
    "locate": "mesh",
    "mesh_with_vertex_count": "mesh",
    "regular_mesh": "mesh",
    "RetargetResult": "pipeline",
    "retarget": "pipeline",
    "RenderResult": "render",
    "draw_mesh": "render",
    "ConformalSolver": "solve",
    "solve_conformal": "solve",
}


def __getattr__(name: str) -> object:
    """Import a public name, or a submodule (``retarget.render``), on first use."""
    module = _LOCATIONS.get(name)
    if module is None:
        if name.startswith("_") or not _is_submodule(name):
            raise AttributeError(f"module 'retarget' has no attribute {name!r}")
        return _import_module(f"retarget.{name}")
    value = getattr(_import_module(f"retarget.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


def _is_submodule(name: str) -> bool:
    return _find_spec(f"retarget.{name}") is not None


__all__ = sorted(_LOCATIONS)  # the public names are the keys above
__version__ = "0.1.0"
