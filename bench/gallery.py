"""Regenerate the README's gallery: retarget against a plain resize and seam carving.

    python bench/gallery.py [--size 320] [--width 1000] [--quality 80] [--out docs/gallery]

One row image per case, ``<case>.jpg``: input | resize (``cv2.resize``, INTER_AREA) |
seam carving (PyPI ``seam_carving``, backward energy, width first, nothing protected) |
retarget, warp only (``crop="none"``) | retarget, crop and warp (``crop="auto"``, the
default). Every method works on the same input, reduced to ``--size`` pixels on its long
side, because seam carving takes seconds per image. The panels of a row share one height,
chosen so the row is at most ``--width`` pixels wide (never enlarged).

Also ``method.jpg``: for chelsea at 1:1, the mesh over the input, the importance map and
the deformed mesh over the output.

Prints the seconds per method and the total size of ``docs/`` (the README's budget is
about 400 KB).
"""

from __future__ import annotations

import argparse
import pathlib
import time
import warnings

import cv2
import numpy as np
import seam_carving
from objects import input_shape, label_image, proportion_change, scenes, warped_labels
from skimage import data

from retarget import RetargetResult, draw_mesh, retarget
from retarget.pipeline import target_size

# (name, source of the image, target aspect); a scene is named "scene:<name>@<aspect>".
CASES = (
    ("chelsea", "chelsea", "1:1"),
    ("coffee", "coffee", "9:16"),
    ("astronaut", "astronaut", "16:9"),
    ("rocket", "rocket", "3:4"),
    ("two_disks", "scene:two disks/brick@16:9", "9:16"),
)
CAPTIONS = ("input", "resize", "seam carving", "retarget (warp)", "retarget (crop + warp)")
GAP = 6  # white pixels between panels
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.45
LINE = 17  # pixels per caption line


def load(source: str, long_side: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The case's RGB image with ``long_side`` pixels on its long side, and for a scene
    its object label image (0 background, k for the k-th object)."""
    if source.startswith("scene:"):
        name, aspect = source.removeprefix("scene:").split("@")
        width, height = input_shape(aspect, long_side)
        scene = next(s for s in scenes(width, height) if s.name == name)
        return scene.image, label_image(scene)
    image = getattr(data, source)()
    scale = long_side / max(image.shape[:2])
    return cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA), None


def wrap(text: str, width: int) -> list[str]:
    """Split a caption into lines no wider than ``width`` pixels, breaking before a
    parenthesis first and between words only where a part is still too wide."""

    def fits(line: str) -> bool:
        return cv2.getTextSize(line, FONT, FONT_SCALE, 1)[0][0] <= width

    if fits(text):
        return [text]
    lines: list[str] = []
    for part in text.replace(" (", "\n(").split("\n"):
        lines.append("")
        for word in part.split():
            trial = f"{lines[-1]} {word}".strip()
            if fits(trial) or not lines[-1]:
                lines[-1] = trial
            else:
                lines.append(word)
    return lines


def row(panels: list[np.ndarray], captions: tuple[str, ...], max_width: int) -> np.ndarray:
    """Panels side by side at one height, each under a white caption band."""
    height = min(p.shape[0] for p in panels)
    spare = max_width - GAP * (len(panels) - 1)
    height = min(height, int(spare / sum(p.shape[1] / p.shape[0] for p in panels)))
    scaled = [cv2.resize(p, (round(p.shape[1] * height / p.shape[0]), height),
                         interpolation=cv2.INTER_AREA) for p in panels]
    wrapped = [wrap(c, s.shape[1] - 4) for c, s in zip(captions, scaled, strict=True)]
    band = LINE * max(len(w) for w in wrapped) + 4
    columns = []
    for panel, lines in zip(scaled, wrapped, strict=True):
        top = np.full((band, panel.shape[1], 3), 255, np.uint8)
        for k, line in enumerate(lines):
            text_width = cv2.getTextSize(line, FONT, FONT_SCALE, 1)[0][0]
            cv2.putText(top, line, ((panel.shape[1] - text_width) // 2, LINE * (k + 1) - 3),
                        FONT, FONT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
        columns += [np.vstack([top, panel]), np.full((band + height, GAP, 3), 255, np.uint8)]
    return np.hstack(columns[:-1])


def save(path: pathlib.Path, image: np.ndarray, quality: int) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_OPTIMIZE, 1])


def gallery_row(image: np.ndarray, aspect: str, max_width: int
                ) -> tuple[np.ndarray, dict[str, float], dict[str, RetargetResult]]:
    """The five panels of one case, the seconds each method took and our two results."""
    size = target_size(image.shape[1], image.shape[0], aspect=aspect)
    seconds: dict[str, float] = {}
    outputs = [image]
    start = time.perf_counter()
    outputs.append(cv2.resize(image, size, interpolation=cv2.INTER_AREA))
    seconds["resize"] = time.perf_counter() - start
    start = time.perf_counter()
    outputs.append(seam_carving.resize(image, size, energy_mode="backward",
                                       order="width-first", keep_mask=None))
    seconds["seam carving"] = time.perf_counter() - start
    results: dict[str, RetargetResult] = {}
    for name, crop in (("warp", "none"), ("crop + warp", "auto")):
        start = time.perf_counter()
        results[name] = retarget(image, aspect=aspect, crop=crop)
        seconds[name] = time.perf_counter() - start
        outputs.append(results[name].image)
    return row(outputs, CAPTIONS, max_width), seconds, results


def object_figures(labels: np.ndarray, results: dict[str, RetargetResult],
                   size: tuple[int, int]) -> str:
    """Per method, each object's proportion change and area kept (as bench/crop.py)."""
    after = {"resize": cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)}
    after |= {name: warped_labels(result, labels) for name, result in results.items()}
    parts = []
    for name, out in after.items():
        shown = " ".join(f"{proportion_change(labels == k, out == k):.2f}/"
                         f"{(out == k).sum() / (labels == k).sum():.2f}"
                         for k in range(1, int(labels.max()) + 1))
        parts.append(f"{name} {shown}")
    return "  objects' proportion change/area kept: " + ", ".join(parts)


def method_figure(max_width: int) -> np.ndarray:
    """Chelsea at 1:1: the mesh over the input, the importance, the deformed mesh."""
    image = data.chelsea()
    result = retarget(image, aspect="1:1")
    half = 0.5 + 0.5j  # area coordinates -> pixel centres, as draw_mesh expects
    # When retarget crops, the mesh covers the kept window only (in input coordinates).
    source = draw_mesh(image, result.mesh.vertices - half, result.mesh.faces)
    heat = cv2.applyColorMap(
        (np.clip(cv2.resize(result.importance, image.shape[1::-1]), 0, 1) * 255).astype(np.uint8),
        cv2.COLORMAP_INFERNO)[..., ::-1]
    output = draw_mesh(result.image, result.deformed - half, result.mesh.faces)
    return row([source, heat, output],
               ("input and its mesh", "importance", "output and the deformed mesh"),
               max_width)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=320, help="long side of the inputs")
    parser.add_argument("--width", type=int, default=1000, help="most pixels per row")
    parser.add_argument("--quality", type=int, default=80, help="JPEG quality")
    parser.add_argument("--out", default="docs/gallery")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the figures are the point here, not the warnings
        for name, source, aspect in CASES:
            image, labels = load(source, args.size)
            panel, seconds, results = gallery_row(image, aspect, args.width)
            save(out / f"{name}.jpg", panel, args.quality)
            timed = "  ".join(f"{k} {v:.2f} s" for k, v in seconds.items())
            cut = results["crop + warp"].diagnostics["crop"]
            print(f"{name:<10} {image.shape[1]}x{image.shape[0]} -> {aspect:<5} "
                  f"row {panel.shape[1]}x{panel.shape[0]}  {timed}  crop + warp cut {cut:.2f}")
            if labels is not None:
                size = results["warp"].image.shape[1::-1]
                print(object_figures(labels, results, size))
        save(out / "method.jpg", method_figure(args.width), args.quality)
    docs = out.parent
    sizes = {p.name: p.stat().st_size for p in sorted(out.glob("*.jpg"))}
    print("  ".join(f"{k} {v / 1024:.0f} KB" for k, v in sizes.items()))
    total = sum(p.stat().st_size for p in docs.rglob("*") if p.is_file())
    print(f"{docs}/ in all: {total / 1024:.0f} KB")


if __name__ == "__main__":
    main()
