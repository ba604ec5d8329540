"""Fold-over rounds at strong aspect changes: the stall rule against the full rounds.

    python bench/folds.py [--size 480] [--seeds 24] [--first-seed 12] [--runs 2]
                          [--crop auto] [--no-photos]

Without a line term, local stiffening stops after ``FOLDOVER_STALL`` rounds in a row
that leave no fewer folds than the fewest so far, and the blends towards uniform weights
take over (:func:`retarget.pipeline._solve_without_foldovers`). This compares it, in one
process, with the full ``FOLDOVER_ROUNDS`` (the stall set out of reach), on:

- the random scenes of ``bench/lines.py`` (one or two objects with known masks over a
  texture, long lines drawn near and through them) at 4:3 -> 1:3, 9:16 -> 16:9,
  3:4 -> 21:9 and 1:1 -> 3:1: the worst object's proportion change (``bench/objects.py``;
  a factor >= 1) under each rule;
- photos of ``skimage.data`` at 640 x 427 and 300 x 800 to 21:9, 16:9, 9:16, 1:3, 3:1
  and 1:1: the importance-weighted distortion and shrinking
  (:func:`retarget.crop.warp_score`) under each rule.

Per case: fold-over rounds and the least time of ``--runs`` interleaved runs under each
rule; then the totals, the time ratio stall / full, the mean and worst measure, and how
many cases each rule made better than the other (by over 0.01 in proportion, 5 % in
score). Everything with ``lines="none"``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from lines import _score, random_scenes
from objects import Scene, input_shape, label_image, proportion_change, warped_labels
from pipeline import photo

from retarget import pipeline, retarget

#: (source aspect, target aspect) of the generated scenes.
SCENE_CASES = (("4:3", "1:3"), ("9:16", "16:9"), ("3:4", "21:9"), ("1:1", "3:1"))
PHOTOS = ("chelsea", "coffee", "astronaut", "camera", "rocket", "brick", "grass", "coins",
          "retina", "stereo_motorcycle")
PHOTO_SIZES = ((640, 427), (300, 800))
PHOTO_ASPECTS = ("21:9", "16:9", "9:16", "1:3", "3:1", "1:1")
#: The two rules: the library's, and a stall count no solve reaches (the full rounds).
RULES = {"stall": pipeline.FOLDOVER_STALL, "full": 10**9}


def _timed(image, aspect: str, runs: int, crop: str):
    """Results and least seconds per rule, the rules interleaved run by run, after an
    untimed call (the first of an image size builds its geometry and factorisations)."""
    seconds: dict[str, list[float]] = {rule: [] for rule in RULES}
    results = {}
    retarget(image, aspect=aspect, crop=crop, lines="none")
    try:
        for run in range(runs):
            # Each rule goes first in every other run: the first of a pair ran slower.
            for rule, stall in list(RULES.items())[::1 if run % 2 == 0 else -1]:
                pipeline.FOLDOVER_STALL = stall
                tic = time.perf_counter()
                results[rule] = retarget(image, aspect=aspect, crop=crop, lines="none")
                seconds[rule].append(time.perf_counter() - tic)
    finally:
        pipeline.FOLDOVER_STALL = RULES["stall"]
    return results, {rule: min(values) for rule, values in seconds.items()}


def _summary(label: str, rows: list[tuple[dict, dict, dict]], margin, relative: bool
             ) -> None:
    """Totals over rows of (rounds, seconds, measure) per rule."""
    rounds = {rule: sum(row[0][rule] for row in rows) for rule in RULES}
    seconds = {rule: sum(row[1][rule] for row in rows) for rule in RULES}
    values = {rule: np.array([row[2][rule] for row in rows]) for rule in RULES}
    tolerance = values["full"] * margin if relative else margin
    better = int(np.sum(values["stall"] + tolerance < values["full"]))
    worse = int(np.sum(values["stall"] > values["full"] + tolerance))
    print(f"{label}: {len(rows)} cases, rounds {rounds['full']} -> {rounds['stall']}, "
          f"time {seconds['full']:.2f} -> {seconds['stall']:.2f} s "
          f"(stall / full {seconds['stall'] / seconds['full']:.2f}), mean "
          f"{values['full'].mean():.4f} -> {values['stall'].mean():.4f}, worst "
          f"{values['full'].max():.3f} -> {values['stall'].max():.3f}; {better} better, "
          f"{worse} worse")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=480, help="long side of the scenes")
    parser.add_argument("--seeds", type=int, default=24, help="random scenes per case")
    parser.add_argument("--first-seed", type=int, default=12)
    parser.add_argument("--runs", type=int, default=2, help="timed runs per rule")
    parser.add_argument("--crop", default="auto")
    parser.add_argument("--no-photos", action="store_true", help="generated scenes only")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    print(f"FOLDOVER_STALL {RULES['stall']} (stall) against the full {pipeline.FOLDOVER_ROUNDS}"
          f" rounds (full); crop={args.crop}; least of {args.runs} interleaved runs")
    print(f"{'case':<28}{'aspect':<14}{'rounds':>12}{'ms':>14}{'measure':>18}")
    retarget(np.zeros((64, 96, 3), np.uint8), aspect="1:3")  # compile and warm up
    scene_rows = []
    for source, target in SCENE_CASES:
        width, height = input_shape(source, args.size)
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        for name, image, masks, _ in random_scenes(width, height, seeds):
            results, seconds = _timed(image, target, args.runs, args.crop)
            labels = label_image(Scene(name, image, tuple(masks)))
            worst = {}
            for rule, result in results.items():
                after = warped_labels(result, labels)
                worst[rule] = max(proportion_change(labels == k, after == k)
                                  for k in range(1, len(masks) + 1))
            rounds = {rule: r.diagnostics["stiffening_rounds"] for rule, r in results.items()}
            scene_rows.append((rounds, seconds, worst))
            print(f"{name:<28}{source + '->' + target:<14}{rounds['full']:>6}{rounds['stall']:>6}"
                  f"{1e3 * seconds['full']:>7.0f}{1e3 * seconds['stall']:>7.0f}"
                  f"{worst['full']:>9.3f}{worst['stall']:>9.3f}")
    photo_rows = []
    for name in () if args.no_photos else PHOTOS:
        for width, height in PHOTO_SIZES:
            image = photo(name, width, height)
            for target in PHOTO_ASPECTS:
                results, seconds = _timed(image, target, args.runs, args.crop)
                score = {rule: _score(r, image) for rule, r in results.items()}
                rounds = {rule: r.diagnostics["stiffening_rounds"]
                          for rule, r in results.items()}
                photo_rows.append((rounds, seconds, score))
                print(f"{name:<28}{f'{width}x{height}->{target}':<14}{rounds['full']:>6}"
                      f"{rounds['stall']:>6}{1e3 * seconds['full']:>7.0f}"
                      f"{1e3 * seconds['stall']:>7.0f}{score['full']:>9.3f}"
                      f"{score['stall']:>9.3f}")
    print()
    _summary("scenes, worst object's proportion change", scene_rows, 0.01, relative=False)
    if photo_rows:
        _summary("photos, importance-weighted distortion and shrinking", photo_rows, 0.05,
                 relative=True)


if __name__ == "__main__":
    main()
