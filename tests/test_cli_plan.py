"""The batch's one planner (retarget/cli/plan.py) over local paths and fsspec URLs."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from retarget.cli.options import RetargetOptions
from retarget.cli.plan import Files, Found, LocalFiles, Task, plan
from retarget.imageio import encode_image

PNG = encode_image(np.zeros((4, 6, 3), np.uint8), "png")
JPEG = encode_image(np.zeros((4, 6, 3), np.uint8), "jpeg")


def planned(found, out_dir: str, files, *, pattern="{stem}.{ext}", overwrite=False,
            **options):
    return list(plan(found, RetargetOptions(aspect="1:1", **options), out_dir=out_dir,
                     pattern=pattern, overwrite=overwrite, files=files))


def summary(items) -> list[tuple]:
    """Status (task or record), input and output names, and the error."""
    return [("task", Path(i.source).name, i.output and Path(i.output).name, None)
            if isinstance(i, Task) else
            (i["status"], Path(i["input"]).name, i["output"] and Path(i["output"]).name,
             i["error"]) for i in items]


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "in" / "sub").mkdir(parents=True)
    (tmp_path / "in" / "a.png").write_bytes(PNG)
    (tmp_path / "in" / "b.jpg").write_bytes(PNG)  # PNG bytes named .jpg: format from bytes
    (tmp_path / "in" / "sub" / "a.png").write_bytes(PNG)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "done.png").write_bytes(PNG)
    (tmp_path / "in" / "done.png").write_bytes(PNG)
    return tmp_path


def test_the_three_decisions(folder: Path):
    inputs = [Found(str(folder / "in" / name), "") for name in
              ("a.png", "b.jpg", "sub/a.png", "done.png")]
    items = planned([{"input": "x", "output": None, "status": "failed", "error": "gone"},
                     *inputs], str(folder / "out"), LocalFiles())
    assert summary(items) == [
        ("failed", "x", None, "gone"),                    # records pass through, in order
        ("task", "a.png", "a.png", None),
        ("task", "b.jpg", "b.png", None),                 # sniffed PNG: the ext follows
        ("failed", "a.png", "a.png",                      # same output as the first a.png
         f"the output name is already taken by {folder / 'in' / 'a.png'}; use a --name "
         "pattern that keeps outputs apart"),
        ("skipped", "done.png", "done.png", None),        # exists, no --overwrite
    ]
    items = planned(inputs[3:], str(folder / "out"), LocalFiles(), overwrite=True)
    assert summary(items) == [("task", "done.png", "done.png", None)]
    items = planned(inputs[:1], str(folder / "in"), LocalFiles())
    assert summary(items) == [("failed", "a.png", "a.png", "the output would replace the input")]


def test_sizes_in_the_name_leave_naming_to_the_worker(folder: Path):
    items = planned([Found(str(folder / "in" / "a.png"), "sub")], str(folder / "out"),
                    LocalFiles(), pattern="{stem}-{width}x{height}.{ext}")
    (task,) = items
    assert task.output is None and task.directory == str(folder / "out" / "sub")
    assert planned([Found(str(folder / "in" / "a.png"), "")], str(folder / "out"),
                   LocalFiles(), pattern="{stem}-{width}.{ext}", size=None,
                   format="jpeg")[0].fields["ext"] == "jpg"


def test_paths_and_urls_plan_alike(folder: Path):
    """Files (paths and URLs) on a local folder and on memory:// give the same plan."""
    fsspec = pytest.importorskip("fsspec")
    memory = fsspec.filesystem("memory")
    for path in (folder / "in").rglob("*"):
        if path.is_file():
            memory.pipe_file(f"/plan-in/{path.relative_to(folder / 'in').as_posix()}",
                             path.read_bytes())
    memory.pipe_file("/plan-out/done.png", PNG)
    names = ("a.png", "b.jpg", "sub/a.png", "done.png")
    try:
        local = planned([Found(str(folder / "in" / n), "") for n in names],
                        str(folder / "out"), LocalFiles())
        urls = planned([Found(f"memory://plan-in/{n}", "") for n in names],
                       "memory://plan-out", Files())
        file_urls = planned([Found(f"file://{folder / 'in' / n}", "") for n in names],
                            f"file://{folder / 'out'}", Files())
    finally:
        for folder_name in ("/plan-in", "/plan-out"):
            memory.rm(folder_name, recursive=True)
    strip = [(kind, name, output, error and error.split(" by ")[0])
             for kind, name, output, error in summary(local)]
    assert [(k, n, o, e and e.split(" by ")[0]) for k, n, o, e in summary(urls)] == strip
    assert [(k, n, o, e and e.split(" by ")[0]) for k, n, o, e in summary(file_urls)] == strip
    assert urls[0].output == "memory://plan-out/a.png"


def test_local_files_write_whole_files(tmp_path: Path):
    files = LocalFiles()
    target = tmp_path / "new" / "x.bin"
    files.write(str(target), b"payload")  # creates the folder
    assert files.read(str(target)) == b"payload" and files.head(str(target), 3) == b"pay"
    assert files.head(str(tmp_path / "missing"), 3) == b""
    assert [p.name for p in target.parent.iterdir()] == ["x.bin"]  # no temp file left
    assert files == LocalFiles() and hash(files) == hash(LocalFiles())  # cache keys


@pytest.mark.parametrize("fmt", ["TIFF", "JPEG", "PNG", "WEBP"])
@pytest.mark.parametrize("orientation", [1, 6, 8])
def test_probe_size_is_the_decoded_size(fmt, orientation):
    """``--server`` reports the input size from the header: the size decoding gives."""
    from PIL import Image

    from retarget.cli.client import probe_size
    from retarget.imageio import decode_image

    exif = Image.Exif()
    exif[0x0112] = orientation
    out = io.BytesIO()
    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(out, fmt, exif=exif)
    decoded = decode_image(out.getvalue())
    assert probe_size(out.getvalue()) == [decoded.width, decoded.height]
