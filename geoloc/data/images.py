"""Reading images from disk, and checking them cheaply without decoding.

Conventions: decoded images are ``uint8`` arrays ``(H, W, 3)`` in RGB order (OpenCV reads
BGR; the swap happens here and nowhere else). Sizes are ``(width, height)``.

Which function to use:

- decode one image for training or statistics: :func:`read_image`; a 16-bit depth map:
  :func:`read_depth16`
- validate a file fast (header size plus end-of-file marker, no decoding): :func:`check_image`;
  every image of a dataset, and that they share one size: :func:`check_same_size` (a PNG costs
  two small reads, so a whole scene is checked when it is opened for training or evaluation)

A PNG or JPEG is complete when its chunks (PNG) or segments and scans (JPEG) reach its end
marker; bytes after the marker (the video of a phone's "motion photo", another tool's trailer)
are allowed, and a file that ends before its marker is refused as truncated, even where OpenCV
would decode its first rows.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from geoloc.data.errors import DatasetError

__all__ = [
    "check_image",
    "check_same_size",
    "read_depth16",
    "read_image",
    "read_raw_image",
    "short_side_size",
]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
_JPEG_START = b"\xff\xd8"
_JPEG_END = b"\xff\xd9"
# JPEG start-of-frame markers carry the size (all SOFn except DHT, JPG and DAC).
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def short_side_size(width: int, height: int, size: int) -> tuple[int, int]:
    """``(width, height)`` after scaling so the shorter side is ``size`` (the longer one truncated).

    The same rule as ``kornia.geometry.transform.resize(..., side="short")``.
    """
    if width <= height:
        return size, int(height * size / width)
    return int(width * size / height), size


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        if path.is_symlink():
            target = os.readlink(path)
            raise DatasetError(path, f"a link to {target}, which does not exist") from None
        raise DatasetError(path, "image file is missing") from None
    except OSError as err:
        raise DatasetError(path, f"cannot read image: {err.strerror or err}") from None


def _ends_complete(data: bytes) -> bool:
    """Whether a PNG or JPEG's last bytes ``data`` hold its end marker (the common case)."""
    if data.startswith(_PNG_SIGNATURE):
        return data.endswith(_PNG_END)
    return _JPEG_END in data[-64:]


def _png_complete(data: bytes) -> bool:
    """Whether the chunks of a PNG reach its IEND chunk (bytes after it are another tool's)."""
    pos = len(_PNG_SIGNATURE)
    while pos + 8 <= len(data):
        length = struct.unpack(">I", data[pos : pos + 4])[0]
        if data[pos + 4 : pos + 8] == b"IEND":
            return True
        pos += 12 + length
    return False


def _jpeg_complete(data: bytes) -> bool:
    """Whether a JPEG's segments and scans reach its end-of-image marker. Segments are skipped
    by their length (an embedded thumbnail's marker is not the image's end); entropy-coded data
    holds no marker (0xFF is followed by 0x00 there, or by a restart marker)."""
    pos = 2
    while pos + 2 <= len(data):
        if data[pos] != 0xFF:
            return True  # not a marker where one belongs: damage the decoder judges
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0xD9:
            return True
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        if pos + 4 > len(data):
            return False
        pos += 2 + struct.unpack(">H", data[pos + 2 : pos + 4])[0]
        if marker == 0xDA:  # start of scan: the entropy-coded data runs to the next marker
            while True:
                pos = data.find(b"\xff", pos)
                if pos < 0 or pos + 1 >= len(data):
                    return False
                following = data[pos + 1]
                if following != 0x00 and not 0xD0 <= following <= 0xD7:
                    break
                pos += 2
    return False


def _check_complete(path: Path, data: bytes) -> None:
    """``DatasetError`` if a PNG or JPEG file is cut short: its chunks or segments end before
    its end marker. Bytes after the marker (a phone's "motion photo" video) are allowed."""
    if data.startswith(_PNG_SIGNATURE):
        if not _png_complete(data):
            raise DatasetError(path, "truncated PNG image (the file ends before its IEND chunk)")
    elif data.startswith(_JPEG_START):
        if not _jpeg_complete(data):
            raise DatasetError(path, "truncated JPEG image (the file ends before its end marker)")


def _decode(path: Path, flags: int) -> np.ndarray:
    data = _read_bytes(path)
    if not data:
        raise DatasetError(path, "image file is empty")
    _check_complete(path, data)
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if image is None:
        raise DatasetError(path, "image cannot be decoded (not an image or corrupt)")
    return image


def read_image(path: Path) -> np.ndarray:
    """Decode a colour (or grey, replicated) image as ``uint8 (H, W, 3)`` RGB."""
    image = _decode(path, cv2.IMREAD_COLOR)
    if image.dtype != np.uint8:
        raise DatasetError(path, f"expected an 8-bit image, got {image.dtype}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _single_channel(path: Path, dtype: type, what: str) -> np.ndarray:
    image = _decode(path, cv2.IMREAD_UNCHANGED)
    if image.ndim != 2 or image.dtype != dtype:
        raise DatasetError(
            path, f"expected a single-channel {what}, got shape {image.shape} {image.dtype}"
        )
    return image


def read_depth16(path: Path) -> np.ndarray:
    """Decode a 16-bit single-channel depth image unchanged (``uint16 (H, W)``)."""
    return _single_channel(path, np.uint16, "16-bit depth image")


def read_raw_image(path: Path) -> np.ndarray:
    """Decode a single-channel 8-bit image unchanged (RobotCar's raw Bayer mosaics)."""
    return _single_channel(path, np.uint8, "8-bit raw image")


def _png_size(path: Path, head: bytes) -> tuple[int, int]:
    if len(head) < 24 or head[12:16] != b"IHDR":
        raise DatasetError(path, "corrupt PNG header (no IHDR chunk)")
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def _jpeg_size(path: Path, data: bytes) -> tuple[int, int]:
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            raise DatasetError(path, f"corrupt JPEG header (no marker at byte {i})")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if marker in _JPEG_SOF:
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(width), int(height)
        i += 2 + length
    raise DatasetError(path, "corrupt JPEG header (no frame size found)")


def _head_and_tail(path: Path, head_bytes: int, tail_bytes: int = 64) -> tuple[bytes, bytes]:
    try:
        with path.open("rb") as f:
            head = f.read(head_bytes)
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - tail_bytes))
            tail = f.read()
    except FileNotFoundError:
        raise DatasetError(path, "image file is missing") from None
    except OSError as err:
        raise DatasetError(path, f"cannot read image: {err.strerror or err}") from None
    return head, tail


def check_image(path: Path) -> tuple[int, int]:
    """``(width, height)`` of a PNG or JPEG from its header, after checking the file is complete.

    Reads the first 32 bytes (a JPEG: up to 64 KiB, to find its frame header) and the last 64;
    other formats are decoded in full.
    Raises :class:`DatasetError` naming the file for a missing, empty, truncated or
    undecodable image. (A PNG whose middle is damaged passes; :func:`read_image` catches it.)
    """
    if path.suffix.lower() not in {".png", ".jpg", ".jpeg"}:
        image = _decode(path, cv2.IMREAD_UNCHANGED)
        return int(image.shape[1]), int(image.shape[0])
    head, tail = _head_and_tail(path, 32)
    if not head:
        raise DatasetError(path, "image file is empty")
    if head.startswith((_PNG_SIGNATURE, _JPEG_START)) and not _ends_complete(head[:8] + tail):
        # bytes after the end marker, or a file cut short: read it all to tell which
        _check_complete(path, _read_bytes(path))
    if head.startswith(_PNG_SIGNATURE):
        return _png_size(path, head[:24])
    if head.startswith(_JPEG_START):
        head, _ = _head_and_tail(path, 65536)
        try:
            return _jpeg_size(path, head)
        except DatasetError:
            # The frame header can sit behind more than 64 KiB of metadata: read it all.
            return _jpeg_size(path, _read_bytes(path))
    raise DatasetError(path, "not a PNG or JPEG file (bad signature)")


def check_same_size(paths: Iterable[Path]) -> tuple[int, int] | None:
    """:func:`check_image` on every path, and their common ``(width, height)`` (``None`` for none).

    :class:`DatasetError` naming the first image of another size and one of the common size.
    """
    size: tuple[int, int] | None = None
    first: Path | None = None
    for path in paths:
        wh = check_image(path)
        if size is None:
            size, first = wh, path
        elif wh != size:
            raise DatasetError(path, f"image is {wh[0]}x{wh[1]} but {first} is {size[0]}x{size[1]}")
    return size
