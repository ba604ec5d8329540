"""The crop option at each edge: the command line (exit 2 for a bad value), the service
in process and live over HTTP (422 problems, the window in the JSON answer)."""

from __future__ import annotations

import base64
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import pytest
from test_service import post, running_client

from retarget.cli import main
from retarget.imageio import decode_image, encode_image, write_image

if TYPE_CHECKING:
    from conftest import LiveServer


def scene(width: int = 320, height: int = 180) -> np.ndarray:
    """A red disk on a gray, lightly textured background (16:9)."""
    rng = np.random.default_rng(4)
    image = np.clip(120 + rng.normal(0, 4, (height, width, 3)), 0, 255).astype(np.uint8)
    y, x = np.mgrid[:height, :width]
    image[(x - width / 2) ** 2 + (y - height / 2) ** 2 <= (0.3 * height) ** 2] = (220, 40, 30)
    return image


@pytest.fixture(scope="module")
def client() -> Any:
    with running_client() as test:
        yield test


def post_json(client: Any, fields: dict[str, str]) -> Any:
    return post(client, encode_image(scene(), "png"), fields,
                headers={"Accept": "application/json"})


@pytest.mark.parametrize("bad", ["0.7", "-0.1", "sideways", "nan"])
def test_cli_refuses_a_bad_crop_with_exit_2(tmp_path: Path, bad: str, capsys) -> None:
    from conftest import cli_usage_error

    source = tmp_path / "in.png"
    write_image(source, scene())
    assert "crop" in cli_usage_error(
        [str(source), "-o", str(tmp_path / "out.png"), "--aspect", "9:16", "--crop", bad],
        capsys)


@pytest.mark.parametrize("crop", ["none", "auto", "0.3"])
def test_cli_crop_values_give_the_target_size(tmp_path: Path, crop: str) -> None:
    source, out = tmp_path / "in.png", tmp_path / "out.png"
    write_image(source, scene())
    assert main([str(source), "-o", str(out), "--aspect", "9:16", "--crop", crop]) == 0
    assert decode_image(out.read_bytes()).image.shape[:2] == (180, 101)


@pytest.mark.parametrize("bad", ["0.51", "-1", "some"])
def test_service_refuses_a_bad_crop_with_422(client: Any, bad: str) -> None:
    answer = post_json(client, {"aspect": "9:16", "crop": bad})
    assert answer.status_code == 422
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert "crop" in answer.json()["detail"]


def test_service_reports_the_window(client: Any) -> None:
    warp = post_json(client, {"aspect": "9:16", "crop": "none"}).json()
    assert warp["crop_window"] == [0.0, 0.0, 101.0, 180.0]
    assert warp["importance_lost"] == 0.0 and warp["diagnostics"]["crop"] == 0.0
    cut = post_json(client, {"aspect": "9:16", "crop": "0.5"}).json()
    x0, y0, x1, y1 = cut["crop_window"]
    assert (y0, y1) == (0.0, 180.0) and x1 - x0 == pytest.approx(101.0)
    assert 0 <= cut["importance_lost"] < 0.1
    assert (cut["width"], cut["height"]) == (101, 180)


def test_live_server_takes_the_crop_field(live_server: LiveServer) -> None:
    """Over real HTTP: multipart with the crop field, the JSON answer carries the window."""
    files = {"image": ("scene.png", encode_image(scene(), "png"), "image/png")}
    with httpx.Client(timeout=60) as http:
        answer = http.post(live_server.url + "/retarget", files=files,
                           data={"aspect": "9:16", "crop": "auto"},
                           headers={"Accept": "application/json"})
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert len(body["crop_window"]) == 4 and 0 <= body["importance_lost"] <= 1
        image = decode_image(base64.b64decode(body["image_base64"])).image
        assert image.shape[:2] == (180, 101)
        refused = http.post(live_server.url + "/retarget", files=files,
                            data={"aspect": "9:16", "crop": "2"})
        assert refused.status_code == 422 and "crop" in refused.json()["detail"]
