"""Crop and warp against the warp alone, a crop alone and a plain resize.

    python bench/crop.py [--size 480] [--out bench/out/crop]
    python bench/crop.py --random 12:90 [--size 640]

Scenes of ``bench/objects.py`` (objects with known masks over real textures) at strong
aspect changes, 3:2 -> 9:16, 16:9 -> 9:16, 16:9 -> 1:1 and 1:1 -> 16:9, and the moderate
4:3 -> 1:1. Per object and method it prints the proportion change (factor >= 1), the
area kept (output pixels over input pixels), whether the object is cut (touches a side
of the output it did not touch in the input) and, for ours, the importance lost.

- ``warp``: ``retarget(crop="none")``;
- ``crop+warp``: ``retarget(crop="auto")``;
- ``crop``: the window of the target's aspect that loses the least importance (the
  same importance map), then resized to the target;
- ``resize``: a plain resize.

Also writes side-by-side images of three photos (coffee 9:16, chelsea 1:1, astronaut
16:9): input | resize | warp | crop+warp.

``--random FIRST:STOP``: instead, the random scenes of ``bench/lines.py`` with those seeds
(one or two objects over a texture, long lines drawn across them, which stand out as
objects too) at its four aspect changes; per case the worst object's proportion change
with the warp alone and with crop and warp, and the fraction cut; then how many cases
exceed 3 %, the worst, the mean, and the objects crop and warp cut (touching a side of
the output they did not touch in the input).
"""

from __future__ import annotations

import argparse
import pathlib
import warnings

import cv2
import numpy as np
from objects import input_shape, label_image, proportion_change, scenes, warped_labels
from skimage import data

from retarget import retarget
from retarget.pipeline import target_size

CASES = (("3:2", "9:16"), ("16:9", "9:16"), ("16:9", "1:1"), ("1:1", "16:9"), ("4:3", "1:1"))
PHOTOS = (("coffee", "9:16"), ("chelsea", "1:1"), ("astronaut", "16:9"))


def best_crop(importance: np.ndarray, shape: tuple[int, int], size: tuple[int, int]
              ) -> tuple[int, int, int, int]:
    """The window of the target's aspect, as large as the image allows, that holds the
    most importance (the map resized to the image): (x0, y0, x1, y1) in pixels."""
    rows, cols = shape
    width, height = size
    imp = cv2.resize(importance, (cols, rows), interpolation=cv2.INTER_LINEAR)
    if width / height < cols / rows:
        crop_w, crop_h = round(rows * width / height), rows
        sums = np.cumsum(np.concatenate([[0.0], imp.sum(axis=0)]))
        start = int(np.argmax(sums[crop_w:] - sums[:-crop_w]))
        return start, 0, start + crop_w, rows
    crop_w, crop_h = cols, round(cols * height / width)
    sums = np.cumsum(np.concatenate([[0.0], imp.sum(axis=1)]))
    start = int(np.argmax(sums[crop_h:] - sums[:-crop_h]))
    return 0, start, cols, start + crop_h


def touches(mask: np.ndarray) -> tuple[bool, bool, bool, bool]:
    return bool(mask[0].any()), bool(mask[-1].any()), bool(mask[:, 0].any()), bool(
        mask[:, -1].any())


def outcome(before: np.ndarray, after: np.ndarray, k: int) -> tuple[float, float, bool]:
    inside, outside = before == k, after == k
    cut = any(b and not a for a, b in zip(touches(inside), touches(outside), strict=True))
    return (proportion_change(inside, outside), float(outside.sum() / inside.sum()), cut)


def methods(image: np.ndarray, labels: np.ndarray, target: str) -> dict[str, tuple]:
    """Per method: the output labels and the importance lost (NaN where not ours)."""
    size = target_size(image.shape[1], image.shape[0], aspect=target)
    found: dict[str, tuple] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, crop in (("warp", "none"), ("crop+warp", "auto")):
            result = retarget(image, aspect=target, crop=crop)
            found[name] = (warped_labels(result, labels), result.importance_lost,
                           result.diagnostics["crop"], result)
    x0, y0, x1, y1 = best_crop(found["warp"][3].importance, image.shape[:2], size)
    window = labels[y0:y1, x0:x1]
    found["crop"] = (cv2.resize(window, size, interpolation=cv2.INTER_NEAREST), float("nan"),
                     1 - (x1 - x0) * (y1 - y0) / (image.shape[0] * image.shape[1]), None)
    found["resize"] = (cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST),
                       float("nan"), 0.0, None)
    return found


def random_cases(first: int, stop: int, size: int) -> None:
    """``--random``: bench/lines.py's random scenes, the warp alone against crop and warp."""
    from lines import ASPECTS, random_scenes
    from objects import Scene

    print("per case: the worst object's proportion change, warp alone and crop+warp, and "
          "the fraction crop+warp cut")
    worst: dict[str, list[float]] = {"warp": [], "crop+warp": []}
    cut_objects = 0
    for source, target in ASPECTS:
        width, height = input_shape(source, size)
        for name, image, masks, _ in random_scenes(width, height, range(first, stop)):
            labels = label_image(Scene(name, image, tuple(masks)))
            changes = {}
            for method, crop in (("warp", "none"), ("crop+warp", "auto")):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = retarget(image, aspect=target, crop=crop)
                after = warped_labels(result, labels)
                parts = [outcome(labels, after, k) for k in range(1, len(masks) + 1)]
                changes[method] = max(c for c, _, _ in parts)
                worst[method].append(changes[method])
                if method == "crop+warp":
                    cut_objects += sum(cut for _, _, cut in parts)
                    fraction = result.diagnostics["crop"]
            print(f"{name:<22}{source + '->' + target:<12}{changes['warp']:8.3f}"
                  f"{changes['crop+warp']:8.3f}{fraction:6.2f}")
    print()
    for method, values in worst.items():
        array = np.array(values)
        print(f"  {method:<10} {array.size} cases, {int(np.sum(array > 1.03))} over 1.03, "
              f"worst {array.max():.3f}, mean {array.mean():.4f}")
    print(f"  objects crop+warp cut: {cut_objects}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=480, help="long side of the scenes")
    parser.add_argument("--out", default="bench/out/crop")
    parser.add_argument("--random", default=None, metavar="FIRST:STOP",
                        help="bench/lines.py's random scenes of these seeds instead")
    args = parser.parse_args()
    if args.random is not None:
        first, stop = (int(v) for v in args.random.split(":"))
        random_cases(first, stop, args.size)
        return
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = ("warp", "crop+warp", "crop", "resize")
    print("per object: proportion change / area kept / cut (x); for crop+warp also the "
          "fraction of the axis cut and the importance lost")
    print(f"{'scene':<22}{'case':<12}" + "".join(f"{n:>22}" for n in names))
    worst = {n: [1.0, 10.0, 0, 0.0] for n in names}
    for source, target in CASES:
        width, height = input_shape(source, args.size)
        for scene in scenes(width, height):
            labels = label_image(scene)
            found = methods(scene.image, labels, target)
            cells = []
            for n in names:
                after, lost, cut_fraction, _ = found[n]
                parts = [outcome(labels, after, k) for k in range(1, len(scene.masks) + 1)]
                text = " ".join(f"{c:.2f}/{a:.2f}{'x' if cut else ''}" for c, a, cut in parts)
                if n == "crop+warp":
                    text += f" {cut_fraction:.2f} {lost:.3f}"
                    worst[n][3] = max(worst[n][3], lost)
                cells.append(text)
                strong = target != "1:1" or source != "4:3"
                if strong:
                    worst[n][0] = max(worst[n][0], *(c for c, _, _ in parts))
                    worst[n][1] = min(worst[n][1], *(a for _, a, _ in parts))
                worst[n][2] += sum(cut for _, _, cut in parts)
            print(f"{scene.name:<22}{source + '->' + target:<12}"
                  + "".join(f"{c:>22}" for c in cells))
    print()
    print("strong changes: worst proportion change, least area kept; all cases: objects cut")
    for n in names:
        change, kept, cut, lost = worst[n]
        extra = f", most importance lost {lost:.3f}" if n == "crop+warp" else ""
        print(f"  {n:<10} change {change:.3f}  area kept {kept:.2f}  cut {cut}{extra}")
    for name, target in PHOTOS:
        image = getattr(data, name)()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            warp = retarget(image, aspect=target, crop="none").image
            both = retarget(image, aspect=target, crop="auto").image
        size = (warp.shape[1], warp.shape[0])
        resized = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        pad = np.full((image.shape[0], 8, 3), 255, np.uint8)

        def fit(img: np.ndarray, rows: int = image.shape[0]) -> np.ndarray:
            canvas = np.full((rows, img.shape[1], 3), 255, np.uint8)
            canvas[: img.shape[0]] = img[:rows]
            return canvas

        panel = np.hstack([image, pad, fit(resized), pad, fit(warp), pad, fit(both)])
        cv2.imwrite(str(out / f"{name}_{target.replace(':', 'x')}.jpg"),
                    cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
    print(f"photos: input | resize | warp | crop+warp in {out}/")


if __name__ == "__main__":
    main()
