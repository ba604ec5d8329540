"""The service as deployed: real uvicorn processes on 127.0.0.1 (fixtures in conftest.py).

``live_server`` is started by ``retarget serve`` with the default process pool,
``tight_server`` by ``python -m uvicorn service.app:app`` with one worker, a queue of one
and a 1 MiB body limit, ``timeout_server`` with a 20 ms request time limit.
"""

from __future__ import annotations

import base64
import json
import os
import select
import socket
import threading
import time
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import httpx2 as httpx
import numpy as np
import pytest
from conftest import bench_module

from retarget.imageio import decode_image, encode_image
from retarget.pipeline import retarget, target_size
from service.errors import PROBLEM_BASE
from service.schemas import RetargetJSON

if TYPE_CHECKING:
    from conftest import LiveServer

#: The worker-process helpers (/proc) of bench/worker_loss.py.
WORKER_LOSS = bench_module("worker_loss")
pytestmark = pytest.mark.slow


def post(server: LiveServer, image: bytes, fields: dict[str, str] | None = None, *,
         path: str = "/retarget", headers: dict[str, str] | None = None,
         timeout: float = 60.0) -> httpx.Response:
    return httpx.post(server.url + path, files={"image": ("upload", image)},
                      data=fields if fields is not None else {"aspect": "16:9"},
                      headers=headers, timeout=timeout)


def assert_problem(response: httpx.Response, status: int, slug: str) -> dict[str, object]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["type"] == PROBLEM_BASE + slug and body["status"] == status
    return body


def library_result(image: np.ndarray, aspect: str) -> np.ndarray:
    """The pipeline's output as a service worker computes it: one BLAS / OpenCV thread.

    (With another BLAS thread count, sums are reordered and a rare pixel can round the
    other way.)
    """
    from threadpoolctl import threadpool_limits

    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1):
            return retarget(image, aspect=aspect, threads=1).image
    finally:
        cv2.setNumThreads(previous)


# ------------------------------------------------------------------------------ 200


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
@pytest.mark.parametrize(("name", "aspect"), [("astronaut", "16:9"), ("chelsea", "1:1")])
def test_round_trip_on_photos(live_server: LiveServer, request: pytest.FixtureRequest,
                              name: str, aspect: str, fmt: str) -> None:
    photo = request.getfixturevalue(name)
    data = encode_image(photo, fmt)
    response = post(live_server, data, {"aspect": aspect})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == f"image/{fmt}"
    rows, cols = photo.shape[:2]
    width, height = target_size(cols, rows, aspect=aspect)
    assert response.headers["x-retarget-width"] == str(width)
    assert response.headers["x-retarget-height"] == str(height)
    assert "render;dur=" in response.headers["server-timing"]
    served = decode_image(response.content)
    assert served.format == fmt and served.image.shape == (height, width, 3)
    expected = library_result(decode_image(data).image, aspect)
    if fmt == "jpeg":  # the same pixels through the same encoder
        expected = decode_image(encode_image(expected, "jpeg")).image
    np.testing.assert_array_equal(served.image, expected)


def test_json_variant(live_server: LiveServer, chelsea: np.ndarray) -> None:
    response = post(live_server, encode_image(chelsea, "png"), {"aspect": "3:4"},
                    headers={"Accept": "application/json"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/json"
    payload = RetargetJSON.model_validate(response.json())
    assert (payload.width, payload.height) == target_size(451, 300, aspect="3:4")
    image = decode_image(base64.b64decode(payload.image_base64)).image
    assert image.shape == (payload.height, payload.width, 3)
    assert payload.mesh.kind.value == "hexagon"
    assert len(payload.mesh.vertices) == len(payload.mesh.deformed) > 0


def test_rgba_png_keeps_alpha(live_server: LiveServer, chelsea: np.ndarray) -> None:
    rows, cols = chelsea.shape[:2]
    alpha = np.tile(np.linspace(0, 255, cols).astype(np.uint8), (rows, 1))
    response = post(live_server, encode_image(np.dstack([chelsea, alpha]), "png"),
                    {"width": "300", "height": "300"})
    assert response.status_code == 200, response.text
    out = decode_image(response.content)
    assert out.has_alpha and out.image.shape == (300, 300, 4)
    assert out.image[:, :, 3].min() < 20 and out.image[:, :, 3].max() > 235


def test_importance_png(live_server: LiveServer, astronaut: np.ndarray) -> None:
    response = post(live_server, encode_image(astronaut, "jpeg"), {}, path="/importance")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    decoded = decode_image(response.content)
    assert decoded.image.shape == (512, 512) and decoded.image.dtype == np.uint8
    assert decoded.image.max() > 200


def test_health_ready_page_metrics(live_server: LiveServer) -> None:
    assert httpx.get(live_server.url + "/healthz").json()["status"] == "ok"
    ready = httpx.get(live_server.url + "/readyz").json()
    assert ready == {"status": "ready", "workers": 2, "pool": "process"}
    page = httpx.get(live_server.url + "/")
    assert page.status_code == 200 and "<form" in page.text
    text = live_server.metrics()
    assert "# TYPE retarget_http_requests_total counter" in text
    assert "retarget_pool_workers 2" in text and "retarget_ready 1" in text


# ------------------------------------------------------------------------------ 4xx


def test_error_statuses(live_server: LiveServer, astronaut: np.ndarray, bomb_png: bytes,
                        gif_bytes: bytes) -> None:
    assert_problem(post(live_server, b"plain text, not an image\n"), 415,
                   "unsupported-media-type")
    assert_problem(post(live_server, gif_bytes), 415, "unsupported-media-type")
    jpeg = encode_image(astronaut, "jpeg")
    assert_problem(post(live_server, jpeg[: len(jpeg) * 2 // 3]), 422, "corrupt-image")
    assert_problem(post(live_server, bomb_png), 422, "image-too-large")
    png = encode_image(astronaut[::4, ::4], "png")
    body = assert_problem(post(live_server, png, {"aspect": "0:1"}), 422, "invalid-parameter")
    assert str(body["detail"]).startswith("aspect must be")
    assert_problem(post(live_server, png, {"aspect": "16:9", "width": "64"}), 422,
                   "invalid-parameter")
    assert_problem(httpx.get(live_server.url + "/missing"), 404, "not-found")
    metrics = live_server.metrics()
    assert 'retarget_rejections_total{reason="corrupt-image"}' in metrics


def _raw_request(server: LiveServer, head: str) -> socket.socket:
    host, port = urllib.parse.urlsplit(server.url).netloc.split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    sock.sendall(head.encode())
    return sock


def _read_response(sock: socket.socket) -> tuple[int, dict[str, str], bytes]:
    data = b""
    while True:  # the 413 closes the connection: read to the end
        try:
            chunk = sock.recv(65536)
        except (ConnectionResetError, TimeoutError):
            break
        if not chunk:
            break
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":")
                                                              for line in lines[1:])}
    return status, headers, body


def test_413_while_streaming_a_chunked_body(tight_server: LiveServer) -> None:
    limit = int(tight_server.env["RETARGET_MAX_BODY_BYTES"])
    sock = _raw_request(tight_server, (
        "POST /retarget HTTP/1.1\r\nHost: test\r\nTransfer-Encoding: chunked\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n\r\n"))
    start = (b'--b\r\nContent-Disposition: form-data; name="image"; filename="big"\r\n'
             b"Content-Type: application/octet-stream\r\n\r\n")  # then an endless file
    sock.sendall(b"%x\r\n" % len(start) + start + b"\r\n")
    chunk = b"x" * 65536
    sent, planned = len(start), 64 * limit
    with sock:
        while sent < planned:
            readable, _, _ = select.select([sock], [], [], 0)
            if readable:
                break  # the server has answered while we are still sending
            try:
                sock.sendall(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
            except (BrokenPipeError, ConnectionResetError):
                break
            sent += len(chunk)
            time.sleep(0.001)
        status, headers, body = _read_response(sock)
    assert status == 413
    assert headers["content-type"] == "application/problem+json"
    assert headers["connection"] == "close"
    assert json.loads(body)["type"] == PROBLEM_BASE + "payload-too-large"
    assert sent < 4 * limit  # answered early, not after the whole body
    assert httpx.get(tight_server.url + "/healthz").status_code == 200


def test_413_from_a_declared_content_length(tight_server: LiveServer) -> None:
    sock = _raw_request(tight_server, (
        "POST /importance HTTP/1.1\r\nHost: test\r\nContent-Length: 52428800\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n\r\n"))
    with sock:
        status, _, body = _read_response(sock)  # no body byte was sent
    assert status == 413 and b"payload-too-large" in body


# ------------------------------------------------------------------------------ 5xx


def test_overload_503_with_retry_after(tight_server: LiveServer, astronaut: np.ndarray
                                       ) -> None:
    big = cv2.resize(astronaut, (1400, 1400), interpolation=cv2.INTER_CUBIC)
    data = encode_image(big, "jpeg", quality=75)
    assert len(data) < int(tight_server.env["RETARGET_MAX_BODY_BYTES"])
    start = threading.Barrier(8)

    def call(_: int) -> httpx.Response:
        start.wait()
        return post(tight_server, data, {"aspect": "16:9"}, timeout=120)

    with ThreadPoolExecutor(8) as threads:
        answers = list(threads.map(call, range(8)))
    statuses = [answer.status_code for answer in answers]
    assert set(statuses) <= {200, 503}, statuses  # no other 5xx
    refused = [answer for answer in answers if answer.status_code == 503]
    assert len(refused) >= 8 - 2 - 2, statuses  # pool 1 + queue 1 (+ slack for timing)
    assert statuses.count(200) >= 2
    for answer in refused:
        assert_problem(answer, 503, "overloaded")
        assert answer.headers["retry-after"] == "2"
    assert httpx.get(tight_server.url + "/healthz").status_code == 200
    metrics = tight_server.metrics()
    assert f'retarget_rejections_total{{reason="overloaded"}} {len(refused)}' in metrics
    assert "retarget_queue_capacity 1" in metrics


def test_timeout_504(timeout_server: LiveServer, astronaut: np.ndarray) -> None:
    response = post(timeout_server, encode_image(astronaut, "png"), {"aspect": "4:3"})
    body = assert_problem(response, 504, "timeout")
    assert "0.02" in str(body["detail"])
    assert httpx.get(timeout_server.url + "/healthz").status_code == 200
    assert 'reason="timeout"' in timeout_server.metrics()


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("how", ["terminate", "kill"])
def test_worker_processes_end_with_the_server(server_logs: Path, how: str) -> None:
    from conftest import start_server, stop_server

    server = start_server(server_logs, f"lifetime-{how}", {"RETARGET_WORKERS": "1"})
    try:
        workers = WORKER_LOSS.children(server.process.pid)
        assert workers, "the process pool has no worker"
        if how == "terminate":  # uvicorn's graceful shutdown stops the pool
            server.process.terminate()
        else:  # no shutdown at all: the workers notice their parent is gone
            server.process.kill()
        server.process.wait(timeout=20)
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(pid) for pid in workers), workers
    finally:
        stop_server(server)


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def test_graceful_shutdown_frees_the_pools_semaphores(server_logs: Path,
                                                      astronaut: np.ndarray) -> None:
    # After jobs had run, a SIGTERM left an executor's queues (named semaphores) alive
    # when uvicorn re-raised the signal, and the resource tracker warned of 5-10 leaked
    # semaphores (or of unlinked ones) in the log: a race, in 3 of 4 runs of this test.
    from conftest import start_server, stop_server

    server = start_server(server_logs, "semaphores", {"RETARGET_WORKERS": "2"})
    try:
        image = encode_image(astronaut[::4, ::4], "png")
        for _ in range(3):
            assert post(server, image).status_code == 200
        server.process.terminate()
        server.process.wait(timeout=20)
        # The resource tracker (same process group) reports when its parent has gone.
        deadline = time.monotonic() + 10
        while _group_alive(server.process.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        log = server.log.read_text()
        assert "resource_tracker" not in log, log
    finally:
        stop_server(server)
