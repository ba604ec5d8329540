"""Safe decoding and encoding of untrusted image bytes.

This is the only module that turns bytes into pixels. The HTTP service and the CLI pass
it whatever they were given, so it trusts nothing:

- the format is detected from the bytes (magic numbers), never from a filename or a
  content type; JPEG, PNG, WebP, TIFF and BMP are accepted, anything else raises
  `UnsupportedImageError`;
- the dimensions are read from the file header by Pillow's format plugin, which reads
  only the header until ``load()``, and an image over ``max_pixels`` or ``max_side``
  raises `ImageTooLargeError` *before* any pixel is decoded, so a decompression bomb (a
  tiny file declaring a huge image) costs well under a millisecond and no memory (WebP's
  canvas is read here from the first chunk, since Pillow's plugin makes libwebp allocate
  the canvas when it opens the file);
- truncated or corrupt data raises `CorruptImageError`, whatever the decoder raised.

All three are `ValueError` subclasses with a common base `ImageDecodeError`; the service
maps `UnsupportedImageError` to 415 and the other two to 422.

Decoded arrays
--------------
`decode_image` returns a `DecodedImage` whose ``image`` is a C-contiguous, writable
array ``(rows, cols)`` (gray) or ``(rows, cols, 3)`` (RGB) or ``(rows, cols, 4)``
(RGBA), channel order **RGB / RGBA** (never OpenCV's BGR), dtype ``uint8``, or
``uint16`` for 16-bit PNG and TIFF files. Sources are mapped as follows:

- gray (8 or 16 bit) stays 2-D; bilevel (1 bit) becomes gray 0 / 255;
- gray + alpha is expanded to RGBA (R = G = B = gray), so every image with alpha has 4
  channels and `has_alpha` means ``image.shape[2] == 4``;
- palette images become RGB, or RGBA when the palette has transparency (likewise gray or
  RGB with a PNG ``tRNS`` colour key, except 16-bit gray, whose key is ignored);
- CMYK (JPEG or TIFF) becomes RGB by Pillow's plain formula, without ICC colour
  management (no embedded colour profile is applied to any image);
- floating-point and 32-bit integer samples raise `UnsupportedImageError`.

The EXIF orientation (tag 274, values 1 to 8, from a JPEG APP1 segment, a TIFF IFD, a
WebP ``EXIF`` chunk or a PNG ``eXIf`` chunk) is applied, so the array is upright as a
viewer would show it; `DecodedImage.orientation` reports the tag. Animated PNG and
WebP and multi-page TIFF decode to their first frame (the PNG default image, the first
WebP frame composited on its canvas, the first TIFF page); `DecodedImage.frames` says how
many the file holds.

Libraries and threads
---------------------
Decoding uses Pillow: each format's plugin class is instantiated directly on an
in-memory stream, which reads only the header until ``load()``; Pillow raises on
truncated data, where OpenCV's ``imdecode`` would silently return a partly grey JPEG.
A gray or YCbCr JPEG whose bytes end with the end-of-image marker, so not cut short, is
decoded by ``cv2.imdecode`` after Pillow's header checks: the same pixels, in two thirds
of the time.
Pillow cannot keep 16 bits of colour, so 16-bit RGB / RGBA / gray+alpha PNG are decoded
by ``cv2.imdecode(..., IMREAD_UNCHANGED)`` (converted from BGR to RGB; OpenCV may log
libpng messages to stderr for corrupt files) and 16-bit colour TIFF by ``tifffile``
(with ``imagecodecs`` for LZW and the other codecs), after the same header checks, and
oriented here: tifffile returns the page as stored, where OpenCV's TIFF reader would
apply the orientation tag itself.
Encoding uses ``cv2.imencode``, except TIFF, which Pillow writes (OpenCV writes RGBA
without the ExtraSamples tag) unless 16-bit colour, which only OpenCV can write.

Because Pillow's ``Image.open`` is not used, Pillow's global decompression-bomb
threshold (``PIL.Image.MAX_IMAGE_PIXELS``, about 89 megapixels for a warning and twice
that for an error) is neither consulted nor changed: ``max_pixels`` and ``max_side`` are
the only limits, whether a caller sets them below it or above it. Nothing here changes
global state, at import or later: no Pillow setting (``MAX_IMAGE_PIXELS``,
``ImageFile.LOAD_TRUNCATED_IMAGES``), no OpenCV setting (threads, log level), no warning
filter. (Importing the module imports Pillow's five plugin modules, which register
themselves with Pillow just as Pillow's own first ``Image.open`` does.) Every call works
on its own objects, and both libraries release the GIL while decoding, so concurrent
calls from several threads are safe and run in parallel. Should the application itself
set ``PIL.ImageFile.LOAD_TRUNCATED_IMAGES``, truncated files would decode padded
instead of raising.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import (
    BmpImagePlugin,
    Image,
    ImageFile,
    JpegImagePlugin,
    PngImagePlugin,
    TiffImagePlugin,
    WebPImagePlugin,
)

from retarget._validate import check_integer
from retarget.images import check_image

__all__ = [
    "FORMATS",
    "CorruptImageError",
    "DecodedImage",
    "ImageDecodeError",
    "ImageTooLargeError",
    "UnsupportedImageError",
    "decode_image",
    "encode_image",
    "media_type",
    "read_image",
    "sniff_format",
    "write_bytes_atomically",
    "write_image",
]

#: The formats that are decoded and encoded, by canonical name.
FORMATS: tuple[str, ...] = ("jpeg", "png", "webp", "tiff", "bmp")

DEFAULT_MAX_PIXELS = 40_000_000
DEFAULT_MAX_SIDE = 16384

_MEDIA_TYPES = {
    "jpeg": "image/jpeg",
    "png": "image/png",
    "webp": "image/webp",
    "tiff": "image/tiff",
    "bmp": "image/bmp",
}
_ALIASES = {"jpg": "jpeg", "jpe": "jpeg", "jfif": "jpeg", "tif": "tiff"}
_DEFAULT_QUALITY = {"jpeg": 90, "webp": 90}
_PNG_COMPRESSION = 6
_JPEG_MAX_SIDE = 65535
_WEBP_MAX_SIDE = 16383

_PILLOW_PLUGINS: dict[str, Any] = {
    "jpeg": JpegImagePlugin.JpegImageFile,
    "png": PngImagePlugin.PngImageFile,
    "webp": WebPImagePlugin.WebPImageFile,
    "tiff": TiffImagePlugin.TiffImageFile,
    "bmp": BmpImagePlugin.BmpImageFile,
}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
_ORIENTATION_TAG = 0x0112


class ImageDecodeError(ValueError):
    """Base class of the errors `decode_image` raises for bad input bytes."""


class UnsupportedImageError(ImageDecodeError):
    """The bytes are not a JPEG, PNG, WebP, TIFF or BMP image (HTTP 415)."""


class ImageTooLargeError(ImageDecodeError):
    """The header declares more pixels, or a longer side, than allowed (HTTP 422)."""


class CorruptImageError(ImageDecodeError):
    """The bytes are empty, truncated or corrupt (HTTP 422)."""


@dataclass(frozen=True, eq=False)
class DecodedImage:
    """An image decoded by `decode_image`.

    Attributes
    ----------
    image : (rows, cols) or (rows, cols, 3) or (rows, cols, 4) uint8 or uint16 array
        The pixels, upright (EXIF orientation applied), channel order RGB or RGBA.
        C-contiguous and writable; owned by the caller.
    format : str
        The format detected from the bytes: ``"jpeg"``, ``"png"``, ``"webp"``,
        ``"tiff"`` or ``"bmp"``.
    has_alpha : bool
        Whether ``image`` has an alpha channel (4 channels).
    orientation : int
        The EXIF orientation tag found in the file, 1 to 8 (1 when absent or invalid).
    orientation_applied : bool
        Whether a rotation or flip was applied to honour ``orientation`` (``orientation
        != 1``).
    frames : int
        How many frames (animated PNG / WebP) or pages (TIFF) the file holds; only the
        first is decoded. 1 for a still image.
    bit_depth : int
        Bits per sample of ``image``: 8 or 16.
    mode : str
        The source's Pillow mode (e.g. ``"P"``, ``"CMYK"``, ``"LA"``, ``"I;16"``;
        ``"RGB;16"`` / ``"RGBA;16"`` / ``"LA;16"`` for 16-bit colour), for diagnostics.
    """

    image: np.ndarray
    format: str
    has_alpha: bool
    orientation: int
    orientation_applied: bool
    frames: int
    bit_depth: int
    mode: str

    @property
    def height(self) -> int:
        """Number of rows of `image`."""
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        """Number of columns of `image`."""
        return int(self.image.shape[1])

    @property
    def media_type(self) -> str:
        """The media type of the source format, e.g. ``"image/png"``."""
        return _MEDIA_TYPES[self.format]


# --------------------------------------------------------------------------------------
# public API


def decode_image(
    data: bytes | bytearray | memoryview,
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_side: int = DEFAULT_MAX_SIDE,
) -> DecodedImage:
    """Decode untrusted image bytes into an RGB / RGBA / gray array, safely.

    Parameters
    ----------
    data : bytes, bytearray or memoryview
        The whole file. Not modified.
    max_pixels : int, optional
        Largest accepted ``width * height`` as declared by the header.
    max_side : int, optional
        Largest accepted width and height.

    Returns
    -------
    DecodedImage
        The pixels (see the module docstring for the mapping of modes and bit depths)
        and what was found about them.

    Raises
    ------
    UnsupportedImageError
        The bytes are not JPEG, PNG, WebP, TIFF or BMP, or hold samples that are not
        supported (floating point, 32-bit integers).
    ImageTooLargeError
        The declared size exceeds ``max_pixels`` or ``max_side``; raised from the header
        alone, before any pixel is decoded.
    CorruptImageError
        The bytes are empty, truncated or corrupt.
    ValueError
        ``data``, ``max_pixels`` or ``max_side`` is not valid.
    """
    buf = _as_bytes(data)
    _check_limit(max_pixels, "max_pixels")
    _check_limit(max_side, "max_side")
    fmt = _format_of(buf)
    if fmt == "webp":
        _check_size(*_webp_size(buf), fmt, max_pixels, max_side)
    try:
        return _decode(buf, fmt, max_pixels, max_side)
    except (ImageDecodeError, MemoryError):
        raise
    except Exception as exc:  # any decoder failure on untrusted bytes means corrupt data
        raise CorruptImageError(f"cannot decode {fmt} image: {type(exc).__name__}: {exc}") from exc


def encode_image(image: np.ndarray, format: str, *, quality: int | None = None) -> bytes:
    """Encode an array as image file bytes.

    Parameters
    ----------
    image : (rows, cols), (rows, cols, 1), (rows, cols, 3) or (rows, cols, 4) array
        Gray, RGB or RGBA (channel order RGB), dtype ``uint8`` or ``uint16``, or floating
        point with every value in [0, 1], which is scaled by 255 and rounded to the
        nearest ``uint8``. Not modified.
    format : str
        ``"png"``, ``"jpeg"`` (or ``"jpg"``), ``"webp"``, ``"tiff"`` (or ``"tif"``) or
        ``"bmp"``, case-insensitive.
    quality : int, optional
        1 to 100, for ``jpeg`` and ``webp`` only (default 90). Passing it for another
        format is an error.

    Returns
    -------
    bytes
        The encoded file. No metadata is written (no EXIF, so no orientation tag: the
        pixels are stored as given).

    Raises
    ------
    ValueError
        ``image``, ``format`` or ``quality`` is not valid, naming which.

    Notes
    -----
    PNG and TIFF keep 16 bits; JPEG, WebP and BMP are 8-bit, so ``uint16`` samples are
    scaled to 8 bits (``round(v / 257)``). JPEG has no alpha: an RGBA image is composited
    on white (what a transparent pixel looks like on a page), not merely stripped, since
    the colour under fully transparent pixels is often arbitrary. WebP, PNG, TIFF and
    BMP (32-bit) keep alpha. Gray is stored as gray except in WebP, which has no gray
    mode. WebP sides are limited to 16383, JPEG sides to 65535.
    """
    fmt = _canonical_format(format)
    pixels = _validated_image(image)
    q = _validated_quality(quality, fmt)
    if pixels.dtype != np.uint8 and pixels.dtype != np.uint16:
        pixels = _float_to_uint8(pixels)
    if pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[:, :, 0]
    if fmt in ("jpeg", "webp", "bmp") and pixels.dtype == np.uint16:
        pixels = _uint16_to_uint8(pixels)
    rows, cols = pixels.shape[:2]
    limit = {"jpeg": _JPEG_MAX_SIDE, "webp": _WEBP_MAX_SIDE}.get(fmt)
    if limit is not None and max(rows, cols) > limit:
        raise ValueError(f"image is {cols} x {rows}; {fmt} allows at most {limit} pixels a side")
    if fmt == "jpeg" and pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = _composite_on_white(pixels)
    if fmt == "tiff" and not (pixels.dtype == np.uint16 and pixels.ndim == 3):
        return _encode_tiff_pillow(pixels)
    return _encode_cv2(pixels, fmt, q)


def read_image(
    path: str | os.PathLike[str],
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_side: int = DEFAULT_MAX_SIDE,
) -> DecodedImage:
    """Read an image file: its bytes, then `decode_image` with the same limits.

    The format is detected from the content; the file's extension is ignored.

    Parameters
    ----------
    path : str or path-like
        The file to read.
    max_pixels, max_side : int, optional
        As for `decode_image`.

    Returns
    -------
    DecodedImage

    Raises
    ------
    OSError
        The file cannot be read.
    UnsupportedImageError, ImageTooLargeError, CorruptImageError, ValueError
        As for `decode_image`.
    """
    _check_limit(max_pixels, "max_pixels")
    _check_limit(max_side, "max_side")
    data = Path(path).read_bytes()
    return decode_image(data, max_pixels=max_pixels, max_side=max_side)


def write_image(
    path: str | os.PathLike[str],
    image: np.ndarray,
    format: str | None = None,
    quality: int | None = None,
) -> None:
    """Encode an image and write it to a file atomically.

    The bytes are written to a temporary file in the destination's directory, flushed
    and fsynced, then renamed over ``path`` with `os.replace`: readers see either the
    old file or the complete new one, and an interruption leaves no partial output (the
    temporary file is removed on any error). A new file gets the default permissions
    (0o666 less the umask).

    Parameters
    ----------
    path : str or path-like
        Destination file; its directory must exist.
    image : array
        As for `encode_image`.
    format : str, optional
        As for `encode_image`; by default taken from the extension of ``path``
        (``.png``, ``.jpg`` / ``.jpeg``, ``.webp``, ``.tif`` / ``.tiff``, ``.bmp``).
    quality : int, optional
        As for `encode_image`.

    Raises
    ------
    ValueError
        ``image``, ``format`` or ``quality`` is not valid, or ``format`` is not given and
        the extension of ``path`` names no supported format.
    OSError
        The file cannot be written.
    """
    target = Path(path)
    if format is None:
        suffix = target.suffix.lower().lstrip(".")
        if _ALIASES.get(suffix, suffix) not in FORMATS:
            raise ValueError(
                f"format is not given and the extension of path {str(target)!r} names no "
                f"supported format; use one of {', '.join(FORMATS)}"
            )
        format = suffix
    write_bytes_atomically(target, encode_image(image, format, quality=quality))


def media_type(format: str) -> str:
    """The media (MIME) type of a format.

    Parameters
    ----------
    format : str
        ``"png"``, ``"jpeg"`` (``"jpg"``), ``"webp"``, ``"tiff"`` (``"tif"``) or
        ``"bmp"``, case-insensitive.

    Returns
    -------
    str
        E.g. ``"image/png"``.

    Raises
    ------
    ValueError
        ``format`` is not one of them.
    """
    return _MEDIA_TYPES[_canonical_format(format)]


# --------------------------------------------------------------------------------------
# argument checks


def _as_bytes(data: object) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    raise ValueError(f"data must be bytes, bytearray or memoryview, not {type(data).__name__}")


def _check_limit(value: object, name: str) -> None:
    check_integer(value, name)


def _canonical_format(format: object) -> str:
    if not isinstance(format, str):
        raise ValueError(f"format must be a string such as 'png', got {format!r}")
    name = format.strip().lower().lstrip(".")
    name = _ALIASES.get(name, name)
    if name not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    return name


# --------------------------------------------------------------------------------------
# format and declared size, from the bytes alone


def sniff_format(data: bytes) -> str | None:
    """The format named by a file's first bytes (magic numbers), or None.

    Parameters
    ----------
    data : bytes
        The file, or at least its first 12 bytes.

    Returns
    -------
    str or None
        ``"jpeg"``, ``"png"``, ``"webp"``, ``"tiff"`` or ``"bmp"``; None for anything else.
    """
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if data.startswith(_PNG_SIGNATURE):
        return "png"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    if data[:4] in _TIFF_MAGICS:
        return "tiff"
    if data.startswith(b"BM"):
        return "bmp"
    return None


def _format_of(data: bytes) -> str:
    fmt = sniff_format(data)
    if fmt is not None:
        return fmt
    if not data:
        raise CorruptImageError("data is empty (0 bytes): not an image")
    magics = (b"\xff\xd8\xff", _PNG_SIGNATURE, b"RIFF", *_TIFF_MAGICS)
    if len(data) < 12 and any(m.startswith(data[: len(m)]) for m in magics):
        raise CorruptImageError(f"data is truncated: {len(data)} bytes end inside a signature")
    raise UnsupportedImageError(
        f"unsupported image format{_guess_format(data)}: only {', '.join(FORMATS)} are accepted"
    )


def _guess_format(data: bytes) -> str:
    """A name for a format we refuse, to make the error message helpful."""
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return " (GIF)"
    if data[4:8] == b"ftyp":
        return " (ISO media: HEIF / AVIF)"
    if data[:4] == b"\x00\x00\x01\x00":
        return " (ICO)"
    if data.startswith(b"%PDF"):
        return " (PDF)"
    if data[:2] == b"\xff\x0a" or data[:12] == b"\x00\x00\x00\x0cJXL \r\n\x87\n":
        return " (JPEG XL)"
    head = data[:256].lstrip().lower()
    if head.startswith((b"<?xml", b"<svg")):
        return " (SVG / XML)"
    return ""


def _webp_size(data: bytes) -> tuple[int, int]:
    """The canvas of a WebP from its first chunk header.

    Read here because Pillow's WebP plugin creates libwebp's animation decoder, which
    allocates the whole canvas, when it opens the file (it checks only Pillow's global
    bomb threshold first, which this module does not use).
    """
    if len(data) < 30:
        raise CorruptImageError("webp data is truncated: the header is incomplete")
    chunk = data[12:16]
    if chunk == b"VP8 " and data[23:26] == b"\x9d\x01\x2a":
        width, height = struct.unpack("<HH", data[26:30])
        return width & 0x3FFF, height & 0x3FFF
    if chunk == b"VP8L" and data[20] == 0x2F:
        (bits,) = struct.unpack("<I", data[21:25])
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":
        return (int.from_bytes(data[24:27], "little") + 1,
                int.from_bytes(data[27:30], "little") + 1)
    raise CorruptImageError(f"webp data is corrupt: bad first chunk {chunk!r}")


#: What Pillow's "not identified by this driver" means once the signature matched: the
#: header gave no mode or no positive size.
_NO_SIZE = {"jpeg": "jpeg data is corrupt: no frame header (SOF) with a size before the scan"}


def _open(data: bytes, fmt: str) -> ImageFile.ImageFile:
    """The format's Pillow plugin on the bytes: it reads the header only, until ``load()``."""
    try:
        return _PILLOW_PLUGINS[fmt](io.BytesIO(data))
    except Exception as exc:
        if "unknown pixel mode" in str(exc) or "unsupported" in str(exc).lower():
            # a valid file with a layout Pillow has no mode for (e.g. 16-bit gray + alpha
            # TIFF, which OpenCV would silently reduce to 8-bit gray)
            raise UnsupportedImageError(f"unsupported {fmt} pixel layout: {exc}") from exc
        if str(exc) == "not identified by this driver":
            raise CorruptImageError(
                _NO_SIZE.get(fmt, f"{fmt} header declares an empty image (no size)")
            ) from exc
        raise


def _check_size(width: int, height: int, fmt: str, max_pixels: int, max_side: int) -> None:
    if width <= 0 or height <= 0:
        raise CorruptImageError(f"{fmt} header declares an empty image ({width} x {height})")
    if width > max_side or height > max_side:
        raise ImageTooLargeError(
            f"image is {width} x {height} pixels; at most {max_side} pixels a side are "
            f"allowed (max_side)"
        )
    if width * height > max_pixels:
        raise ImageTooLargeError(
            f"image is {width} x {height} = {width * height} pixels; at most {max_pixels} "
            f"are allowed (max_pixels)"
        )


# --------------------------------------------------------------------------------------
# decoding


def _decode(data: bytes, fmt: str, max_pixels: int, max_side: int) -> DecodedImage:
    with _open(data, fmt) as im:
        width, height = im.size
        _check_size(width, height, fmt, max_pixels, max_side)  # before any pixel is decoded
        frames = _frame_count(im)
        if fmt == "png" and _png_16bit_colour(data):
            pixels = _decode_opencv(data, width, height)
            mode = {4: "LA;16", 6: "RGBA;16"}.get(data[25], "RGB;16")
            orientation = _orientation(_png_exif(data))
        elif fmt == "tiff" and _tiff_16bit_colour(im):
            # as stored: Pillow swaps its size for orientations 5 to 8
            pixels, mode = _decode_tifffile(data, im.tag_v2[256], im.tag_v2[257])
            orientation = _orientation(im.getexif())
        else:
            orientation = _orientation(im.getexif())  # before load(), which may drop it
            if fmt == "jpeg" and im.mode in ("L", "RGB") and data.endswith(_JPEG_END):
                pixels = _decode_jpeg_opencv(data, width, height, gray=im.mode == "L")
                return _result(pixels, fmt, orientation, frames, im.mode)
            im.load()
            pixels, mode = _pillow_pixels(im), im.mode
            # recent Pillow (13 here) orients TIFF pixels in load() and drops the tag
            upright = fmt == "tiff" and _ORIENTATION_TAG not in im.tag_v2
            return _result(pixels, fmt, orientation, frames, mode, upright=upright)
    return _result(pixels, fmt, orientation, frames, mode)


def _result(pixels: np.ndarray, fmt: str, orientation: int, frames: int, mode: str, *,
            upright: bool = False) -> DecodedImage:
    if not upright:
        pixels = _orient(pixels, orientation)
    pixels = np.array(pixels, order="C")  # own, writable, contiguous
    return DecodedImage(
        image=pixels,
        format=fmt,
        has_alpha=pixels.ndim == 3 and pixels.shape[2] == 4,
        orientation=orientation,
        orientation_applied=orientation != 1,
        frames=frames,
        bit_depth=8 * pixels.itemsize,
        mode=mode,
    )


def _frame_count(im: Image.Image) -> int:
    try:
        return max(1, int(getattr(im, "n_frames", 1)))
    except Exception:  # a broken later frame or page does not spoil the first
        im.seek(0)
        return 1


def _png_16bit_colour(data: bytes) -> bool:
    """16-bit RGB, RGBA or gray + alpha, which Pillow would reduce to 8 bits.

    Bytes 24 and 25 are the IHDR's bit depth and colour type (Pillow has checked the
    chunk and its CRC).
    """
    return data[24] == 16 and data[25] in (2, 4, 6)


def _tiff_16bit_colour(im: Image.Image) -> bool:
    """16-bit samples with two or more per pixel, which Pillow would reduce to 8 bits."""
    bits = im.tag_v2.get(258, (1,))
    bits = bits if isinstance(bits, tuple) else (bits,)
    samples = im.tag_v2.get(277, 1)
    photometric = im.tag_v2.get(262, 2)  # 0, 1: gray (+ extra samples); 2: RGB
    return max(bits) == 16 and samples >= 2 and photometric in (0, 1, 2)


def _imdecode(data: bytes, fmt: str, width: int, height: int, flags: int) -> np.ndarray:
    """``cv2.imdecode`` of ``data`` with ``flags``, checked against the header's size;
    :class:`CorruptImageError` naming ``fmt`` when OpenCV cannot decode it."""
    try:
        pixels = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as exc:
        raise CorruptImageError(f"cannot decode {fmt} image: {exc}") from exc
    if pixels is None:
        raise CorruptImageError(f"cannot decode {fmt} image: truncated or corrupt data")
    _check_decoded(pixels, width, height)
    return pixels


def _decode_opencv(data: bytes, width: int, height: int) -> np.ndarray:
    """A 16-bit colour PNG, as RGB / RGBA (gray + alpha expanded to RGBA)."""
    pixels = _imdecode(data, "png", width, height, cv2.IMREAD_UNCHANGED)
    if pixels.ndim == 2 or pixels.shape[2] == 1:  # should OpenCV reduce gray + alpha
        return pixels.reshape(height, width)
    return cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB if pixels.shape[2] == 3  # see _encode_cv2
                        else cv2.COLOR_BGRA2RGBA)


#: The JPEG end-of-image marker. Entropy-coded data cannot hold it (a 0xFF there is
#: followed by 0x00 or a restart marker), and Pillow has read every segment up to the
#: first scan when it opens the file: bytes that end with it were not cut short.
_JPEG_END = b"\xff\xd9"


def _decode_jpeg_opencv(data: bytes, width: int, height: int, *, gray: bool) -> np.ndarray:
    """A complete gray or YCbCr JPEG (ending with :data:`_JPEG_END`), as stored (not
    oriented), gray or RGB.

    OpenCV's decoder (libjpeg-turbo, as Pillow's) gives the same pixels as Pillow's
    ``load()`` in about two thirds of the time at 1 MP (3.6-3.9 ms against 5.4-6.9),
    most of the difference being Pillow's copy out of its own image memory. It does not
    report data that ends early, so it only decodes bytes that end with the end-of-image
    marker; any other JPEG (cut short, trailing bytes, CMYK) goes to Pillow, which raises
    on truncation.
    """
    flags = cv2.IMREAD_IGNORE_ORIENTATION | (cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    pixels = _imdecode(data, "jpeg", width, height, flags)
    return pixels if gray else cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)


def _decode_tifffile(data: bytes, width: int, height: int) -> tuple[np.ndarray, str]:
    """The first page of a 16-bit colour TIFF, as stored (tifffile ignores orientation)."""
    import tifffile  # here: about 0.1 s to import, for these files only

    with tifffile.TiffFile(io.BytesIO(data)) as tif:
        page = tif.pages.first
        pixels = page.asarray()
        if page.planarconfig == tifffile.PLANARCONFIG.SEPARATE:
            pixels = np.moveaxis(pixels, 0, -1)
    _check_decoded(pixels, width, height)
    if pixels.dtype != np.uint16:
        raise UnsupportedImageError(f"unsupported sample type {pixels.dtype}")
    channels = pixels.shape[2]
    if channels == 2:  # gray + alpha
        gray, alpha = pixels[:, :, 0], pixels[:, :, 1]
        return np.dstack([gray, gray, gray, alpha]), "LA;16"
    if channels in (3, 4):
        return pixels, ("RGB;16", "RGBA;16")[channels - 3]
    raise UnsupportedImageError(f"unsupported number of channels: {channels}")


def _check_decoded(pixels: np.ndarray, width: int, height: int) -> None:
    if pixels.shape[:2] != (height, width):
        raise CorruptImageError(
            f"decoded size {pixels.shape[1]} x {pixels.shape[0]} differs from the header's "
            f"{width} x {height}"
        )


_GRAY16_MODES = ("I;16", "I;16L", "I;16B", "I;16N")
_ALPHA_MODES = ("RGBA", "LA", "PA", "RGBa", "La")


def _pillow_pixels(im: Image.Image) -> np.ndarray:
    mode = im.mode
    if mode in _GRAY16_MODES:
        return np.asarray(im).astype(np.uint16, copy=False)  # native byte order
    if mode == "I":  # 32-bit integers (older Pillow reads 16-bit gray PNG this way)
        values = np.asarray(im)
        if values.size and (values.min() < 0 or values.max() > 65535):
            raise UnsupportedImageError("unsupported 32-bit integer samples")
        return values.astype(np.uint16)
    if mode == "F":
        raise UnsupportedImageError("unsupported floating-point samples")
    transparent = im.info.get("transparency") is not None
    if mode in _ALPHA_MODES or (transparent and mode in ("P", "L", "RGB", "1")):
        target = "RGBA"
    elif mode in ("L", "1"):
        target = "L"
    else:  # RGB, P, CMYK, YCbCr, RGBX, LAB, HSV ...
        target = "RGB"
    if mode != target:
        try:
            im = im.convert(target)
        except ValueError as exc:
            raise UnsupportedImageError(f"unsupported image mode {mode}: {exc}") from exc
    return np.asarray(im)


def _png_exif(data: bytes) -> Image.Exif:
    """The EXIF of a PNG's eXIf chunk, found by walking the chunks (no decoding)."""
    exif = Image.Exif()
    pos, n = 8, len(data)
    while pos + 8 <= n:
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        if ctype == b"eXIf":
            payload = data[pos + 8 : pos + 8 + length]
            with contextlib.suppress(Exception):
                exif.load(payload if payload.startswith(b"Exif") else b"Exif\x00\x00" + payload)
            break
        if ctype == b"IEND":
            break
        pos += 12 + length
    return exif


def _orientation(exif: Image.Exif) -> int:
    try:
        value = int(exif.get(_ORIENTATION_TAG, 1))
    except Exception:  # unreadable EXIF: show the image as stored
        return 1
    return value if 1 <= value <= 8 else 1


def _orient(pixels: np.ndarray, orientation: int) -> np.ndarray:
    """Apply an EXIF orientation (views only; same as Pillow's ``exif_transpose``)."""
    if orientation == 2:
        return pixels[:, ::-1]
    if orientation == 3:
        return pixels[::-1, ::-1]
    if orientation == 4:
        return pixels[::-1]
    if orientation == 5:
        return pixels.swapaxes(0, 1)
    if orientation == 6:
        return np.rot90(pixels, -1)
    if orientation == 7:
        return pixels[::-1, ::-1].swapaxes(0, 1)
    if orientation == 8:
        return np.rot90(pixels, 1)
    return pixels


# --------------------------------------------------------------------------------------
# encoding


def _validated_image(image: object) -> np.ndarray:
    # The library's image policy, widened for encoding: 1 x 1 and any floating dtype,
    # whose values are scaled by 255 and so must lie in [0, 1].
    return check_image(image, min_size=1, any_float=True, unit_range=True)  # type: ignore[arg-type]


def _validated_quality(quality: object, fmt: str) -> int | None:
    if fmt not in _DEFAULT_QUALITY:
        if quality is not None:
            raise ValueError(f"quality applies to jpeg and webp only, not to format {fmt!r}")
        return None
    if quality is None:
        return _DEFAULT_QUALITY[fmt]
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)):
        raise ValueError(f"quality must be an integer from 1 to 100, got {quality!r}")
    if not 1 <= quality <= 100:
        raise ValueError(f"quality must be from 1 to 100, got {quality}")
    return int(quality)


def _float_to_uint8(pixels: np.ndarray) -> np.ndarray:
    return np.rint(pixels.astype(np.float64) * 255.0).astype(np.uint8)


def _uint16_to_uint8(pixels: np.ndarray) -> np.ndarray:
    return ((pixels.astype(np.uint32) + 128) // 257).astype(np.uint8)


def _composite_on_white(rgba: np.ndarray) -> np.ndarray:
    rgb = rgba[:, :, :3].astype(np.uint32)
    alpha = rgba[:, :, 3:].astype(np.uint32)
    out = (rgb * alpha + 255 * (255 - alpha) + 127) // 255
    return out.astype(np.uint8)


def _encode_cv2(pixels: np.ndarray, fmt: str, quality: int | None) -> bytes:
    pixels = np.ascontiguousarray(pixels)
    if pixels.ndim == 3:
        # RGB(A) -> BGR(A) by OpenCV: numpy's pixels[:, :, [2, 1, 0]] took 7 ms at 1 MP,
        # more than the JPEG encoding itself (3.5 ms); the same bytes in 0.25 ms.
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR if pixels.shape[2] == 3
                              else cv2.COLOR_RGBA2BGRA)
    params: list[int] = []
    if fmt == "jpeg":
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality or 0)]
    elif fmt == "webp":
        params = [cv2.IMWRITE_WEBP_QUALITY, int(quality or 0)]
    elif fmt == "png":
        params = [cv2.IMWRITE_PNG_COMPRESSION, _PNG_COMPRESSION]
    ext = {"jpeg": ".jpg", "png": ".png", "webp": ".webp", "tiff": ".tiff", "bmp": ".bmp"}[fmt]
    try:
        ok, buf = cv2.imencode(ext, pixels, params)
    except cv2.error as exc:
        raise ValueError(f"image cannot be encoded as {fmt}: {exc}") from exc
    if not ok:
        raise ValueError(f"image cannot be encoded as {fmt}")
    return buf.tobytes()


def _encode_tiff_pillow(pixels: np.ndarray) -> bytes:
    """uint8 gray / RGB / RGBA and uint16 gray, which Pillow writes with ExtraSamples."""
    if pixels.dtype == np.uint16:
        pixels = pixels.astype("<u2", copy=False)
    im = Image.fromarray(np.ascontiguousarray(pixels))  # L, RGB, RGBA or I;16
    out = io.BytesIO()
    im.save(out, format="TIFF", compression="tiff_lzw")
    return out.getvalue()


# --------------------------------------------------------------------------------------
# files


def write_bytes_atomically(path: str | os.PathLike[str], payload: bytes) -> None:
    """Write a file whole or not at all: a temporary file beside it, then a rename.

    The temporary file is ``.NAME.XXXXXXXXXXXX.tmp`` in the target's folder; it is
    fsynced, renamed over ``path``, and the folder fsynced so that the rename is durable.
    On any error or interruption the temporary file is removed.

    Parameters
    ----------
    path : str or path-like
        The file to write; its folder must exist.
    payload : bytes
        The file's content.

    Raises
    ------
    OSError
        The file cannot be written.
    """
    target = Path(path)
    directory = target.parent
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = directory / f".{target.name[:200]}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_directory(directory)


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable (POSIX); best effort where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)
