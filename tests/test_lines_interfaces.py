"""The lines switch and the line cue's parameters (``line_min_length``, ``line_weight``)
at each edge: the command line (exit 2 for a bad value), the service in process and live
over HTTP (422 problems, the segments and their bending in the JSON answer)."""

from __future__ import annotations

import argparse
import base64
import inspect
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import pytest
from test_pipeline_lines import lines_scene
from test_service import post, running_client

from retarget import retarget
from retarget.cli import main
from retarget.cli.options import RetargetOptions, add_retarget_arguments
from retarget.imageio import decode_image, encode_image, write_image
from retarget.lines import DEFAULT_MIN_LENGTH, DEFAULT_WEIGHT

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


@pytest.mark.parametrize(("option", "bad"), [
    ("--line-min-length", "0"), ("--line-min-length", "1.5"), ("--line-min-length", "-0.1"),
    ("--line-min-length", "nan"), ("--line-min-length", "long"),
    ("--line-weight", "-1"), ("--line-weight", "2e4"), ("--line-weight", "inf"),
    ("--line-weight", "nan"), ("--line-weight", "heavy"),
])
def test_cli_refuses_bad_line_parameters_with_exit_2(tmp_path: Path, option: str, bad: str,
                                                     capsys) -> None:
    from conftest import cli_usage_error

    source = tmp_path / "in.png"
    write_image(source, lines_scene())
    message = cli_usage_error([str(source), "-o", str(tmp_path / "out.png"), "--aspect", "1:1",
                               "--lines", "auto", option, bad], capsys)
    assert option in message and option.removeprefix("--").replace("-", "_") in message


def test_every_edge_defaults_the_line_parameters_as_the_library() -> None:
    """The command line, the options it sends to a service and the service's form fields
    take the library's defaults, so a call that names none gives the same answer
    everywhere."""
    from service.routes.retarget import retarget_image

    library = inspect.signature(retarget).parameters
    service = inspect.signature(retarget_image).parameters
    parser = argparse.ArgumentParser()
    add_retarget_arguments(parser)
    options = RetargetOptions.from_args(parser.parse_args(["--aspect", "1:1"]))
    for name, default in (("line_min_length", DEFAULT_MIN_LENGTH),
                          ("line_weight", DEFAULT_WEIGHT)):
        assert library[name].default == default
        assert service[name].default == default
        assert options.pipeline_kwargs()[name] == default
        assert float(options.form_fields("png")[name]) == default


def test_cli_options_carry_the_line_parameters() -> None:
    parser = argparse.ArgumentParser()
    add_retarget_arguments(parser)
    options = RetargetOptions.from_args(parser.parse_args([
        "--aspect", "1:1", "--lines", "auto", "--line-min-length", "0.3",
        "--line-weight", "1024"]))
    kwargs = options.pipeline_kwargs()
    assert (kwargs["line_min_length"], kwargs["line_weight"]) == (0.3, 1024.0)
    fields = options.form_fields("png")
    assert (float(fields["line_min_length"]), float(fields["line_weight"])) == (0.3, 1024.0)


def test_cli_line_weight_reaches_the_pipeline(tmp_path: Path) -> None:
    """``--line-weight 0`` keeps no line: the warp alone is that of ``--lines none``, bit
    for bit; the default weight changes it (the lines of the scene are held)."""
    source = tmp_path / "in.png"
    write_image(source, lines_scene())
    images = {}
    for label, extra in (("none", ["--lines", "none"]),
                         ("weightless", ["--lines", "auto", "--line-weight", "0"]),
                         ("auto", ["--lines", "auto"])):
        out = tmp_path / f"{label}.png"
        assert main([str(source), "-o", str(out), "--aspect", "1:1", "--crop", "none",
                     *extra]) == 0
        images[label] = decode_image(out.read_bytes()).image
    assert np.array_equal(images["weightless"], images["none"])
    assert not np.array_equal(images["auto"], images["none"])


@pytest.mark.parametrize(("field", "bad"), [
    ("line_min_length", "0"), ("line_min_length", "1.5"), ("line_min_length", "nan"),
    ("line_min_length", "long"), ("line_weight", "-1"), ("line_weight", "20000"),
    ("line_weight", "inf"), ("line_weight", "heavy"),
])
def test_service_refuses_bad_line_parameters_with_422(client: Any, field: str,
                                                      bad: str) -> None:
    answer = post_json(client, {"aspect": "1:1", "lines": "auto", field: bad})
    assert answer.status_code == 422
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert field in answer.json()["detail"]


def test_service_line_parameters_reach_the_pipeline(client: Any) -> None:
    """``line_min_length=1`` keeps no line of the scene (each is shorter than its longer
    side); ``line_weight=0`` reports the lines found but keeps none straight: the warp of
    ``lines="none"``."""
    fields = {"aspect": "1:1", "crop": "none", "lines": "auto"}
    held = post_json(client, fields).json()
    plain = post_json(client, {**fields, "lines": "none"}).json()
    assert len(held["lines"]) >= 3
    assert post_json(client, {**fields, "line_min_length": "1"}).json()["lines"] == []
    weightless = post_json(client, {**fields, "line_weight": "0"}).json()
    assert len(weightless["lines"]) == len(held["lines"])
    assert weightless["image_base64"] == plain["image_base64"]
    assert held["image_base64"] != plain["image_base64"]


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
        # The cue's parameters: none of the scene's lines is as long as its longer side.
        shortest = http.post(live_server.url + "/retarget", files=files,
                             data={"aspect": "1:1", "lines": "auto", "crop": "none",
                                   "line_min_length": "1"},
                             headers={"Accept": "application/json"})
        assert shortest.status_code == 200, shortest.text
        assert shortest.json()["lines"] == []
        heavy = http.post(live_server.url + "/retarget", files=files,
                          data={"aspect": "1:1", "lines": "auto", "line_weight": "1e5"})
        assert heavy.status_code == 422 and "line_weight" in heavy.json()["detail"]


def test_cli_verbose_tells_the_lines_found_and_the_most_bent(tmp_path: Path,
                                                             capsys) -> None:
    source, out = tmp_path / "in.png", tmp_path / "out.png"
    write_image(source, lines_scene())
    assert main([str(source), "-o", str(out), "--aspect", "1:1", "--crop", "none",
                 "--lines", "auto", "-v"]) == 0
    result = retarget(lines_scene(), aspect="1:1", crop="none", lines="auto")
    err = capsys.readouterr().err
    assert (f"{result.lines.shape[0]} straight lines found, the most bent by "
            f"{result.line_bending.max():.2f} px in the output") in err
    assert main([str(source), "-o", str(out), "--aspect", "1:1", "-v"]) == 0
    assert "lines found" not in capsys.readouterr().err
