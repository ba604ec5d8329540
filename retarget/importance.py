"""Importance of every part of an image, and the per-face weights it induces (§5.3).

The map says where distortion would be noticed: salient objects, strong edges, faces, or
whatever the caller marks. The retargeting energy weights each mesh face by the mean
importance over its part inside the image (after :func:`dilated_by_cell`, so thin parts
of objects stay stiff), mapped to a positive weight
``floor + (1 - floor) * importance ** gamma``.

The ``"auto"`` map is led by salient objects (:func:`_objects`: the minimum barrier
distance from the image border in colour and texture strength, which leaves background
texture of any contrast low);
colour contrast, edges and fine-grained saliency add detail near those objects only, and
detected faces are protected on top. The blend before it, which fires on every blade of
grass, is kept as ``"classic"``.

Maps are computed at a reduced working resolution (at most ``max_side`` pixels on the long
side, 512 by default): spectral residual saliency works on a 64 x 64 spectrum anyway, and
faces and edges at that scale are what a mesh cell of a few dozen pixels can resolve. A 12
megapixel photo thus pays for a quarter-megapixel analysis.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import os
import re
import threading
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._lru import LockedLRU
from retarget._validate import check_integer
from retarget.images import check_image

__all__ = [
    "ANALYSIS_SIDE",
    "CLASSIC_METHOD",
    "DEFAULT_FLOOR",
    "DEFAULT_GAMMA",
    "DEFAULT_METHOD",
    "EDGE_SCALE",
    "FLOOR_EXPONENT",
    "IMPORTANCE_METHODS",
    "MIN_FLOOR",
    "NAMED_METHODS",
    "PROTECT_WEIGHT",
    "ImportanceLayers",
    "combine_user_map",
    "dilated_by_cell",
    "face_weights",
    "fine_grained_saliency",
    "importance_at",
    "importance_layers",
    "importance_map",
    "map_pixel_faces",
    "mean_importance_per_face",
    "parse_importance_method",
    "reads_image",
    "squeeze_floor",
    "working_image",
    "working_shape",
]

IMPORTANCE_METHODS: tuple[str, ...] = (
    "spectral_residual", "fine_grained", "contrast", "edges", "objects", "faces",
)

#: Methods by name besides the cues: the default blend, the blend before it, nothing.
NAMED_METHODS: tuple[str, ...] = ("auto", "classic", "none")
#: The ``"auto"`` combination: weights of the blended cues, faces protected on top.
#: Salient objects lead; contrast, edges and fine-grained saliency count near them only
#: (see :func:`importance_map`). Chosen on ``bench/objects.py`` and ``bench/quality.py``.
DEFAULT_METHOD: Mapping[str, float] = {
    "objects": 0.7, "contrast": 0.15, "edges": 0.1, "fine_grained": 0.05, "faces": 1.0,
}
#: The ``"classic"`` combination, ``"auto"`` until salient objects were a cue: colour
#: contrast, edges and fine-grained saliency. It fires on background texture.
CLASSIC_METHOD: Mapping[str, float] = {
    "contrast": 0.5, "edges": 0.3, "fine_grained": 0.2, "faces": 1.0,
}
#: Saliency and edge cues are computed on a copy at most this large: mesh cells span
#: about 1/32 of the shorter side, several analysis pixels.
ANALYSIS_SIDE = 256
#: Blurred Sobel magnitude counted as a full-strength edge at least (gray levels x 4):
#: keeps sensor noise on a plain background from being stretched to importance 1.
EDGE_SCALE = 100.0
#: Weight of the least important face relative to the most important one.
DEFAULT_FLOOR = 0.02
#: Lowest floor of ``floor="auto"`` (:func:`squeeze_floor`), reached at a squeeze of 1.32.
#: 0.002 kept the scenes of bench/objects.py a little rounder still, but doubled the
#: fold-over rounds on photos and left the renderer a pixel it could not invert.
MIN_FLOOR = 0.005
#: How fast the ``"auto"`` floor falls with the squeeze (measured on bench/objects.py:
#: exponents 3 and 5 against fixed floors of 0.02, 0.01, 0.005 and 0.002).
FLOOR_EXPONENT = 5.0
#: Exponent on the importance before the floor is applied.
DEFAULT_GAMMA = 2.0
#: Weight of a fully protected cell (faces, the user's protect mask), against at most 1
#: for automatic importance.
PROTECT_WEIGHT = 8.0

FloatMap = NDArray[np.float32]


def importance_map(
    image: ArrayLike,
    method: str | Mapping[str, float] = "auto",
    *,
    user_map: ArrayLike | None = None,
    protect_mask: ArrayLike | None = None,
    mode: Literal["add", "replace"] = "add",
    max_side: int | None = 512,
) -> FloatMap:
    """Importance of each pixel, in [0, 1].

    Parameters
    ----------
    image : (rows, cols) or (rows, cols, 3 | 4) array
        uint8, uint16 or float32 (in [0, 1]); RGB channel order. Alpha is ignored.
    method : str or mapping
        ``"auto"`` (:data:`DEFAULT_METHOD`), ``"classic"`` (:data:`CLASSIC_METHOD`, the
        ``"auto"`` of earlier versions), ``"none"`` (uniform zero, for a user map
        alone), one of :data:`IMPORTANCE_METHODS`, or a mapping from those names to
        non-negative weights. Saliency and edge cues are blended by their weights; when
        ``objects`` is among them, the others count only near salient objects.
        ``faces`` is a protection: detected faces are raised to at least their weight.
    user_map : (r, c) array, optional
        An importance image of any size (resized to the image), finite, scaled to [0, 1]
        by its maximum if it exceeds 1. Uint8 maps are divided by 255.
    protect_mask : (r, c) array, optional
        Non-zero where the image must be protected (importance 1); resized by nearest
        neighbour.
    mode : {"add", "replace"}
        ``"add"`` takes the pixelwise maximum of the automatic map and the user's;
        ``"replace"`` uses only the user's (``user_map`` and/or ``protect_mask``).
    max_side : int or None
        Work at most at this many pixels on the long side, then resize up; ``None``
        works at full resolution.

    Returns
    -------
    importance : (rows, cols) float32 array
        In [0, 1], the image's size.
    """
    array = check_image(image)
    small, _ = working_image(array, max_side)
    importance = importance_at(small, method, user_map=user_map, protect_mask=protect_mask,
                               mode=mode)
    if importance.shape != array.shape[:2]:
        importance = cv2.resize(importance, (array.shape[1], array.shape[0]),
                                interpolation=cv2.INTER_LINEAR)
    return np.clip(importance, 0.0, 1.0)


def importance_at(
    image: NDArray,
    method: str | Mapping[str, float] = "auto",
    *,
    user_map: ArrayLike | None = None,
    protect_mask: ArrayLike | None = None,
    mode: Literal["add", "replace"] = "add",
) -> FloatMap:
    """Importance computed at the resolution of ``image`` (see :func:`importance_map`)."""
    return importance_layers(
        image, method, user_map=user_map, protect_mask=protect_mask, mode=mode
    ).importance


@dataclass(frozen=True, eq=False)
class ImportanceLayers:
    """The importance map and, separately, what must be protected.

    Attributes
    ----------
    importance : (r, c) float32 array
        In [0, 1]: everything combined (what :func:`importance_map` returns).
    protected : (r, c) float32 array
        1 on detected faces and the user's protect mask, 0 elsewhere. The pipeline gives
        protected cells a weight above any automatic importance.
    """

    importance: FloatMap
    protected: FloatMap


def importance_layers(
    image: NDArray,
    method: str | Mapping[str, float] = "auto",
    *,
    user_map: ArrayLike | None = None,
    protect_mask: ArrayLike | None = None,
    mode: Literal["add", "replace"] = "add",
    threads: int | None = 1,
) -> ImportanceLayers:
    """Importance and protection at the resolution of ``image`` (see :func:`importance_map`).

    ``threads``: None or more than 1 runs the face detector in a thread of its own while
    the other cues are computed (OpenCV releases the GIL in both); 1 runs them in turn.
    The result is the same either way.
    """
    weights = _method_weights(method)
    threads = check_integer(threads, "threads", optional=True)  # >= 1 or None
    if mode not in ("add", "replace"):
        raise ValueError(f"mode must be 'add' or 'replace', got {mode!r}")
    if mode == "replace" and user_map is None and protect_mask is None:
        raise ValueError("mode='replace' needs a user_map or a protect_mask")
    shape = image.shape[:2]
    protected = np.zeros(shape, dtype=np.float32)
    if not reads_image(weights, mode):
        automatic = np.zeros(shape, dtype=np.float32)
    else:
        automatic, faces = _automatic(image, weights, concurrent=threads != 1)
        protected = np.maximum(protected, faces)
    combined = combine_user_map(automatic, user_map=user_map, protect_mask=protect_mask,
                                mode=mode)
    if protect_mask is not None:
        protected = np.maximum(protected, combine_user_map(
            np.zeros(shape, np.float32), protect_mask=protect_mask, mode="replace"))
    return ImportanceLayers(importance=combined, protected=protected)


def reads_image(method: str | Mapping[str, float] = "auto",
                mode: Literal["add", "replace"] = "add") -> bool:
    """Whether :func:`importance_layers` reads the image's pixels for this method and
    mode, or only its shape (no cue weighted, or ``mode="replace"``: the user's maps
    alone). A caller may then skip making the image it would pass."""
    return mode != "replace" and any(w > 0 for w in _method_weights(method).values())


def combine_user_map(
    automatic: FloatMap,
    *,
    user_map: ArrayLike | None = None,
    protect_mask: ArrayLike | None = None,
    mode: Literal["add", "replace"] = "add",
) -> FloatMap:
    """Merge a user importance map and protect mask into an automatic map of any size."""
    result = automatic.astype(np.float32, copy=True)
    if mode == "replace":
        result[:] = 0.0
    shape = result.shape
    if user_map is not None:
        user = _validate_user_map(user_map, "user_map")
        if user.max() > 1.0:
            user = user / user.max()
        user = cv2.resize(user, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
        result = np.maximum(result, np.clip(user, 0.0, 1.0))
    if protect_mask is not None:
        mask = _validate_user_map(protect_mask, "protect_mask") > 0
        mask = cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]),
                          interpolation=cv2.INTER_NEAREST).astype(bool)
        result[mask] = 1.0
    return result


def map_pixel_faces(mesh, shape: tuple[int, int]) -> NDArray[np.intp]:
    """The face holding each pixel centre of a ``shape`` map over the mesh's image.

    Parameters
    ----------
    mesh : Mesh
        In the image's pixel coordinates: its rectangle ``mesh.origin + [0, mesh.width]
        x [0, mesh.height]`` (``origin`` 0 but for a cropped result's mesh).
    shape : (rows, cols)
        Size of an importance map covering the same image rectangle.

    Returns
    -------
    faces : (rows * cols,) int array, read-only
        Face index per map pixel (row-major), -1 where no face holds it. It depends on the
        geometry only, so it can be computed before the map (see
        :func:`mean_importance_per_face`). The last few are kept by a digest of the
        mesh and the shape: locating a 256 x 192 map took 6 ms, paid again by every crop
        candidate's score (:func:`retarget.pipeline.retarget`) for the map its own solve
        had located.
    """
    from retarget.mesh import locate

    rows, cols = (int(v) for v in shape)
    if rows < 1 or cols < 1:
        raise ValueError(f"shape must be a positive (rows, cols), got {shape!r}")
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.complex128)
    faces = np.ascontiguousarray(mesh.faces)
    digest = hashlib.blake2b(vertices, digest_size=16)
    digest.update(faces)
    key = (digest.digest(), faces.shape, faces.dtype.str, float(mesh.width),
           float(mesh.height), complex(mesh.origin), rows, cols)
    known = _PIXEL_FACES.get(key)
    if known is not None:
        return known
    corner = complex(mesh.origin)
    x = corner.real + (np.arange(cols) + 0.5) * (mesh.width / cols)
    y = corner.imag + (np.arange(rows) + 0.5) * (mesh.height / rows)
    located = locate(mesh, (x[None, :] + 1j * y[:, None]).ravel())
    located.flags.writeable = False
    _PIXEL_FACES.put(key, located)
    return located


#: Located maps :func:`map_pixel_faces` keeps.
PIXEL_FACES_CACHE_SIZE = 16
_PIXEL_FACES: LockedLRU[NDArray[np.intp]] = LockedLRU(PIXEL_FACES_CACHE_SIZE)


def mean_importance_per_face(mesh, importance: ArrayLike,
                             pixel_faces: NDArray[np.intp] | None = None
                             ) -> NDArray[np.float64]:
    """Mean importance over each face's part inside the image, without a loop over faces.

    Parameters
    ----------
    mesh : Mesh
        In the image's pixel coordinates (its rectangle, as :func:`map_pixel_faces`).
    importance : (r, c) array
        The importance map at any resolution covering the same image rectangle; map
        pixel centres are mapped onto the image, located in the mesh in O(1) each and
        averaged per face with ``bincount``.
    pixel_faces : (r * c,) int array, optional
        :func:`map_pixel_faces` of this mesh and map size, if already known.

    Returns
    -------
    mean : (F,) float array
        Faces that no map pixel centre falls in (slivers at the border) take the
        importance at their inside part's nearest map pixel.
    """
    imp = np.asarray(importance, dtype=np.float64)
    if imp.ndim != 2 or imp.size == 0:
        raise ValueError(f"importance must be a non-empty 2-D map, got shape {imp.shape}")
    rows, cols = imp.shape
    if pixel_faces is None:
        pixel_faces = map_pixel_faces(mesh, (rows, cols))
    face = np.asarray(pixel_faces)
    if face.shape != (imp.size,):
        raise ValueError(f"pixel_faces must have shape ({imp.size},) like the map, "
                         f"got {face.shape}")
    sx, sy = mesh.width / cols, mesh.height / rows
    found = face >= 0
    count = np.bincount(face[found], minlength=mesh.faces.shape[0])
    total = np.bincount(face[found], weights=imp.ravel()[found], minlength=mesh.faces.shape[0])
    mean = np.divide(total, count, out=np.zeros_like(total), where=count > 0)
    empty = np.flatnonzero(count == 0)
    if empty.size:
        centre = mesh.vertices[mesh.faces[empty]].mean(axis=1) - complex(mesh.origin)
        c = np.clip(np.floor(centre.real / sx).astype(np.intp), 0, cols - 1)
        r = np.clip(np.floor(centre.imag / sy).astype(np.intp), 0, rows - 1)
        mean[empty] = imp[r, c]
    return mean


def dilated_by_cell(importance: ArrayLike, cell_pixels: float,
                    radius: float = 0.5) -> FloatMap:
    """The importance map dilated (grey maximum) over a disk of ``radius`` cells.

    A face's weight is the mean importance over it; for a face half inside an object
    that is half the object's, so thin parts (legs, poles, tails) would bend. Dilating
    the map by about half a cell first gives every face that an object reaches the
    object's importance, while a face in the background a cell away keeps its own.

    Parameters
    ----------
    importance : (r, c) array
        The importance map.
    cell_pixels : float
        A mesh cell's edge in map pixels (positive).
    radius : float
        Non-negative, in cells; 0 returns the map unchanged (as float32).

    Returns
    -------
    dilated : (r, c) float32 array
    """
    imp = np.asarray(importance, dtype=np.float32)
    if imp.ndim != 2 or imp.size == 0:
        raise ValueError(f"importance must be a non-empty 2-D map, got shape {imp.shape}")
    if not (np.isfinite(cell_pixels) and cell_pixels > 0):
        raise ValueError(f"cell_pixels must be a positive number, got {cell_pixels!r}")
    if not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"radius must be a non-negative number of cells, got {radius!r}")
    pixels = round(radius * cell_pixels)
    if pixels < 1:
        return imp.copy()
    return _disk_dilated(imp, pixels)


def face_weights(
    importance: ArrayLike, *, floor: float = DEFAULT_FLOOR, gamma: float = DEFAULT_GAMMA
) -> NDArray[np.float64]:
    """Positive energy weights ``floor + (1 - floor) * importance ** gamma``.

    Parameters
    ----------
    importance : (F,) array
        Per-face importance in [0, 1] (values outside are clipped).
    floor : float
        In (0, 1]: the weight of an unimportant face; 1 gives uniform weights.
    gamma : float
        Positive; above 1 concentrates the weight on the most important faces.

    Returns
    -------
    weights : (F,) float array
        In [floor, 1].
    """
    if not (isinstance(floor, int | float) and 0 < floor <= 1):
        raise ValueError(f"floor must be in (0, 1], got {floor!r}")
    if not (isinstance(gamma, int | float) and np.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be a positive number, got {gamma!r}")
    imp = np.clip(np.asarray(importance, dtype=np.float64), 0.0, 1.0)
    if not np.all(np.isfinite(imp)):
        raise ValueError("importance must be finite")
    return floor + (1.0 - floor) * imp**gamma


def squeeze_floor(scale_x: float, scale_y: float) -> float:
    """The weight floor of ``floor="auto"``: lower the more the aspect ratio changes.

    ``DEFAULT_FLOOR / squeeze ** FLOOR_EXPONENT``, clipped to ``[MIN_FLOOR,
    DEFAULT_FLOOR]``, where ``squeeze = max(sx, sy) / min(sx, sy)`` is how much the two
    axes are scaled against each other. The unimportant cells must absorb the whole
    change of proportions: at 4:3 -> 1:1 a floor of 0.02 leaves them stiff enough that
    objects give way (two disks over brick changed by 1.07 in ``bench/objects.py``, the
    single objects by up to 1.02), at 0.005 by 1.03 and 1.006; at 16:9 -> 1:1 by 1.16
    and 1.03 at 0.02, 1.08 and 1.02 at 0.005. A floor below :data:`MIN_FLOOR` shrinks
    objects (the energy does not penalise uniform scaling) and folds more cells.

    Parameters
    ----------
    scale_x, scale_y : float
        Output over input width, and height (positive).

    Returns
    -------
    floor : float
        In ``[MIN_FLOOR, DEFAULT_FLOOR]``; :data:`DEFAULT_FLOOR` when the proportions do
        not change.
    """
    for name, value in (("scale_x", scale_x), ("scale_y", scale_y)):
        if isinstance(value, bool) or not (isinstance(value, int | float | np.number)
                                           and np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    squeeze = max(scale_x, scale_y) / min(scale_x, scale_y)
    return float(np.clip(DEFAULT_FLOOR / squeeze**FLOOR_EXPONENT, MIN_FLOOR, DEFAULT_FLOOR))


def working_shape(shape: tuple[int, ...], max_side: int | None) -> tuple[int, int]:
    """``(rows, cols)`` of :func:`working_image` for an image of ``shape``, without it."""
    rows, cols = (int(v) for v in shape[:2])
    if max_side is None:
        return rows, cols
    max_side = check_integer(max_side, "max_side", minimum=16)
    factor = max(rows, cols) / max_side
    if factor <= 1:
        return rows, cols
    return max(1, round(rows / factor)), max(1, round(cols / factor))


def working_image(image: NDArray, max_side: int | None) -> tuple[NDArray, float]:
    """The image shrunk (INTER_AREA) so its long side is at most ``max_side``; and the
    factor from working to full resolution."""
    rows, cols = working_shape(image.shape, max_side)
    if (rows, cols) == image.shape[:2]:
        return image, 1.0
    factor = max(image.shape[:2]) / max_side
    return cv2.resize(image, (cols, rows), interpolation=cv2.INTER_AREA), factor


def parse_importance_method(importance: str) -> str | dict[str, float]:
    """The ``method`` of :func:`importance_map` from its text form.

    The one parser of the syntax the command line and the service take: ``auto``,
    ``classic``, ``none``, a cue name, or a weighted blend of cues such as
    ``contrast:0.7,edges:0.3`` (``=`` may replace ``:``; spaces are ignored).

    Parameters
    ----------
    importance : str
        The text.

    Returns
    -------
    str or dict of str to float
        A method name, or ``{cue: weight}`` with non-negative weights.

    Raises
    ------
    ValueError
        ``importance`` names no method, or a blend term is not ``CUE:WEIGHT`` with a
        known cue and a finite weight >= 0.
    """
    if not isinstance(importance, str):
        raise ValueError(f"importance must be a string, got {type(importance).__name__}")
    names = (*NAMED_METHODS, *IMPORTANCE_METHODS)
    if not re.search(r"[:=,]", importance):
        method = importance.strip()
        if method not in names:
            raise ValueError(f"importance must be one of {', '.join(names)} or a blend like "
                             f"'contrast:0.7,edges:0.3', got {importance!r}")
        return method
    weights: dict[str, float] = {}
    for term in importance.split(","):
        match = re.fullmatch(r"\s*(\w+)\s*[:=]\s*(\S+)\s*", term)
        if not match:
            raise ValueError(f"importance blend terms must be CUE:WEIGHT, got {term!r}")
        name, text = match.groups()
        if name not in IMPORTANCE_METHODS:
            raise ValueError(f"importance blend cues must be in {', '.join(IMPORTANCE_METHODS)}"
                             f", got {name!r}")
        try:
            weight = float(text)
        except ValueError:
            weight = math.nan
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"importance weights must be numbers >= 0, got {term.strip()!r}")
        weights[name] = weight
    return weights


# ---------------------------------------------------------------------------- internals


def _validate_user_map(values: ArrayLike, name: str) -> NDArray[np.float32]:
    array = np.asarray(values)
    if array.ndim == 3 and array.shape[2] in (1, 3, 4):
        array = array[..., :3].mean(axis=2) if array.shape[2] > 1 else array[..., 0]
    if array.ndim != 2 or array.size == 0 or min(array.shape) < 1:
        raise ValueError(f"{name} must be a non-empty 2-D array, got shape {array.shape}")
    if array.dtype == bool:
        array = array.astype(np.float32)
    if not np.issubdtype(array.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got {array.dtype}")
    scale = 255.0 if array.dtype == np.uint8 else 65535.0 if array.dtype == np.uint16 else 1.0
    out = array.astype(np.float32) / np.float32(scale)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must not contain NaN or infinity")
    if out.min() < 0:
        raise ValueError(f"{name} must be non-negative")
    return out


def _method_weights(method: str | Mapping[str, float]) -> dict[str, float]:
    if isinstance(method, str):
        if method == "auto":
            return dict(DEFAULT_METHOD)
        if method == "classic":
            return dict(CLASSIC_METHOD)
        if method == "none":
            return {}
        if method not in IMPORTANCE_METHODS:
            raise ValueError(
                f"method must be 'auto', 'classic', 'none', one of {IMPORTANCE_METHODS} "
                f"or a mapping, "
                f"got {method!r}"
            )
        return {method: 1.0}
    if not isinstance(method, Mapping):
        raise ValueError(f"method must be a string or a mapping, got {type(method).__name__}")
    weights = {}
    for name, weight in method.items():
        if name not in IMPORTANCE_METHODS:
            raise ValueError(f"method keys must be in {IMPORTANCE_METHODS}, got {name!r}")
        if not (isinstance(weight, int | float) and np.isfinite(weight) and weight >= 0):
            raise ValueError(f"method weight of {name!r} must be a non-negative number")
        weights[name] = float(weight)
    return weights


def _automatic(image: NDArray, weights: Mapping[str, float], concurrent: bool = False
               ) -> tuple[FloatMap, FloatMap]:
    """The blended cues with faces raised to their weight, and the face mask alone.

    ``concurrent``: detect the faces in a thread of their own meanwhile. For a 1 MP input
    the cascade took 16 ms on one core and 9 ms on two, the other cues 10 ms on either
    (OpenCV barely spreads them); ``astronaut`` at the 1 MP map's size took 24.6-28.5 ms
    in turn and 20.1-22.7 ms together (least of 15 calls, two rounds).

    With ``objects`` in the blend, the other cues count only near salient objects
    (:func:`_near_objects`): edges and saliency then add the parts of an object whose
    colour the border shares (a saucer on a table of its colour), but not the texture of
    the background, on which they fire as strongly as on the object.
    """
    shape = image.shape[:2]
    small, _ = working_image(image, ANALYSIS_SIDE)
    bgr, gray = _as_bgr_and_gray(small)
    detect_faces = weights.get("faces", 0.0) > 0
    # Faces are detected on the input's gray shrunk, not on the gray of the shrunk input:
    # the two differ by one level on about a seventh of the pixels, enough to change
    # detections (7 of 192 test scenes). They are the same image only when nothing was
    # shrunk.
    face_gray = gray if small is image else None
    with (ThreadPoolExecutor(1, thread_name_prefix="retarget-faces")
          if concurrent and detect_faces else contextlib.nullcontext()) as executor:
        pending = (executor.submit(_faces_of, image, face_gray)
                   if executor is not None else None)
        blend = _blended_cues(bgr, gray, weights)
        faces = np.zeros(shape, dtype=np.float32)
        if detect_faces:
            faces = pending.result() if pending is not None else _faces_of(image, face_gray)
    if blend.shape != shape:
        blend = cv2.resize(blend, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    if detect_faces:
        blend = np.maximum(blend, np.float32(min(weights["faces"], 1.0)) * faces)
    return blend, faces


def _faces_of(image: NDArray, gray: NDArray[np.uint8] | None) -> FloatMap:
    """:func:`_faces` of ``gray``, or of ``image``'s gray when None."""
    return _faces(_as_gray(image) if gray is None else gray)


def _blended_cues(bgr: NDArray[np.uint8], gray: NDArray[np.uint8],
                  weights: Mapping[str, float]) -> FloatMap:
    """The weighted blend of every cue but the faces, at the analysis size."""
    blend = np.zeros(gray.shape, dtype=np.float32)
    total = 0.0
    # The objects' texture channel and the edges cue read the same gradient: made once.
    gradient = (_gradient_magnitude(gray) if weights.get("objects", 0.0) > 0
                and weights.get("edges", 0.0) > 0 else None)
    cues = {"spectral_residual": _spectral_residual, "fine_grained": _fine_grained,
            "contrast": _contrast, "edges": functools.partial(_edges, gradient=gradient)}
    near = None
    if weights.get("objects", 0.0) > 0:
        salient = _objects(bgr, gray, gradient)
        blend += np.float32(weights["objects"]) * salient
        total += weights["objects"]
        near = _near_objects(salient)
    for name, compute in cues.items():
        weight = weights.get(name, 0.0)
        if weight > 0:
            cue = compute(bgr, gray)
            blend += np.float32(weight) * (cue if near is None else cue * near)
            total += weight
    if total > 0:
        # A blend of several cues is rarely 1 anywhere: stretch it so its 99th percentile
        # is, as each cue is, unless the whole image is flat.
        blend /= np.float32(total)
        top = _percentile(blend, 99.0)
        if len(weights.keys() & {*cues, "objects"}) > 1 and top > 0.05:
            blend = np.clip(blend / np.float32(top), 0.0, 1.0)
    return blend


def _as_bgr_and_gray(image: NDArray) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    image = _as_uint8(image)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), image
    rgb = np.ascontiguousarray(image[..., :3])
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def _as_gray(image: NDArray) -> NDArray[np.uint8]:
    """The gray of :func:`_as_bgr_and_gray` alone."""
    image = _as_uint8(image)
    if image.ndim == 2:
        return image
    return cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)


def _as_uint8(image: NDArray) -> NDArray[np.uint8]:
    """8 bits per channel, a single channel as a 2-D image."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype == np.float32:
        image = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    return image


def _percentile(values: NDArray, q: float | tuple[float, ...]) -> float | tuple[float, ...]:
    """``np.percentile(values, q)`` (linear) of finite values, bit for bit, from one
    partition at the two ranks each percentile needs.

    np.percentile also partitions at the extremes, copies and checks for NaN: about
    0.35 ms at 256 x 192, against 0.05. As numpy does, a Python number ``q`` is
    interpolated in the values' precision, a tuple in float64.

    Parameters
    ----------
    values : array
        Finite numbers, any shape.
    q : float or tuple of float
        Percentiles in [0, 100].

    Returns
    -------
    float or tuple of float
        As ``q``.
    """
    flat = values.ravel()
    count = flat.size
    index = (count - 1) * np.atleast_1d(np.true_divide(q, 100))
    below = np.floor(index).astype(np.intp)
    above = np.minimum(below + 1, count - 1)
    ordered = np.partition(flat, np.unique(np.concatenate((below, above))))
    low, high = ordered[below], ordered[above]
    step = high - low
    gamma = index - below
    if np.ndim(q) == 0:
        # numpy's _lerp with a Python weight: arithmetic in the values' dtype.
        weight = float(gamma[0])
        if weight >= 0.5:
            return float(high[0] - step[0] * (1 - weight))
        return float(low[0] + step[0] * weight)
    # With an array of weights the lerp promotes to float64.
    result = np.where(gamma >= 0.5, high - step * (1 - gamma), low + step * gamma)
    return tuple(float(v) for v in result)


def _normalised(values: NDArray) -> FloatMap:
    """Map a cue's 1st percentile to 0 and its 99th to 1, clipped: robust to outliers and to
    the offset some saliency maps carry over the whole image."""
    values = values.astype(np.float32, copy=False)
    low, top = _percentile(values, (1.0, 99.0))
    if top - low <= 1e-12:
        return np.zeros(values.shape, dtype=np.float32)
    return np.clip((values - np.float32(low)) / np.float32(top - low), 0.0, 1.0)


def _spectral_residual(bgr: NDArray[np.uint8], gray: NDArray[np.uint8]) -> FloatMap:
    ok, saliency = _spectral_residual_saliency().computeSaliency(bgr)
    if not ok:
        return np.zeros(gray.shape, dtype=np.float32)
    smooth = cv2.GaussianBlur(saliency, (0, 0), max(1.0, 0.02 * max(gray.shape)))
    return _normalised(smooth)


def _fine_grained(bgr: NDArray[np.uint8], gray: NDArray[np.uint8]) -> FloatMap:
    saliency = fine_grained_saliency(gray)
    sigma = max(1.0, 0.01 * max(gray.shape))
    smooth = cv2.GaussianBlur(saliency, (0, 0), sigma)
    return _normalised(smooth)


def fine_grained_saliency(gray: NDArray[np.uint8]) -> FloatMap:
    """OpenCV's ``StaticSaliencyFineGrained`` map of a gray uint8 image, bit for bit.

    Computed by :mod:`retarget._saliency` (numba, without the GIL): at 256 x 192 about a
    fifteenth of OpenCV's time, and the GIL stays free for the mesh built meanwhile.

    Parameters
    ----------
    gray : (rows, cols) uint8 array

    Returns
    -------
    saliency : (rows, cols) float32 array
        In [0, 1], multiples of 1/255, as ``computeSaliency`` returns them.

    Raises
    ------
    ValueError
        If ``gray`` is not a non-empty 2-D uint8 array.
    """
    from retarget import _saliency

    if not (isinstance(gray, np.ndarray) and gray.dtype == np.uint8 and gray.ndim == 2
            and gray.size > 0):
        got = (f"dtype {gray.dtype}, shape {gray.shape}" if isinstance(gray, np.ndarray)
               else type(gray).__name__)
        raise ValueError(f"gray must be a non-empty 2-D uint8 array, got {got}")
    blurred = cv2.GaussianBlur(cv2.GaussianBlur(gray, (3, 3), 0), (3, 3), 0)
    integral = cv2.integral(blurred, sdepth=cv2.CV_32F)
    result = _saliency.fine_grained_bytes(blurred, integral, _saliency.NEIGHBOURHOODS)
    # OpenCV converts its 8-bit map with a float32 scale of 1/255.
    return result.astype(np.float32) * np.float32(1.0 / 255.0)


#: Lab distance from the image's mean colour counted as full contrast at least.
CONTRAST_SCALE = 40.0


def _contrast(bgr: NDArray[np.uint8], gray: NDArray[np.uint8]) -> FloatMap:
    """Frequency-tuned saliency (Achanta et al. 2009): how far each blurred pixel's Lab
    colour is from the image's mean colour. Marks whole uniform objects, not only their
    outlines, which the edge and spectral cues miss."""
    lab8 = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)
    lab = lab8.astype(np.float32)
    blurred = cv2.GaussianBlur(lab, (0, 0), max(1.0, 0.01 * max(gray.shape)))
    difference = cv2.subtract(blurred, (*_mean_colour(lab8), 0.0))
    # cv2.transform sums the three squared channels: the numpy sum over a trailing axis of
    # three is about 20 times slower (1.7 ms at 256 x 192), with the same result.
    squared = cv2.transform(cv2.multiply(difference, difference), np.ones((1, 3), np.float32))
    distance = np.sqrt(squared)
    top = max(_percentile(distance, 99.0), CONTRAST_SCALE)
    return np.clip(distance / np.float32(top), 0.0, 1.0)


def _mean_colour(lab: NDArray[np.uint8]) -> tuple[float, float, float]:
    """Mean of each channel of a (rows, cols, 3) uint8 image, exact: cv2.mean sums in
    double (0.01 ms at 256 x 192). numpy's float32 mean over a trailing axis of three took
    0.6 ms and came within a float32 ulp of it, and :func:`_contrast` subtracts the mean
    from float32 values, which rounds it to float32 anyway."""
    return cv2.mean(lab)[:3]


def _gradient_magnitude(gray: NDArray[np.uint8]) -> FloatMap:
    """``|(Sobel x, Sobel y)|`` of ``gray`` (3 x 3 kernels: a unit slope reads 8), float32."""
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    # Not cv2.magnitude: its SIMD and scalar paths round differently (1 ulp), and which
    # elements take which path varied between calls, so the same image gave maps that
    # differed in the last bit (and a rare output pixel). numpy rounds every op the same.
    return np.sqrt(gx * gx + gy * gy)


def _edges(bgr: NDArray[np.uint8], gray: NDArray[np.uint8],
           gradient: FloatMap | None = None) -> FloatMap:
    """Blurred gradient magnitude (``gradient``: :func:`_gradient_magnitude` of ``gray``,
    made if None), scaled by its 99th percentile or :data:`EDGE_SCALE`."""
    magnitude = _gradient_magnitude(gray) if gradient is None else gradient
    # Spread edges over their neighbourhood: a cell is important if it holds structure.
    smooth = cv2.GaussianBlur(magnitude, (0, 0), max(1.0, 0.01 * max(gray.shape)))
    top = max(_percentile(smooth, 99.0), EDGE_SCALE)
    return np.clip(smooth / np.float32(top), 0.0, 1.0)


#: The salient-object cue works at most this many pixels on the long side: objects worth
#: keeping span many cells, and the coarser copy averages background texture away (112
#: rather than 128 kept the cue within the fine-grained cue's time, about 2 ms at
#: 256 x 192 before that cue's kernel was vectorised).
OBJECT_SIDE = 112
#: Weight of the texture channel of the barrier distance (:func:`_texture_strength`), in
#: Lab units per unit of ``log(1 + |gradient|)``, and its blur in pixels of the
#: :data:`OBJECT_SIDE` copy. Chosen on 96 random scenes of ``bench/lines.py`` (seeds 12-35,
#: four aspect changes, the warp with ``crop="auto"``): weight 25, 40, 60 at blur 3-5 left
#: 11-14, 10-11 and 11 objects changed by more than 3% in proportion at 4:3 -> 9:16 (13
#: without the channel), the worst 1.24-1.37, 1.07-1.10 and 1.73 (1.59). Checked on seeds
#: 36-89 (the objects over 3%, four aspect changes: 29 without the channel, 13 with it).
TEXTURE_WEIGHT = 40.0
TEXTURE_SIGMA = 4.0
#: Raster passes of the minimum barrier distance transform (three, as Zhang et al.; two
#: gave the same proportions on bench/objects.py but left more cells bent inwards, which
#: the Wachspress and Laplace renderers could not invert).
BARRIER_PASSES = 3


def _objects(bgr: NDArray[np.uint8], gray: NDArray[np.uint8],
             gradient: FloatMap | None = None) -> FloatMap:
    """Salient objects by the minimum barrier distance from the image border (Zhang et al.,
    ICCV 2015), robust to an object that touches one side.

    A pixel is background when a path from the border reaches it without crossing a
    barrier of colour or texture strength: texture of any contrast is connected to the
    border through its own colours, a whole object is not. The barrier distance is
    computed from each side separately (Lab and :func:`_texture_strength`, summed over
    channels) and the largest of the four is dropped, so an object cut by one side is
    still found from the other three, and a scene whose top and bottom differ (sky,
    ground) is not taken for an object. ``gradient``: :func:`_gradient_magnitude` of
    ``gray``, made if None.
    """
    small, _ = working_image(bgr, OBJECT_SIDE)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2LAB).astype(np.float32)
    lab = cv2.GaussianBlur(lab, (0, 0), 1.0)
    texture = _texture_strength(
        _gradient_magnitude(gray) if gradient is None else gradient, lab.shape[:2])
    channels = np.ascontiguousarray(
        np.concatenate([lab.transpose(2, 0, 1), texture[None]], axis=0))
    from retarget import _saliency

    per_side = _saliency.barrier_distance_per_side(channels, BARRIER_PASSES)
    barrier = _saliency.sum_without_largest(per_side)
    salient = _stretched(barrier)
    if salient.shape != gray.shape:
        salient = cv2.resize(salient, (gray.shape[1], gray.shape[0]),
                             interpolation=cv2.INTER_LINEAR)
    return salient


def _texture_strength(gradient: FloatMap, shape: tuple[int, int]) -> FloatMap:
    """``TEXTURE_WEIGHT * log(1 + |gradient| / 8)`` (``gradient``: the image's
    :func:`_gradient_magnitude`, so gray levels per pixel), averaged down to ``shape`` and
    blurred by :data:`TEXTURE_SIGMA`: a barrier channel
    that tells a smooth object from a busy background of its mean colour.

    The colour channels are read on a copy shrunk to :data:`OBJECT_SIDE`, where fine
    texture averages to its mean colour (so it does not wall itself off), and so does an
    object of that colour: a piece of wooden table on beige gravel had a mean importance
    of 0.13 and changed by 1.23-1.59 in proportion at four aspect changes (0.27 and
    1.00-1.10 with this channel). The gradient's strength survives the averaging;
    its logarithm makes the channel read ratios of texture strength, not the contrast of
    the texture itself.
    """
    magnitude = gradient / np.float32(8)
    if magnitude.shape != shape:
        magnitude = cv2.resize(magnitude, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    magnitude = cv2.GaussianBlur(magnitude, (0, 0), TEXTURE_SIGMA)
    return np.float32(TEXTURE_WEIGHT) * np.log1p(magnitude)


def _stretched(values: NDArray[np.float32]) -> FloatMap:
    """Scale to [0, 1] by the 99th percentile and push apart the two sides of the Otsu
    threshold with a sigmoid: the map says object or background, not how much."""
    top = _percentile(values, 99.0)
    if top <= OBJECT_MIN_BARRIER:
        return np.zeros(values.shape, dtype=np.float32)
    scaled = np.clip(values / np.float32(top), 0.0, 1.0)
    threshold, _ = cv2.threshold((scaled * 255).astype(np.uint8), 0, 255,
                                 cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    centre = np.float32(max(threshold / 255.0, 0.1))
    return (1.0 / (1.0 + np.exp(-OBJECT_SHARPNESS * (scaled - centre)))).astype(np.float32)


def _near_objects(salient: FloatMap) -> FloatMap:
    """1 on and around salient objects, fading to 0 about :data:`OBJECT_NEIGHBOURHOOD` of
    the long side away: where other cues may add importance."""
    radius = max(1, round(OBJECT_NEIGHBOURHOOD * max(salient.shape)))
    grown = _disk_dilated(salient, radius)
    return cv2.GaussianBlur(grown, (0, 0), radius / 2)


def _disk_dilated(values: FloatMap, radius: int) -> FloatMap:
    """``cv2.dilate`` by OpenCV's elliptic disk of ``2 * radius + 1`` pixels (replicated
    border), bit for bit, as the maximum of its dilations by a few centred rectangles.

    OpenCV visits every point of a kernel that is not a rectangle (349 at radius 10,
    0.6 ms at 256 x 192) but dilates by a rectangle separably: the disk, whose rows
    narrow away from its middle row, is the union of one rectangle per distinct row
    width (7 at radius 10, 0.3 ms together). The maximum is exact, so the order of the
    rectangles does not matter. Below radius 4 OpenCV's own loop is the faster.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    if radius < 4:
        return cv2.dilate(values, kernel, borderType=cv2.BORDER_REPLICATE)
    # Half the width of each row from the middle one down (the disk is symmetric).
    half_widths = (kernel[radius:].sum(axis=1).astype(np.intp) - 1) // 2
    result = None
    for half_width in np.unique(half_widths):  # a few rectangles, not pixels
        half_height = int(np.flatnonzero(half_widths >= half_width).max())
        rectangle = np.ones((2 * half_height + 1, 2 * int(half_width) + 1), np.uint8)
        grown = cv2.dilate(values, rectangle, borderType=cv2.BORDER_REPLICATE)
        result = grown if result is None else np.maximum(result, grown, out=result)
    return result


#: Reach of the other cues around salient objects, as a fraction of the long side.
OBJECT_NEIGHBOURHOOD = 0.04
#: Barrier (Lab units summed over three sides) below which nothing stands out: flat image.
OBJECT_MIN_BARRIER = 15.0
#: Slope of the sigmoid around the Otsu threshold, per unit of the scaled barrier.
OBJECT_SHARPNESS = 20.0


#: Faces are detected on a copy at most this many pixels on the long side: a face small
#: enough to be missed there spans less than one mesh cell.
FACE_DETECTION_SIDE = 256


def _faces(gray: NDArray[np.uint8]) -> FloatMap:
    """Each detected frontal face as a filled ellipse covering forehead to chin."""
    mask = np.zeros(gray.shape, dtype=np.float32)
    small, factor = working_image(gray, FACE_DETECTION_SIDE)
    # Faces under a twelfth of the shorter side span a few cells at most.
    smallest = max(20, min(small.shape) // 12)
    equalised = cv2.equalizeHist(small)
    with _cascade() as cascade:
        found = cascade.detectMultiScale(equalised, scaleFactor=1.25, minNeighbors=6,
                                         minSize=(smallest, smallest))
    for x, y, w, h in np.asarray(found, dtype=np.float64).reshape(-1, 4) * factor:
        # A handful of faces, not pixels: a loop is fine.
        centre = (round(x + w / 2), round(y + h / 2))
        axes = (round(w * 0.6), round(h * 0.8))
        cv2.ellipse(mask, centre, axes, 0, 0, 360, 1.0, thickness=-1)
    return mask


_LOCAL = threading.local()


def _spectral_residual_saliency():
    # OpenCV algorithm objects are not safe to share between threads: one per thread.
    obj = getattr(_LOCAL, "spectral_residual", None)
    if obj is None:
        obj = cv2.saliency.StaticSaliencySpectralResidual_create()
        _LOCAL.spectral_residual = obj
    return obj


#: Loaded face cascades not in use: an OpenCV cascade is not safe to share between
#: threads, and loading one takes milliseconds, so each is lent to one detection at a time
#: (the pipeline detects in a thread of its own, a new one each job).
_IDLE_CASCADES: list[cv2.CascadeClassifier] = []
_CASCADES_LOCK = threading.Lock()


@contextlib.contextmanager
def _cascade() -> Iterator[cv2.CascadeClassifier]:
    """A face cascade lent for the ``with`` block: no other thread uses it meanwhile."""
    with _CASCADES_LOCK:
        cascade = _IDLE_CASCADES.pop() if _IDLE_CASCADES else None
    if cascade is None:
        path = os.path.join(cv2.data.haarcascades, "haarcascade_frontalface_default.xml")
        cascade = cv2.CascadeClassifier(path)
        if cascade.empty():
            raise RuntimeError(f"could not load OpenCV's face cascade from {path}")
    try:
        yield cascade
    finally:
        with _CASCADES_LOCK:
            _IDLE_CASCADES.append(cascade)
