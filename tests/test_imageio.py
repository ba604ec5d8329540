"""Tests of retarget.imageio: safe decoding of untrusted bytes, encoding, files."""

from __future__ import annotations

import io
import os
import struct
import threading
import time
import tracemalloc
import zlib
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
import skimage.data
from PIL import Image, ImageFile, ImageOps

from retarget import imageio
from retarget.imageio import (
    CorruptImageError,
    DecodedImage,
    ImageDecodeError,
    ImageTooLargeError,
    UnsupportedImageError,
    decode_image,
    encode_image,
    media_type,
    read_image,
    write_image,
)

RNG = np.random.default_rng(20240611)


# --------------------------------------------------------------------------------------
# helpers


def pil_bytes(im: Image.Image, fmt: str, **params) -> bytes:
    out = io.BytesIO()
    im.save(out, format=fmt, **params)
    return out.getvalue()


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return (
        struct.pack(">I", len(payload))
        + kind
        + payload
        + struct.pack(">I", zlib.crc32(kind + payload))
    )


def raw_png(width: int, height: int, depth: int, color_type: int, idat: bytes) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, depth, color_type, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", idat)
        + png_chunk(b"IEND", b"")
    )


def with_png_exif(png: bytes, orientation: int) -> bytes:
    exif = Image.Exif()
    exif[0x0112] = orientation
    payload = exif.tobytes()
    payload = payload[6:] if payload.startswith(b"Exif\x00\x00") else payload
    return png[:33] + png_chunk(b"eXIf", payload) + png[33:]


def asymmetric_rgb(rows: int = 24, cols: int = 36) -> np.ndarray:
    """Distinct, blocky content (JPEG-friendly) with pure red in the top-left corner."""
    image = np.zeros((rows, cols, 3), np.uint8)
    image[:, :, 1] = (np.arange(cols) * 255 // (cols - 1))[None, :]
    image[:, :, 2] = (np.arange(rows) * 255 // (rows - 1))[:, None]
    image[: rows // 3, : cols // 3] = (255, 0, 0)
    return image


def measure(fn):
    """Run fn, returning (exception, seconds, peak traced bytes)."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        fn()
    except Exception as exc:
        error = exc
    else:
        error = None
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return error, elapsed, peak


@pytest.fixture(scope="module")
def photos() -> dict[str, np.ndarray]:
    return {
        "astronaut": skimage.data.astronaut(),
        "chelsea": skimage.data.chelsea(),
        "camera": skimage.data.camera(),
    }


# --------------------------------------------------------------------------------------
# real photographs


@pytest.mark.parametrize("name", ["astronaut", "chelsea", "camera"])
def test_photographs_round_trip_png_exactly(photos, name):
    photo = photos[name]
    decoded = decode_image(pil_bytes(Image.fromarray(photo), "PNG"))
    assert isinstance(decoded, DecodedImage)
    assert decoded.format == "png"
    assert decoded.image.dtype == np.uint8
    assert decoded.image.flags.c_contiguous and decoded.image.flags.writeable
    assert not decoded.has_alpha
    assert decoded.frames == 1 and not decoded.orientation_applied
    np.testing.assert_array_equal(decoded.image, photo)
    assert (decoded.height, decoded.width) == photo.shape[:2]


@pytest.mark.parametrize("name", ["astronaut", "chelsea", "camera"])
@pytest.mark.parametrize("fmt", ["jpeg", "webp"])
def test_photographs_lossy_decode_close_to_original(photos, name, fmt):
    photo = photos[name]
    decoded = decode_image(pil_bytes(Image.fromarray(photo), fmt.upper(), quality=92))
    assert decoded.format == fmt
    expected_shape = photo.shape if fmt == "jpeg" or photo.ndim == 3 else (*photo.shape, 3)
    assert decoded.image.shape == expected_shape
    expected = photo if photo.ndim == decoded.image.ndim else np.dstack([photo] * 3)
    error = np.abs(decoded.image.astype(int) - expected.astype(int))
    assert error.mean() < 4


def test_photograph_channel_order_is_rgb_not_bgr(photos):
    # OpenCV writes BGR; a red-dominant photo must come back red-dominant.
    chelsea = photos["chelsea"]  # an orange cat: mean R > mean B
    ok, buf = cv2.imencode(".png", cv2.cvtColor(chelsea, cv2.COLOR_RGB2BGR))
    assert ok
    decoded = decode_image(buf.tobytes()).image
    np.testing.assert_array_equal(decoded, chelsea)
    assert decoded[..., 0].mean() > decoded[..., 2].mean() + 20


# --------------------------------------------------------------------------------------
# format detection


@pytest.mark.parametrize(
    ("fmt", "pil_fmt", "params"),
    [
        ("jpeg", "JPEG", {}),
        ("png", "PNG", {}),
        ("webp", "WEBP", {"lossless": True}),
        ("tiff", "TIFF", {}),
        ("bmp", "BMP", {}),
    ],
)
def test_format_detected_from_bytes(fmt, pil_fmt, params):
    image = asymmetric_rgb()
    decoded = decode_image(pil_bytes(Image.fromarray(image), pil_fmt, **params))
    assert decoded.format == fmt
    assert decoded.media_type == media_type(fmt)
    assert decoded.image.shape == image.shape
    error = np.abs(decoded.image.astype(int) - image)
    if fmt == "jpeg":  # lossy, with chroma subsampling at the sharp edges
        assert error.mean() < 6
    else:
        assert error.max() == 0


def test_extension_is_ignored_when_reading(tmp_path):
    path = tmp_path / "photo.jpg"  # really a PNG
    path.write_bytes(pil_bytes(Image.fromarray(asymmetric_rgb()), "PNG"))
    assert read_image(path).format == "png"


@pytest.mark.parametrize(
    "data",
    [
        pil_bytes(Image.new("RGB", (4, 4)), "GIF"),
        pil_bytes(Image.new("RGB", (4, 4)), "ICO"),
        b"<svg xmlns='http://www.w3.org/2000/svg'/>",
        b"%PDF-1.4 not an image",
        b"\x00\x00\x00\x1cftypavif" + bytes(32),
        b"hello, world: plain text is not an image",
        b"RIFF\x10\x00\x00\x00WAVEfmt ",
        bytes(100),
    ],
    ids=["gif", "ico", "svg", "pdf", "avif", "text", "wav", "zeros"],
)
def test_unsupported_formats_raise_unsupported(data):
    with pytest.raises(UnsupportedImageError, match="unsupported image format") as info:
        decode_image(data)
    assert isinstance(info.value, ValueError)
    assert isinstance(info.value, ImageDecodeError)


def test_gif_error_names_gif():
    with pytest.raises(UnsupportedImageError, match="GIF"):
        decode_image(pil_bytes(Image.new("RGB", (4, 4)), "GIF"))


def test_empty_input_is_corrupt_with_clear_message():
    with pytest.raises(CorruptImageError, match="empty"):
        decode_image(b"")


@pytest.mark.parametrize("prefix", [b"\x89", b"\x89PNG", b"\xff\xd8", b"RIF", b"II*"])
def test_partial_signature_is_truncated(prefix):
    with pytest.raises(CorruptImageError, match="truncated"):
        decode_image(prefix)


def test_bytearray_and_memoryview_accepted_and_not_mutated():
    data = pil_bytes(Image.fromarray(asymmetric_rgb()), "PNG")
    as_array = bytearray(data)
    a = decode_image(as_array)
    b = decode_image(memoryview(data))
    assert bytes(as_array) == data
    np.testing.assert_array_equal(a.image, b.image)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"max_pixels": 0}, "max_pixels"),
        ({"max_side": -5}, "max_side"),
        ({"max_side": 1.5}, "max_side"),
        ({"max_pixels": True}, "max_pixels"),
    ],
)
def test_limit_parameters_validated(kwargs, name):
    with pytest.raises(ValueError, match=name):
        decode_image(pil_bytes(Image.new("L", (2, 2)), "PNG"), **kwargs)


def test_data_must_be_bytes():
    with pytest.raises(ValueError, match="data"):
        decode_image("not bytes")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# size limits and decompression bombs


def png_bomb(width: int = 100_000, height: int = 100_000) -> bytes:
    # A small compressed stream of zeros (what a real bomb's IDAT starts with).
    return raw_png(width, height, 8, 2, zlib.compress(bytes(1 << 20), 9))


def jpeg_bomb(width: int = 65_500, height: int = 65_500) -> bytes:
    data = bytearray(pil_bytes(Image.new("RGB", (8, 8), (10, 20, 30)), "JPEG"))
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def webp_bomb() -> bytes:
    data = bytearray(pil_bytes(Image.new("RGBA", (8, 8)), "WEBP", exif=b"Exif\x00\x00MM"))
    assert data[12:16] == b"VP8X"
    data[24:27] = (16383).to_bytes(3, "little")
    data[27:30] = (16383).to_bytes(3, "little")
    return bytes(data)


def tiff_bomb() -> bytes:
    # little-endian TIFF, one IFD: 100000 x 100000 gray, one tiny strip
    entries = [
        (256, 4, 1, 100_000),
        (257, 4, 1, 100_000),
        (258, 3, 1, 8),
        (259, 3, 1, 1),
        (262, 3, 1, 1),
        (273, 4, 1, 8 + 2 + 12 * 8 + 4),
        (278, 4, 1, 100_000),
        (279, 4, 1, 16),
    ]
    ifd = struct.pack("<H", len(entries))
    ifd += b"".join(struct.pack("<HHII", *e) for e in entries) + struct.pack("<I", 0)
    return b"II*\x00" + struct.pack("<I", 8) + ifd + bytes(16)


def bmp_bomb() -> bytes:
    data = bytearray(pil_bytes(Image.new("RGB", (4, 4)), "BMP"))
    data[18:26] = struct.pack("<ii", 60_000, -60_000)
    return bytes(data)


@pytest.mark.parametrize("make", [png_bomb, jpeg_bomb, webp_bomb, tiff_bomb, bmp_bomb])
def test_decompression_bombs_refused_fast_and_without_memory(make):
    data = make()
    assert len(data) < 5_000
    error, elapsed, peak = measure(lambda: decode_image(data))
    assert isinstance(error, ImageTooLargeError), error
    assert isinstance(error, ValueError)
    assert elapsed < 0.5  # milliseconds in practice; generous for a shared machine
    assert peak < 2_000_000  # bytes traced by Python (numpy registers its allocations)


def test_bomb_refused_before_any_decoder_runs(monkeypatch):
    """Pillow's plugins read the header only; no pixel decoder runs for a bomb."""
    def explode(*args, **kwargs):
        raise AssertionError("a decoder was called for an oversized image")

    monkeypatch.setattr(ImageFile.ImageFile, "load", explode)
    monkeypatch.setattr(cv2, "imdecode", explode)
    monkeypatch.setattr(pytest.importorskip("tifffile"), "TiffFile", explode)
    with pytest.raises(ImageTooLargeError, match="max_side"):
        decode_image(png_bomb())
    with pytest.raises(ImageTooLargeError, match="max_pixels"):
        decode_image(jpeg_bomb(10_000, 10_000))


def bomb_100k(fmt: str, side: int = 100_000) -> tuple[bytes, int]:
    """A small file of ``fmt`` declaring side x side pixels (JPEG: at most 65535)."""
    side = min(side, 65_535) if fmt == "jpeg" else side
    if fmt == "png":
        return png_bomb(side, side), side
    if fmt == "jpeg":
        return jpeg_bomb(side, side), side
    if fmt == "tiff":
        data = bytearray(tiff_bomb())
        data[18:22] = data[30:34] = struct.pack("<I", side)  # ImageWidth, ImageLength
        return bytes(data), side
    if fmt == "bmp":
        data = bytearray(bmp_bomb())
        data[18:26] = struct.pack("<ii", side, side)
        return bytes(data), side
    data = bytearray(webp_bomb())  # VP8X: 24-bit canvas fields
    data[24:27] = data[27:30] = (side - 1).to_bytes(3, "little")
    return bytes(data), side


BOMB_SCRIPT = """
import json, resource, sys, time
from retarget.imageio import decode_image
bombs = json.loads(sys.stdin.read())
with open("/proc/self/status") as status:
    vm = next(int(line.split()[1]) for line in status if line.startswith("VmSize:")) * 1024
cap = vm + (256 << 20)  # a 100k x 100k canvas (10 GB and more) cannot fit
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
out = {}
for fmt, data in bombs.items():
    start = time.perf_counter()
    try:
        decode_image(bytes.fromhex(data))
    except Exception as error:
        out[fmt] = [type(error).__name__, str(error), time.perf_counter() - start]
    else:
        out[fmt] = ["decoded", "", time.perf_counter() - start]
print(json.dumps(out))
"""


@pytest.mark.parametrize("fmt", imageio.FORMATS)
def test_100k_bombs_refused_fast_without_allocating(fmt):
    """Each accepted format declaring 100000 x 100000: the header's size error, at once."""
    data, side = bomb_100k(fmt)
    error, elapsed, peak = measure(lambda: decode_image(data))
    assert isinstance(error, ImageTooLargeError), error
    assert str(error) == (f"image is {side} x {side} pixels; at most 16384 pixels a side are "
                          "allowed (max_side)")
    assert elapsed < 0.5 and peak < 2_000_000
    error, _, _ = measure(lambda: decode_image(data, max_side=side))
    assert isinstance(error, ImageTooLargeError) and "max_pixels" in str(error), error


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
def test_100k_bombs_refused_under_an_address_space_cap():
    """Native allocations too: with 256 MB of address space to spare, no decoder may
    allocate the declared canvas (libwebp's would, were the size not checked first)."""
    import json
    import subprocess
    import sys

    # 100k a side, and 12k a side (144 MP: past max_pixels but under Pillow's own
    # threshold, which would otherwise stop libwebp's canvas allocation).
    bombs = {f"{fmt}-{side}": bomb_100k(fmt, side)[0].hex()
             for fmt in imageio.FORMATS for side in (100_000, 12_000)}
    run = subprocess.run([sys.executable, "-c", BOMB_SCRIPT], input=json.dumps(bombs),
                         capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert run.returncode == 0, run.stderr
    results = json.loads(run.stdout)
    assert results.keys() == bombs.keys()
    for name, (kind, message, seconds) in results.items():
        limit = "max_pixels" if name.endswith("-12000") else "max_side"
        assert kind == "ImageTooLargeError" and limit in message, (name, kind, message)
        assert seconds < 0.5, name


def test_limits_are_parameters():
    data = pil_bytes(Image.new("RGB", (100, 50)), "PNG")
    assert decode_image(data, max_pixels=5000, max_side=100).image.shape == (50, 100, 3)
    with pytest.raises(ImageTooLargeError, match="max_pixels"):
        decode_image(data, max_pixels=4999)
    with pytest.raises(ImageTooLargeError, match="max_side"):
        decode_image(data, max_side=99)


def test_default_side_limit_refuses_long_thin_image():
    data = raw_png(20_000, 1, 8, 0, zlib.compress(bytes(20_001)))  # 20000 pixels only
    with pytest.raises(ImageTooLargeError, match="16384"):
        decode_image(data)
    assert decode_image(data, max_side=20_000).image.shape == (1, 20_000)


def test_read_image_applies_limits(tmp_path):
    path = tmp_path / "bomb.png"
    path.write_bytes(png_bomb())
    with pytest.raises(ImageTooLargeError):
        read_image(path)
    small = tmp_path / "small.png"
    small.write_bytes(pil_bytes(Image.new("L", (30, 20)), "PNG"))
    with pytest.raises(ImageTooLargeError):
        read_image(small, max_pixels=100)
    assert read_image(small).image.shape == (20, 30)


def test_pillow_global_bomb_threshold_neither_used_nor_changed(monkeypatch):
    before = (Image.MAX_IMAGE_PIXELS, ImageFile.LOAD_TRUNCATED_IMAGES)
    # With Pillow's own threshold tiny, our limits still decide (no Pillow bomb error).
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)
    decoded = decode_image(pil_bytes(Image.fromarray(asymmetric_rgb(60, 60)), "PNG"))
    assert decoded.image.shape == (60, 60, 3)
    monkeypatch.undo()
    assert (Image.MAX_IMAGE_PIXELS, ImageFile.LOAD_TRUNCATED_IMAGES) == before


# --------------------------------------------------------------------------------------
# truncated and corrupt data


def sample_files() -> dict[str, bytes]:
    image = Image.fromarray(RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    rgb16 = RNG.integers(0, 65536, (48, 64, 3), dtype=np.uint16)
    return {
        "jpeg": pil_bytes(image, "JPEG", quality=90),
        "png": pil_bytes(image, "PNG"),
        "png16": encode_image(rgb16, "png"),
        "webp": pil_bytes(image, "WEBP", quality=80),
        "webp-lossless": pil_bytes(image, "WEBP", lossless=True),
        "tiff": pil_bytes(image, "TIFF"),
        "tiff-lzw": pil_bytes(image, "TIFF", compression="tiff_lzw"),
        "tiff16": encode_image(rgb16, "tiff"),
        "bmp": pil_bytes(image, "BMP"),
    }


SAMPLES = sample_files()


@pytest.mark.parametrize("name", sorted(SAMPLES))
@pytest.mark.parametrize("fraction", [0.02, 0.1, 0.5, 0.9])
def test_truncated_files_raise_corrupt(name, fraction):
    data = SAMPLES[name]
    assert decode_image(data).image.shape[:2] == (48, 64)
    cut = data[: max(1, int(len(data) * fraction))]
    with pytest.raises(CorruptImageError) as info:
        decode_image(cut)
    assert str(info.value)


@pytest.mark.filterwarnings("ignore::UserWarning")  # Pillow warns about damaged TIFF tags
@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_mangled_files_raise_only_decode_errors(name):
    """Random byte damage: either a decoded image or one of our errors, never another."""
    data = SAMPLES[name]
    rng = np.random.default_rng(len(name))
    for _ in range(25):
        mangled = bytearray(data)
        # damage the first 200 bytes (headers) and a few anywhere
        for pos in rng.integers(0, min(200, len(data)), 3):
            mangled[pos] = rng.integers(0, 256)
        for pos in rng.integers(0, len(data), 3):
            mangled[pos] = rng.integers(0, 256)
        try:
            decoded = decode_image(bytes(mangled), max_pixels=1_000_000, max_side=4096)
        except ImageDecodeError as exc:
            assert str(exc)
        else:
            assert decoded.image.ndim in (2, 3)


def test_png_with_bad_ihdr_checksum_is_corrupt():
    data = bytearray(SAMPLES["png"])
    data[29] ^= 0xFF
    with pytest.raises(CorruptImageError, match="checksum"):
        decode_image(bytes(data))


def test_jpeg_without_frame_header_is_corrupt():
    with pytest.raises(CorruptImageError, match="SOF"):
        decode_image(b"\xff\xd8\xff\xda\x00\x02" + bytes(20))


def test_zero_size_header_is_corrupt():
    with pytest.raises(CorruptImageError, match="empty image"):
        decode_image(raw_png(0, 10, 8, 0, zlib.compress(b"")))


# --------------------------------------------------------------------------------------
# EXIF orientation


def test_jpeg_exif_orientation_6_is_rotated_clockwise():
    stored = asymmetric_rgb(24, 36)  # red block top-left as stored
    exif = Image.Exif()
    exif[0x0112] = 6
    data = pil_bytes(Image.fromarray(stored), "JPEG", quality=95, exif=exif)
    decoded = decode_image(data)
    assert decoded.orientation == 6 and decoded.orientation_applied
    assert decoded.image.shape == (36, 24, 3)
    expected = np.rot90(stored, -1)  # 90 degrees clockwise: red block now top-right
    assert np.abs(decoded.image.astype(int) - expected).mean() < 3
    assert np.abs(decoded.image[2, -2].astype(int) - (255, 0, 0)).max() < 12


def pillow_decoded(data: bytes) -> np.ndarray:
    """Pillow's own pixels of a file, upright (its Image.open, load and EXIF transpose)."""
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(ImageOps.exif_transpose(im))


JPEG_VARIANTS = [
    ("gray", {"quality": 90}),
    ("rgb 4:2:0", {"quality": 85, "subsampling": 2}),
    ("rgb 4:2:2", {"quality": 85, "subsampling": 1}),
    ("rgb 4:4:4", {"quality": 95, "subsampling": 0}),
    ("progressive", {"quality": 80, "progressive": True}),
    ("optimized", {"quality": 75, "optimize": True}),
    ("restart markers", {"quality": 90, "restart_marker_blocks": 4}),
]


@pytest.mark.parametrize(("name", "params"), JPEG_VARIANTS, ids=[v[0] for v in JPEG_VARIANTS])
def test_complete_jpegs_decode_by_opencv_to_pillow_s_pixels(name, params, monkeypatch):
    """A complete gray or YCbCr JPEG takes OpenCV's decoder (two thirds of Pillow's
    time), which gives exactly Pillow's pixels, for every layout Pillow writes."""
    photo = skimage.data.chelsea()[:150, :210]
    image = Image.fromarray(photo).convert("L") if name == "gray" else Image.fromarray(photo)
    data = pil_bytes(image, "JPEG", **params)
    used = []
    original = imageio._decode_jpeg_opencv
    monkeypatch.setattr(imageio, "_decode_jpeg_opencv",
                        lambda *args, **kwargs: used.append(1) or original(*args, **kwargs))
    decoded = decode_image(data)
    assert used == [1]
    assert decoded.image.dtype == np.uint8 and decoded.mode == image.mode
    assert np.array_equal(decoded.image, pillow_decoded(data))


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_opencv_jpeg_decoding_applies_the_exif_orientation_once(orientation):
    stored = skimage.data.astronaut()[:64, :96]
    exif = Image.Exif()
    exif[0x0112] = orientation
    data = pil_bytes(Image.fromarray(stored), "JPEG", quality=92, exif=exif)
    decoded = decode_image(data)
    assert decoded.orientation == orientation
    assert np.array_equal(decoded.image, pillow_decoded(data))


def test_jpegs_that_do_not_end_with_the_marker_take_pillow(monkeypatch):
    """Bytes after the end-of-image marker, or none: Pillow decodes (and raises on the cut
    file), OpenCV's decoder is not asked."""
    data = pil_bytes(Image.fromarray(skimage.data.coffee()[:80, :120]), "JPEG", quality=90)
    monkeypatch.setattr(imageio, "_decode_jpeg_opencv",
                        lambda *args, **kwargs: pytest.fail("OpenCV decoded"))
    trailing = decode_image(data + b"trailing bytes")
    assert np.array_equal(trailing.image, pillow_decoded(data))
    for cut in (len(data) - 2, len(data) - 1, len(data) // 2):
        with pytest.raises(CorruptImageError):
            decode_image(data[:cut])


def test_a_cmyk_jpeg_still_takes_pillow(monkeypatch):
    monkeypatch.setattr(imageio, "_decode_jpeg_opencv",
                        lambda *args, **kwargs: pytest.fail("OpenCV decoded"))
    cmyk = Image.fromarray(RNG.integers(0, 256, (8, 8, 4), dtype=np.uint8), "CMYK")
    assert decode_image(pil_bytes(cmyk, "JPEG", quality=95)).mode == "CMYK"


@pytest.mark.parametrize("orientation", range(1, 9))
def test_all_orientations_match_pillow_exif_transpose(orientation):
    stored = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    exif = Image.Exif()
    exif[0x0112] = orientation
    data = pil_bytes(Image.fromarray(stored), "WEBP", lossless=True, exif=exif)
    decoded = decode_image(data)
    reference = np.asarray(ImageOps.exif_transpose(Image.open(io.BytesIO(data))))
    np.testing.assert_array_equal(decoded.image, reference)
    assert decoded.orientation == orientation
    assert decoded.orientation_applied == (orientation != 1)


def test_tiff_orientation_tag_applied():
    stored = RNG.integers(0, 256, (5, 7), dtype=np.uint8)
    data = pil_bytes(Image.fromarray(stored), "TIFF", tiffinfo={0x0112: 8})
    decoded = decode_image(data)
    np.testing.assert_array_equal(decoded.image, np.rot90(stored, 1))  # counter-clockwise


@pytest.mark.parametrize("orientation", range(1, 9))
def test_tiff_orientation_reported_and_applied_once(orientation):
    stored = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    data = pil_bytes(Image.fromarray(stored), "TIFF", tiffinfo={0x0112: orientation})
    decoded = decode_image(data)
    assert decoded.orientation == orientation
    expected = np.asarray(ImageOps.exif_transpose(Image.open(io.BytesIO(data))))
    np.testing.assert_array_equal(decoded.image, expected)


def test_png_exif_orientation_applied_8_and_16_bit():
    rgb16 = RNG.integers(0, 65536, (4, 6, 3), dtype=np.uint16)
    decoded = decode_image(with_png_exif(encode_image(rgb16, "png"), 6))
    assert decoded.image.dtype == np.uint16
    np.testing.assert_array_equal(decoded.image, np.rot90(rgb16, -1))
    rgb8 = (rgb16 >> 8).astype(np.uint8)
    decoded = decode_image(with_png_exif(encode_image(rgb8, "png"), 3))
    np.testing.assert_array_equal(decoded.image, rgb8[::-1, ::-1])


def test_16_bit_colour_tiff_orientation_applied_once():
    tifffile = pytest.importorskip("tifffile")
    rgb16 = RNG.integers(0, 65536, (4, 6, 3), dtype=np.uint16)
    out = io.BytesIO()
    tifffile.imwrite(out, rgb16, photometric="rgb", extratags=[(274, "H", 1, 6, True)])
    decoded = decode_image(out.getvalue())
    assert decoded.orientation == 6 and decoded.image.dtype == np.uint16
    np.testing.assert_array_equal(decoded.image, np.rot90(rgb16, -1))


def test_invalid_orientation_value_ignored():
    exif = Image.Exif()
    exif[0x0112] = 9
    stored = asymmetric_rgb(8, 12)
    decoded = decode_image(pil_bytes(Image.fromarray(stored), "PNG", exif=exif))
    assert decoded.orientation == 1 and not decoded.orientation_applied
    np.testing.assert_array_equal(decoded.image, stored)


# --------------------------------------------------------------------------------------
# modes: gray, gray+alpha, RGBA, 16-bit, palette, CMYK, bilevel


def test_gray_stays_two_dimensional():
    gray = RNG.integers(0, 256, (9, 11), dtype=np.uint8)
    for fmt in ("PNG", "TIFF", "BMP"):
        decoded = decode_image(pil_bytes(Image.fromarray(gray), fmt))
        assert decoded.image.shape == (9, 11) and not decoded.has_alpha
        np.testing.assert_array_equal(decoded.image, gray)
    ok, buf = cv2.imencode(".jpg", gray)
    assert ok and decode_image(buf.tobytes()).image.shape == (9, 11)


def test_gray_alpha_expands_to_rgba():
    gray = RNG.integers(0, 256, (6, 8), dtype=np.uint8)
    alpha = RNG.integers(0, 256, (6, 8), dtype=np.uint8)
    data = pil_bytes(Image.fromarray(np.dstack([gray, alpha]), "LA"), "PNG")
    decoded = decode_image(data)
    assert decoded.has_alpha and decoded.mode == "LA"
    np.testing.assert_array_equal(decoded.image, np.dstack([gray, gray, gray, alpha]))


def test_gray_alpha_16_bit_png_expands_to_rgba_16_bit():
    gray = RNG.integers(0, 65536, (4, 5), dtype=np.uint16)
    alpha = RNG.integers(0, 65536, (4, 5), dtype=np.uint16)
    samples = np.dstack([gray, alpha]).astype(">u2")
    raw = b"".join(b"\x00" + row.tobytes() for row in samples)
    decoded = decode_image(raw_png(5, 4, 16, 4, zlib.compress(raw)))
    assert decoded.image.dtype == np.uint16 and decoded.mode == "LA;16"
    np.testing.assert_array_equal(decoded.image, np.dstack([gray, gray, gray, alpha]))


@pytest.mark.parametrize("fmt", ["PNG", "TIFF", "WEBP"])
def test_rgba_keeps_alpha(fmt):
    rgba = RNG.integers(0, 256, (6, 8, 4), dtype=np.uint8)
    rgba[..., 3] = np.where(rgba[..., 3] < 128, 0, 255)
    params = {"lossless": True, "exact": True} if fmt == "WEBP" else {}
    decoded = decode_image(pil_bytes(Image.fromarray(rgba), fmt, **params))
    assert decoded.has_alpha and decoded.image.shape == (6, 8, 4)
    np.testing.assert_array_equal(decoded.image, rgba)


@pytest.mark.parametrize("fmt", ["png", "tiff"])
@pytest.mark.parametrize("channels", [0, 3, 4])
def test_16_bit_kept(fmt, channels):
    shape = (7, 5) if channels == 0 else (7, 5, channels)
    image = RNG.integers(0, 65536, shape, dtype=np.uint16)
    bgr = image if channels == 0 else image[..., [2, 1, 0, 3][:channels]]
    ok, buf = cv2.imencode("." + fmt, np.ascontiguousarray(bgr))  # an independent writer
    assert ok
    decoded = decode_image(buf.tobytes())
    assert decoded.image.dtype == np.uint16 and decoded.bit_depth == 16
    assert decoded.has_alpha == (channels == 4)
    np.testing.assert_array_equal(decoded.image, image)


def test_16_bit_big_endian_tiff_gray():
    gray = RNG.integers(0, 65536, (4, 6), dtype=np.uint16)
    im = Image.frombytes("I;16B", (6, 4), gray.astype(">u2").tobytes())
    decoded = decode_image(pil_bytes(im, "TIFF"))
    assert decoded.image.dtype == np.uint16
    np.testing.assert_array_equal(decoded.image, gray)


def test_palette_becomes_rgb():
    palette = RNG.integers(0, 256, (256, 3), dtype=np.uint8)
    index = RNG.integers(0, 16, (6, 9), dtype=np.uint8)
    im = Image.fromarray(index, "L").convert("P")
    im.putpalette(palette.ravel().tolist())
    for fmt in ("PNG", "BMP", "TIFF"):
        decoded = decode_image(pil_bytes(im, fmt))
        assert decoded.image.shape == (6, 9, 3) and decoded.mode == "P"
        np.testing.assert_array_equal(decoded.image, palette[index])


def test_palette_with_transparency_becomes_rgba():
    palette = RNG.integers(0, 256, (256, 3), dtype=np.uint8)
    index = RNG.integers(0, 4, (6, 9), dtype=np.uint8)
    im = Image.fromarray(index, "L").convert("P")
    im.putpalette(palette.ravel().tolist())
    decoded = decode_image(pil_bytes(im, "PNG", transparency=2))
    assert decoded.has_alpha
    np.testing.assert_array_equal(decoded.image[..., :3], palette[index])
    np.testing.assert_array_equal(decoded.image[..., 3], np.where(index == 2, 0, 255))


def test_cmyk_becomes_rgb():
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[:4, :4] = (255, 0, 0)
    rgb[:4, 4:] = (0, 255, 0)
    rgb[4:, :4] = (0, 0, 255)
    rgb[4:, 4:] = (255, 255, 255)
    cmyk = Image.fromarray(rgb).convert("CMYK")
    tiff = decode_image(pil_bytes(cmyk, "TIFF"))
    assert tiff.mode == "CMYK" and tiff.image.shape == (8, 8, 3)
    np.testing.assert_array_equal(tiff.image, rgb)
    jpeg = decode_image(pil_bytes(cmyk, "JPEG", quality=95))
    assert jpeg.mode == "CMYK" and jpeg.image.shape == (8, 8, 3)
    assert np.abs(jpeg.image.astype(int) - rgb).max() < 40


def test_bilevel_becomes_gray_0_255():
    bits = RNG.integers(0, 2, (5, 16), dtype=np.uint8).astype(bool)
    decoded = decode_image(pil_bytes(Image.fromarray(bits), "PNG"))
    assert decoded.image.dtype == np.uint8
    np.testing.assert_array_equal(decoded.image, np.where(bits, 255, 0))


def test_float_tiff_unsupported():
    im = Image.fromarray(np.zeros((3, 3), np.float32))
    with pytest.raises(UnsupportedImageError, match="floating"):
        decode_image(pil_bytes(im, "TIFF"))


# --------------------------------------------------------------------------------------
# animated and multi-page: the first frame


def frames_rgba() -> list[Image.Image]:
    colours = [(255, 0, 0, 200), (0, 255, 0, 200), (0, 0, 255, 200)]
    return [Image.new("RGBA", (10, 6), c) for c in colours]


@pytest.mark.parametrize(
    ("fmt", "params"),
    [("PNG", {}), ("WEBP", {"lossless": True}), ("TIFF", {})],
)
def test_animated_and_multipage_decode_first_frame(fmt, params):
    first, *rest = frames_rgba()
    data = pil_bytes(first, fmt, save_all=True, append_images=rest, **params)
    decoded = decode_image(data)
    assert decoded.frames == 3
    assert decoded.image.shape == (6, 10, 4)
    assert (decoded.image == (255, 0, 0, 200)).all()


# --------------------------------------------------------------------------------------
# encoding


@pytest.mark.parametrize("fmt", ["png", "tiff"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels", [0, 1, 3, 4])
def test_lossless_encode_round_trip(fmt, dtype, channels):
    top = np.iinfo(dtype).max + 1
    shape = (5, 7) if channels == 0 else (5, 7, channels)
    image = RNG.integers(0, top, shape, dtype=dtype)
    decoded = decode_image(encode_image(image, fmt))
    assert decoded.format == fmt and decoded.image.dtype == dtype
    expected = image[..., 0] if channels == 1 else image
    np.testing.assert_array_equal(decoded.image, expected)


def test_encode_bmp_round_trip_with_alpha():
    rgba = RNG.integers(0, 256, (5, 7, 4), dtype=np.uint8)
    for image in (rgba[..., :3], rgba, rgba[..., 0]):
        decoded = decode_image(encode_image(image, "bmp"))
        assert decoded.format == "bmp"
        np.testing.assert_array_equal(decoded.image, image)


def test_encode_jpeg_close_and_quality_matters(photos):
    photo = photos["astronaut"]
    high = encode_image(photo, "jpeg", quality=95)
    low = encode_image(photo, "JPG", quality=10)
    assert len(low) < len(high) / 3
    decoded = decode_image(high)
    assert decoded.format == "jpeg"
    assert np.abs(decoded.image.astype(int) - photo).mean() < 3


def test_encode_jpeg_composites_alpha_on_white():
    rgba = np.zeros((16, 16, 4), np.uint8)
    rgba[..., :3] = (0, 0, 200)  # blue, but ...
    rgba[:8, ..., 3] = 255  # opaque top half
    rgba[8:, ..., 3] = 0  # fully transparent bottom half
    decoded = decode_image(encode_image(rgba, "jpeg", quality=100)).image
    assert decoded.shape == (16, 16, 3)
    assert np.abs(decoded[1:6, 1:15].astype(int) - (0, 0, 200)).max() < 12
    assert np.abs(decoded[11:, 1:15].astype(int) - 255).max() < 12
    half = rgba.copy()
    half[..., 3] = 128
    mixed = decode_image(encode_image(half, "jpeg", quality=100)).image
    assert np.abs(mixed[4:12, 4:12].astype(int) - (127, 127, 228)).max() < 6


def test_encode_webp_keeps_alpha():
    rgba = np.zeros((16, 16, 4), np.uint8)
    rgba[..., :3] = (30, 160, 90)
    rgba[:, :8, 3] = 255
    decoded = decode_image(encode_image(rgba, "webp", quality=90))
    assert decoded.format == "webp" and decoded.has_alpha
    np.testing.assert_array_equal(decoded.image[..., 3], rgba[..., 3])
    assert np.abs(decoded.image[:, :8, :3].astype(int) - (30, 160, 90)).max() < 8


def test_encode_16_bit_to_8_bit_formats_scales():
    image = np.full((8, 8, 3), 65535, np.uint16)
    image[:4] = 257 * 100
    for fmt in ("jpeg", "webp", "bmp"):
        decoded = decode_image(
            encode_image(image, fmt, quality=100) if fmt != "bmp" else encode_image(image, fmt)
        ).image
        assert decoded.dtype == np.uint8
        assert np.abs(decoded[:3].astype(int) - 100).max() <= 3
        assert np.abs(decoded[5:].astype(int) - 255).max() <= 3


def test_encode_float_rounds_to_uint8():
    values = np.array([[0.0, 0.2, 0.4 / 255, 1.0, 0.6 / 255, 254.6 / 255, 0.5]], np.float32)
    decoded = decode_image(encode_image(values, "png")).image
    np.testing.assert_array_equal(decoded, [[0, 51, 0, 255, 1, 255, 128]])


@pytest.mark.parametrize(
    "image",
    [
        np.full((4, 4), 1.5, np.float32),
        np.full((4, 4), -0.1, np.float64),
        np.full((4, 4), np.nan, np.float32),
        np.zeros((4, 4), np.int64),
        np.zeros((4, 4), bool),
        np.zeros((4, 4, 2), np.uint8),
        np.zeros((4, 4, 5), np.uint8),
        np.zeros(16, np.uint8),
        np.zeros((0, 4, 3), np.uint8),
        [[0, 1], [2, 3]],
    ],
    ids=[
        "above-1",
        "below-0",
        "nan",
        "int64",
        "bool",
        "2-channels",
        "5-channels",
        "1-d",
        "empty",
        "list",
    ],
)
def test_encode_rejects_bad_image(image):
    with pytest.raises(ValueError, match="image"):
        encode_image(image, "png")


@pytest.mark.parametrize("quality", [0, 101, -1, 50.5, True, "90"])
@pytest.mark.parametrize("fmt", ["jpeg", "webp"])
def test_encode_rejects_bad_quality(fmt, quality):
    with pytest.raises(ValueError, match="quality"):
        encode_image(np.zeros((4, 4, 3), np.uint8), fmt, quality=quality)


@pytest.mark.parametrize("fmt", ["png", "tiff", "bmp"])
def test_quality_only_for_lossy_formats(fmt):
    with pytest.raises(ValueError, match="quality"):
        encode_image(np.zeros((4, 4, 3), np.uint8), fmt, quality=90)


@pytest.mark.parametrize("fmt", ["gif", "", "jpeg2000", None, 3])
def test_encode_rejects_bad_format(fmt):
    with pytest.raises(ValueError, match="format"):
        encode_image(np.zeros((4, 4, 3), np.uint8), fmt)  # type: ignore[arg-type]


def test_encode_webp_side_limit_named():
    with pytest.raises(ValueError, match=r"image.*16383"):
        encode_image(np.zeros((1, 16384), np.uint8), "webp")


def test_encode_never_mutates_input():
    base = RNG.integers(0, 256, (10, 12, 4), dtype=np.uint8)
    view = base[::2, ::-1]  # non-contiguous
    view.flags.writeable = False
    snapshot = view.copy()
    floats = RNG.random((5, 6, 3)).astype(np.float32)
    float_snapshot = floats.copy()
    for fmt in ("png", "jpeg", "webp", "tiff", "bmp"):
        encode_image(view, fmt)
        encode_image(floats, fmt)
    np.testing.assert_array_equal(view, snapshot)
    np.testing.assert_array_equal(floats, float_snapshot)


def test_media_type():
    assert media_type("png") == "image/png"
    assert media_type("JPG") == "image/jpeg"
    assert media_type("jpeg") == "image/jpeg"
    assert media_type("webp") == "image/webp"
    assert media_type("tif") == "image/tiff"
    assert media_type("bmp") == "image/bmp"
    with pytest.raises(ValueError, match="format"):
        media_type("gif")


# --------------------------------------------------------------------------------------
# files


def test_write_image_format_from_extension(tmp_path):
    image = asymmetric_rgb()
    for name, fmt in [
        ("a.png", "png"),
        ("b.JPG", "jpeg"),
        ("c.jpeg", "jpeg"),
        ("d.webp", "webp"),
        ("e.tif", "tiff"),
        ("f.bmp", "bmp"),
    ]:
        write_image(tmp_path / name, image)
        assert read_image(tmp_path / name).format == fmt
    write_image(tmp_path / "g.bin", image, format="png")
    assert read_image(str(tmp_path / "g.bin")).format == "png"
    with pytest.raises(ValueError, match="format"):
        write_image(tmp_path / "h.gif", image)
    assert not (tmp_path / "h.gif").exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_write_image_quality_passed(tmp_path):
    photo = skimage.data.camera()
    write_image(tmp_path / "low.jpg", photo, quality=5)
    write_image(tmp_path / "high.jpg", photo, quality=95)
    assert (tmp_path / "low.jpg").stat().st_size < (tmp_path / "high.jpg").stat().st_size / 3


def test_write_image_overwrites_and_is_atomic(tmp_path, monkeypatch):
    target = tmp_path / "out.png"
    old = np.zeros((4, 4), np.uint8)
    write_image(target, old)
    old_bytes = target.read_bytes()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # e.g. Ctrl-C between writing and renaming

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_image(target, np.full((4, 4), 255, np.uint8))
    assert target.read_bytes() == old_bytes  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["out.png"]  # no temporary left

    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        write_image(target, np.full((4, 4), 255, np.uint8))
    assert target.read_bytes() == old_bytes
    assert [p.name for p in tmp_path.iterdir()] == ["out.png"]

    monkeypatch.undo()
    write_image(target, np.full((4, 4), 255, np.uint8))
    assert (read_image(target).image == 255).all()
    assert [p.name for p in tmp_path.iterdir()] == ["out.png"]


def test_write_image_bad_image_creates_nothing(tmp_path):
    with pytest.raises(ValueError, match="image"):
        write_image(tmp_path / "x.png", np.zeros((3, 3), np.int32))
    assert list(tmp_path.iterdir()) == []


def test_write_image_default_permissions(tmp_path):
    target = tmp_path / "perm.png"
    write_image(target, np.zeros((2, 2), np.uint8))
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


# --------------------------------------------------------------------------------------
# threads


def test_concurrent_decodes_agree(photos):
    blobs = [encode_image(photos[name], "png") for name in ("astronaut", "chelsea", "camera")]
    expected = [decode_image(b).image for b in blobs]
    barrier = threading.Barrier(4)

    def work(i: int) -> bool:
        barrier.wait()
        return all(
            np.array_equal(decode_image(b).image, e) for b, e in zip(blobs, expected, strict=True)
        )

    with ThreadPoolExecutor(max_workers=4) as pool:
        assert all(pool.map(work, range(4)))


@pytest.mark.parametrize("channels", [3, 4])
@pytest.mark.parametrize(("fmt", "ext", "params"), [
    ("jpeg", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
    ("webp", ".webp", [cv2.IMWRITE_WEBP_QUALITY, 90]),
    ("bmp", ".bmp", []),
])
def test_encode_writes_what_opencv_writes_for_the_reversed_channels(fmt, ext, params,
                                                                     channels):
    """The RGB(A) -> BGR(A) swap by cvtColor gives OpenCV the same bytes as the reversed
    channels (a non-contiguous view too); JPEG is given RGB only (alpha is composited)."""
    rng = np.random.default_rng(channels)
    image = rng.integers(0, 256, (41, 58, channels), dtype=np.uint8)[:, ::2]
    if fmt == "jpeg":
        image = image[:, :, :3]
    order = [2, 1, 0, 3][: image.shape[2]]
    expected = cv2.imencode(ext, np.ascontiguousarray(image[:, :, order]), params)[1]
    quality = 90 if fmt != "bmp" else None
    assert encode_image(image, fmt, quality=quality) == expected.tobytes()
