"""End-to-end retargeting speed per stage and per aspect change, against a bare remap.

    python bench/pipeline.py [--runs 3] [--big-runs 1] [--no-big] [--photos survey]

Cases: 4:3 -> 1:1, 16:9 -> 1:1, 1:1 -> 16:9 and 4:3 -> 9:16, each on photos of
skimage.data (chelsea, coffee, astronaut, or ``--photos``) resized to about 1 megapixel
and 12 megapixels. Prints, per case, the median (over runs, then over photos) of each
stage (importance, mesh, solve, render, total) and the number of fold-over stiffening
rounds (the median over photos and the most), every time as a multiple of a bare 1 MP
``cv2.remap`` (bilinear, RGB uint8, float32 maps) measured in the same run, and the total
relative to the 4:3 -> 1:1 case of the same size. Targets (issue 14): each 1 MP case
within 12x remap and within 1.5x of the 4:3 -> 1:1 case. The photos of a case have one
size, so after the first run a job finds its size's geometry and symbolic factorisation
cached, as in a batch or the service; ``--cold`` clears them before every run.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import cv2
import numpy as np
from skimage import data

from retarget.pipeline import retarget

PHOTOS = ("chelsea", "coffee", "astronaut")
#: ``--photos survey``: photos of every kind skimage.data ships (animals, people, objects,
#: scenes, micrographs, text, textures). The three above fold least: at 4:3 -> 9:16 they
#: take 4-7 fold-over rounds, these 0-8 (5.5 on average at 0.3 MP).
SURVEY = ("chelsea", "coffee", "astronaut", "camera", "rocket", "stereo_motorcycle",
          "immunohistochemistry", "hubble_deep_field", "coins", "page", "text", "retina",
          "cat", "colorwheel", "brick", "grass", "gravel", "moon")
#: (label, source width:height, target aspect)
CASES = (
    ("4:3 -> 1:1", (4, 3), "1:1"),
    ("16:9 -> 1:1", (16, 9), "1:1"),
    ("1:1 -> 16:9", (1, 1), "16:9"),
    ("4:3 -> 9:16", (4, 3), "9:16"),
)
STAGES = ("importance", "mesh", "solve", "crop", "render", "total")
SIZES = (("1 MP", 1.0e6), ("12 MP", 12.0e6))


def photo(name: str, width: int, height: int) -> np.ndarray:
    image = getattr(data, name)()
    if isinstance(image, tuple):  # stereo_motorcycle: (left, right, disparity)
        image = image[0]
    if image.ndim == 2:
        image = np.dstack([image] * 3)
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_CUBIC)


def source_size(pixels: float, ratio: tuple[int, int]) -> tuple[int, int]:
    """(width, height) with about ``pixels`` pixels and the ratio ``w:h``."""
    w, h = ratio
    height = round((pixels * h / w) ** 0.5)
    return round(height * w / h), height


def remap_seconds(runs: int = 50) -> float:
    """Median time of a bare bilinear ``cv2.remap`` of a 1 MP RGB image (1155 x 866)."""
    rows, cols = 866, 1155
    image = np.random.default_rng(0).integers(0, 256, (rows, cols, 3), dtype=np.uint8)
    y, x = np.mgrid[:rows, :cols].astype(np.float32)
    map_x, map_y = x * 0.97 + 3.0, y * 0.98 + 2.0
    cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR)
    times = []
    for _ in range(runs):
        tic = time.perf_counter()
        cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR)
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def clear_size_caches() -> None:
    """Forget what the library keeps per image size (geometry, assembly plans, symbolic
    factorisations, index maps, condition estimates), so that the next job runs as the
    first of its size would."""
    from retarget import energy, importance, pipeline, solve

    pipeline._shared_geometry.cache_clear()
    importance._PIXEL_FACES.clear()
    energy._PLANS.clear()
    with solve._SYMBOLIC_LOCK:
        solve._SYMBOLIC.clear()
    solve._BLOCKS.clear()
    pipeline._PROBES.clear()
    pipeline._SOLVERS.clear()


def time_case(image: np.ndarray, aspect: str, runs: int, crop: str,
              cold: bool = False) -> dict[str, float]:
    """Median stage times (seconds), stiffening rounds and flips of ``retarget`` over runs,
    and ``remap``, the median bare remap measured between the runs (the machine's speed
    drifts within a run, so each case gets its own baseline)."""
    stages: dict[str, list[float]] = {"remap": []}
    for _ in range(runs):
        stages["remap"].append(remap_seconds(9))
        if cold:
            clear_size_caches()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = retarget(image, aspect=aspect, crop=crop)
        for key in STAGES:
            stages.setdefault(key, []).append(result.timings.get(key, 0.0))
        stages.setdefault("rounds", []).append(result.diagnostics["stiffening_rounds"])
        stages.setdefault("flipped", []).append(result.diagnostics["flipped_faces"])
    return {key: statistics.median(values) for key, values in stages.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs per 1 MP photo")
    parser.add_argument("--big-runs", type=int, default=1, help="runs per 12 MP photo")
    parser.add_argument("--no-big", action="store_true", help="skip the 12 MP cases")
    parser.add_argument("--crop", default="auto",
                        help="crop of retarget(): auto (the default), none or a fraction; "
                        "'crop' is the time of the crop candidates' solves")
    parser.add_argument("--cold", action="store_true",
                        help="every run as the first of its size: the per-size caches "
                        "(geometry, assembly, symbolic factorisation) cleared before it")
    parser.add_argument("--photos", default=",".join(PHOTOS),
                        help="comma-separated skimage.data names, or 'survey' for "
                        f"{len(SURVEY)} photos of every kind")
    args = parser.parse_args()
    photos = SURVEY if args.photos == "survey" else tuple(
        name.strip() for name in args.photos.split(",") if name.strip())
    unknown = [name for name in photos if not callable(getattr(data, name, None))]
    if unknown or not photos:
        parser.error(f"--photos: not skimage.data photos: {', '.join(unknown) or '(none)'}")
    # Warm caches (element matrices, JIT, cascades) before anything is timed.
    retarget(photo(photos[0], 640, 480), aspect="1:1")
    cold = "; cold (per-size caches cleared before every run)" if args.cold else ""
    print(f"OpenCV threads {cv2.getNumThreads()}; bare 1 MP remap measured between runs; "
          f"crop={args.crop}{cold}; "
          f"photos {', '.join(photos)}; medians over {args.runs} runs "
          f"(1 MP) / {args.big_runs} (12 MP), then over photos; times in bare remaps")
    header = "".join(f"{s:>11}" for s in STAGES)
    for label, pixels in SIZES:
        if args.no_big and pixels > 2e6:
            continue
        runs = args.runs if pixels < 2e6 else args.big_runs
        print(f"\n{label:<6}{'case':<14}{header}{'rounds':>8}{'max':>5}{'flips':>7}"
              f"{'vs 4:3->1:1':>13}{'remap':>10}")
        reference = None
        for case, ratio, aspect in CASES:
            width, height = source_size(pixels, ratio)
            per_photo = [time_case(photo(name, width, height), aspect, runs, args.crop,
                                   args.cold) for name in photos]
            median = {k: statistics.median(p[k] for p in per_photo) for k in per_photo[0]}
            remap = median["remap"]
            relative = median["total"] / remap
            reference = relative if reference is None else reference
            shown = "".join(f"{median[s] / remap:10.1f}x" for s in STAGES)
            most = max(p["rounds"] for p in per_photo)
            print(f"{'':<6}{case:<14}{shown}{median['rounds']:8g}{most:5g}{median['flipped']:7g}"
                  f"{relative / reference:12.2f}x{remap * 1e3:8.2f}ms")


if __name__ == "__main__":
    main()
