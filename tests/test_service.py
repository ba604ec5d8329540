"""The HTTP service in process (FastAPI TestClient; thread workers).

Covers every status of the API (200 image and JSON, 400, 404, 413, 415, 422, 503, 504),
the equality of the served image with the library's result, alpha, default formats, the
metrics exposition, the OpenAPI description and the pieces (body-limit middleware,
worker pool, Accept negotiation, settings) on their own.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from retarget.imageio import decode_image, encode_image
from retarget.importance import importance_map
from retarget.pipeline import retarget, target_size
from service import jobs
from service.app import create_app
from service.errors import PROBLEM_BASE
from service.middleware import BodyLimitMiddleware
from service.routes.common import importance_option, wants_json
from service.schemas import RetargetJSON
from service.settings import Settings
from service.workers import WorkerPool

PROBLEM_JSON = "application/problem+json"


@contextmanager
def running_client(**settings: Any) -> Iterator[TestClient]:
    """A TestClient of a fresh app (thread pool of one unless told), once ready."""
    options: dict[str, Any] = {"pool": "thread", "workers": 1, "queue_size": 4}
    options.update(settings)
    app = create_app(Settings(**options))
    with TestClient(app) as client:
        deadline = time.monotonic() + 60
        while client.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, "the pool did not get ready"
            time.sleep(0.05)
        yield client


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    with running_client() as test_client:
        yield test_client


@pytest.fixture(scope="module")
def photo(astronaut: np.ndarray) -> np.ndarray:
    """A 192 x 192 photo: quick to retarget."""
    return cv2.resize(astronaut, (192, 192), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def photo_png(photo: np.ndarray) -> bytes:
    return encode_image(photo, "png")


def post(client: TestClient, data: bytes, fields: dict[str, str] | None = None,
         path: str = "/retarget", *, headers: dict[str, str] | None = None,
         **files: bytes) -> Any:
    uploads = {"image": ("upload", data, "application/octet-stream")}
    uploads.update({name: (name, value, "application/octet-stream")
                    for name, value in files.items()})
    return client.post(path, files=uploads, data=fields if fields is not None else
                       {"aspect": "16:9"}, headers=headers)


def sample(client: TestClient, name: str, **labels: str) -> float | None:
    """The value of one metric sample in the app's registry (None when absent)."""
    registry = client.app.state.service.metrics.registry  # type: ignore[attr-defined]
    return registry.get_sample_value(name, labels)


def assert_problem(response: Any, status: int, slug: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM_JSON)
    body = response.json()
    assert body["type"] == PROBLEM_BASE + slug
    assert body["status"] == status
    assert body["title"] and body["detail"]
    return body


# ------------------------------------------------------------------------------ 200


def test_retarget_png_equals_the_library_result(client: TestClient, photo_png: bytes) -> None:
    response = post(client, photo_png, {"aspect": "16:9"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    source = decode_image(photo_png).image
    expected = retarget(source, aspect="16:9", threads=1).image
    width, height = target_size(192, 192, aspect="16:9")
    assert (int(response.headers["x-retarget-width"]),
            int(response.headers["x-retarget-height"])) == (width, height)
    served = decode_image(response.content).image
    assert served.shape == (height, width, 3)
    np.testing.assert_array_equal(served, expected)
    timings = response.headers["x-retarget-timings"]
    for stage in ("decode", "importance", "mesh", "solve", "render", "encode"):
        assert re.search(rf"(^|;){stage}=\d+\.\dms", timings), timings
    assert "render;dur=" in response.headers["server-timing"]


def test_tiny_uploads_are_retargeted_or_refused_by_name(client: TestClient) -> None:
    # Icons and thumbnails: under 24 px across the mesh used to be too coarse for the
    # sliding border (422 "singular", or a worker lost to a crash in the LU fallback).
    rng = np.random.default_rng(7)
    for rows, cols, aspect in ((12, 12, "16:9"), (3, 40, "2:1"), (13, 38, "1:1"),
                               (10, 20, "9:16")):
        png = encode_image(rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8), "png")
        response = post(client, png, {"aspect": aspect})
        assert response.status_code == 200, response.text
        width, height = target_size(cols, rows, aspect=aspect)
        assert decode_image(response.content).image.shape == (height, width, 3)
    tiny = encode_image(np.zeros((2, 2, 3), np.uint8), "png")
    body = assert_problem(post(client, tiny, {"aspect": "16:9"}), 422, "invalid-parameter")
    assert "aspect '16:9' of a 2 x 2 image gives 2 x 1" in body["detail"]


def test_json_diagnostics_say_when_the_identity_shortcut_answered(
        client: TestClient, photo_png: bytes, photo: np.ndarray) -> None:
    def diagnostics(width: int, height: int) -> dict[str, Any]:
        response = client.post("/retarget", files={"image": ("a.png", photo_png)},
                               data={"width": str(width), "height": str(height)},
                               headers={"Accept": "application/json"})
        assert response.status_code == 200, response.text
        return RetargetJSON.model_validate(response.json()).diagnostics

    same = diagnostics(*photo.shape[1::-1])  # the input's size: no solve, no render
    assert same["shortcut"] == "identity" and same["stiffening_rounds"] == 0
    squeezed = diagnostics(150, 192)
    assert "shortcut" not in squeezed and squeezed["faces"] > 0
    assert "overlapping_faces" in squeezed


def test_retarget_json_variant(client: TestClient, photo_png: bytes) -> None:
    response = client.post("/retarget", files={"image": ("a.png", photo_png)},
                           data={"width": "160", "height": "120", "mesh": "square"},
                           headers={"Accept": "application/json"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/json"
    payload = RetargetJSON.model_validate(response.json())
    assert (payload.width, payload.height, payload.format.value) == (160, 120, "png")
    image = decode_image(base64.b64decode(payload.image_base64)).image
    assert image.shape == (120, 160, 3)
    mesh = payload.mesh
    assert mesh.kind.value == "square" and mesh.edge > 0
    assert len(mesh.vertices) == len(mesh.deformed)
    assert all(len(face) == 4 for face in mesh.faces)
    assert max(max(face) for face in mesh.faces) < len(mesh.vertices)
    xs = [x for x, _ in mesh.deformed]
    assert min(xs) == pytest.approx(0, abs=1e-3) and max(xs) == pytest.approx(160, abs=1e-3)
    assert payload.energy is not None and payload.energy >= 0
    assert {"decode", "render", "encode", "work"} <= set(payload.timings)
    assert "queue=" in response.headers["x-retarget-timings"]
    assert "faces" in payload.diagnostics
    assert response.headers["x-retarget-width"] == "160"


def test_jpeg_in_jpeg_out_and_format_override(client: TestClient, photo: np.ndarray) -> None:
    data = encode_image(photo, "jpeg", quality=90)
    response = post(client, data, {"aspect": "1:2"})
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/jpeg"
    expected = retarget(decode_image(data).image, aspect="1:2", threads=1).image
    served = decode_image(response.content).image
    assert served.shape == expected.shape
    # the same pixels through the same encoder (default quality 90)
    np.testing.assert_array_equal(served, decode_image(encode_image(expected, "jpeg")).image)
    response = post(client, data, {"aspect": "1:2", "format": "webp", "quality": "80"})
    assert response.headers["content-type"] == "image/webp"
    assert decode_image(response.content).format == "webp"


def test_bmp_and_tiff_default_to_png_and_quality_is_ignored_for_png(
        client: TestClient, photo: np.ndarray) -> None:
    for fmt in ("bmp", "tiff"):
        response = post(client, encode_image(photo, fmt), {"aspect": "2", "quality": "50"})
        assert response.status_code == 200, response.text
        assert response.headers["content-type"] == "image/png"
        assert 'filename="retargeted.png"' in response.headers["content-disposition"]


def test_rgba_keeps_alpha_in_png_and_is_composited_on_white_in_jpeg(
        client: TestClient, photo: np.ndarray) -> None:
    alpha = np.zeros(photo.shape[:2], np.uint8)
    alpha[:, 96:] = 255  # right half opaque, left half transparent
    rgba = np.dstack([photo, alpha])
    response = post(client, encode_image(rgba, "png"), {"aspect": "4:3"})
    assert response.status_code == 200
    out = decode_image(response.content)
    assert out.has_alpha and out.image.shape[2] == 4
    expected = retarget(rgba, aspect="4:3", threads=1).image
    np.testing.assert_array_equal(out.image, expected)
    response = post(client, encode_image(rgba, "png"), {"aspect": "4:3", "format": "jpeg"})
    flat = decode_image(response.content).image
    assert flat.shape[2] == 3
    assert flat[:, :5].mean() > 245  # transparent -> white


def test_gray_input_and_user_maps(client: TestClient, photo: np.ndarray) -> None:
    gray = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY)
    mask = np.zeros((40, 40, 3), np.uint8)
    mask[10:30, 10:30] = 255
    response = post(client, encode_image(gray, "png"), {"aspect": "16:9"},
                    protect_mask=encode_image(mask, "png"),
                    importance_map=encode_image(gray, "jpeg"))
    assert response.status_code == 200, response.text
    assert decode_image(response.content).image.ndim == 2


def test_importance_blend_is_accepted(client: TestClient, photo_png: bytes) -> None:
    response = post(client, photo_png, {"aspect": "3:4", "importance": "contrast:0.7,edges:0.3"})
    assert response.status_code == 200, response.text
    assert importance_option("contrast:0.7, edges=0.3") == {"contrast": 0.7, "edges": 0.3}
    assert importance_option(" faces ") == "faces"


def test_importance_route(client: TestClient, photo_png: bytes) -> None:
    response = post(client, photo_png, {"importance": "edges"}, path="/importance")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    decoded = decode_image(response.content)
    assert decoded.image.shape == (192, 192) and decoded.image.dtype == np.uint8
    expected = importance_map(decode_image(photo_png).image, "edges")
    assert np.abs(decoded.image / 255.0 - expected).max() <= 0.5 / 255 + 1e-6


def test_health_ready_page_and_static(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok", "workers": None, "pool": None}
    ready = client.get("/readyz").json()
    assert ready == {"status": "ready", "workers": 1, "pool": "thread"}
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'type="file"' in page.text and "/static/app.js" in page.text
    script = client.get("/static/app.js")
    assert script.status_code == 200 and "fetch(" in script.text


def test_readyz_is_503_before_startup() -> None:
    app = create_app(Settings(pool="thread", workers=1))
    client = TestClient(app)  # no `with`: the lifespan (pool start, warm-up) does not run
    assert client.get("/healthz").status_code == 200
    assert_problem(client.get("/readyz"), 503, "not-ready")


# ------------------------------------------------------------------------------ 4xx


def test_unsupported_media_type(client: TestClient, photo_png: bytes, gif_bytes: bytes
                                ) -> None:
    body = assert_problem(post(client, b"just some text\n" * 10), 415, "unsupported-media-type")
    assert "jpeg" in body["detail"]
    assert_problem(post(client, gif_bytes), 415, "unsupported-media-type")
    body = assert_problem(post(client, photo_png, protect_mask=b"GIF89a not really"), 415,
                          "unsupported-media-type")
    assert body["detail"].startswith("protect_mask:")


def test_corrupt_and_oversized_images(client: TestClient, photo: np.ndarray,
                                      bomb_png: bytes) -> None:
    jpeg = encode_image(photo, "jpeg")
    body = assert_problem(post(client, jpeg[: len(jpeg) // 2]), 422, "corrupt-image")
    assert "jpeg" in body["detail"]
    body = assert_problem(post(client, bomb_png), 422, "image-too-large")
    assert "max_side" in body["detail"] or "max_pixels" in body["detail"]
    assert_problem(post(client, b""), 422, "corrupt-image")


def test_invalid_parameters_carry_the_library_message(client: TestClient,
                                                      photo_png: bytes) -> None:
    body = assert_problem(post(client, photo_png, {"aspect": "0:1"}), 422, "invalid-parameter")
    assert body["detail"].startswith("aspect must be")
    body = assert_problem(post(client, photo_png, {"aspect": "16:9", "width": "100"}), 422,
                          "invalid-parameter")
    assert "not both" in body["detail"]
    assert_problem(post(client, photo_png, {"width": "100"}), 422, "invalid-parameter")
    assert_problem(post(client, photo_png, {}), 422, "invalid-parameter")
    body = assert_problem(post(client, photo_png, {"width": "2000", "height": "100"}), 422,
                          "invalid-parameter")
    assert "size" in body["detail"]  # the library's MAX_SCALE / aspect limits
    body = assert_problem(post(client, photo_png, {"aspect": "1", "mesh": "pentagon"}), 422,
                          "invalid-parameter")
    assert body["errors"][0]["loc"] == ["body", "mesh"]
    assert_problem(post(client, photo_png, {"aspect": "1", "importance": "magic"}), 422,
                   "invalid-parameter")
    assert_problem(post(client, photo_png, {"aspect": "1", "cell": "1"}), 422,
                   "invalid-parameter")
    body = assert_problem(client.post("/retarget", data={"aspect": "1"}), 422,
                          "invalid-parameter")
    assert "image" in body["detail"]


def test_malformed_body_not_found_and_method(client: TestClient) -> None:
    response = client.post("/retarget", content=b"--x\r\nbroken",
                           headers={"Content-Type": "multipart/form-data; boundary=x"})
    assert response.status_code in (400, 422)
    assert response.headers["content-type"].startswith(PROBLEM_JSON)
    assert_problem(client.get("/nowhere"), 404, "not-found")
    response = client.get("/retarget")
    assert_problem(response, 405, "method-not-allowed")
    assert "POST" in response.headers["allow"]


def test_body_limit_413_without_content_length() -> None:
    with running_client(max_body_bytes=64 * 1024) as small:
        def chunks() -> Iterator[bytes]:
            for _ in range(10):
                yield b"x" * 16 * 1024

        response = small.post("/retarget", content=chunks(),
                              headers={"Content-Type": "multipart/form-data; boundary=b"})
        assert_problem(response, 413, "payload-too-large")
        response = small.post("/retarget", content=b"x" * (65 * 1024),
                              headers={"Content-Type": "multipart/form-data; boundary=b"})
        assert_problem(response, 413, "payload-too-large")
        assert sample(small, "retarget_rejections_total", reason="payload-too-large") == 2
        assert sample(small, "retarget_http_requests_total", route="/retarget", method="POST",
                      status="413") == 2


def _run_asgi(app: Any, headers: list[tuple[bytes, bytes]], chunks: list[bytes]
              ) -> tuple[list[dict[str, Any]], int]:
    """Drive an ASGI app with a request streamed in ``chunks``; (sent messages, reads)."""
    sent: list[dict[str, Any]] = []
    reads = 0

    async def receive() -> dict[str, Any]:
        nonlocal reads
        reads += 1
        if reads <= len(chunks):
            return {"type": "http.request", "body": chunks[reads - 1],
                    "more_body": reads < len(chunks)}
        await asyncio.sleep(3600)  # the client would wait; the app must not
        raise AssertionError("unreachable")

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = {"type": "http", "method": "POST", "path": "/x", "headers": headers}
    asyncio.run(asyncio.wait_for(app(scope, receive, send), 5))
    return sent, reads


def test_body_limit_middleware_counts_streamed_bytes_whatever_content_length_says() -> None:
    seen: list[str] = []

    async def app(scope: Any, receive: Any, send: Any) -> None:
        while True:  # read the whole body, as a form parser would
            message = await receive()
            seen.append(message["type"])
            if message["type"] == "http.disconnect" or not message.get("more_body"):
                break
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    limited = BodyLimitMiddleware(app, max_body_bytes=100)
    chunks = [b"a" * 40] * 10
    sent, reads = _run_asgi(limited, [(b"content-length", b"10")], chunks)  # a lie
    assert sent[0]["status"] == 413 and len(sent) == 2  # the app's 200 was dropped
    assert json.loads(sent[1]["body"])["type"] == PROBLEM_BASE + "payload-too-large"
    assert (b"connection", b"close") in sent[0]["headers"]
    assert reads == 3  # answered at the chunk that passed the limit; nothing more read
    assert seen[-1] == "http.disconnect"

    seen.clear()
    sent, reads = _run_asgi(limited, [(b"content-length", b"1000")], chunks)
    assert sent[0]["status"] == 413 and reads == 0 and not seen  # refused from the header

    sent, reads = _run_asgi(limited, [], [b"a" * 50, b"a" * 50])  # exactly the limit: fine
    assert sent[0]["status"] == 200


# ------------------------------------------------------------------------------ 5xx


def _slow_job(seconds: float) -> Any:
    def slow(job: Any) -> Any:
        time.sleep(seconds)
        return jobs.JobResult(b"x", "image/png", "png", 2, 2, {"work": seconds},
                              time.monotonic())
    return slow


def test_overload_503_with_retry_after(monkeypatch: pytest.MonkeyPatch,
                                       small_png: bytes) -> None:
    monkeypatch.setattr("service.routes.retarget.run_retarget", _slow_job(0.6))
    with running_client(workers=1, queue_size=1, retry_after=3) as busy:
        statuses: list[int] = []
        answers: list[Any] = []
        lock = threading.Lock()

        def call() -> None:
            response = post(busy, small_png)
            with lock:
                statuses.append(response.status_code)
                answers.append(response)

        threads = [threading.Thread(target=call) for _ in range(5)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        # one running + one queued; the others find the queue full (normally all three)
        assert set(statuses) == {200, 503} and statuses.count(200) >= 2, statuses
        refused = [a for a in answers if a.status_code == 503]
        for answer in refused:
            assert_problem(answer, 503, "overloaded")
            assert answer.headers["retry-after"] == "3"
        assert sample(busy, "retarget_rejections_total", reason="overloaded") == len(refused)
        assert sample(busy, "retarget_queue_depth") == 0


def test_timeout_504_and_the_slot_is_held_until_the_work_ends(
        monkeypatch: pytest.MonkeyPatch, small_png: bytes) -> None:
    monkeypatch.setattr("service.routes.retarget.run_retarget", _slow_job(0.5))
    with running_client(request_timeout=0.05, workers=1, queue_size=0) as slow:
        tic = time.monotonic()
        body = assert_problem(post(slow, small_png), 504, "timeout")
        assert time.monotonic() - tic < 0.45
        assert "0.05" in body["detail"]
        pool = slow.app.state.service.pool  # type: ignore[attr-defined]
        assert pool.in_flight == 1  # still running in the background
        assert_problem(post(slow, small_png), 503, "overloaded")
        time.sleep(0.6)
        assert pool.in_flight == 0
        assert sample(slow, "retarget_rejections_total", reason="timeout") == 1


def test_pool_cancels_queued_jobs_on_timeout() -> None:
    ran: list[int] = []

    def work(n: int) -> int:
        time.sleep(0.3)
        ran.append(n)
        return n

    async def scenario() -> None:
        pool = WorkerPool(1, 2, kind="thread", warm=False)
        pool.start()
        first = asyncio.create_task(pool.run(work, 1, timeout=5))
        await asyncio.sleep(0.05)
        with pytest.raises(Exception, match="longer than"):
            await pool.run(work, 2, timeout=0.05)  # queued behind 1: cancelled, never runs
        assert (await first)[0] == 1
        await asyncio.sleep(0.4)
        assert ran == [1] and pool.in_flight == 0
        pool.shutdown()

    asyncio.run(scenario())


def test_unhandled_errors_are_500_problems(monkeypatch: pytest.MonkeyPatch,
                                           small_png: bytes) -> None:
    def broken(job: Any) -> Any:
        raise RuntimeError("secret internals")

    monkeypatch.setattr("service.routes.retarget.run_retarget", broken)
    with running_client() as failing:
        failing_client = TestClient(failing.app, raise_server_exceptions=False)
        body = assert_problem(post(failing_client, small_png), 500, "internal-error")
        assert "secret" not in body["detail"]


# ------------------------------------------------------------------------ metrics, docs


def test_metrics_exposition(client: TestClient, photo_png: bytes) -> None:
    post(client, photo_png, {"aspect": "1"})
    post(client, b"nonsense")
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain; version=0.0.4")
    text = response.text
    assert sample(client, "retarget_http_requests_total", route="/retarget", method="POST",
                  status="200") >= 1
    assert sample(client, "retarget_rejections_total", reason="unsupported-media-type") >= 1
    for stage in ("queue", "decode", "importance", "mesh", "solve", "render", "encode"):
        assert sample(client, "retarget_stage_duration_seconds_count", stage=stage) >= 1
    assert sample(client, "retarget_stage_duration_seconds_bucket", stage="render",
                  le="+Inf") >= 1
    assert "retarget_http_requests_created" not in text  # no _created series (see metrics)
    for gauge in ("retarget_queue_depth", "retarget_jobs_in_flight", "retarget_pool_workers",
                  "retarget_ready"):
        assert re.search(rf"^# TYPE {gauge} gauge$", text, re.M)
    assert sample(client, "retarget_pool_workers") == 1  # read from the pool at the scrape
    assert sample(client, "retarget_ready") == 1
    # every sample line is "name{labels} number"
    for line in text.splitlines():
        if line and not line.startswith("#"):
            assert re.fullmatch(r'[a-z_]+(\{[^}]*\})? (\+Inf|-?[0-9.e+-]+)', line), line
    client.get("/no/such/path")
    assert sample(client, "retarget_http_requests_total", route="unmatched", method="GET",
                  status="404") >= 1


def test_openapi_documents_every_response(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    post_retarget = schema["paths"]["/retarget"]["post"]
    ok = post_retarget["responses"]["200"]["content"]
    for media in ("image/png", "image/jpeg", "image/webp"):
        assert ok[media]["schema"] == {"type": "string", "format": "binary"}
    assert ok["application/json"]["schema"]["$ref"] == "#/components/schemas/RetargetJSON"
    for status in ("400", "413", "415", "422", "503", "504"):
        content = post_retarget["responses"][status]["content"]
        assert list(content) == ["application/problem+json"], status
    assert "Retry-After" in post_retarget["responses"]["503"]["headers"]
    assert set(schema["paths"]["/importance"]["post"]["responses"]["200"]["content"]) == {
        "image/png"}
    assert "503" in schema["paths"]["/readyz"]["get"]["responses"]
    assert "/" not in schema["paths"]
    # every $ref resolves
    components = schema["components"]["schemas"]
    refs = re.findall(r'"\$ref": "#/components/schemas/([^"]+)"', json.dumps(schema))
    assert refs and all(name in components for name in refs)
    assert {"Problem", "RetargetJSON", "MeshJSON"} <= set(components)


# ------------------------------------------------------------------------ small pieces


@pytest.mark.parametrize(("accept", "expected"), [
    (None, False), ("", False), ("*/*", False), ("image/png", False),
    ("application/json", True), ("application/json, image/*;q=0.5", True),
    ("image/*, application/json;q=0.9", False), ("application/json;q=0.5, */*;q=0.1", True),
    ("text/html", False),
])
def test_accept_negotiation(accept: str | None, expected: bool) -> None:
    assert wants_json(accept) is expected


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RETARGET_WORKERS", "3")
    monkeypatch.setenv("RETARGET_QUEUE_SIZE", "0")
    monkeypatch.setenv("RETARGET_MAX_BODY_BYTES", "1000")
    monkeypatch.setenv("RETARGET_REQUEST_TIMEOUT", "2.5")
    monkeypatch.setenv("RETARGET_DEFAULT_FORMAT", "webp")
    settings = Settings()
    assert (settings.workers, settings.queue_size, settings.max_body_bytes) == (3, 0, 1000)
    assert settings.request_timeout == 2.5 and settings.default_format == "webp"
    assert settings.pool == "process" and settings.max_pixels == 40_000_000
    monkeypatch.setenv("RETARGET_DEFAULT_FORMAT", "gif")
    with pytest.raises(ValueError, match="default_format"):
        Settings()


def test_default_format_setting(monkeypatch: pytest.MonkeyPatch, photo: np.ndarray) -> None:
    with running_client(default_format="webp", default_quality=50) as webp:
        response = post(webp, encode_image(photo, "jpeg"), {"aspect": "1"})
        assert response.headers["content-type"] == "image/webp"


def test_serve_command_is_registered() -> None:
    from retarget.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", "--help"])
    assert exit_info.value.code == 0


def test_favicon_is_an_svg(client: TestClient) -> None:
    response = client.get("/favicon.ico")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("image/svg+xml")
    assert response.content.startswith(b"<svg") and len(response.content) < 2048
    assert "/favicon.ico" not in client.get("/openapi.json").json()["paths"]


def test_routes_take_the_state_as_a_dependency() -> None:
    """`StateDep` is FastAPI's dependency: a test can swap the state the routes see."""
    from dataclasses import replace

    from service.routes.common import service_state

    with running_client() as ready:
        app = ready.app
        real = app.state.service  # type: ignore[attr-defined]
        idle = WorkerPool(1, 0, kind="thread", warm=False)  # never started: not ready
        app.dependency_overrides[service_state] = lambda: replace(real, pool=idle)
        try:
            assert_problem(ready.get("/readyz"), 503, "not-ready")
        finally:
            app.dependency_overrides.clear()
        assert ready.get("/readyz").json()["status"] == "ready"
