"""Objects over textured backgrounds: does the importance keep their shape?

    python bench/objects.py [--size 640] [--out bench/out/objects] [--methods auto,classic]

Generated scenes with known masks: disks, an ellipse, the ``skimage.data.horse``
silhouette, two objects in one image and one object cut by the image border, each filled
with real photo texture (``skimage.data`` photos) and laid over real textures (brick, grass
and gravel, tinted) or a photo. Every scene is retargeted 4:3 -> 1:1, 16:9 -> 1:1,
1:1 -> 16:9 and 4:3 -> 3:4 with each importance method, with the objects' own mask as
``importance_map`` (the oracle: what the warp can do given a perfect map) and by a plain
resize. Prints per object:

- the proportion change: the spread of the object's pixels, x against y, output over
  input (``std x / std y``), as a factor >= 1 (1.0 means unchanged);
- the importance contrast: mean importance inside the objects over mean outside.

The scenes and the measures are importable (``tests/test_objects.py`` uses them).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import warnings
from collections.abc import Callable, Iterator

import cv2
import numpy as np
from numpy.typing import NDArray
from skimage import data

from retarget import retarget
from retarget.render import render

#: Input shapes (width, height) per aspect, and the retargeting cases of the issue.
CASES = (("4:3", "1:1"), ("16:9", "1:1"), ("1:1", "16:9"), ("4:3", "3:4"))
#: Targets of issue 12 on the proportion change (factor >= 1) and the contrast.
SINGLE_OBJECT_TARGET = 1.03
SCENE_TARGET = 1.10
ORACLE_MARGIN = 0.03
CONTRAST_TARGET = 20.0


@dataclasses.dataclass(frozen=True)
class Scene:
    """A generated image and the mask of each of its objects."""

    name: str
    image: NDArray[np.uint8]
    masks: tuple[NDArray[np.bool_], ...]

    @property
    def union(self) -> NDArray[np.bool_]:
        return np.logical_or.reduce(self.masks)


def input_shape(aspect: str, long_side: int) -> tuple[int, int]:
    """(width, height) of an input of ``aspect`` ("W:H") with ``long_side`` pixels."""
    w, h = (float(v) for v in aspect.split(":"))
    if w >= h:
        return long_side, round(long_side * h / w)
    return round(long_side * w / h), long_side


# ----------------------------------------------------------------------------- textures


def _gray_texture(name: str, width: int, height: int, scale: float) -> NDArray[np.float32]:
    """A ``skimage.data`` texture, scaled by ``scale`` and tiled (mirrored) to the size."""
    texture = getattr(data, name)().astype(np.float32) / 255.0
    texture = cv2.resize(texture, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    reps = (height // texture.shape[0] + 2, width // texture.shape[1] + 2)
    tiled = np.block([[texture[:, ::(-1) ** c][::(-1) ** r] for c in range(reps[1])]
                      for r in range(reps[0])])
    return tiled[:height, :width]


def _tinted(gray: NDArray[np.float32], dark: tuple[int, int, int],
            light: tuple[int, int, int]) -> NDArray[np.uint8]:
    """Map a gray texture onto the colour ramp dark -> light, full contrast."""
    low, high = np.percentile(gray, (1, 99))
    t = np.clip((gray - low) / max(high - low, 1e-6), 0, 1)[..., None]
    ramp = np.asarray(dark, np.float32) + t * (np.asarray(light, np.float32)
                                                 - np.asarray(dark, np.float32))
    return np.clip(ramp + 0.5, 0, 255).astype(np.uint8)


def background(kind: str, width: int, height: int) -> NDArray[np.uint8]:
    """A textured RGB background: tinted brick, grass or gravel, or a photo."""
    if kind == "brick":
        return _tinted(_gray_texture("brick", width, height, 0.8), (90, 40, 30), (215, 150, 120))
    if kind == "grass":
        return _tinted(_gray_texture("grass", width, height, 0.7), (20, 60, 15), (150, 200, 90))
    if kind == "gravel":
        return _tinted(_gray_texture("gravel", width, height, 0.6), (70, 60, 50), (210, 195, 170))
    if kind == "photo":
        # The sky and the wall of a real photo, scaled to fill the frame.
        photo = data.rocket()[:300, 330:640]
        return cv2.resize(photo, (width, height), interpolation=cv2.INTER_AREA)
    raise ValueError(f"unknown background {kind!r}")


def _fill(name: str, width: int, height: int) -> NDArray[np.uint8]:
    """A photo (``skimage.data``) cropped to its centre and resized to cover the size."""
    photos: dict[str, Callable[[], NDArray]] = {
        "astronaut": lambda: data.astronaut()[30:330, 130:430],
        "coffee": lambda: data.coffee()[40:330, 120:480],
        "chelsea": lambda: data.chelsea()[60:260, 100:360],
        "flowers": lambda: data.astronaut()[360:512, 0:190],
    }
    return cv2.resize(photos[name](), (width, height), interpolation=cv2.INTER_AREA)


# ------------------------------------------------------------------------------ objects


def _ellipse(width: int, height: int, cx: float, cy: float, ax: float, ay: float
             ) -> NDArray[np.bool_]:
    y, x = np.mgrid[:height, :width]
    return ((x + 0.5 - cx) / ax) ** 2 + ((y + 0.5 - cy) / ay) ** 2 <= 1.0


def _horse(width: int, height: int, cx: float, cy: float, span: float) -> NDArray[np.bool_]:
    """The ``skimage.data.horse`` silhouette, ``span`` pixels wide, centred at (cx, cy)."""
    silhouette = ~data.horse()  # True on the horse
    scale = span / silhouette.shape[1]
    small = cv2.resize(silhouette.astype(np.uint8), None, fx=scale, fy=scale,
                       interpolation=cv2.INTER_NEAREST).astype(bool)
    mask = np.zeros((height, width), bool)
    top, left = round(cy - small.shape[0] / 2), round(cx - small.shape[1] / 2)
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + small.shape[0], height), min(left + small.shape[1], width)
    mask[r0:r1, c0:c1] = small[r0 - top:r1 - top, c0 - left:c1 - left]
    return mask


def _compose(bg: NDArray[np.uint8], masks: list[NDArray[np.bool_]], fills: list[str]
             ) -> NDArray[np.uint8]:
    image = bg.copy()
    height, width = bg.shape[:2]
    for mask, fill in zip(masks, fills, strict=True):
        image[mask] = _fill(fill, width, height)[mask]
    # Soften the pasted edges by a pixel, as a photographed object's would be.
    soft = cv2.GaussianBlur(image, (3, 3), 0)
    edge = cv2.dilate(np.logical_or.reduce(masks).astype(np.uint8), np.ones((3, 3))) - \
        cv2.erode(np.logical_or.reduce(masks).astype(np.uint8), np.ones((3, 3)))
    image[edge > 0] = soft[edge > 0]
    return image


def scenes(width: int, height: int) -> Iterator[Scene]:
    """Every generated scene at ``width`` x ``height``."""
    short = min(width, height)

    def one(name: str, bg: str, masks: list[NDArray[np.bool_]], fills: list[str]) -> Scene:
        return Scene(name, _compose(background(bg, width, height), masks, fills),
                     tuple(masks))

    yield one("disk/brick", "brick",
              [_ellipse(width, height, 0.5 * width, 0.5 * height, 0.22 * short, 0.22 * short)],
              ["astronaut"])
    yield one("ellipse/grass", "grass",
              [_ellipse(width, height, 0.45 * width, 0.55 * height, 0.26 * short, 0.16 * short)],
              ["coffee"])
    yield one("horse/gravel", "gravel",
              [_horse(width, height, 0.5 * width, 0.52 * height, 0.55 * short)], ["chelsea"])
    yield one("disk/photo", "photo",
              [_ellipse(width, height, 0.55 * width, 0.5 * height, 0.2 * short, 0.2 * short)],
              ["flowers"])
    yield one("two disks/brick", "brick",
              [_ellipse(width, height, 0.27 * width, 0.5 * height, 0.17 * short, 0.17 * short),
               _ellipse(width, height, 0.73 * width, 0.45 * height, 0.15 * short, 0.15 * short)],
              ["coffee", "astronaut"])
    yield one("border ellipse/grass", "grass",
              [_ellipse(width, height, 0.06 * width, 0.5 * height, 0.24 * short, 0.3 * short)],
              ["astronaut"])


# ----------------------------------------------------------------------------- measures


def spread_ratio(mask: NDArray[np.bool_]) -> float:
    """``std x / std y`` of the mask's pixels (its proportions, whatever its size)."""
    y, x = np.nonzero(mask)
    return float(np.std(x) / np.std(y))


def proportion_change(before: NDArray[np.bool_], after: NDArray[np.bool_]) -> float:
    """How much an object's proportions changed, as a factor >= 1 (1 means unchanged)."""
    if not after.any():
        return float("inf")
    ratio = spread_ratio(after) / spread_ratio(before)
    return max(ratio, 1.0 / ratio)


def importance_contrast(importance: NDArray, union: NDArray[np.bool_]) -> float:
    """Mean importance inside the objects over the mean outside, on the map's grid."""
    mask = cv2.resize(union.astype(np.uint8), importance.shape[::-1],
                      interpolation=cv2.INTER_NEAREST).astype(bool)
    outside = float(importance[~mask].mean())
    return float(importance[mask].mean()) / max(outside, 1e-6)


def warped_labels(result, labels: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """An object label image carried through the same deformation as ``result.image``."""
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half)
    return render(labels, mesh, result.deformed - half, result.image.shape[:2],
                  interpolation="nearest").image


def label_image(scene: Scene) -> NDArray[np.uint8]:
    labels = np.zeros(scene.image.shape[:2], np.uint8)
    for index, mask in enumerate(scene.masks, start=1):
        labels[mask] = index
    return labels


@dataclasses.dataclass(frozen=True)
class Outcome:
    """Per-object proportion changes and the importance contrast of one method."""

    changes: tuple[float, ...]
    contrast: float
    area_kept: tuple[float, ...]


def evaluate(scene: Scene, aspect: str, method: str, **options) -> Outcome:
    """Retarget ``scene`` to ``aspect`` by ``method``: an importance method name, ``"oracle"``
    (the objects' own mask as the map, replace mode) or ``"resize"``; ``options`` go to
    :func:`retarget.retarget`."""
    labels = label_image(scene)
    count = len(scene.masks)
    if method == "resize":
        from retarget.pipeline import target_size

        size = target_size(scene.image.shape[1], scene.image.shape[0], aspect=aspect)
        after = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
        contrast = float("nan")
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if method == "oracle":
                result = retarget(scene.image, aspect=aspect, importance_map=scene.union,
                                  importance_mode="replace", **options)
            else:
                result = retarget(scene.image, aspect=aspect, importance=method, **options)
        after = warped_labels(result, labels)
        contrast = importance_contrast(result.importance, scene.union)
    changes = tuple(proportion_change(labels == k, after == k) for k in range(1, count + 1))
    kept = tuple(float((after == k).sum() / (labels == k).sum()) for k in range(1, count + 1))
    return Outcome(changes, contrast, kept)


# --------------------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=640, help="long side of the inputs")
    parser.add_argument("--methods", default="auto,classic",
                        help="importance methods to compare, comma-separated")
    parser.add_argument("--out", default="bench/out/objects")
    args = parser.parse_args()
    methods = [*args.methods.split(","), "oracle", "resize"]
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("proportion change per object (factor >= 1; 1 = unchanged) and, in brackets, the "
          "importance contrast (mean inside / mean outside); the warp alone (crop='none')")
    header = "".join(f"{m:>22}" for m in methods)
    print(f"{'scene':<22}{'case':<12}{header}")
    worst: dict[str, float] = dict.fromkeys(methods, 1.0)
    worst_single: dict[str, float] = dict.fromkeys(methods, 1.0)
    beyond_oracle: dict[str, float] = dict.fromkeys(methods, -1.0)
    lowest_contrast: dict[str, float] = dict.fromkeys(methods, float("inf"))
    for source, target in CASES:
        width, height = input_shape(source, args.size)
        for scene in scenes(width, height):
            outcomes = {m: evaluate(scene, target, m) for m in methods}
            cells = []
            for m in methods:
                o = outcomes[m]
                worst[m] = max(worst[m], *o.changes)
                if len(o.changes) == 1:
                    worst_single[m] = max(worst_single[m], o.changes[0])
                beyond_oracle[m] = max(beyond_oracle[m], max(
                    a - b for a, b in zip(o.changes, outcomes["oracle"].changes, strict=True)))
                if np.isfinite(o.contrast):
                    lowest_contrast[m] = min(lowest_contrast[m], o.contrast)
                shown = "/".join(f"{c:.3f}" for c in o.changes)
                contrast = f" ({o.contrast:.1f})" if np.isfinite(o.contrast) else ""
                cells.append(f"{shown}{contrast}")
            row = "".join(f"{c:>22}" for c in cells)
            print(f"{scene.name:<22}{source + '->' + target:<12}{row}")
            if source == "4:3" and target == "1:1":
                cv2.imwrite(str(out / f"{scene.name.replace('/', '_')}.png"),
                            cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR))
    print()
    print(f"{'summary':<34}" + "".join(f"{m:>22}" for m in methods))
    print(f"{'worst single object':<34}" + "".join(f"{worst_single[m]:22.3f}" for m in methods))
    print(f"{'worst of any scene':<34}" + "".join(f"{worst[m]:22.3f}" for m in methods))
    print(f"{'most beyond the oracle':<34}" + "".join(f"{beyond_oracle[m]:22.3f}"
                                                  for m in methods))
    print(f"{'lowest contrast':<34}" + "".join(f"{lowest_contrast[m]:22.1f}" for m in methods))
    print(f"targets: single <= {SINGLE_OBJECT_TARGET}, scenes <= {SCENE_TARGET}, oracle + "
          f"{ORACLE_MARGIN}, contrast >= {CONTRAST_TARGET}; scene images in {out}/")


if __name__ == "__main__":
    main()
