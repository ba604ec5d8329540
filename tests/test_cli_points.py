"""``--point X,Y:X2,Y2`` on ``retarget run`` (pixels) and ``retarget batch`` (fractions)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_interactive import mark_centre, marked_scene

from retarget.cli import main
from retarget.cli.options import RetargetOptions
from retarget.imageio import read_image, write_image


def test_run_moves_the_marked_pixel_to_its_target(tmp_path: Path):
    source, out = tmp_path / "mark.png", tmp_path / "out.png"
    write_image(source, marked_scene(40, 30))
    assert main(["run", str(source), "-o", str(out), "--size", "80x96", "--importance",
                 "none", "--point", "40,30:35,30", "--point", "100,70:_,72"]) == 0
    image = read_image(out).image
    assert image.shape == (96, 80)
    assert abs(mark_centre(image) - (35 + 30j)) < 0.5
    plain = tmp_path / "plain.png"
    assert main(["run", str(source), "-o", str(plain), "--size", "80x96",
                 "--importance", "none"]) == 0
    assert abs(mark_centre(read_image(plain).image) - (35 + 30j)) > 5  # the handle did it


def test_batch_points_are_fractions_of_each_image(tmp_path: Path):
    folder, out, report = tmp_path / "in", tmp_path / "out", tmp_path / "r.jsonl"
    folder.mkdir()
    # The same relative mark position in two sizes: pixel 40 of 128 is the fraction
    # 40.5 / 128 (edge to edge), which is pixel 80.5 of 256 (a 4 x 4 mark's centre).
    write_image(folder / "small.png", marked_scene(40, 30))
    write_image(folder / "large.png", marked_scene(81, 61, (192, 256), mark=4))
    fx, fy, tx, ty = 40.5 / 128, 30.5 / 96, 35.5 / 80, 33.5 / 96
    assert main(["batch", str(folder), "--out-dir", str(out), "--aspect", "5:6",
                 "--importance", "none", "--jobs", "1", "--quiet", "--report", str(report),
                 "--point", f"{fx!r},{fy!r}:{tx!r},{ty!r}"]) == 0
    records = [json.loads(line) for line in report.read_text().splitlines()]
    assert {r["status"] for r in records} == {"ok"}
    for name, (width, height) in (("small.png", (80, 96)), ("large.png", (160, 192))):
        image = read_image(out / name).image
        assert image.shape == (height, width)
        assert abs(mark_centre(image) - complex(tx * width - 0.5, ty * height - 0.5)) < 0.5


def test_relative_points_convert_edge_to_edge():
    options = RetargetOptions(size=(50, 20), points=(((0.0, 1.0), (0.5, None)),),
                              relative_points=True)
    assert options.pixel_points((100, 40)) == [((-0.5, 39.5), (24.5, None))]
    fields = options.form_fields("png", (100, 40))
    assert json.loads(fields["points"]) == [[[-0.5, 39.5], [24.5, None]]]
    with pytest.raises(ValueError, match="image size"):
        options.pixel_points(None)


@pytest.mark.parametrize("value", ["1,2", "a,b:c,d", "1,2:3", "nan,1:2,3", "1,2:inf,3",
                                   "1,2:_,_", "1;2:3;4", ""])
def test_bad_point_syntax_exits_2(tmp_path: Path, value: str, capsys):
    source = tmp_path / "mark.png"
    write_image(source, marked_scene(40, 30))
    for args in (["run", str(source), "-o", str(tmp_path / "x.png")],
                 ["batch", str(tmp_path), "--out-dir", str(tmp_path / "o")]):
        with pytest.raises(SystemExit) as excinfo:
            main([*args, "--aspect", "1:1", "--point", value])
        assert excinfo.value.code == 2
        assert "--point" in capsys.readouterr().err


def test_points_outside_exit_1_and_batch_finishes_the_others(tmp_path: Path, capsys):
    folder, out, report = tmp_path / "in", tmp_path / "out", tmp_path / "r.jsonl"
    folder.mkdir()
    write_image(folder / "mark.png", marked_scene(40, 30))
    assert main(["run", str(folder / "mark.png"), "-o", str(tmp_path / "x.png"),
                 "--aspect", "1:1", "--point", "200,30:10,10"]) == 1
    assert "points[0] lies outside the input" in capsys.readouterr().err
    # Two handles a pixel apart share a face in the small image only.
    write_image(folder / "tiny.png", marked_scene(20, 15, (48, 64)))
    write_image(folder / "big.png", marked_scene(200, 150, (480, 640)))
    code = main(["batch", str(folder), "--out-dir", str(out), "--aspect", "1:1",
                 "--importance", "none", "--jobs", "1", "--report", str(report),
                 "--point", "0.5,0.5:0.5,0.5", "--point", "0.54,0.5:0.54,0.5"])
    records = {Path(r["input"]).name: r for r in map(json.loads,
                                                      report.read_text().splitlines())}
    assert code == 1
    assert records["big.png"]["status"] == "ok"
    assert records["tiny.png"]["status"] == records["mark.png"]["status"] == "failed"
    assert "one mesh face" in records["tiny.png"]["error"]


def test_points_through_the_service_match_local(tmp_path: Path, live_server):
    """``--server`` sends the handles as the points field; batch's relative ones are made
    pixels from each image's header first."""
    folder = tmp_path / "in"
    folder.mkdir()
    write_image(folder / "mark.png", marked_scene(40, 30))
    args = ["--size", "80x96", "--importance", "none", "--point", "40,30:35,30"]
    local, remote = tmp_path / "local.png", tmp_path / "remote.png"
    assert main(["run", str(folder / "mark.png"), "-o", str(local), *args]) == 0
    assert main(["run", str(folder / "mark.png"), "-o", str(remote), *args,
                 "--server", live_server.url]) == 0
    assert (read_image(local).image == read_image(remote).image).all()
    out = tmp_path / "out"
    fraction = f"{40.5 / 128!r},{30.5 / 96!r}:{35.5 / 80!r},{30.5 / 96!r}"
    assert main(["batch", str(folder), "--out-dir", str(out), "--size", "80x96",
                 "--importance", "none", "--point", fraction, "--quiet",
                 "--server", live_server.url]) == 0
    assert abs(mark_centre(read_image(out / "mark.png").image) - (35 + 30j)) < 0.5
