"""Benchmark of Retargeter.update (moving handles) against a fresh retarget(points=...).

Run: ``.venv/bin/python bench/interactive.py [--runs N] [--threads T]``.

1 MP: skimage astronaut upscaled to 1024 x 1024, squeezed to 768 x 1024, two handles (the
face moved left, a point of the rocket pinned on y only). A scripted drag moves the first
handle along a line, one ``update`` per step. Reported, as medians over the runs, with
the ratios against the fresh call measured in the same process:

* fresh ``retarget(..., points=..., crop="none")`` (importance, mesh, weights, fold-over
  solve, render at full size);
* ``update`` with new targets: the solve alone (no factorisation) and the whole update at
  full size and at a 512 px preview (what the page asks for while dragging);
* ``update`` after adding a handle (new rows, one factorisation);
* the largest vertex difference between an update and the fresh call with the same
  handles (the prepared solve's stiffening rounds are printed: they must be 0 for the
  two to agree exactly).
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import skimage.data

from retarget import Retargeter
from retarget.pipeline import retarget

SIZE = (768, 1024)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    image = cv2.resize(skimage.data.astronaut(), (1024, 1024), interpolation=cv2.INTER_CUBIC)
    options = dict(threads=args.threads)

    def handles(step: float) -> list:
        return [((420, 300), (300 - step, 300 + 0.3 * step)), ((800, 200), (None, 190))]

    retarget(image, size=SIZE, points=handles(0), crop="none", **options)  # JIT warm-up
    fresh_times = []
    for _ in range(args.runs):
        tic = time.perf_counter()
        fresh = retarget(image, size=SIZE, points=handles(10), crop="none", **options)
        fresh_times.append(time.perf_counter() - tic)
    tic = time.perf_counter()
    editor = Retargeter(image, size=SIZE, points=handles(0), **options)
    prepare = time.perf_counter() - tic

    steps = np.linspace(0, 40, 8 * args.runs)
    solve, full, preview = [], [], []
    for k, step in enumerate(steps):
        result = editor.update(handles(float(step)), preview=512 if k % 2 else None)
        (preview if k % 2 else full).append(result.timings["total"])
        solve.append(result.timings["solve"])
    drag_start = time.perf_counter()
    for step in steps:
        editor.update(handles(float(step)), preview=512)
    per_second = steps.size / (time.perf_counter() - drag_start)
    added = []
    for k in range(args.runs):
        tic = time.perf_counter()
        editor.update([*handles(10), ((200 + 40 * k, 800), (150 + 30 * k, 800))])
        added.append(time.perf_counter() - tic)
    same = editor.update(handles(10))

    base = statistics.median(fresh_times)
    print(f"1 MP {image.shape[1]} x {image.shape[0]} -> {SIZE[0]} x {SIZE[1]}, "
          f"{same.diagnostics['vertices']} vertices, runs={args.runs}, threads={args.threads}")
    print(f"prepare (retarget + one factorisation): {prepare * 1e3:8.1f} ms")
    print(f"fresh retarget(points=...)          : {base * 1e3:8.1f} ms   1.00x")
    for name, values in (("update, solve only", solve), ("update, full-size render", full),
                         ("update, 512 px preview", preview),
                         ("update adding a handle (refactor)", added)):
        median = statistics.median(values)
        print(f"{name:36s}: {median * 1e3:8.1f} ms   {base / median:5.1f}x faster "
              f"(n={len(values)})")
    print(f"scripted drag at 512 px preview: {per_second:.1f} updates per second "
          f"({steps.size} updates)")
    print(f"stiffening rounds: prepared {editor.result.diagnostics['stiffening_rounds']}, "
          f"fresh {fresh.diagnostics['stiffening_rounds']}; "
          f"max |update - fresh| = {np.abs(same.deformed - fresh.deformed).max():.2e} px")


if __name__ == "__main__":
    main()
