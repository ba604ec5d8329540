"""Cost of each importance cue at the pipeline's working size, and our fine-grained
saliency against OpenCV's ``StaticSaliencyFineGrained`` in the same run.

    python bench/importance.py [--runs 21]

Each photo (skimage.data) is shrunk as the pipeline shrinks a 1 MP 4:3 photo (long side
256). Prints the median time of every cue, the salient-object cue's against the
fine-grained cue's (issue: it must cost no more; set when the fine-grained cue took about
2 ms here, before its kernel was vectorised, since when the ratio is about 2 with the
salient-object cue unchanged, 2.2-2.8 since the cue's texture channel: 1.9 -> 2.7 ms),
and of ``fine_grained_saliency`` (numba) next to
OpenCV's ``computeSaliency`` on the same image, with their ratio and whether the two maps
are equal bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np
from skimage import data

from retarget import importance
from retarget.importance import fine_grained_saliency, working_image

PHOTOS = ("chelsea", "coffee", "astronaut", "camera")


def median_ms(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm (compilation, cascades)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def report(name: str, runs: int, opencv: cv2.saliency.StaticSaliencyFineGrained) -> None:
    image = getattr(data, name)()
    if image.ndim == 2:
        image = np.dstack([image] * 3)
    full = cv2.resize(image, (1155, 866), interpolation=cv2.INTER_CUBIC)
    resize = median_ms(lambda: working_image(full, 256), runs)
    small, _ = working_image(full, 256)
    bgr = cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
    gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    cues = {
        "contrast": lambda: importance._contrast(bgr, gray),
        "edges": lambda: importance._edges(bgr, gray),
        "fine_grained": lambda: importance._fine_grained(bgr, gray),
        "objects": lambda: importance._objects(bgr, gray),
        "faces": lambda: importance._faces(gray),
    }
    times = {k: median_ms(f, runs) for k, f in cues.items()}
    shown = "  ".join(f"{k} {t:5.2f}" for k, t in times.items())
    ours = median_ms(lambda: fine_grained_saliency(gray), runs)
    theirs = median_ms(lambda: opencv.computeSaliency(bgr), runs)
    equal = np.array_equal(fine_grained_saliency(gray), opencv.computeSaliency(bgr)[1])
    print(f"{name:<10} {small.shape[1]}x{small.shape[0]}  resize {resize:5.2f}  {shown}")
    print(f"{'':<10} salient objects / fine-grained cue: "
          f"{times['objects'] / times['fine_grained']:4.2f}")
    print(f"{'':<10} fine-grained saliency: ours {ours:5.2f}, OpenCV {theirs:5.2f} "
          f"({theirs / ours:3.1f}x), equal bit for bit: {equal}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=21)
    args = parser.parse_args()
    print(f"OpenCV threads {cv2.getNumThreads()}, median of {args.runs} runs, ms")
    opencv = cv2.saliency.StaticSaliencyFineGrained_create()
    for name in PHOTOS:
        report(name, args.runs, opencv)


if __name__ == "__main__":
    main()
