"""Shape preservation on real photos: our map against a plain resize.

    python bench/quality.py [--aspect 1:1] [--out bench/out/quality]

For each photo (skimage.data, plus a generated disk scene) prints the importance-weighted
mean local distortion ``sigma_max / sigma_min - 1`` of the deformation (per mesh face, from
:func:`retarget.face_distortion`, weighted by the face's mean importance times its area in
the image) for retarget and for a plain resize (whose distortion is the same everywhere),
and writes side-by-side images: input | importance | resize | ours | deformed mesh.
"""

from __future__ import annotations

import argparse
import pathlib
import warnings

import cv2
import numpy as np
from objects import proportion_change, warped_labels
from skimage import data

from retarget import draw_mesh, face_distortion, retarget
from retarget.importance import importance_map, mean_importance_per_face, parse_importance_method
from retarget.mesh import face_areas


def disk_scene() -> np.ndarray:
    rng = np.random.default_rng(0)
    image = np.clip(110 + rng.normal(0, 3, (480, 640, 3)), 0, 255).astype(np.uint8)
    y, x = np.mgrid[:480, :640]
    image[(x - 320) ** 2 + (y - 240) ** 2 <= 72**2] = (230, 60, 40)
    return image


def photos() -> dict[str, np.ndarray]:
    found = {name: getattr(data, name)() for name in
             ("astronaut", "chelsea", "coffee", "rocket", "camera", "coins", "hubble_deep_field")}
    found["disk"] = disk_scene()
    return {k: (np.dstack([v] * 3) if v.ndim == 2 else v) for k, v in found.items()}


#: Parts of the photos placed by hand (centre x, centre y, half width, half height, as
#: fractions of the photo's width and height; ellipses): a judge that no importance map
#: drew. Their proportion change is printed as for the scenes of ``bench/objects.py``.
PARTS: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "chelsea": {"left eye": (0.38, 0.40, 0.07, 0.10), "right eye": (0.70, 0.45, 0.055, 0.09),
                "nose": (0.57, 0.79, 0.07, 0.06)},
    "coffee": {"cup": (0.49, 0.33, 0.19, 0.28), "saucer": (0.46, 0.55, 0.40, 0.45)},
    "rocket": {"rocket": (0.50, 0.66, 0.022, 0.34)},
    "disk": {"disk": (0.50, 0.50, 0.1125, 0.15)},
}


def part_labels(name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Label image of the hand-placed parts of photo ``name`` (0 elsewhere)."""
    rows, cols = shape[:2]
    labels = np.zeros((rows, cols), np.uint8)
    y, x = np.mgrid[:rows, :cols]
    for index, (cx, cy, ax, ay) in enumerate(PARTS.get(name, {}).values(), start=1):
        inside = ((x + 0.5 - cx * cols) / (ax * cols)) ** 2 + \
            ((y + 0.5 - cy * rows) / (ay * rows)) ** 2 <= 1
        labels[inside] = index
    return labels


def weighted_distortion(result, importance_weights: np.ndarray) -> float:
    distortion = face_distortion(result.mesh, result.deformed)
    finite = np.isfinite(distortion)
    w = importance_weights[finite]
    return float(np.sum(w * (distortion[finite] - 1)) / np.sum(w))


def fit(img: np.ndarray, rows: int) -> np.ndarray:
    """Pad an RGB image with white below to ``rows`` rows."""
    canvas = np.full((rows, img.shape[1], 3), 255, np.uint8)
    canvas[: img.shape[0]] = img[:rows]
    return canvas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aspect", default="1:1")
    parser.add_argument("--boundary", default="sliding", choices=("sliding", "fixed"))
    parser.add_argument("--importance", default="auto",
                        help="importance method (auto, classic, a cue name)")
    parser.add_argument("--judge", default=None,
                        help="weigh the distortion by this method's importance map instead "
                             "of the one used for the warp (so a map does not grade itself)")
    parser.add_argument("--floor", default=None, type=float,
                        help="face weight floor (default: the library's)")
    parser.add_argument("--out", default="bench/out/quality")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"aspect {args.aspect}, boundary {args.boundary}, importance {args.importance}, "
          f"floor {args.floor or 'default'}, judged by {args.judge or 'its own map'}; "
          "weighted mean of "
          "(sigma_max/sigma_min - 1) over faces, weights = mean importance x area inside "
          "the image")
    print("'top quarter': the same over the faces holding the most important quarter of the area")
    print(f"{'photo':<18}{'size':>12}{'resize':>10}{'retarget':>10}{'ratio':>8}"
          f"{'top quarter':>13}{'flips':>7}{'energy':>12}")
    for name, image in photos().items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            options = {} if args.floor is None else {"floor": args.floor}
            result = retarget(image, aspect=args.aspect, boundary=args.boundary,
                              importance=parse_importance_method(args.importance), **options)
        rows, cols = image.shape[:2]
        out_rows, out_cols = result.image.shape[:2]
        judged = result.importance if args.judge is None else cv2.resize(
            importance_map(image, parse_importance_method(args.judge)),
            result.importance.shape[::-1], interpolation=cv2.INTER_AREA)
        importance = mean_importance_per_face(result.mesh, judged)
        weights = importance * face_areas(result.mesh) * result.mesh.inside_fraction
        ours = weighted_distortion(result, weights)
        order = np.argsort(-importance)
        area = (face_areas(result.mesh) * result.mesh.inside_fraction)[order]
        top = np.zeros_like(importance)
        top[order[np.cumsum(area) <= 0.25 * area.sum()]] = 1.0
        ours_top = weighted_distortion(result, top * face_areas(result.mesh))
        sx, sy = out_cols / cols, out_rows / rows
        plain = max(sx, sy) / min(sx, sy) - 1
        print(f"{name:<18}{f'{cols}x{rows}':>12}{plain:10.3f}{ours:10.3f}"
              f"{(ours / plain if plain else float('nan')):8.2f}{ours_top:13.3f}"
              f"{result.diagnostics['flipped_faces']:7d}{result.energy:12.4g}")
        labels = part_labels(name, image.shape)
        if labels.any():
            after = warped_labels(result, labels)
            plain_after = cv2.resize(labels, (out_cols, out_rows),
                                     interpolation=cv2.INTER_NEAREST)
            shown = ", ".join(
                f"{part} {proportion_change(labels == k, after == k):.3f} "
                f"(resize {proportion_change(labels == k, plain_after == k):.3f})"
                for k, part in enumerate(PARTS[name], start=1))
            print(f"{'':<18}parts' proportion change: {shown}")
        resized = cv2.resize(image, (out_cols, out_rows), interpolation=cv2.INTER_AREA)
        heat = cv2.applyColorMap(
            (cv2.resize(result.importance, (cols, rows)) * 255).astype(np.uint8),
            cv2.COLORMAP_INFERNO)[..., ::-1]
        overlay = draw_mesh(result.image, result.deformed - (0.5 + 0.5j), result.mesh.faces)
        pad = np.full((rows, 8, 3), 255, np.uint8)

        panel = np.hstack([image, pad, heat, pad, fit(resized, rows), pad,
                           fit(result.image, rows), pad, fit(overlay, rows)])
        cv2.imwrite(str(out / f"{name}.png"), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
    print(f"side-by-side images in {out}/")


if __name__ == "__main__":
    main()
