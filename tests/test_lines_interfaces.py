"""The lines switch at each edge: the command line (exit 2 for a bad value), the service
in process and live over HTTP (422 problems, the segments and their bending in the JSON
answer)."""

from __future__ import annotations

import argparse
import base64
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import pytest
from test_pipeline_lines import lines_scene
from test_service import post, running_client

from retarget.cli import main
from retarget.cli.options import RetargetOptions, add_retarget_arguments
from retarget.imageio import decode_image, encode_image, write_image

if TYPE_CHECKING:
    from conftest import LiveServer


@pytest.fixture(scope="module")
def client() -> Any:
    with running_client() as test:
        yield test


def post_json(client: Any, fields: dict[str, str]) -> Any:
    return post(client, encode_image(lines_scene(), "png"), fields,
                headers={"Accept": "application/json"})


@pytest.mark.parametrize("bad", ["yes", "", "straight", "0.5"])
def test_cli_refuses_a_bad_lines_value_with_exit_2(tmp_path: Path, bad: str, capsys) -> None:
    from conftest import cli_usage_error

    source = tmp_path / "in.png"
    write_image(source, lines_scene())
    assert "lines" in cli_usage_error(
        [str(source), "-o", str(tmp_path / "out.png"), "--aspect", "1:1", "--lines", bad],
        capsys)


@pytest.mark.parametrize("lines", ["none", "auto", "AUTO"])
def test_cli_lines_values_give_the_target_size(tmp_path: Path, lines: str) -> None:
    source, out = tmp_path / "in.png", tmp_path / "out.png"
    write_image(source, lines_scene())
    assert main([str(source), "-o", str(out), "--aspect", "1:1", "--lines", lines]) == 0
    assert decode_image(out.read_bytes()).image.shape[:2] == (240, 240)


def test_cli_options_carry_lines_to_the_library_and_the_service() -> None:
    parser = argparse.ArgumentParser()
    add_retarget_arguments(parser)
    options = RetargetOptions.from_args(parser.parse_args(["--aspect", "1:1", "--lines",
                                                           "auto"]))
    assert options.pipeline_kwargs()["lines"] == "auto"
    assert options.form_fields("png")["lines"] == "auto"
    default = RetargetOptions.from_args(parser.parse_args(["--aspect", "1:1"]))
    assert default.pipeline_kwargs()["lines"] == "none"


@pytest.mark.parametrize("bad", ["yes", "Auto ", "1"])
def test_service_refuses_a_bad_lines_value_with_422(client: Any, bad: str) -> None:
    answer = post_json(client, {"aspect": "1:1", "lines": bad})
    assert answer.status_code == 422
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert "lines" in answer.json()["detail"]


def test_service_reports_the_segments_and_their_bending(client: Any) -> None:
    plain = post_json(client, {"aspect": "1:1", "crop": "none"}).json()
    assert plain["lines"] == []
    body = post_json(client, {"aspect": "1:1", "crop": "none", "lines": "auto"}).json()
    assert len(body["lines"]) >= 3
    segments = np.array(body["lines"])
    assert segments.shape[1] == 5
    assert np.all(segments[:, [0, 2]] >= 0) and np.all(segments[:, [0, 2]] <= 320)
    assert np.all(segments[:, 4] >= 0)
    assert (body["width"], body["height"]) == (240, 240)


def test_live_server_takes_the_lines_field(live_server: LiveServer) -> None:
    """Over real HTTP: multipart with the lines field, the JSON answer carries the lines."""
    files = {"image": ("scene.png", encode_image(lines_scene(), "png"), "image/png")}
    with httpx.Client(timeout=60) as http:
        answer = http.post(live_server.url + "/retarget", files=files,
                           data={"aspect": "1:1", "lines": "auto", "crop": "none"},
                           headers={"Accept": "application/json"})
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert len(body["lines"]) >= 3
        image = decode_image(base64.b64decode(body["image_base64"])).image
        assert image.shape[:2] == (240, 240)
        refused = http.post(live_server.url + "/retarget", files=files,
                            data={"aspect": "1:1", "lines": "sometimes"})
        assert refused.status_code == 422 and "lines" in refused.json()["detail"]
