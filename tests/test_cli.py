"""The ``retarget`` command line: one image, stdin / stdout, batches, Ctrl-C, help and errors.

Each behaviour is checked in process through ``main(argv)`` and, where the process
boundary matters (exit status, stdout bytes, signals, tracebacks), through the real
console script ``.venv/bin/retarget`` in a subprocess. Images are small (~160 px) real
photos from skimage, so the whole module runs in well under a minute.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from skimage import data

from retarget.cli import _with_default_command, main
from retarget.cli.progress import Progress
from retarget.imageio import decode_image, read_image, write_image

SCRIPT = Path(sys.executable).with_name("retarget")
COMMANDS = {"run", "batch", "serve", "tables", "experiments"}
SIDE = 160


def script(*args: str, **kwargs) -> subprocess.CompletedProcess:
    """Run the console script (``python -m retarget.cli`` if it is not installed)."""
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "retarget.cli"]
    kwargs.setdefault("capture_output", True)
    kwargs.setdefault("timeout", 120)
    return subprocess.run([*command, *args], check=False, **kwargs)


def small(image: np.ndarray, side: int = SIDE) -> np.ndarray:
    """``image`` resized so its longer side is ``side`` pixels."""
    from conftest import small as resize_longer_side

    return resize_longer_side(image, side)


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """astronaut.jpg, chelsea.png, coffee.jpg (small) in a folder of their own."""
    folder = tmp_path_factory.mktemp("photos")
    paths = {}
    for name, ext in (("astronaut", "jpg"), ("chelsea", "png"), ("coffee", "jpg")):
        path = folder / f"{name}.{ext}"
        write_image(path, small(getattr(data, name)()))
        paths[name] = path
    return paths


@pytest.fixture
def broken(tmp_path: Path, photos: dict[str, Path]) -> dict[str, Path]:
    """A truncated JPEG, a text file named .png and a zero-byte file, in ``tmp_path/in``."""
    folder = tmp_path / "in"
    folder.mkdir()
    jpeg = photos["astronaut"].read_bytes()
    paths = {"truncated": folder / "truncated.jpg", "text": folder / "notes.png",
             "empty": folder / "empty.jpg"}
    paths["truncated"].write_bytes(jpeg[: len(jpeg) // 3])
    paths["text"].write_text("this is not an image\n")
    paths["empty"].write_bytes(b"")
    return paths


def leftovers(folder: Path) -> list[str]:
    """Hidden or temporary files under ``folder`` (write_image's ``.NAME.XXXX.tmp``)."""
    return [str(p) for p in folder.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


# ------------------------------------------------------------------------- one image


def test_single_image_through_console_script(tmp_path: Path, photos: dict[str, Path]):
    out, imp, mesh = tmp_path / "wide.png", tmp_path / "imp.png", tmp_path / "mesh.png"
    done = script(str(photos["astronaut"]), "-o", str(out), "--aspect", "16:9",
                  "--show-importance", str(imp), "--show-mesh", str(mesh), "-v")
    assert done.returncode == 0, done.stderr
    image = read_image(out)
    assert image.format == "png" and (image.width, image.height) == (SIDE, round(SIDE * 9 / 16))
    importance = read_image(imp).image
    assert importance.dtype == np.uint8 and importance.shape == (SIDE, SIDE)  # input size
    assert importance.max() > 128
    drawn = read_image(mesh).image
    assert drawn.shape == image.image.shape and not np.array_equal(drawn, image.image)
    assert b"-> 160x90" in done.stderr and b"energy" in done.stderr
    assert leftovers(tmp_path) == []


def test_single_image_in_process(tmp_path: Path, photos: dict[str, Path]):
    out = tmp_path / "small.jpg"
    code = main(["run", str(photos["chelsea"]), "-o", str(out), "--size", "100x90",
                 "--mesh", "square", "--coordinates", "wachspress", "--boundary", "fixed",
                 "--importance", "contrast:0.7,edges:0.3", "--cell", "8", "--quality", "70",
                 "--debug"])
    assert code == 0
    image = read_image(out)
    assert image.format == "jpeg" and (image.width, image.height) == (100, 90)


def test_protect_mask(tmp_path: Path, photos: dict[str, Path]):
    mask = np.zeros((40, 40), np.uint8)
    mask[10:30, 10:30] = 255
    write_image(tmp_path / "mask.png", mask)
    out = tmp_path / "out.webp"
    assert main([str(photos["coffee"]), "-o", str(out), "--aspect", "1:1",
                 "--protect", str(tmp_path / "mask.png")]) == 0
    assert read_image(out).format == "webp"


def test_stdin_to_stdout_through_console_script(photos: dict[str, Path]):
    source = photos["coffee"].read_bytes()
    done = script("-", "--aspect", "1:1", input=source)  # output: stdout, input's format
    assert done.returncode == 0, done.stderr
    image = decode_image(done.stdout)
    assert image.format == "jpeg" and image.width == image.height
    done = script("-", "-o", "-", "--aspect", "1:1", "--format", "png", input=source)
    assert done.returncode == 0 and decode_image(done.stdout).format == "png"


def test_stdin_to_stdout_in_process(monkeypatch, photos: dict[str, Path]):
    class Stream(io.TextIOWrapper):
        def isatty(self) -> bool:
            return False

    stdin = Stream(io.BytesIO(photos["chelsea"].read_bytes()))
    stdout = Stream(io.BytesIO())
    monkeypatch.setattr(sys, "stdin", stdin)
    monkeypatch.setattr(sys, "stdout", stdout)
    assert main(["-", "--aspect", "3:4"]) == 0
    image = decode_image(stdout.buffer.getvalue())
    assert image.format == "png" and image.width * 4 == pytest.approx(image.height * 3, abs=4)


def test_stdout_to_terminal_is_refused(monkeypatch, capsys, photos: dict[str, Path]):
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True, raising=False)
    assert main([str(photos["coffee"]), "-o", "-", "--aspect", "1:1"]) == 2
    assert "terminal" in capsys.readouterr().err


# ---------------------------------------------------------------------------- errors


def test_errors_are_one_line_without_traceback(tmp_path: Path, broken: dict[str, Path]):
    cases = [
        ((str(tmp_path / "missing.jpg"), "-o", "x.png", "--aspect", "1:1"), 1,
         "No such file or directory"),
        ((str(broken["text"]), "-o", "x.png", "--aspect", "1:1"), 1, "unsupported image"),
        ((str(broken["truncated"]), "-o", "x.png", "--aspect", "1:1"), 1, "truncated"),
        ((str(broken["empty"]), "-o", "x.png", "--aspect", "1:1"), 1, "empty"),
    ]
    for args, status, words in cases:
        done = script(*args, cwd=tmp_path)
        lines = done.stderr.decode().strip().splitlines()
        assert done.returncode == status, (args, done.stderr)
        assert len(lines) == 1 and lines[0].startswith("retarget: error: "), lines
        assert words in lines[0]
    done = script("--debug", str(broken["text"]), "-o", "x.png", "--aspect", "1:1",
                  cwd=tmp_path)
    assert done.returncode == 1 and b"Traceback" in done.stderr


def test_usage_errors_exit_2(tmp_path: Path, photos: dict[str, Path], capsys):
    image = str(photos["coffee"])
    for args in ([image, "-o", "x.png"],                            # no target
                 [image, "-o", "x.png", "--aspect", "1:1", "--size", "9x9"],
                 [image, "-o", "x.png", "--aspect", "banana"],
                 [image, "-o", "x.png", "--size", "1x100"],
                 [image, "-o", "x.png", "--aspect", "1:1", "--mesh", "pentagon"],
                 [image, "-o", "x.png", "--aspect", "1:1", "--importance", "magic"],
                 [image, "-o", "x.png", "--aspect", "1:1", "--quality", "101"]):
        with pytest.raises(SystemExit) as excinfo:
            main(args)
        assert excinfo.value.code == 2, args
    capsys.readouterr()
    assert main([image, "-o", str(tmp_path / "x.gif"), "--aspect", "1:1"]) == 2
    assert "use --format" in capsys.readouterr().err
    assert main([image, "--aspect", "1:1"]) == 2  # no -o for a file input
    assert "-o/--output" in capsys.readouterr().err


def test_library_errors_exit_1(tmp_path: Path, photos: dict[str, Path], capsys):
    code = main([str(photos["coffee"]), "-o", str(tmp_path / "x.png"), "--aspect", "1:1",
                 "--cell", "100000"])
    assert code == 1
    assert capsys.readouterr().err.startswith("retarget: error: cell must be")


def test_debug_reraises_in_process(tmp_path: Path):
    with pytest.raises(FileNotFoundError):
        main(["--debug", str(tmp_path / "missing.jpg"), "-o", "x.png", "--aspect", "1:1"])


# ------------------------------------------------------------------------------ help


def test_help_lists_every_command():
    done = script("--help")
    assert done.returncode == 0
    text = done.stdout.decode()
    for command in COMMANDS:
        assert re.search(rf"^\s+{command}\s", text, re.MULTILINE), command
    assert "retarget IMAGE" in text or "IMAGE -o OUT" in text


@pytest.mark.parametrize("command", ["run", "batch", "tables", "serve", "experiments"])
def test_command_help(command: str, capsys):
    with pytest.raises(SystemExit) as excinfo:
        main([command, "--help"])
    assert excinfo.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: retarget {command}")
    if command in ("run", "batch"):
        for option in ("--aspect", "--size", "--mesh", "--coordinates", "--cell", "--boundary",
                       "--importance", "--protect", "--quality", "--format", "--server"):
            assert option in text, option
    if command == "run":
        assert "--show-importance" in text and "--show-mesh" in text
    if command == "batch":
        for option in ("--out-dir", "--jobs", "--overwrite", "--name", "--report", "-r"):
            assert option in text, option
        assert "{stem}" in text and "{width}" in text
        assert "--cluster" in text


def test_experiment_fig10_meets_the_paper(capsys):
    """Every point inverted, within the paper's iteration counts (mean 7, max 14)."""
    assert main(["experiments", "fig10", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    for case in ("distorted_plain", "distorted_safeguarded"):
        assert stats[case]["converged"] == 1.0 and stats[case]["points"] == 397
        assert stats[case]["mean"] <= 7 and stats[case]["max"] <= 14, stats[case]
    # Near-conformal cells start close to the answer: fewer iterations.
    assert stats["smooth_warp_plain"]["mean"] < stats["distorted_plain"]["mean"]


@pytest.mark.slow
def test_experiment_fig6_orders_the_meshes(capsys):
    """Fig. 6: every family is affine on triangles; hexagons with harmonic coordinates win."""
    assert main(["experiments", "fig6", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    energy = {(row["mesh"], row["coordinates"]): row["energy"] for row in rows}
    triangle = [value for (mesh, _), value in energy.items() if mesh == "triangle"]
    assert max(triangle) - min(triangle) < 1e-9 * max(triangle)
    assert min(energy, key=energy.get) == ("hexagon", "harmonic")
    for kind in ("square", "hexagon"):  # the triangulated map is the stiffest on every mesh
        assert energy[(kind, "triangulated")] > 2 * energy[(kind, "harmonic")]


def test_experiment_options_are_checked(capsys):
    assert main(["experiments", "fig10", "--vertices", "50"]) == 2
    assert "--vertices applies to fig6 only" in capsys.readouterr().err
    assert main(["experiments", "fig6", "--vertices", "2"]) == 2


def test_bare_form_means_run(tmp_path: Path, monkeypatch):
    assert _with_default_command(["a.jpg", "-o", "b.jpg"], COMMANDS)[0] == "run"
    assert _with_default_command(["--debug", "-", "--aspect", "1"], COMMANDS)[:2] == [
        "--debug", "run"]
    assert _with_default_command(["-o", "b.jpg", "a.jpg"], COMMANDS)[0] == "run"
    assert _with_default_command(["batch", "x"], COMMANDS)[0] == "batch"
    assert _with_default_command(["--help"], COMMANDS) == ["--help"]
    assert _with_default_command(["bacth", "x"], COMMANDS) == ["bacth", "x"]  # typo: rejected
    (tmp_path / "photo").write_bytes(b"")
    monkeypatch.chdir(tmp_path)
    assert _with_default_command(["photo"], COMMANDS)[0] == "run"  # an existing file


# ----------------------------------------------------------------------------- batch


def read_report(path: Path) -> list[dict]:
    """The JSONL report, one dict per line."""
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_batch_of_photos_and_broken_files(tmp_path: Path, photos: dict[str, Path],
                                          broken: dict[str, Path]):
    """Console script, two worker processes: good images written, bad ones reported."""
    out, report = tmp_path / "out", tmp_path / "report.jsonl"
    inputs = [str(p) for p in photos.values()] + [str(p) for p in broken.values()]
    done = script("batch", *inputs, "--out-dir", str(out), "--aspect", "1:1", "--jobs", "2",
                  "--report", str(report))
    stderr = done.stderr.decode()
    assert done.returncode == 1, stderr
    for name in ("astronaut.jpg", "chelsea.png", "coffee.jpg"):
        image = read_image(out / name)
        assert image.width == image.height
    assert sorted(p.name for p in out.iterdir()) == ["astronaut.jpg", "chelsea.png",
                                                     "coffee.jpg"]
    records = {Path(r["input"]).name: r for r in read_report(report)}
    assert len(records) == 6
    for name in ("astronaut.jpg", "chelsea.png", "coffee.jpg"):
        record = records[name]
        assert record["status"] == "ok" and record["error"] is None
        assert record["input_size"][0] == SIDE or record["input_size"][1] == SIDE
        assert record["output_size"][0] == record["output_size"][1]
        assert record["energy"] >= -1e-6
        assert {"importance", "solve", "render", "total"} <= set(record["timings"])
    for key, words in (("truncated", "truncated"), ("text", "unsupported"),
                       ("empty", "empty")):
        record = records[broken[key].name]
        assert record["status"] == "failed" and words in record["error"]
        assert record["output_size"] is None
        assert f"failed: {broken[key]}: " in stderr  # listed at the end
    assert "3 written, 0 skipped, 3 failed" in stderr
    assert leftovers(out) == []


def test_batch_skip_and_overwrite(tmp_path: Path, photos: dict[str, Path], capsys):
    out, report = tmp_path / "out", tmp_path / "r.jsonl"
    folder = str(photos["coffee"].parent)
    args = ["batch", folder, "--out-dir", str(out), "--aspect", "4:3", "--jobs", "1"]
    assert main([*args, "--report", str(report)]) == 0
    assert {r["status"] for r in read_report(report)} == {"ok"}
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert len(stamps) == 3
    assert main([*args, "--report", str(report)]) == 0
    assert {r["status"] for r in read_report(report)} == {"skipped"}
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == stamps
    assert "0 written, 3 skipped" in capsys.readouterr().err
    time.sleep(0.01)
    assert main([*args, "--overwrite", "--report", str(report)]) == 0
    assert {r["status"] for r in read_report(report)} == {"ok"}
    assert all(p.stat().st_mtime_ns > stamps[p.name] for p in out.iterdir())


def test_batch_name_pattern(tmp_path: Path, photos: dict[str, Path]):
    folder = str(photos["coffee"].parent)
    out = tmp_path / "out"
    assert main(["batch", folder, "--out-dir", str(out), "--aspect", "16:9", "--jobs", "1",
                 "--name", "{stem}-{aspect}-{width}x{height}.{ext}", "--quiet"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["astronaut-16x9-160x90.jpg", "chelsea-16x9-160x90.png",
                     "coffee-16x9-160x90.jpg"]
    for name in names:
        image = read_image(out / name)
        assert (image.width, image.height) == (160, 90)
    out2 = tmp_path / "out2"
    assert main(["batch", folder, "--out-dir", str(out2), "--size", "64x48", "--jobs", "1",
                 "--format", "webp", "--name", "{format}/{stem}_{width}.{ext}",
                 "--quiet"]) == 0
    assert sorted(p.name for p in (out2 / "webp").iterdir()) == [
        "astronaut_64.webp", "chelsea_64.webp", "coffee_64.webp"]
    assert main(["batch", folder, "--out-dir", str(out), "--aspect", "1", "--name", "{"]) == 2
    assert main(["batch", folder, "--out-dir", str(out), "--aspect", "1",
                 "--name", "{stem}-{nope}.png"]) == 2
    assert main(["batch", folder, "--out-dir", str(out), "--aspect", "1",
                 "--name", "../{stem}.png"]) == 2


def test_batch_folders_globs_and_collisions(tmp_path: Path, photos: dict[str, Path]):
    root = tmp_path / "tree"
    (root / "sub" / "deeper").mkdir(parents=True)
    (root / ".hidden").mkdir()
    shutil.copy(photos["coffee"], root / "top.jpg")
    shutil.copy(photos["chelsea"], root / "sub" / "cat.png")
    shutil.copy(photos["astronaut"], root / "sub" / "deeper" / "top.jpg")
    shutil.copy(photos["astronaut"], root / ".hidden" / "secret.jpg")
    (root / "readme.txt").write_text("not an image")
    out, report = root / "out", tmp_path / "r.jsonl"   # out-dir inside the input folder

    assert main(["batch", str(root), "--out-dir", str(out), "--aspect", "1", "--jobs", "1",
                 "--quiet"]) == 0  # not recursive: only top.jpg
    assert [p.name for p in out.iterdir()] == ["top.jpg"]
    assert main(["batch", str(root), "-r", "--out-dir", str(out), "--aspect", "1",
                 "--jobs", "1", "--report", str(report), "--quiet"]) == 0
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*.*")) == [
        "sub/cat.png", "sub/deeper/top.jpg", "top.jpg"]  # the tree is mirrored
    statuses = sorted((Path(r["input"]).name, r["status"]) for r in read_report(report))
    assert statuses == [("cat.png", "ok"), ("top.jpg", "ok"), ("top.jpg", "skipped")]

    flat = tmp_path / "flat"
    pattern = str(root / "**" / "*.jpg")
    assert main(["batch", pattern, str(tmp_path / "nothing-*.png"), "-r", "--out-dir",
                 str(flat), "--aspect", "1", "--jobs", "1", "--report", str(report),
                 "--quiet"]) == 1
    records = read_report(report)
    assert [r["status"] for r in records].count("ok") == 1
    failures = [r["error"] for r in records if r["status"] == "failed"]
    assert any("already taken" in e for e in failures)  # two top.jpg, one flat folder
    assert any("no image files match" in e for e in failures)


def test_progress_bar_on_a_terminal():
    stream = io.StringIO()
    progress = Progress(4, stream, bar=True)
    for status in ("ok", "skipped", "failed", "ok"):
        progress.update({"status": status, "input": "a", "output": "b", "error": "x",
                         "seconds": 0.1})
    progress.close()
    text = stream.getvalue()
    assert text.count("\r") >= 2 and "4/4" in text and "img/s" in text and "ETA" in text
    assert "1 failed" in text and "100%" in text


#: Images of the interrupted batches: enough that a loaded machine, whose polling here may
#: lag by seconds, still finds the batch running (60 once all finished first).
INTERRUPTED_COPIES = 400


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ignored_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def interrupt_batch(tmp_path: Path, source: Path, jobs: int,
                    copies: int = INTERRUPTED_COPIES, ignored: bool = False
                    ) -> tuple[subprocess.CompletedProcess, Path, Path]:
    """Start a batch of ``copies`` images, SIGINT it once two outputs exist (``ignored``:
    started with SIGINT ignored, as a background job of a script)."""
    folder, out, report = tmp_path / "many", tmp_path / "out", tmp_path / "r.jsonl"
    folder.mkdir()
    for index in range(copies):
        shutil.copy(source, folder / f"img{index:03d}{source.suffix}")
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "retarget.cli"]
    # With Ctrl-C's default action, as at a terminal: a suite run as a background job
    # (no job control) inherits SIGINT ignored, and a batch keeps an ignored SIGINT
    # ignored (its worker pool ran on to the end, exit 0).
    process = subprocess.Popen([*command, "batch", str(folder), "--out-dir", str(out),
                                "--aspect", "16:9", "--jobs", str(jobs), "--report",
                                str(report)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=_ignored_sigint if ignored else _default_sigint)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and process.poll() is None:
        if out.exists() and len([p for p in out.iterdir() if not p.name.startswith(".")]) >= 2:
            break
        time.sleep(0.02)
    assert process.poll() is None, "the batch ended before it could be interrupted"
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=30)
    done = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
    return done, out, report


@pytest.mark.parametrize("jobs", [1, 2])
def test_an_ignored_sigint_stays_ignored(tmp_path: Path, photos: dict[str, Path],
                                         jobs: int):
    """Started with SIGINT ignored (a script's background job), a batch runs to the end
    whatever --jobs: --jobs 1 used to install its own handler and stop."""
    done, out, report = interrupt_batch(tmp_path, photos["coffee"], jobs, copies=60,
                                        ignored=True)
    assert done.returncode == 0, done.stderr.decode()
    assert len([path for path in out.iterdir() if path.suffix == ".jpg"]) == 60
    assert len(report.read_text().splitlines()) == 60


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_stops_cleanly(tmp_path: Path, photos: dict[str, Path], jobs: int):
    done, out, report = interrupt_batch(tmp_path, photos["coffee"], jobs)
    stderr = done.stderr.decode()
    assert done.returncode == 130, stderr
    assert "retarget: interrupted:" in stderr and "not processed" in stderr
    assert "Traceback" not in stderr
    assert leftovers(out) == []
    written = sorted(out.iterdir())
    assert 2 <= len(written) < INTERRUPTED_COPIES
    for path in written:
        image = read_image(path)  # every output is complete
        assert (image.width, image.height) == (SIDE, 90)
    records = read_report(report)
    assert {r["status"] for r in records} == {"ok"}
    assert sorted(Path(r["output"]).name for r in records) == [p.name for p in written]


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_while_an_image_is_reported_keeps_its_report_line(
        tmp_path: Path, photos: dict[str, Path], monkeypatch: pytest.MonkeyPatch, jobs: int):
    """A Ctrl-C after an output is written but before its record reaches the report (the
    gap behind a lost line in ``test_ctrl_c_stops_cleanly``) waits for the record."""
    import os

    from retarget.cli import batch

    folder, out, report = tmp_path / "many", tmp_path / "out", tmp_path / "r.jsonl"
    folder.mkdir()
    for index in range(3):
        shutil.copy(photos["coffee"], folder / f"img{index}.jpg")
    original = batch.Reporter.finish

    def finish_after_a_ctrl_c(self: batch.Reporter, record: dict) -> None:
        if record["status"] == "ok":
            os.kill(os.getpid(), signal.SIGINT)  # handled at the next bytecode, right here
        original(self, record)

    monkeypatch.setattr(batch.Reporter, "finish", finish_after_a_ctrl_c)
    code = main(["batch", str(folder), "--out-dir", str(out), "--aspect", "16:9",
                 "--jobs", str(jobs), "--report", str(report), "--quiet"])
    assert code == 130
    written = sorted(p.name for p in out.iterdir())
    assert leftovers(out) == []
    if jobs == 1:
        assert written == ["img0.jpg"]  # the first image, then the deferred Ctrl-C
    assert written and sorted(Path(r["output"]).name for r in read_report(report)) == written
