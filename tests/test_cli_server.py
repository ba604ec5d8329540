"""``retarget ... --server URL``: the same commands through a running service.

A live service (``uvicorn service.app:app``, one worker process, no admission queue, so
concurrent requests get 503 + Retry-After) is started once for the module; the retry
logic is also checked deterministically against a scripted fake server.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest
from skimage import data

from retarget import retarget
from retarget.cli import main
from retarget.cli.client import ServiceClient, ServiceError
from retarget.imageio import decode_image, encode_image, read_image, write_image

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(sys.executable).with_name("retarget")


def script(*args: str, **kwargs) -> subprocess.CompletedProcess:
    """Run the console script (``python -m retarget.cli`` if it is not installed)."""
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "retarget.cli"]
    return subprocess.run([*command, *args], capture_output=True, timeout=120, check=False,
                          **kwargs)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small astronaut.jpg, chelsea.png, coffee.jpg and three broken files."""
    folder = tmp_path_factory.mktemp("server-photos")
    paths = {}
    for name, ext in (("astronaut", "jpg"), ("chelsea", "png"), ("coffee", "jpg")):
        image = getattr(data, name)()
        rows, cols = image.shape[:2]
        scale = 128 / max(rows, cols)
        image = cv2.resize(image, (round(cols * scale), round(rows * scale)),
                           interpolation=cv2.INTER_AREA)
        paths[name] = folder / f"{name}.{ext}"
        write_image(paths[name], image)
    jpeg = paths["astronaut"].read_bytes()
    paths["truncated"] = folder / "truncated.jpg"
    paths["truncated"].write_bytes(jpeg[: len(jpeg) // 3])
    paths["text"] = folder / "notes.png"
    paths["text"].write_text("not an image")
    paths["empty"] = folder / "empty.jpg"
    paths["empty"].write_bytes(b"")
    return paths


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A live service: one worker process, queue 0 (a second concurrent job gets 503)."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RETARGET_")}
    env.update(RETARGET_WORKERS="1", RETARGET_QUEUE_SIZE="0", RETARGET_RETRY_AFTER="1",
               PYTHONUNBUFFERED="1")
    log = tmp_path_factory.mktemp("service-log") / "service.log"
    with log.open("wb") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
             "--port", str(port), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            if process.poll() is not None:
                pytest.fail(f"the service exited with {process.returncode}:\n"
                            f"{log.read_text()}")
            with contextlib.suppress(OSError):
                with urllib.request.urlopen(url + "/readyz", timeout=2) as answer:
                    if answer.status == 200:
                        break
            if time.monotonic() > deadline:
                pytest.fail(f"the service was not ready within 90 s:\n{log.read_text()}")
            time.sleep(0.1)
        yield url
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


def read_report(path: Path) -> list[dict]:
    """The JSONL report, one dict per line."""
    return [json.loads(line) for line in path.read_text().splitlines()]


# -------------------------------------------------------------------- live service


def test_single_image_matches_local(tmp_path: Path, photos: dict[str, Path], service: str):
    local, remote = tmp_path / "local.png", tmp_path / "remote.png"
    mesh = tmp_path / "mesh.png"
    assert main([str(photos["chelsea"]), "-o", str(local), "--aspect", "1:1"]) == 0
    done = script(str(photos["chelsea"]), "-o", str(remote), "--aspect", "1:1",
                  "--server", service, "--show-mesh", str(mesh))
    assert done.returncode == 0, done.stderr
    a, b = read_image(local).image, read_image(remote).image
    assert a.shape == b.shape
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1  # same library, same result
    assert read_image(mesh).image.shape == b.shape


def test_stdin_stdout_and_tiff_through_service(tmp_path: Path, photos: dict[str, Path],
                                               service: str):
    done = script("-", "--size", "100x100", "--server", service,
                  input=photos["coffee"].read_bytes())
    assert done.returncode == 0, done.stderr
    image = decode_image(done.stdout)
    assert image.format == "jpeg" and (image.width, image.height) == (100, 100)
    tiff = tmp_path / "in.tif"
    write_image(tiff, read_image(photos["coffee"]).image)
    out = tmp_path / "out.tif"  # the service encodes no TIFF: PNG, re-encoded here
    assert main([str(tiff), "-o", str(out), "--aspect", "1", "--server", service]) == 0
    assert read_image(out).format == "tiff"


def test_show_importance_needs_local_work(tmp_path: Path, photos: dict[str, Path],
                                         capsys):
    assert main([str(photos["coffee"]), "-o", str(tmp_path / "x.png"), "--aspect", "1",
                 "--server", "http://127.0.0.1:9", "--show-importance", "i.png"]) == 2
    assert "--show-importance" in capsys.readouterr().err


def test_batch_through_service(tmp_path: Path, photos: dict[str, Path], service: str,
                               capsys):
    out, report = tmp_path / "out", tmp_path / "r.jsonl"
    code = main(["batch", *(str(p) for p in photos.values()), "--out-dir", str(out),
                 "--aspect", "16:9", "--jobs", "1", "--report", str(report),
                 "--server", service])
    err = capsys.readouterr().err
    assert code == 1, err
    assert sorted(p.name for p in out.iterdir()) == ["astronaut.jpg", "chelsea.png",
                                                     "coffee.jpg"]
    records = {Path(r["input"]).name: r for r in read_report(report)}
    assert len(records) == 6
    for name in ("astronaut.jpg", "chelsea.png", "coffee.jpg"):
        record = records[name]
        image = read_image(out / name)
        assert record["status"] == "ok"
        assert record["output_size"] == [image.width, image.height] == [128, 72]
        assert max(record["input_size"]) == 128
        assert record["energy"] is not None and record["timings"]["render"] >= 0
    assert "415" in records["notes.png"]["error"]
    assert "unsupported image format" in records["notes.png"]["error"]
    assert "422" in records["truncated.jpg"]["error"]
    assert "truncated" in records["truncated.jpg"]["error"]
    assert "empty" in records["empty.jpg"]["error"]
    assert "3 written, 0 skipped, 3 failed" in err

    assert main(["batch", str(photos["coffee"]), "--out-dir", str(out), "--aspect", "16:9",
                 "--server", service, "--report", str(report)]) == 0
    assert read_report(report)[0]["status"] == "skipped"


def test_batch_retries_when_overloaded(tmp_path: Path, photos: dict[str, Path],
                                       service: str):
    """Three requests at once on one worker without queue: 503s, retried after 1 s."""
    folder = tmp_path / "in"
    folder.mkdir()
    for index in range(6):
        (folder / f"c{index}.jpg").write_bytes(photos["coffee"].read_bytes())
    out, report = tmp_path / "out", tmp_path / "r.jsonl"
    done = script("batch", str(folder), "--out-dir", str(out), "--aspect", "1:1",
                  "--jobs", "3", "--report", str(report), "--server", service)
    assert done.returncode == 0, done.stderr
    records = read_report(report)
    assert [r["status"] for r in records] == ["ok"] * 6
    assert any(r["attempts"] > 1 for r in records)
    assert len(list(out.iterdir())) == 6


def test_unreachable_service_is_one_error(tmp_path: Path, photos: dict[str, Path], capsys):
    code = main(["batch", str(photos["coffee"]), "--out-dir", str(tmp_path / "out"),
                 "--aspect", "1", "--server", f"http://127.0.0.1:{free_port()}"])
    assert code == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("retarget: error: cannot reach the retarget service")
    assert "\n" not in err


# ---------------------------------------------------------------- scripted server


class Scripted(BaseHTTPRequestHandler):
    """Answers POSTs from the class's ``answers`` list, last one repeated."""

    answers: ClassVar[list[tuple[int, dict[str, str], bytes]]] = []
    bodies: ClassVar[list[bytes]] = []
    url: ClassVar[str] = ""

    def do_POST(self) -> None:
        body = self.rfile.read(int(self.headers["Content-Length"]))
        type(self).bodies.append(body)
        index = min(len(type(self).bodies), len(type(self).answers)) - 1
        status, headers, payload = type(self).answers[index]
        self.send_response(status)
        for name, value in headers.items():
            self.send_header(name, value)
        self.send_header("Content-Length", str(len(payload)))
        self.end_headers()
        self.wfile.write(payload)

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def scripted() -> Iterator[type[Scripted]]:
    """A fake service whose answers each test scripts."""
    handler = type("Handler", (Scripted,), {"answers": [], "bodies": []})
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    handler.url = f"http://127.0.0.1:{server.server_address[1]}"
    yield handler
    server.shutdown()
    server.server_close()


def ok_answer() -> tuple[int, dict[str, str], bytes]:
    """A 200 JSON answer like the service's."""
    png = encode_image(np.zeros((4, 6, 3), np.uint8), "png")
    body = {"width": 6, "height": 4, "format": "png", "media_type": "image/png",
            "image_base64": base64.b64encode(png).decode(), "energy": 1.5,
            "timings": {"render": 12.0}, "diagnostics": {"flipped_faces": 0}}
    return 200, {"Content-Type": "application/json"}, json.dumps(body).encode()


def problem(status: int, detail: str, **headers: str) -> tuple[int, dict[str, str], bytes]:
    """A problem+json answer."""
    body = {"type": "about:blank", "title": "x", "status": status, "detail": detail}
    return status, {"Content-Type": "application/problem+json", **headers}, \
        json.dumps(body).encode()


def test_client_honours_retry_after(scripted: type[Scripted]):
    scripted.answers = [problem(503, "busy", **{"Retry-After": "1"}), ok_answer()]
    client = ServiceClient(scripted.url, retries=3)
    started = time.monotonic()
    reply = client.retarget(b"IMAGE-BYTES", "a.jpg", {"aspect": "16:9", "mesh": "square"})
    assert time.monotonic() - started >= 0.95
    assert reply.attempts == 2 and (reply.width, reply.height) == (6, 4)
    assert reply.timings == {"render": 0.012} and reply.energy == 1.5
    body = scripted.bodies[0]
    assert b'name="aspect"\r\n\r\n16:9\r\n' in body and b'name="mesh"\r\n\r\nsquare' in body
    assert b'name="image"; filename="a.jpg"' in body and b"IMAGE-BYTES" in body


def test_client_gives_up_after_bounded_retries(scripted: type[Scripted]):
    scripted.answers = [problem(503, "still busy", **{"Retry-After": "0"})]
    with pytest.raises(ServiceError, match=r"503 .*after 3 attempts.*still busy"):
        ServiceClient(scripted.url, retries=2).retarget(b"x", "a.jpg", {"aspect": "1"})
    assert len(scripted.bodies) == 3


def test_client_4xx_is_not_retried(scripted: type[Scripted]):
    scripted.answers = [problem(422, "cell must be at least 2 pixels, got 1.0")]
    with pytest.raises(ServiceError, match=r"422.*cell must be at least 2") as excinfo:
        ServiceClient(scripted.url, retries=5).retarget(b"x", "a.jpg", {"aspect": "1"})
    assert excinfo.value.status == 422 and len(scripted.bodies) == 1


def test_client_rejects_bad_urls():
    for url in ("localhost:8000", "ftp://host/", "http://"):
        with pytest.raises(ValueError, match="server must be"):
            ServiceClient(url)
    assert ServiceClient("http://h:1/retarget").endpoint == "http://h:1/retarget"
    assert ServiceClient("http://h:1/").endpoint == "http://h:1/retarget"


def test_report_lists_the_kept_lines_locally_and_through_the_service(
        tmp_path: Path, service: str) -> None:
    """With ``--lines auto`` each report line carries the kept segments and their bending,
    the same computed here as through the service (the service's JSON ``lines``); without
    it the report is as before."""
    from test_pipeline_lines import lines_scene

    source = tmp_path / "scene.png"
    write_image(source, lines_scene())
    reports = {}
    for label, extra in (("local", []), ("server", ["--server", service]),
                         ("plain", ["--lines", "none"])):
        report = tmp_path / f"{label}.jsonl"
        options = ["--lines", "auto"] if label != "plain" else []
        assert main(["batch", str(source), "--out-dir", str(tmp_path / label), "--aspect",
                     "1:1", "--crop", "none", "--jobs", "1", "--quiet", "--report",
                     str(report), *options, *extra]) == 0
        reports[label] = read_report(report)[0]
    assert "lines" not in reports["plain"]
    local, served = np.array(reports["local"]["lines"]), np.array(reports["server"]["lines"])
    assert local.shape[1] == 5 and local.shape[0] >= 3
    np.testing.assert_allclose(served, local, atol=1e-9)
    # The library's own answer: its segments (input area coordinates) and bending.
    expected = retarget(lines_scene(), aspect="1:1", crop="none", lines="auto")
    np.testing.assert_allclose(local[:, :4:2] + 1j * local[:, 1:4:2], expected.lines,
                               atol=1e-9)
    np.testing.assert_allclose(local[:, 4], expected.line_bending, atol=1e-9)
