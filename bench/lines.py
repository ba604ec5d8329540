"""Straight lines stay straight: ``lines="none"`` against ``lines="auto"`` (issue 17).

    python bench/lines.py [--size 640] [--runs 3] [--weight W] [--min-length L]

Cases:

- generated scenes (``bench/objects.py`` textures and objects) with drawn straight lines
  4 px wide, passing near the objects and next to them, retargeted 4:3 -> 1:1 and
  16:9 -> 1:1. A line's deviation is measured on the known drawn segment, mapped
  through the deformation's barycentric map (:func:`retarget.lines.line_bending`: the
  largest distance of its image from the chord, in output pixels). A plain resize maps a
  straight drawing to a straight line, so the straight drawing's own deviation under the
  map is 0 and the issue's target reads "at most 1 px";
- photos with real lines (``skimage.data.camera``, ``rocket``, ``stereo_motorcycle``):
  their lines are the segments ``lines="auto"`` detects, measured under both maps.

Per case: the largest line deviation with either setting (and how many lines exceed
1 px), the objects' proportion change (``bench/objects.py``; a factor >= 1) with either
setting, and the time of the whole pipeline: ``--runs`` interleaved runs per setting in
this process, the least of each, as a ratio auto / none. Everything with ``crop="none"``
(the warp alone, as ``bench/objects.py``) unless ``--crop auto``. The photos go side by
side (none | auto) to ``--out``.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time
import warnings

import cv2
import numpy as np
from numpy.typing import NDArray
from skimage import data

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from objects import (
    Scene,
    _compose,
    _ellipse,
    background,
    input_shape,
    label_image,
    proportion_change,
    warped_labels,
)

from retarget import retarget
from retarget.lines import line_bending

#: Issue 17's targets.
DEVIATION_TARGET = 1.0
PROPORTION_TARGET = 0.01
TIME_TARGET = 1.15
#: Width of the drawn lines, pixels.
LINE_WIDTH = 4


def _draw(image: NDArray[np.uint8], lines: list[tuple[float, float, float, float]],
          colour: tuple[int, int, int]) -> NDArray[np.uint8]:
    """Lines (x0, y0, x1, y1) in pixel-centre coordinates, antialiased."""
    out = image.copy()
    shift = 4
    for x0, y0, x1, y1 in lines:
        cv2.line(out, (round(x0 * 16), round(y0 * 16)), (round(x1 * 16), round(y1 * 16)),
                 colour, LINE_WIDTH, cv2.LINE_AA, shift)
    return out


def line_scenes(width: int, height: int):
    """(name, image, object masks, drawn segments as (N, 2) complex pixel centres)."""
    short = min(width, height)
    cases = []
    # Three long lines and a salient disk, one line passing just above the disk (the
    # issue's scene).
    disk = _ellipse(width, height, 0.5 * width, 0.55 * height, 0.22 * short, 0.22 * short)
    top = 0.55 * height - 0.22 * short - 0.04 * short
    lines = [(0.03 * width, top, 0.97 * width, top),
             (0.12 * width, 0.08 * height, 0.12 * width, 0.92 * height),
             (0.8 * width, 0.06 * height, 0.95 * width, 0.94 * height)]
    cases.append(("3 lines+disk/brick", background("brick", width, height), [disk],
                  ["astronaut"], lines, (20, 20, 20)))
    # A horizon over grass, an ellipse standing on it, a pole beside it.
    ellipse = _ellipse(width, height, 0.45 * width, 0.6 * height, 0.25 * short, 0.15 * short)
    horizon = 0.6 * height - 0.15 * short - 0.03 * short
    lines = [(0.02 * width, horizon, 0.98 * width, horizon),
             (0.45 * width + 0.31 * short, 0.1 * height, 0.45 * width + 0.31 * short,
              0.95 * height)]
    cases.append(("horizon+pole/grass", background("grass", width, height), [ellipse],
                  ["coffee"], lines, (240, 240, 240)))
    # Two disks on gravel, a line passing between them and one under both.
    left = _ellipse(width, height, 0.27 * width, 0.45 * height, 0.16 * short, 0.16 * short)
    right = _ellipse(width, height, 0.73 * width, 0.45 * height, 0.15 * short, 0.15 * short)
    lines = [(0.5 * width, 0.05 * height, 0.5 * width, 0.95 * height),
             (0.04 * width, 0.45 * height + 0.21 * short, 0.96 * width,
              0.45 * height + 0.21 * short)]
    cases.append(("2 disks+cross/gravel", background("gravel", width, height),
                  [left, right], ["coffee", "astronaut"], lines, (30, 30, 160)))
    for name, bg, masks, fills, lines, colour in cases:
        image = _draw(_compose(bg, masks, fills), lines, colour)
        segments = np.array([[x0 + 1j * y0, x1 + 1j * y1] for x0, y0, x1, y1 in lines])
        yield name, image, masks, segments


def photos():
    """(name, image, target aspect) of photos with real lines."""
    yield "camera", data.camera(), "3:4"
    yield "rocket", data.rocket(), "1:1"
    try:
        motorcycle = data.stereo_motorcycle()[0]
    except Exception as error:
        print(f"stereo_motorcycle unavailable: {error}")
    else:
        yield "motorcycle", motorcycle, "1:1"


def _timed(image, aspect, runs, **options):
    """Results and the least total seconds of ``runs`` runs of each option set,
    interleaved (the least: the machine is shared, and other processes only add time)."""
    seconds: dict[str, list[float]] = {key: [] for key in options}
    results = {}
    for _ in range(runs):
        for key, opts in options.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tic = time.perf_counter()
                results[key] = retarget(image, aspect=aspect, **opts)
                seconds[key].append(time.perf_counter() - tic)
    return results, {key: min(v) for key, v in seconds.items()}


def _row(name, case, dev_none, dev_auto, prop_none, prop_auto, ratio, count):
    over_none = int(np.sum(dev_none > DEVIATION_TARGET))
    over_auto = int(np.sum(dev_auto > DEVIATION_TARGET))
    props = (f"{prop_none:8.3f}{prop_auto:8.3f}" if np.isfinite(prop_none)
             else f"{'-':>8}{'-':>8}")
    print(f"{name:<22}{case:<10}{count:>4}{dev_none.max(initial=0):9.2f}{over_none:>4}"
          f"{dev_auto.max(initial=0):9.2f}{over_auto:>4}{props}{ratio:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=640, help="long side of the scenes")
    parser.add_argument("--runs", type=int, default=3, help="timed runs per setting")
    parser.add_argument("--weight", type=float, default=None, help="line_weight")
    parser.add_argument("--min-length", type=float, default=None, help="line_min_length")
    parser.add_argument("--crop", default="none")
    parser.add_argument("--out", default="bench/out/lines",
                        help="where the photos' side-by-side images (none | auto) go")
    args = parser.parse_args()
    extra = {}
    if args.weight is not None:
        extra["line_weight"] = args.weight
    if args.min_length is not None:
        extra["line_min_length"] = args.min_length
    options = {"none": dict(lines="none", crop=args.crop),
               "auto": dict(lines="auto", crop=args.crop, **extra)}
    print(f"largest line deviation (output px) and lines over {DEVIATION_TARGET:g} px, "
          f"proportion change (factor >= 1), time auto/none (best of {args.runs})")
    print(f"{'case':<22}{'aspect':<10}{'n':>4}{'none':>9}{'>1':>4}{'auto':>9}{'>1':>4}"
          f"{'p none':>8}{'p auto':>8}{'time':>8}")
    ratios, worst_auto, worst_prop = [], 0.0, -1.0
    # Warm up (the compiled renderer, OpenCV's first calls) before anything is timed.
    retarget(data.camera()[:64, :64], aspect="1:2", lines="auto")
    for source, target in (("4:3", "1:1"), ("16:9", "1:1")):
        width, height = input_shape(source, args.size)
        for name, image, masks, segments in line_scenes(width, height):
            results, seconds = _timed(image, target, args.runs, **options)
            area = segments + (0.5 + 0.5j)  # pixel centres -> area coordinates
            labels = label_image(Scene(name, image, tuple(masks)))
            dev, prop = {}, {}
            for key, result in results.items():
                dev[key] = line_bending(result.mesh, result.deformed, area)
                after = warped_labels(result, labels)
                prop[key] = max(proportion_change(labels == k, after == k)
                                for k in range(1, len(masks) + 1))
            ratio = seconds["auto"] / seconds["none"]
            ratios.append(ratio)
            worst_auto = max(worst_auto, float(dev["auto"].max()))
            worst_prop = max(worst_prop, prop["auto"] - prop["none"])
            _row(name, f"{source}->{target}", dev["none"], dev["auto"], prop["none"],
                 prop["auto"], ratio, segments.shape[0])
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, image, target in photos():
        results, seconds = _timed(image, target, args.runs, **options)
        pair = [np.atleast_3d(results[key].image) for key in ("none", "auto")]
        gap = np.full((pair[0].shape[0], 8, pair[0].shape[2]), 255, np.uint8)
        side_by_side = np.concatenate([pair[0], gap, pair[1]], axis=1)
        if side_by_side.shape[2] == 3:
            side_by_side = cv2.cvtColor(side_by_side, cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(out / f"{name}_none_auto.png"), side_by_side)
        segments = results["auto"].lines
        dev = {key: line_bending(r.mesh, r.deformed, segments) for key, r in results.items()}
        ratio = seconds["auto"] / seconds["none"]
        ratios.append(ratio)
        _row(name, f"->{target}", dev["none"], dev["auto"], float("nan"), float("nan"),
             ratio, segments.shape[0])
        worst_auto = max(worst_auto, float(dev["auto"].max(initial=0)))
    print()
    print(f"worst line deviation with lines='auto': {worst_auto:.2f} px "
          f"(target {DEVIATION_TARGET:g}); worst proportion change added: {worst_prop:+.4f} "
          f"(target {PROPORTION_TARGET}); time ratio median {statistics.median(ratios):.2f}, "
          f"max {max(ratios):.2f} (target {TIME_TARGET}); photos side by side in {out}/")


if __name__ == "__main__":
    main()
