"""retarget against its peers on the same photos and targets, in process and whole-process.

    python bench/peers.py [--runs 3] [--seam-runs 1] [--copies 4] [--steady 5]
                          [--format jpg] [--no-seam] [--no-magick]

Cases: those of bench/pipeline.py (4:3 -> 1:1, 16:9 -> 1:1, 1:1 -> 16:9, 4:3 -> 9:16),
each on photos of skimage.data resized to about 1 megapixel.

- In process: ``retarget`` (median of ``--runs``) against PyPI ``seam-carving`` 1.1.0
  (``seam_carving.resize``, backward energy, median of ``--seam-runs``; seconds per image).
  Target (issue 14): retarget at least 100x faster.
- Whole process, batch throughput: ``retarget batch --jobs 2`` over the files of a case
  (``--copies`` copies of each photo, JPEG quality 95 or PNG, written in that format)
  against ImageMagick ``convert IN -liquid-rescale WxH! OUT`` (liblqr), two processes at
  a time over the same files; wall time per case, process start, decoding and encoding
  included. Also ``retarget batch`` over one image (the batch's fixed cost: interpreter,
  imports, warm-up) and the steady rate: a second batch of ``--steady`` times as many
  files, whose extra seconds over the first, per extra file, are our wall seconds per
  image once the workers run (process and worker start cancel out), against
  ImageMagick's wall seconds per image. Target: retarget at least 15x faster. Skipped
  with a message when ImageMagick (with the lqr delegate) is missing: ``apt-get install
  imagemagick``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
from pipeline import CASES, PHOTOS, clear_size_caches, photo, source_size

from retarget.pipeline import retarget, target_size

ROOT = pathlib.Path(__file__).resolve().parent.parent
JOBS = 2


def median_seconds(function, runs: int, before=None) -> float:
    """Median seconds of ``function()`` over ``runs`` calls, ``before()`` untimed ahead of
    each."""
    times = []
    for _ in range(runs):
        if before is not None:
            before()
        tic = time.perf_counter()
        function()
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def imagemagick() -> list[str] | None:
    """The command of an ImageMagick with liquid rescale (liblqr), or None."""
    candidates = [shutil.which("magick"), *(
        str(pathlib.Path(folder) / "convert") for folder in os.get_exec_path())]
    for candidate in candidates:
        if not candidate or not os.access(candidate, os.X_OK):
            continue
        try:
            version = subprocess.run([candidate, "-version"], capture_output=True, text=True,
                                     timeout=30)
            configure = subprocess.run([candidate, "-list", "configure"], capture_output=True,
                                       text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        delegates = [line for line in configure.stdout.splitlines()
                     if line.startswith("DELEGATES")]
        if version.stdout.startswith("Version: ImageMagick") and any(
                "lqr" in line.split() for line in delegates):
            return [candidate]
    return None


def in_process(images: dict[str, np.ndarray], aspect: str, runs: int, seam_runs: int,
               seam: bool, cold: bool = False) -> tuple[float, float | None]:
    """Median over photos of retarget's and seam-carving's median seconds per image
    (``cold``: every retarget run as the first of its size)."""
    ours, theirs = [], []
    for image in images.values():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ours.append(median_seconds(lambda image=image: retarget(image, aspect=aspect),
                                       runs, clear_size_caches if cold else None))
        if seam:
            import seam_carving

            rows, cols = image.shape[:2]
            size = target_size(cols, rows, aspect=aspect)
            theirs.append(median_seconds(
                lambda image=image, size=size: seam_carving.resize(
                    image, size, energy_mode="backward", order="width-first"),
                seam_runs))
    return statistics.median(ours), (statistics.median(theirs) if theirs else None)


def batch_seconds(inputs: pathlib.Path, out: pathlib.Path, aspect: str) -> float:
    """Wall seconds of ``retarget batch --jobs 2`` over a folder, as a user runs it."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [sys.executable, "-m", "retarget.cli", "batch", str(inputs), "--out-dir",
               str(out), "--aspect", aspect, "--jobs", str(JOBS), "--quiet"]
    tic = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - tic


def whole_process(folder: pathlib.Path, images: dict[str, np.ndarray], aspect: str,
                  magick: list[str] | None, suffix: str, steady: int
                  ) -> tuple[float, float, float, float | None]:
    """Wall seconds of ``retarget batch --jobs 2`` over one image and over all, our steady
    wall seconds per image (from a batch of ``steady`` copies of all), and ImageMagick's
    wall seconds over all, 2 at a time."""
    inputs, single, many = folder / "in", folder / "one", folder / "many"
    for path in (inputs, single, many):
        path.mkdir()
    for name, image in images.items():
        cv2.imwrite(str(inputs / f"{name}.{suffix}"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        for copy in range(steady):
            shutil.copy(inputs / f"{name}.{suffix}", many / f"{name}-{copy}.{suffix}")
    shutil.copy(inputs / f"{next(iter(images))}.{suffix}", single)
    fixed = batch_seconds(single, folder / "ours-one", aspect)
    ours = batch_seconds(inputs, folder / "ours", aspect)
    more = batch_seconds(many, folder / "ours-many", aspect)
    per_image = max(more - ours, 1e-9) / max((steady - 1) * len(images), 1)
    if magick is None:
        return fixed, ours, per_image, None
    (folder / "magick").mkdir()

    def rescale(name: str) -> None:
        rows, cols = images[name].shape[:2]
        width, height = target_size(cols, rows, aspect=aspect)
        subprocess.run([*magick, str(inputs / f"{name}.{suffix}"), "-liquid-rescale",
                        f"{width}x{height}!", str(folder / "magick" / f"{name}.{suffix}")],
                       check=True, stdout=subprocess.DEVNULL)

    tic = time.perf_counter()
    with ThreadPoolExecutor(JOBS) as pool:
        list(pool.map(rescale, images))
    return fixed, ours, per_image, time.perf_counter() - tic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="retarget runs per photo")
    parser.add_argument("--seam-runs", type=int, default=1, help="seam-carving runs per photo")
    parser.add_argument("--no-seam", action="store_true", help="skip seam-carving")
    parser.add_argument("--cold", action="store_true",
                        help="in process, every retarget run as the first of its size (the "
                        "per-size caches cleared before it; the photos of a case share "
                        "a size, so otherwise the runs after the first find them warm)")
    parser.add_argument("--no-magick", action="store_true", help="skip ImageMagick")
    parser.add_argument("--copies", type=int, default=4,
                        help="copies of each photo in the whole-process batches")
    parser.add_argument("--steady", type=int, default=5,
                        help="the steady-rate batch holds this many times the files (>= 2)")
    parser.add_argument("--format", choices=("jpg", "png"), default="jpg",
                        help="file format of the whole-process batches")
    args = parser.parse_args()
    if args.steady < 2:
        parser.error(f"--steady must be at least 2, got {args.steady}")
    seam = not args.no_seam
    if seam:
        try:
            import seam_carving  # noqa: F401
        except ImportError:
            print("seam-carving not installed (pip install seam-carving==1.1.0): skipped")
            seam = False
    magick = None if args.no_magick else imagemagick()
    if magick is None and not args.no_magick:
        print("ImageMagick with liquid rescale not found (apt-get install imagemagick): "
              "skipped")
    retarget(photo(PHOTOS[0], 640, 480), aspect="1:1")  # warm caches, JIT, cascades
    print(f"photos {', '.join(PHOTOS)} at about 1 MP; in process: medians over photos of "
          f"{'cold ' if args.cold else ''}"
          f"{args.runs} retarget / {args.seam_runs} seam-carving runs each; whole process: "
          f"one batch of {len(PHOTOS) * args.copies} {args.format} files per case, {JOBS} "
          "processes "
          "each side; 'fixed': retarget batch over one image; 'per image': our steady wall "
          f"seconds per image (a batch of {args.steady}x the files), against ImageMagick's "
          "wall seconds per image in 'steady'")
    print(f"{'case':<14}{'retarget':>10}{'seam-carving':>14}{'faster':>9}"
          f"{'fixed':>9}{'batch':>9}{'ImageMagick':>13}{'faster':>9}{'per image':>11}"
          f"{'steady':>8}")
    with tempfile.TemporaryDirectory() as scratch:
        for index, (case, ratio, aspect) in enumerate(CASES):
            width, height = source_size(1.0e6, ratio)
            images = {name: photo(name, width, height) for name in PHOTOS}
            ours, theirs = in_process(images, aspect, args.runs, args.seam_runs, seam,
                                      args.cold)
            folder = pathlib.Path(scratch) / str(index)
            folder.mkdir()
            copies = {f"{name}-{k}": image for name, image in images.items()
                      for k in range(args.copies)}
            fixed, batch, per_image, lqr = whole_process(folder, copies, aspect, magick,
                                                         args.format, args.steady)
            seam_text = (f"{theirs:13.2f}s{theirs / ours:8.0f}x" if theirs is not None
                         else f"{'-':>14}{'-':>9}")
            lqr_text = (f"{lqr:12.2f}s{lqr / batch:8.1f}x{per_image * 1e3:9.1f}ms"
                        f"{lqr / len(copies) / per_image:7.1f}x" if lqr is not None
                        else f"{'-':>13}{'-':>9}{per_image * 1e3:9.1f}ms{'-':>8}")
            print(f"{case:<14}{ours * 1e3:8.1f}ms{seam_text}{fixed:8.2f}s{batch:8.2f}s"
                  f"{lqr_text}", flush=True)


if __name__ == "__main__":
    main()
