"""Straight lines stay straight: ``lines="none"`` against ``lines="auto"`` (issue 17).

    python bench/lines.py [--size 640] [--runs 3] [--seeds 12] [--first-seed 0]
                          [--weight W] [--min-length L] [--crop auto]
                          [--no-photos | --photos survey]

Cases:

- generated scenes (``bench/objects.py`` textures and objects) with drawn straight lines
  4 px wide, passing near the objects and next to them, retargeted 4:3 -> 1:1 and
  16:9 -> 1:1. A line's deviation is measured on the known drawn segment, mapped
  through the deformation's barycentric map (:func:`retarget.lines.line_bending`: the
  largest distance of its image from the chord, in output pixels). A plain resize maps a
  straight drawing to a straight line, so the straight drawing's own deviation under the
  map is 0 and the issue's target reads "at most 1 px";
- photos with real lines (``skimage.data.camera``, ``rocket``, ``stereo_motorcycle``):
  their lines are the segments ``lines="auto"`` detects, measured under both maps; with
  ``--photos survey`` instead every photo of ``bench/pipeline.py``'s survey (18, of every
  kind) at the four aspect changes, resized to ``--size``: photos nothing was tuned on.
  Their objects have no masks: the importance-weighted distortion and shrinking of
  :func:`retarget.crop.warp_score`, auto minus none, stands for them.

Per case: the largest line deviation with either setting (and how many lines exceed
1 px), the objects' proportion change (``bench/objects.py``; a factor >= 1) with either
setting, and the time of the whole pipeline: ``--runs`` interleaved runs per setting in
this process, the least of each, as a ratio auto / none. Everything with ``crop="none"``
(the warp alone, as ``bench/objects.py``) unless ``--crop auto``. The photos go side by
side (none | auto) to ``--out``, and with ``--gallery docs/gallery`` as the README's
``lines_<name>.jpg``.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import time
import warnings

import cv2
import numpy as np
from numpy.typing import NDArray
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
from skimage import data

from retarget import retarget
from retarget.crop import warp_score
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


def _clipped(width: int, height: int, point: complex, direction: complex,
             margin: float) -> tuple[float, float, float, float]:
    """The chord of the line through ``point`` along ``direction`` across the image,
    ``margin`` pixels inside its border, as (x0, y0, x1, y1)."""
    low, high = -math.inf, math.inf
    for origin, step, size in ((point.real, direction.real, width),
                               (point.imag, direction.imag, height)):
        if abs(step) < 1e-9:
            continue
        a, b = (margin - origin) / step, (size - margin - origin) / step
        low, high = max(low, min(a, b)), min(high, max(a, b))
    p, q = point + low * direction, point + high * direction
    return p.real, p.imag, q.real, q.imag


#: Where a random scene's lines pass, relative to its objects.
PLACES = ("near", "through", "away")


def random_scenes(width: int, height: int, seeds: range):
    """Random scenes: 1-2 ellipses (photo fills) over a random texture, 2-3 long lines at
    random angles (horizontal, vertical or any), each passing near an object (a gap of
    3-8 % of the shorter side), through one, or away from all (at least 12 %).

    Yields (name, image, object masks, drawn segments as (N, 2) complex pixel centres).
    """
    short = min(width, height)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        texture = str(rng.choice(["brick", "grass", "gravel", "photo"]))
        objects = []
        for _ in range(int(rng.integers(1, 3))):
            radius = rng.uniform(0.13, 0.22) * short
            ax, ay = radius * rng.uniform(0.75, 1.3), radius
            cx = rng.uniform(0.2, 0.8) * width
            cy = rng.uniform(0.3, 0.7) * height
            objects.append((cx + 1j * cy, ax, ay))
        masks = [_ellipse(width, height, c.real, c.imag, ax, ay) for c, ax, ay in objects]
        fills = [str(rng.choice(["astronaut", "coffee", "chelsea"])) for _ in masks]
        lines, places = [], []
        for _ in range(int(rng.integers(2, 4))):
            place = str(rng.choice(PLACES))
            kind = rng.choice(["horizontal", "vertical", "slanted"])
            angle = {"horizontal": 0.0, "vertical": math.pi / 2}.get(
                str(kind), rng.uniform(0, math.pi))
            direction = complex(math.cos(angle), math.sin(angle))
            centre, ax, ay = objects[int(rng.integers(len(objects)))]
            # The ellipse's extent across the line (its support in the normal direction).
            normal = 1j * direction
            reach = math.hypot(ax * normal.real, ay * normal.imag)
            if place == "near":
                offset = reach + rng.uniform(0.03, 0.08) * short
                point = centre + rng.choice([-1, 1]) * offset * normal
            elif place == "through":
                point = centre + rng.uniform(-0.4, 0.4) * reach * normal
            else:
                for _ in range(50):
                    point = complex(rng.uniform(0.05, 0.95) * width,
                                    rng.uniform(0.05, 0.95) * height)
                    gaps = [abs(((point - c) * np.conj(direction)).imag)
                            - math.hypot(a * normal.real, b * normal.imag)
                            for c, a, b in objects]
                    if min(gaps) >= 0.12 * short:
                        break
                else:
                    continue
            x0, y0, x1, y1 = _clipped(width, height, point, direction,
                                      rng.uniform(0.02, 0.06) * short)
            if math.hypot(x1 - x0, y1 - y0) < 0.4 * max(width, height):
                continue
            lines.append((x0, y0, x1, y1))
            places.append(place[0])
        if not lines:
            continue
        colour = (20, 20, 20) if rng.random() < 0.5 else (240, 240, 235)
        image = _draw(_compose(background(texture, width, height), masks, fills), lines,
                      colour)
        segments = np.array([[x0 + 1j * y0, x1 + 1j * y1] for x0, y0, x1, y1 in lines])
        yield f"#{seed} {''.join(places)}/{texture}", image, masks, segments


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



def survey_photos(size: int):
    """(name, image, target aspect, case) of every photo of ``bench/pipeline.py``'s survey
    (animals, people, objects, scenes, micrographs, text, textures: nothing was tuned on
    them but the three of :func:`photos`) at the four aspect changes, resized to the
    source aspect with ``size`` pixels on the long side; made one at a time (72 photos of
    4 MP would hold 0.9 GB)."""
    from pipeline import SURVEY, photo  # bench/pipeline.py

    for source, target in ASPECTS:
        width, height = input_shape(source, size)
        for name in SURVEY:
            yield name, photo(name, width, height), target, f"{source}->{target}"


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


#: The aspect changes of every generated scene.
ASPECTS = (("4:3", "1:1"), ("16:9", "1:1"), ("1:1", "16:9"), ("4:3", "9:16"))


def _row(name: str, case: str, count: int, excess: dict, change: float, ratio: float
         ) -> None:
    over = {key: int(np.sum(value > DEVIATION_TARGET)) for key, value in excess.items()}
    shown = f"{change:+9.4f}" if np.isfinite(change) else f"{'-':>9}"
    print(f"{name:<26}{case:<11}{count:>3}{excess['none'].max(initial=0):8.2f}"
          f"{over['none']:>3}{excess['auto'].max(initial=0):8.2f}{over['auto']:>3}"
          f"{shown}{ratio:7.2f}")


def _in_window(segments: NDArray[np.complex128], mesh) -> NDArray[np.complex128]:
    """The parts of segments (area coordinates) inside the rectangle a result's mesh
    covers (a cropped result's mesh covers its window: ``Mesh.origin``), as many rows
    (a segment wholly outside keeps its row, collapsed onto the window's corner, and
    measures 0)."""
    corner = complex(mesh.origin)
    low = np.array([corner.real, corner.imag])
    high = low + np.array([mesh.width, mesh.height])
    clipped = segments.copy()
    for k, (p, q) in enumerate(segments):  # a few segments: a loop is fine
        start, stop = 0.0, 1.0
        for axis, (a, b) in enumerate(((p.real, q.real), (p.imag, q.imag))):
            if a == b:
                if not low[axis] <= a <= high[axis]:
                    start, stop = 1.0, 0.0
                continue
            t0, t1 = sorted(((low[axis] - a) / (b - a), (high[axis] - a) / (b - a)))
            start, stop = max(start, t0), min(stop, t1)
        clipped[k] = (p + start * (q - p), p + stop * (q - p)) if start < stop else corner
    return clipped


def _plain(result) -> NDArray[np.complex128]:
    """The mesh under the plain resize to the result's size (a straight line's own map;
    of its window, when cropped)."""
    height, width = result.image.shape[:2]
    vertices = result.mesh.vertices - result.mesh.origin
    return (vertices.real * width / result.mesh.width
            + 1j * vertices.imag * height / result.mesh.height)


def _score(result, image) -> float:
    """:func:`retarget.crop.warp_score` of a result (of its window, when cropped), at the
    scale of the kept axis (a window cuts the squeezed one only)."""
    rows, cols = image.shape[:2]
    height, width = result.image.shape[:2]
    scale = max(width / cols, height / rows)
    return warp_score(result.mesh, result.deformed, result.face_importance, scale)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=640, help="long side of the scenes")
    parser.add_argument("--runs", type=int, default=3, help="timed runs per setting")
    parser.add_argument("--seeds", type=int, default=12, help="random scenes per aspect")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="seed of the first random scene (12 and on: scenes nothing "
                             "was tuned on)")
    parser.add_argument("--weight", type=float, default=None, help="line_weight")
    parser.add_argument("--min-length", type=float, default=None, help="line_min_length")
    parser.add_argument("--crop", default="none")
    parser.add_argument("--no-photos", action="store_true", help="generated scenes only")
    parser.add_argument("--photos", choices=("lines", "survey"), default="lines",
                        help="lines: camera, rocket and stereo_motorcycle (side by side to "
                             "--out); survey: every photo of bench/pipeline.py's survey at "
                             "the four aspect changes, resized to --size (no images)")
    parser.add_argument("--gallery", default=None,
                        help="also write the photos side by side as lines_<name>.jpg there "
                             "(the README's gallery: docs/gallery)")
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
    print(f"per case: the largest line deviation beyond the straight drawing's own (output "
          f"px) and the lines over {DEVIATION_TARGET:g} px, none and auto; the objects' "
          f"proportion change, auto minus none (worst object); time auto / none (least of "
          f"{args.runs} interleaved runs). Random scenes: lines n(ear), t(hrough), a(way)")
    print(f"{'case':<26}{'aspect':<11}{'n':>3}{'none':>8}{'>1':>3}{'auto':>8}{'>1':>3}"
          f"{'prop':>9}{'time':>7}")
    worst_excess, over_lines, all_lines = 0.0, 0, 0
    changes: list[float] = []
    ratios: list[float] = []
    total = {"none": 0.0, "auto": 0.0}
    # Warm up (the compiled renderer, OpenCV's first calls) before anything is timed.
    retarget(data.camera()[:64, :64], aspect="1:2", lines="auto")
    for source, target in ASPECTS:
        width, height = input_shape(source, args.size)
        scenes = [*line_scenes(width, height),
                  *random_scenes(width, height,
                                 range(args.first_seed, args.first_seed + args.seeds))]
        for name, image, masks, segments in scenes:
            results, seconds = _timed(image, target, args.runs, **options)
            area = segments + (0.5 + 0.5j)  # pixel centres -> area coordinates
            labels = label_image(Scene(name, image, tuple(masks)))
            excess, proportion = {}, {}
            for key, result in results.items():
                # A plain resize keeps the drawing straight: its own deviation, 0 up to
                # the barycentric interpolant's rounding, is measured on the same part
                # (the window, when cropped) and subtracted.
                seen = _in_window(area, result.mesh)
                own = line_bending(result.mesh, _plain(result), seen)
                excess[key] = line_bending(result.mesh, result.deformed, seen) - own
                after = warped_labels(result, labels)
                proportion[key] = np.array([proportion_change(labels == k, after == k)
                                            for k in range(1, len(masks) + 1)])
            change = float(np.max(proportion["auto"] - proportion["none"]))
            ratio = seconds["auto"] / seconds["none"]
            for key in total:
                total[key] += seconds[key]
            ratios.append(ratio)
            changes.append(change)
            worst_excess = max(worst_excess, float(excess["auto"].max()))
            over_lines += int(np.sum(excess["auto"] > DEVIATION_TARGET))
            all_lines += excess["auto"].size
            _row(name, f"{source}->{target}", segments.shape[0], excess, change, ratio)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.no_photos:
        real = iter(())
    elif args.photos == "survey":
        real = survey_photos(args.size)
    else:
        real = ((name, image, target, f"->{target}") for name, image, target in photos())
    # The photos' objects have no masks: the importance-weighted distortion and shrinking
    # of crop.warp_score, auto minus none, stands for them.
    score_changes: list[float] = []
    for name, image, target, case in real:
        results, seconds = _timed(image, target, args.runs, **options)
        score_changes.append(_score(results["auto"], image) - _score(results["none"], image))
        if args.photos == "lines":
            pair = [np.atleast_3d(results[key].image) for key in ("none", "auto")]
            gap = np.full((pair[0].shape[0], 8, pair[0].shape[2]), 255, np.uint8)
            side_by_side = np.concatenate([pair[0], gap, pair[1]], axis=1)
            if side_by_side.shape[2] == 3:
                side_by_side = cv2.cvtColor(side_by_side, cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(out / f"{name}_none_auto.png"), side_by_side)
            if args.gallery:
                cv2.imwrite(str(pathlib.Path(args.gallery) / f"lines_{name}.jpg"), side_by_side,
                            [cv2.IMWRITE_JPEG_QUALITY, 80, cv2.IMWRITE_JPEG_OPTIMIZE, 1])
        # Real lines: the segments lines="auto" detects, measured under both maps (a
        # plain resize keeps them straight: their own deviation is 0).
        segments = results["auto"].lines
        excess = {key: line_bending(r.mesh, r.deformed, segments)
                  for key, r in results.items()}
        ratio = seconds["auto"] / seconds["none"]
        for key in total:
            total[key] += seconds[key]
        ratios.append(ratio)
        worst_excess = max(worst_excess, float(excess["auto"].max(initial=0)))
        over_lines += int(np.sum(excess["auto"] > DEVIATION_TARGET))
        all_lines += excess["auto"].size
        _row(name, case, segments.shape[0], excess, float("nan"), ratio)
    print()
    worse = int(np.sum(np.array(changes) > PROPORTION_TARGET))
    slow = int(np.sum(np.array(ratios) > TIME_TARGET))
    print(f"{len(ratios)} cases, {args.runs} timed runs per setting and case")
    print(f"lines: {over_lines} of {all_lines} more than {DEVIATION_TARGET:g} px beyond their "
          f"straight drawing with lines='auto', worst {worst_excess:.2f} px "
          f"(target: none over {DEVIATION_TARGET:g})")
    print(f"objects: {worse} of {len(changes)} cases worse by more than {PROPORTION_TARGET} in "
          f"proportion with lines='auto', worst {max(changes):+.4f} "
          f"(target: none over {PROPORTION_TARGET})")
    print(f"time: auto / none median {statistics.median(ratios):.2f}, all cases together "
          f"{total['auto'] / total['none']:.2f}, worst {max(ratios):.2f}, {slow} cases over "
          f"{TIME_TARGET} (target: at most {TIME_TARGET})")
    if score_changes:
        print(f"photos: importance-weighted distortion and shrinking (crop.warp_score) auto "
              f"minus none, mean {statistics.mean(score_changes):+.4f}, median "
              f"{statistics.median(score_changes):+.4f}, largest {max(score_changes):+.4f}, "
              f"{sum(change > 0.01 for change in score_changes)} of {len(score_changes)} "
              f"over +0.01")
    if not args.no_photos and args.photos == "lines":
        print(f"photos side by side in {out}/")


if __name__ == "__main__":
    main()
