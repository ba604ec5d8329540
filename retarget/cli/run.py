"""``retarget run IMAGE -o OUT``: one image (also the bare form ``retarget IMAGE ...``)."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from retarget.cli.job import result_lines, retarget_remote, run_local
from retarget.cli.options import (
    RetargetOptions,
    UsageError,
    add_retarget_arguments,
    add_server_arguments,
    format_from_suffix,
)
from retarget.imageio import sniff_format, write_bytes_atomically

__all__ = ["add_parser", "importance_image", "run_one"]

DESCRIPTION = """\
Retarget one image: change its aspect ratio (or size) keeping its important regions
undistorted. IMAGE and OUT may be '-' for standard input and output (binary); the output
format is --format, else OUT's extension, else the input's format. `retarget IMAGE ...`
is short for `retarget run IMAGE ...`."""

EPILOG = """\
examples:
  retarget photo.jpg -o wide.jpg --aspect 16:9
  retarget photo.jpg -o small.png --size 640x480 --mesh square --show-mesh mesh.png
  cat photo.jpg | retarget - --aspect 1:1 --format webp > square.webp
  retarget photo.jpg -o out.jpg --aspect 4:3 --server http://127.0.0.1:8000"""


def add_parser(commands: argparse._SubParsersAction, parents: list) -> None:
    """Register ``run``."""
    parser = commands.add_parser(
        "run", prog="retarget run", parents=parents,
        help="retarget one image (the default command: "
        "`retarget IMAGE ...` is `retarget run IMAGE ...`)",
        description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("image", metavar="IMAGE", help="input image file, or - for stdin")
    parser.add_argument("-o", "--output", metavar="OUT",
                        help="output image file, or - for stdout (default: - when IMAGE is -)")
    add_retarget_arguments(parser)
    debug = parser.add_argument_group("debug images")
    debug.add_argument("--show-importance", metavar="FILE",
                       help="write the importance map as 8-bit gray at the input size")
    debug.add_argument("--show-mesh", metavar="FILE",
                       help="write the output image with the deformed mesh drawn over it")
    add_server_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="print sizes, energy, timings and diagnostics to stderr")
    parser.set_defaults(handler=run_one)


def run_one(args: argparse.Namespace) -> int:
    """The ``run`` command; returns the exit status."""
    options = RetargetOptions.from_args(args)
    output = args.output
    if output is None:
        if args.image != "-":
            raise UsageError("the following argument is required: -o/--output "
                             "(use -o - for standard output)")
        output = "-"
    if output == "-" and sys.stdout.isatty():
        raise UsageError("refusing to write image data to a terminal; use -o FILE or "
                         "redirect standard output")
    if args.server and args.show_importance:
        raise UsageError("--show-importance is not available with --server (the service "
                         "does not return the importance map)")
    data = sys.stdin.buffer.read() if args.image == "-" else Path(args.image).read_bytes()
    fmt = _output_format(options, output, data)
    started = time.perf_counter()
    sink = sys.stdout.buffer if output == "-" else None
    # With the image on stdout, anything else printed meanwhile goes to stderr.
    with contextlib.redirect_stdout(sys.stderr) if sink else contextlib.nullcontext():
        if args.server:
            info = _remote(args, options, data, fmt, output, sink)
        else:
            info = _local(args, options, data, fmt, output, sink)
    if args.verbose:
        _describe(args.image, output, info, time.perf_counter() - started, options.lines)
    return 0


def _output_format(options: RetargetOptions, output: str, data: bytes) -> str:
    if options.format:
        return options.format
    if output != "-":
        suffix = Path(output).suffix
        if suffix:
            fmt = format_from_suffix(suffix)
            if fmt is None:
                raise UsageError(f"cannot tell the output format from {output!r}; use "
                                 "--format")
            return fmt
    return sniff_format(data[:16]) or "png"


def _write(output: str, payload: bytes, sink: BinaryIO | None) -> None:
    if sink is not None:
        sink.write(payload)
        sink.flush()
    else:
        write_bytes_atomically(output, payload)


def _local(args: argparse.Namespace, options: RetargetOptions, data: bytes, fmt: str,
           output: str, sink: BinaryIO | None) -> dict[str, Any]:
    from retarget.imageio import decode_image, encode_image, write_image
    from retarget.render import draw_mesh

    decoded = decode_image(data)
    result = run_local(decoded.image, options, threads=None)
    if output == "-":
        _write(output, encode_image(result.image, fmt, quality=options.quality_for(fmt)), sink)
    else:
        write_image(output, result.image, fmt, options.quality_for(fmt))
    if args.show_importance:
        write_image(args.show_importance, importance_image(result.importance, decoded.width,
                                                           decoded.height))
    if args.show_mesh:
        drawn = draw_mesh(result.image, result.deformed - (0.5 + 0.5j), result.mesh.faces)
        write_image(args.show_mesh, drawn)
    rows, cols = result.image.shape[:2]
    return {"input_size": (decoded.width, decoded.height), "output_size": (cols, rows),
            "energy": result.energy, "timings": result.timings,
            "diagnostics": result.diagnostics, "lines": result_lines(result)}


def importance_image(importance: np.ndarray, width: int, height: int) -> np.ndarray:
    """The working-resolution importance map as 8-bit gray at the input size."""
    import cv2

    full = cv2.resize(np.asarray(importance, dtype=np.float32), (width, height),
                      interpolation=cv2.INTER_LINEAR)
    return np.round(np.clip(full, 0.0, 1.0) * 255.0).astype(np.uint8)


def _remote(args: argparse.Namespace, options: RetargetOptions, data: bytes, fmt: str,
            output: str, sink: BinaryIO | None) -> dict[str, Any]:
    from retarget.cli.client import ServiceClient, probe_size

    name = "stdin" if args.image == "-" else Path(args.image).name
    with ServiceClient(args.server, timeout=args.timeout, retries=args.retries) as client:
        payload, reply = retarget_remote(client, data, name, options, fmt)
    _write(output, payload, sink)
    if args.show_mesh:
        _remote_mesh(args.show_mesh, reply)
    return {"input_size": probe_size(data), "output_size": (reply.width, reply.height),
            "energy": reply.energy, "timings": reply.timings,
            "diagnostics": reply.diagnostics, "attempts": reply.attempts, "lines": reply.lines}


def _remote_mesh(path: str, reply: Any) -> None:
    """``--show-mesh`` from the mesh the service returns (area coordinates)."""
    from retarget.imageio import decode_image, write_image
    from retarget.render import draw_mesh

    if not reply.mesh:
        raise ValueError("the service returned no mesh for --show-mesh")
    deformed = np.array([complex(x, y) for x, y in reply.mesh["deformed"]])
    faces = np.array(reply.mesh["faces"], dtype=np.intp)
    image = decode_image(reply.image).image
    write_image(path, draw_mesh(image, deformed - (0.5 + 0.5j), faces))


def _describe(source: str, output: str, info: dict[str, Any], seconds: float,
              lines_option: str) -> None:
    size_in = info.get("input_size")
    size_out = info["output_size"]
    text_in = f"{size_in[0]}x{size_in[1]}" if size_in else "?"
    stages = ", ".join(f"{name} {value:.3f}" for name, value in info["timings"].items())
    energy = info.get("energy")
    energy_text = f"energy {energy:.6g}, " if energy is not None else ""
    print(f"retarget: {source}: {text_in} -> {size_out[0]}x{size_out[1]} into {output}, "
          f"{energy_text}{seconds:.2f} s ({stages})", file=sys.stderr)
    diagnostics = info.get("diagnostics") or {}
    if lines_option == "auto":
        bends = [row[4] for row in info.get("lines") or []]
        most = f", the most bent by {max(bends):.2f} px in the output" if bends else ""
        print(f"retarget: {len(bends)} straight lines found{most}", file=sys.stderr)
    problems = {name: diagnostics.get(name) for name in
                ("flipped_faces", "uncovered_pixels", "not_converged")}
    if any(problems.values()):
        print("retarget: warning: " + ", ".join(f"{k} = {v}" for k, v in problems.items()),
              file=sys.stderr)
