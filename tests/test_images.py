"""Tests of retarget.images: one image policy for the pipeline, the renderer and the encoder."""

from __future__ import annotations

import numpy as np
import pytest
import skimage.data

from retarget._validate import check_integer, is_integer
from retarget.imageio import decode_image, encode_image
from retarget.images import check_image
from retarget.mesh import regular_mesh
from retarget.pipeline import retarget
from retarget.render import draw_mesh, render

MESH = regular_mesh("square", 12.0, 12.0, 4.0)

BAD_IMAGES = {
    "int32": np.zeros((12, 12), np.int32),
    "bool": np.zeros((12, 12), bool),
    "complex": np.zeros((12, 12), np.complex64),
    "2-channels": np.zeros((12, 12, 2), np.uint8),
    "5-channels": np.zeros((12, 12, 5), np.uint8),
    "1-d": np.zeros(144, np.uint8),
    "4-d": np.zeros((12, 12, 3, 1), np.uint8),
    "empty": np.zeros((0, 12, 3), np.uint8),
    "nan": np.full((12, 12), np.nan, np.float32),
    "inf": np.full((12, 12, 3), np.inf, np.float32),
    "ragged": [[0, 1], [2]],
    "string": "an image",
    "none": None,
}


@pytest.mark.parametrize("image", BAD_IMAGES.values(), ids=BAD_IMAGES.keys())
def test_the_same_bad_images_are_refused_everywhere_naming_the_parameter(image):
    with pytest.raises(ValueError, match=r"^image "):
        retarget(image, aspect=1.0)
    with pytest.raises(ValueError, match=r"^image "):
        render(image, MESH, MESH.vertices, (12, 12))
    with pytest.raises(ValueError, match=r"^image "):
        draw_mesh(image, MESH.vertices, MESH.faces)
    with pytest.raises(ValueError, match=r"^image "):
        encode_image(image, "png")
    with pytest.raises(ValueError, match=r"^picture "):
        check_image(image, "picture")


def test_the_same_good_images_are_accepted_everywhere():
    rgb = skimage.data.chelsea()[:24, :36]
    images = {
        "gray": rgb[..., 0],
        "gray with a channel axis": rgb[..., :1],
        "rgba uint16": np.dstack([rgb, np.full(rgb.shape[:2], 200, np.uint8)]).astype(
            np.uint16
        ) * 257,
        "rgb float32": (rgb / 255).astype(np.float32),
    }
    mesh = regular_mesh("hexagon", 36.0, 24.0, 6.0)
    for name, image in images.items():
        result = retarget(image, aspect=1.0)
        rendered = render(image, mesh, mesh.vertices, (24, 36))
        decoded = decode_image(encode_image(image, "png")).image
        assert result.image.dtype == rendered.image.dtype == image.dtype, name
        # The renderer and the encoder keep a single channel axis; the pipeline returns
        # gray (its documented squeeze).
        assert rendered.image.shape == image.shape, name
        assert draw_mesh(image, mesh.vertices, mesh.faces).shape == image.shape, name
        assert decoded.shape[:2] == image.shape[:2], name
        np.testing.assert_array_equal(rendered.image, image)  # identity warp
    floats = [[[0.0, 0.5, 1.0]] * 4] * 3  # a nested list of floats is float64 ...
    assert encode_image(floats, "png")  # ... which the encoder takes (values in [0, 1])
    with pytest.raises(ValueError, match="image must be uint8, uint16 or float32"):
        render(floats, mesh, mesh.vertices, (24, 36))


def test_the_keywords_are_the_only_differences():
    one_pixel = np.full((1, 1, 3), 7, np.uint8)
    mesh = regular_mesh("square", 1.0, 1.0, 1.0)
    assert render(one_pixel, mesh, mesh.vertices, (2, 2)).image.shape == (2, 2, 3)
    assert decode_image(encode_image(one_pixel, "png")).image.shape == (1, 1, 3)
    with pytest.raises(ValueError, match="image must be at least 2 x 2 pixels"):
        retarget(one_pixel, aspect=1.0)
    above_one = np.full((4, 4), 1.5, np.float32)
    check_image(above_one)  # float32 values are not bounded by the policy ...
    with pytest.raises(ValueError, match=r"image values must lie in \[0, 1\]"):
        encode_image(above_one, "png")  # ... but the encoder scales them by 255
    float64 = np.zeros((4, 4), np.float64)
    with pytest.raises(ValueError, match="float32"):
        check_image(float64)
    assert check_image(float64, any_float=True, unit_range=True) is float64
    column = np.zeros((4, 4, 1), np.uint8)
    assert check_image(column).shape == (4, 4)
    assert check_image(column, squeeze=False) is column


def test_check_integer():
    assert check_integer(np.int64(3), "n", minimum=3) == 3
    assert type(check_integer(np.uint8(3), "n")) is int
    assert check_integer(None, "threads", optional=True) is None
    cases = [
        (0, {}, "count must be a positive integer, got 0"),
        (True, {}, "count must be a positive integer, got True"),
        (2.0, {}, "count must be a positive integer, got 2.0"),
        ("3", {}, "count must be a positive integer, got '3'"),
        (None, {}, "count must be a positive integer, got None"),
        (2, {"minimum": 3}, "count must be an integer >= 3, got 2"),
        (65, {"minimum": 2, "maximum": 64}, r"count must be an integer in \[2, 64\], got 65"),
        (0, {"optional": True}, "count must be a positive integer or None, got 0"),
    ]
    for value, bounds, message in cases:
        assert not is_integer(value, **{k: v for k, v in bounds.items() if k != "optional"})
        with pytest.raises(ValueError, match=f"^{message}$"):
            check_integer(value, "count", **bounds)
