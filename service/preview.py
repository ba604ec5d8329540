"""Interactive previews: prepared problems kept per worker, named by the image's digest.

The page uploads an image once; later requests name it by its SHA-256 digest. Each worker
(process or thread) keeps the prepared problems it made (:class:`retarget.Retargeter`:
importance, mesh, weights, factorisation) in a least-recently-used cache bounded in bytes
(``RETARGET_PREVIEW_CACHE_BYTES``). A problem is keyed by the digest and everything that
went into preparing it (the mesh options, the importance options, the masks); the output
size and the handles are not part of the key, they only change the values of a re-solve.

The server process keeps the uploaded bytes too (:class:`UploadStore`, a bounded LRU of
encoded images, an eighth of a worker's budget) and attaches them to every job naming
the digest: the pool hands a job to any idle worker, so the second request of a drag
often reaches a worker that has not seen the image; that worker decodes and prepares it,
the others ignore the bytes, and after one preparation per worker every request is a
hit. Only when the server
process does not hold the bytes either (evicted, restarted, another replica) does the
request fail with `ImageNotHeld` (409 ``image-not-held``): the client sends the same
request again with the image. A miss costs only time.
"""

from __future__ import annotations

import base64
import hashlib
import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from retarget.constraints import point_constraints
from retarget.imageio import decode_image, encode_image, media_type
from retarget.interactive import Retargeter
from retarget.lines import line_table

from .errors import ApiError
from .jobs import JobResult, _decode_map, _points

__all__ = ["ImageNotHeld", "PreviewCache", "PreviewJob", "UploadStore", "cache", "parse_points",
           "run_preview"]

#: Length of a SHA-256 digest in hex.
DIGEST_LENGTH = 64


class ImageNotHeld(ApiError):
    """The worker holds no prepared problem for the digest: send the image again."""

    status = 409
    slug = "image-not-held"
    title = "Image not held"


@dataclass(frozen=True)
class PreviewJob:
    """One ``POST /retarget/preview``: a digest, maybe the bytes, options and handles."""

    digest: str
    image: bytes | None = None
    importance_map: bytes | None = None
    protect_mask: bytes | None = None
    prepare: dict[str, Any] = field(default_factory=dict)  # retarget options (the key)
    target: dict[str, Any] = field(default_factory=dict)  # aspect or size
    points: list | None = None
    preview: int | None = 512
    draft: bool = False  # no fold-over rounds (a frame of a drag)
    resent: bool = False  # the image is the server's copy, not the client's upload
    format: str = "jpeg"
    quality: int = 80
    cache_bytes: int = 512 * 1024 * 1024
    max_pixels: int = 40_000_000
    max_side: int = 16384


class PreviewCache:
    """An LRU of prepared problems bounded by their estimated bytes, safe across threads.

    The newest entry is always kept, even alone above the limit (the request that made
    it is answered from it); older ones are dropped, oldest first, until the rest fits.
    """

    def __init__(self, limit_bytes: int) -> None:
        self.limit_bytes = limit_bytes
        self._entries: OrderedDict[str, tuple[Retargeter, threading.Lock, int]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    @property
    def nbytes(self) -> int:
        """Estimated bytes held."""
        with self._lock:
            return sum(size for _, _, size in self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: str) -> tuple[Retargeter, threading.Lock] | None:
        """The entry of ``key``, now the most recently used, or None (a miss)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry[0], entry[1]

    def put(self, key: str, editor: Retargeter) -> tuple[Retargeter, threading.Lock]:
        """Keep ``editor`` under ``key``; evict the least recently used beyond the limit."""
        entry = (editor, threading.Lock(), editor.nbytes)
        with self._lock:
            self._entries[key] = entry
            self._entries.move_to_end(key)
            total = sum(size for _, _, size in self._entries.values())
            while total > self.limit_bytes and len(self._entries) > 1:
                _, (_, _, size) = self._entries.popitem(last=False)
                total -= size
        return entry[0], entry[1]


class UploadStore:
    """Encoded uploads by digest in the server process, an LRU bounded in bytes."""

    def __init__(self, limit_bytes: int) -> None:
        self.limit_bytes = limit_bytes
        self._items: OrderedDict[str, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def put(self, digest: str, data: bytes) -> None:
        with self._lock:
            self._items[digest] = data
            self._items.move_to_end(digest)
            total = sum(len(item) for item in self._items.values())
            while total > self.limit_bytes and len(self._items) > 1:
                _, dropped = self._items.popitem(last=False)
                total -= len(dropped)

    def get(self, digest: str) -> bytes | None:
        with self._lock:
            data = self._items.get(digest)
            if data is not None:
                self._items.move_to_end(digest)
            return data

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


#: This worker's cache (one per process; the threads of a thread pool share it).
cache = PreviewCache(512 * 1024 * 1024)


def parse_points(text: str | None) -> list | None:
    """The ``points`` form field: JSON ``[[[x, y], [x2, y2]], ...]``, null for a free
    target coordinate. Only the syntax is checked here; the library checks the values.

    Raises
    ------
    ValueError
        Naming ``points``, for text that is not such JSON.
    """
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"points must be JSON like [[[x, y], [x2, y2]]]: {error}") from None
    if not isinstance(value, list) or not all(
            isinstance(pair, list) and len(pair) == 2
            and all(isinstance(p, list) and len(p) == 2 for p in pair) for pair in value):
        raise ValueError("points must be a JSON list of [[x, y], [x2, y2]] pairs, got "
                         f"{text[:80]!r}")
    return [(tuple(source), tuple(target)) for source, target in value]


def preview_key(job: PreviewJob) -> str:
    """The cache key: the image digest and what the preparation depended on."""
    hasher = hashlib.sha256(job.digest.encode())
    hasher.update(json.dumps(job.prepare, sort_keys=True, default=str).encode())
    for upload in (job.importance_map, job.protect_mask):
        hasher.update(b"-" if upload is None else hashlib.sha256(upload).digest())
    return hasher.hexdigest()


def run_preview(job: PreviewJob) -> JobResult:
    """Re-solve and render a held problem, or prepare it from the image (in a worker).

    Returns the JSON payload: ``digest``, ``cache`` (``"hit"`` or ``"prepared"``),
    ``resent`` (the image came from the server's copy), ``width``/``height`` (the full
    output size: the handles' and the mesh's coordinates), ``preview_width``/
    ``preview_height`` and ``image_base64`` of the rendered preview, ``handles`` (where
    each handle's source point landed, output pixels), ``lines`` (with ``lines="auto"``,
    each segment kept straight as ``[x0, y0, x1, y1, bending]``: endpoints in input
    pixels, the bending in output pixels of the full size), ``mesh`` (faces, vertices in
    input pixels, deformed in output pixels), ``cache_entries``, ``cache_bytes`` and
    ``timings`` (milliseconds).
    """
    started = time.monotonic()
    tic = time.perf_counter()
    cache.limit_bytes = job.cache_bytes
    key = preview_key(job)
    entry = cache.get(key)
    timings: dict[str, float] = {}
    state = "hit"
    if entry is None:
        if job.image is None:
            raise ImageNotHeld(
                f"this worker holds no prepared image {job.digest} with these options; send "
                "the request again with the image")
        if hashlib.sha256(job.image).hexdigest() != job.digest:
            raise ValueError("digest must be the SHA-256 (hex) of the uploaded image")
        decoded = decode_image(job.image, max_pixels=job.max_pixels, max_side=job.max_side)
        user_map = _decode_map(job.importance_map, "importance_map", job)
        mask = _decode_map(job.protect_mask, "protect_mask", job)
        editor = Retargeter(decoded.image, **job.target, points=job.points,
                            importance_map=user_map, protect_mask=mask, threads=1,
                            **job.prepare)
        entry = cache.put(key, editor)
        state = "prepared"
        timings["prepare"] = time.perf_counter() - tic
    editor, lock = entry
    with lock:  # one update at a time per problem (thread workers share the cache)
        result = editor.update(job.points if job.points is not None else [],
                               **job.target, preview=job.preview, draft=job.draft)
        handles = editor.handles
    timings["solve"] = result.timings["solve"]
    timings["render"] = result.timings["render"]
    tic = time.perf_counter()
    encoded = encode_image(result.image, job.format,
                           quality=job.quality if job.format in ("jpeg", "webp") else None)
    timings["encode"] = time.perf_counter() - tic
    timings["work"] = time.monotonic() - started
    width, height = editor.size
    landed: list[list[float]] = []
    if handles is not None:
        rows = point_constraints(editor.mesh, handles.sources, np.zeros(len(handles)),
                                 editor.coordinates)
        landed = _points(rows.operator @ result.deformed - (0.5 + 0.5j))
    half = 0.5 + 0.5j
    payload = {
        "digest": job.digest,
        "cache": state,
        "resent": job.resent,
        "width": width,
        "height": height,
        "preview_width": int(result.image.shape[1]),
        "preview_height": int(result.image.shape[0]),
        "format": job.format,
        "media_type": media_type(job.format),
        "image_base64": base64.b64encode(encoded).decode("ascii"),
        "handles": landed,
        "folded_faces": int(result.diagnostics["folded_faces"]),
        "draft": bool(result.diagnostics["draft"]),
        "stiffening_rounds": int(result.diagnostics["stiffening_rounds"]),
        "lines": line_table(result.lines, result.line_bending, -half),
        "mesh": {
            "faces": editor.mesh.faces.tolist(),
            "vertices": _points(editor.mesh.vertices - half),
            "deformed": _points(result.deformed - half),
        },
        "cache_entries": len(cache),
        "cache_bytes": cache.nbytes,
        "timings": {name: round(seconds * 1000.0, 3) for name, seconds in timings.items()},
    }
    body = json.dumps(payload, allow_nan=False, separators=(",", ":")).encode()
    return JobResult(body, "application/json", job.format, width, height, timings, started)
