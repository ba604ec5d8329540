"""Benchmark of Retargeter.update (moving handles) against a fresh retarget(points=...).

Run: ``.venv/bin/python bench/interactive.py [--runs N] [--threads T]``.

1 MP: skimage astronaut upscaled to 1024 x 1024, squeezed to 768 x 1024, two handles (the
face moved left, a point of the rocket pinned on y only). A scripted drag moves the first
handle along a line, one ``update`` per step. Two cases: ``floor=0.05``, where no solve
folds a face over the target (no stiffening round), and the default ``floor="auto"``
(0.005 here), where every solve of the drag runs rounds. Reported per case, as medians
over the drag, with the ratios against the fresh call measured in the same process:

* fresh ``retarget(..., points=..., crop="none")`` (importance, mesh, weights, fold-over
  solve, render at full size), and its ``solve`` stage alone;
* ``update`` with new targets: the solve alone (with the rounds it replays) and the whole
  update at full size and at a 512 px preview (what the page asks for while dragging);
* ``update`` after adding a handle (new rows, one factorisation);
* the stiffening rounds and factorisations per update, the updates that needed none
  (every round's weights held), and the largest vertex difference between an update and
  the fresh call with the same handles, over every step of the drag.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import cv2
import numpy as np
import skimage.data

from retarget import Retargeter
from retarget.pipeline import retarget

SIZE = (768, 1024)
#: Drag steps per run.
STEPS = 8


def handles(step: float) -> list:
    """The two handles with the first dragged by ``step`` pixels."""
    return [((420, 300), (300 - step, 300 + 0.3 * step)), ((800, 200), (None, 190))]


def case(image: np.ndarray, runs: int, options: dict) -> None:
    """Measure and print one case (``options`` of :func:`retarget`)."""
    retarget(image, size=SIZE, points=handles(0), crop="none", **options)  # JIT warm-up
    steps = np.linspace(0, 40, STEPS * runs)
    fresh_total, fresh_solve, fresh = [], [], {}
    for step in steps[::STEPS // 2]:
        result = retarget(image, size=SIZE, points=handles(float(step)), crop="none",
                          **options)
        fresh[float(step)] = result
        fresh_total.append(result.timings["total"])
        fresh_solve.append(result.timings["solve"])
    tic = time.perf_counter()
    editor = Retargeter(image, size=SIZE, points=handles(0), **options)
    prepare = time.perf_counter() - tic

    solve, full, preview, rounds, made, difference = [], [], [], [], [], 0.0
    for k, step in enumerate(steps):
        result = editor.update(handles(float(step)), preview=512 if k % 2 else None)
        (preview if k % 2 else full).append(result.timings["total"])
        solve.append(result.timings["solve"])
        rounds.append(result.diagnostics["stiffening_rounds"])
        made.append(result.diagnostics["factorisations"])
        if float(step) in fresh:
            difference = max(difference, float(np.abs(
                result.deformed - fresh[float(step)].deformed).max()))
    drag_start = time.perf_counter()
    for step in steps:
        editor.update(handles(float(step)), preview=512)
    per_second = steps.size / (time.perf_counter() - drag_start)
    # The page's drag: draft frames (no fold-over rounds), then the release, exact.
    drafts, draft_folds = [], []
    for step in steps:
        result = editor.update(handles(float(step)), preview=512, draft=True)
        drafts.append(result.timings["total"])
        draft_folds.append(result.diagnostics["folded_faces"])
    release = editor.update(handles(float(steps[-1])), preview=512)
    added = []
    for k in range(runs):
        tic = time.perf_counter()
        editor.update([*handles(10), ((200 + 40 * k, 800), (150 + 30 * k, 800))])
        added.append(time.perf_counter() - tic)

    base, base_solve = statistics.median(fresh_total), statistics.median(fresh_solve)
    print(f"\n{options}: prepared rounds {editor.result.diagnostics['stiffening_rounds']}, "
          f"floor {editor.result.diagnostics['floor']:.3g}")
    print(f"prepare (retarget + one factorisation): {prepare * 1e3:8.1f} ms")
    print(f"fresh retarget(points=...)          : {base * 1e3:8.1f} ms   1.00x "
          f"(n={len(fresh_total)})")
    print(f"fresh retarget, its solve stage     : {base_solve * 1e3:8.1f} ms")
    for name, values in (("update, solve only", solve), ("update, full-size render", full),
                         ("update, 512 px preview", preview),
                         ("update adding a handle (refactor)", added)):
        median = statistics.median(values)
        print(f"{name:36s}: {median * 1e3:8.1f} ms   {base / median:5.1f}x faster "
              f"(n={len(values)})")
    print(f"update solve vs fresh solve stage   : {base_solve / statistics.median(solve):5.1f}x"
          " faster")
    print(f"scripted drag at 512 px preview: {per_second:.1f} updates per second "
          f"({steps.size} updates)")
    print(f"rounds per update: median {statistics.median(rounds)}, max {max(rounds)}; "
          f"factorisations per update: median {statistics.median(made)}, "
          f"none in {made.count(0)} of {len(made)}")
    print(f"max |update - fresh| over {len(fresh)} drag steps = {difference:.2e} px")
    print(f"draft frames at 512 px preview: {statistics.median(drafts) * 1e3:.1f} ms "
          f"({1 / statistics.median(drafts):.1f} per second), folded faces median "
          f"{statistics.median(draft_folds)}, max {max(draft_folds)}; the exact release "
          f"{release.timings['total'] * 1e3:.1f} ms with "
          f"{release.diagnostics['stiffening_rounds']} rounds")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    image = cv2.resize(skimage.data.astronaut(), (1024, 1024), interpolation=cv2.INTER_CUBIC)
    print(f"1 MP {image.shape[1]} x {image.shape[0]} -> {SIZE[0]} x {SIZE[1]}, "
          f"runs={args.runs}, threads={args.threads}")
    warnings.simplefilter("ignore", RuntimeWarning)  # folded faces of the rounds
    for floor in (0.05, "auto"):
        case(image, args.runs, dict(threads=args.threads, floor=floor))


if __name__ == "__main__":
    main()
