"""Handles on the service: ``points`` on POST /retarget and the preview mode's cache.

In process (TestClient, one thread worker, so the cache seen is the one worker's) and
once against a live uvicorn server with two worker processes (each with its own cache:
a miss is answered 409 and the client sends the image again).
"""

from __future__ import annotations

import base64
import hashlib
import json
import time
import uuid

import cv2
import numpy as np
import pytest
from skimage import data
from test_service import PROBLEM_JSON, running_client

from retarget import Retargeter
from retarget.imageio import decode_image, encode_image
from retarget.pipeline import retarget
from service.errors import PROBLEM_BASE

SIZE = {"width": "100", "height": "128"}


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    return cv2.resize(data.astronaut(), (128, 128), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def png(photo) -> bytes:
    return encode_image(photo, "png")


@pytest.fixture(scope="module")
def client():
    with running_client() as test_client:
        yield test_client


def preview(client, digest: str, points: list, image: bytes | None = None, **fields):
    form = {"digest": digest, **SIZE, "points": json.dumps(points), "preview": "64", **fields}
    files = {"image": ("photo.png", image, "image/png")} if image is not None else None
    return client.post("/retarget/preview", data=form, files=files)


def test_points_through_multipart_match_the_library(client, png, photo):
    points = [[[64, 64], [50, 60]], [[100, 30], [None, 25]]]
    answer = client.post("/retarget", data={**SIZE, "points": json.dumps(points)},
                         files={"image": ("photo.png", png, "image/png")},
                         headers={"Accept": "application/json"})
    assert answer.status_code == 200, answer.text
    served = np.array(answer.json()["mesh"]["deformed"])
    expected = retarget(decode_image(png).image, size=(100, 128), points=points)
    np.testing.assert_allclose(served[:, 0] + 1j * served[:, 1], expected.deformed, atol=1e-4)
    plain = client.post("/retarget", data=SIZE, files={"image": ("photo.png", png)},
                        headers={"Accept": "application/json"}).json()
    assert np.abs(np.array(plain["mesh"]["deformed"]) - served).max() > 1.0


def test_preview_miss_then_prepare_then_hit(client, png):
    digest = hashlib.sha256(png).hexdigest()
    points = [[[64, 64], [50, 60]]]
    missed = preview(client, digest, points, importance="contrast")
    assert missed.status_code == 409
    assert missed.headers["content-type"].startswith(PROBLEM_JSON)
    assert missed.json()["type"] == PROBLEM_BASE + "image-not-held"
    assert "send the request again with the image" in missed.json()["detail"]
    prepared = preview(client, digest, points, png, importance="contrast")
    assert prepared.status_code == 200, prepared.text
    assert prepared.json()["cache"] == "prepared"
    for target in ([45.0, 62.5], [55.25, 58.0]):
        moved = preview(client, digest, [[[64, 64], target]], importance="contrast")
        body = moved.json()
        assert body["cache"] == "hit"
        assert body["handles"] == [pytest.approx(target, abs=1e-3)]
        assert (body["width"], body["height"]) == (100, 128)
        assert (body["preview_width"], body["preview_height"]) == (50, 64)
        image = decode_image(base64.b64decode(body["image_base64"])).image
        assert image.shape[:2] == (64, 50)
    # Other preparation options are another problem: prepared from the kept bytes.
    other = preview(client, digest, points, importance="edges").json()
    assert other["cache"] == "prepared" and other["resent"]
    # The handles are read back through the family of the energy.
    wachspress = preview(client, digest, points, coordinates="wachspress").json()
    assert wachspress["handles"] == [pytest.approx([50.0, 60.0], abs=1e-3)]


def test_draft_frames_skip_the_rounds_and_the_release_replays_them(client, png, photo):
    # A strong squeeze that needs fold-over rounds: a draft frame solves once with the
    # weights the last answer ended with; the frame without draft equals the library's
    # fresh call with the same handle.
    digest = hashlib.sha256(png).hexdigest()
    narrow = {"width": "56", "height": "128"}
    first = preview(client, digest, [[[64, 64], [30, 70]]], png, **narrow).json()
    assert first["stiffening_rounds"] > 0 and not first["draft"]
    points = [[[64, 64], [33.0, 67.5]]]
    drafted = preview(client, digest, points, draft="true", **narrow).json()
    assert drafted["draft"] and drafted["stiffening_rounds"] == 0
    assert drafted["handles"] == [pytest.approx([33.0, 67.5], abs=1e-3)]
    released = preview(client, digest, points, **narrow).json()
    assert not released["draft"]
    fresh = retarget(photo, size=(56, 128), points=points, crop="none")
    assert released["stiffening_rounds"] == fresh.diagnostics["stiffening_rounds"]
    served = np.array(released["mesh"]["deformed"])
    # (the answer rounds positions to 1e-4 px)
    np.testing.assert_allclose(served[:, 0] + 1j * served[:, 1], fresh.deformed - 0.5 - 0.5j,
                               atol=1e-4)
    assert preview(client, digest, points, draft="maybe", **narrow).status_code == 422


def test_preview_keeps_lines_and_upright_as_the_library(client):
    """The line cue and the turning term reach the prepared problem: an exact preview with
    ``lines="auto"`` (and a weight, a shortest length, ``upright``) is the library's call
    with the same options, its kept segments reported; other values are another
    preparation; bad ones are 422 problems naming the field."""
    from test_pipeline_lines import lines_scene

    scene = lines_scene()
    encoded = encode_image(scene, "png")
    digest = hashlib.sha256(encoded).hexdigest()
    points = [[[160, 125], [120, 120]]]
    size = {"width": "240", "height": "240"}
    options = {"lines": "auto", "line_min_length": "0.5", "line_weight": "2048",
               "upright": "1"}
    answer = preview(client, digest, points, encoded, **size, **options)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    fresh = retarget(scene, size=(240, 240), points=points, crop="none", lines="auto",
                     line_min_length=0.5, line_weight=2048.0, upright=1.0)
    served = np.array(body["mesh"]["deformed"])
    np.testing.assert_allclose(served[:, 0] + 1j * served[:, 1], fresh.deformed - 0.5 - 0.5j,
                               atol=1e-4)
    segments = np.array(body["lines"])
    assert segments.shape == (fresh.lines.shape[0], 5) and segments.shape[0] >= 3
    np.testing.assert_allclose(segments[:, 0] + 1j * segments[:, 1],
                               fresh.lines[:, 0] - 0.5 - 0.5j, atol=1e-9)
    np.testing.assert_allclose(segments[:, 4], fresh.line_bending, atol=1e-9)
    plain = preview(client, digest, points, encoded, **size).json()
    assert plain["cache"] == "prepared" and plain["lines"] == []
    assert np.abs(np.array(plain["mesh"]["deformed"]) - served).max() > 0.5
    for field, bad in (("lines", "always"), ("line_weight", "-1"),
                       ("line_min_length", "0"), ("upright", "nan")):
        refused = preview(client, digest, points, **size, **{**options, field: bad})
        assert refused.status_code == 422, (field, refused.text)
        assert refused.headers["content-type"].startswith(PROBLEM_JSON)
        assert field in refused.json()["detail"]


def test_preview_without_digest_hashes_the_upload_and_checks_a_given_one(client, png):
    answer = client.post("/retarget/preview", data={**SIZE, "preview": "32"},
                         files={"image": ("photo.png", png)})
    assert answer.status_code == 200
    assert answer.json()["digest"] == hashlib.sha256(png).hexdigest()
    wrong = preview(client, "0" * 64, [], png)  # checked by the route
    assert wrong.status_code == 422 and "digest" in wrong.json()["detail"]
    assert preview(client, "xyz", [], png).status_code == 422


def test_lru_bound_holds_under_a_burst_of_distinct_images(photo):
    rng = np.random.default_rng(1)
    images = [encode_image(np.clip(photo.astype(int) + rng.integers(-3, 4, photo.shape),
                                   0, 255).astype(np.uint8), "png") for _ in range(6)]
    entry = Retargeter(decode_image(images[0]).image, size=(100, 128)).nbytes
    limit = int(2.5 * entry)  # two problems fit, not three
    with running_client(preview_cache_bytes=limit) as test_client:
        digests = [hashlib.sha256(image).hexdigest() for image in images]
        for digest, image in zip(digests, images, strict=True):
            body = preview(test_client, digest, [], image).json()
            assert body["cache"] == "prepared"
            assert body["cache_bytes"] <= limit and body["cache_entries"] <= 2
        # Evicted from the worker; the server kept the bytes (36 kB each, under its
        # share of the budget) and sends them again.
        again = preview(test_client, digests[0], []).json()
        assert again["cache"] == "prepared" and again["resent"]
        assert again["cache_entries"] == 2
        # Without the server's copy (another replica, a restart) the client is told.
        test_client.app.state.preview_uploads.clear()
        assert preview(test_client, digests[1], []).status_code == 409
        assert preview(test_client, digests[-1], []).json()["cache"] == "hit"
        assert preview(test_client, digests[0], []).json()["cache"] == "hit"
        assert preview(test_client, digests[-2], []).status_code == 409  # evicted by [0]


@pytest.mark.parametrize(("points", "words"), [
    ("[[[64, 64], [50, 60]]", "points must be JSON"),
    ('{"a": 1}', "points must be a JSON list"),
    ("[[64, 64, 50, 60]]", "points must be a JSON list"),
    ("[[[640, 64], [50, 60]]]", "outside the input"),
    ("[[[64, 64], [500, 60]]]", "outside the output"),
    ("[[[NaN, 64], [50, 60]]]", "finite"),
    ("[[[64, 64], [null, null]]]", "None"),
    ("[[[64, 64], [50, 60]], [[65, 64], [52, 60]]]", "one mesh face"),
])
def test_bad_points_are_422_problems(client, png, points, words):
    digest = hashlib.sha256(png).hexdigest()
    for answer in (
        client.post("/retarget", data={**SIZE, "points": points},
                    files={"image": ("photo.png", png)}),
        client.post("/retarget/preview", data={"digest": digest, **SIZE, "points": points},
                    files={"image": ("photo.png", png)}),
    ):
        assert answer.status_code == 422, answer.text
        problem = answer.json()
        assert problem["type"] == PROBLEM_BASE + "invalid-parameter"
        assert words in problem["detail"] and "points" in problem["detail"]


def test_openapi_describes_points_with_an_example(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    for body in ("Body_retarget_image", "Body_preview_image"):
        field = schemas[body]["properties"]["points"]
        assert field["type"] == "string"
        assert json.loads(field["examples"][0])[0] == [[120, 80], [90, 80]]


def multipart(fields: dict[str, str], image: bytes | None) -> tuple[bytes, str]:
    """A multipart/form-data body for urllib."""
    boundary = uuid.uuid4().hex
    parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n'
             f"{value}\r\n".encode() for name, value in fields.items()]
    if image is not None:
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="image"; '
                     f'filename="photo.png"\r\nContent-Type: image/png\r\n\r\n'.encode()
                     + image + b"\r\n")
    return b"".join(parts) + f"--{boundary}--\r\n".encode(), boundary


def test_live_drag_with_two_worker_processes(live_server, png):
    """A 409 until the image is sent; then each worker prepares it once (the second from
    the bytes the server kept) and every later request hits."""
    digest = hashlib.sha256(png).hexdigest()
    states, started = [], time.perf_counter()
    for step in range(12):
        target = [50.0 - step, 60.0 + 0.5 * step]
        fields = {"digest": digest, **SIZE, "preview": "64",
                  "points": json.dumps([[[64, 64], target]])}
        body, boundary = multipart(fields, None)
        headers = {"Content-Type": f"multipart/form-data; boundary={boundary}"}
        status, _, answer = live_server.request("POST", "/retarget/preview", body=body,
                                                headers=headers)
        if status == 409:
            assert json.loads(answer)["type"] == PROBLEM_BASE + "image-not-held"
            states.append("miss")
            body, boundary = multipart(fields, png)
            headers = {"Content-Type": f"multipart/form-data; boundary={boundary}"}
            status, _, answer = live_server.request("POST", "/retarget/preview", body=body,
                                                    headers=headers)
        assert status == 200, answer
        reply = json.loads(answer)
        assert reply["handles"] == [pytest.approx(target, abs=1e-3)]
        states.append(reply["cache"])
    misses = states.count("miss")
    prepared = states.count("prepared")
    assert misses == 1  # the first request, before the server had the bytes
    assert 1 <= prepared <= 2  # once per worker process at most
    assert states.count("hit") == 12 - prepared
    print(f"\nlive drag: {12 / (time.perf_counter() - started):.1f} previews/s, "
          f"hit rate {states.count('hit') / 12:.2f} ({prepared} prepared, {misses} 409)")
