"""Reading line images from disk: 8/16-bit grey or colour PNG and TIFF.

SYNOPSIS::

    from calib.line_image import load_line_image, read_line_image
    img = load_line_image("out/render/cam1_t00.png", saturation_level=4095)
    img.pixels, img.saturated                                # (rows, width) float64, bool
    pixels = read_line_image("out/render/cam1_t00.png")      # just the pixels, DN

File formats, grey conversion and the saturation level: ``docs/detection.md``
("Reading an image"); pixel convention and units: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import ImageError

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*")
_BGR_TO_GRAY = np.array([0.114, 0.587, 0.299])       # ITU-R BT.601 luma, OpenCV's BGR order


@dataclass(frozen=True)
class LineImage:
    """A line image as read from disk.

    Attributes
    ----------
    pixels : ndarray, shape (rows, width), float64
        Grey values in DN (colour images converted with BT.601 luma weights).
    saturated : ndarray, shape (rows, width), bool
        Pixels at or above ``saturation_level`` (in any colour channel).
    bit_depth : int
        Bits per sample of the file, 8 or 16.
    saturation_level : float
        Value at which the sensor clips, DN.
    path : str
    """

    pixels: np.ndarray
    saturated: np.ndarray
    bit_depth: int
    saturation_level: float
    path: str = "<array>"


def _check_png_chunks(data: bytes, name: str) -> None:
    # walk the chunks first: a clear message, and libpng never prints its own to stderr
    pos = len(_PNG_MAGIC)
    while True:
        if pos + 12 > len(data):
            raise ImageError(f"{name}: truncated PNG (no IEND chunk)")
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > len(data):
            raise ImageError(f"{name}: truncated PNG (chunk {kind!r} runs past the end)")
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(data[pos + 4:end - 4]) != crc:
            raise ImageError(f"{name}: corrupt PNG (bad checksum in chunk {kind!r})")
        if kind == b"IEND":
            return
        pos = end


def load_line_image(path, saturation_level: float | None = None) -> LineImage:
    """Read an 8- or 16-bit grey or colour PNG or TIFF line image (one row or more).

    Parameters
    ----------
    path : str or Path
    saturation_level : float, optional
        Clipping level in DN. Default ``2**bit_depth - 1``; a 12-bit sensor stored in
        a 16-bit file needs 4095 here.

    Raises
    ------
    ImageError
        Missing, empty, non-image, corrupt or truncated file, or an unsupported sample type.
    """
    name = str(path)
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{name}: no such image file")
    data = p.read_bytes()
    if not data:
        raise ImageError(f"{name}: empty file")
    if data.startswith(_PNG_MAGIC):
        _check_png_chunks(data, name)
    elif data[:4] not in _TIFF_MAGIC:
        raise ImageError(f"{name}: not a PNG or TIFF file")
    level_before = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # our message suffices
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    finally:
        cv2.utils.logging.setLogLevel(level_before)
    if img is None or img.size == 0:
        raise ImageError(f"{name}: cannot decode the image (corrupt or truncated file?)")
    if img.dtype == np.uint8:
        bits = 8
    elif img.dtype == np.uint16:
        bits = 16
    else:
        raise ImageError(f"{name}: unsupported sample type {img.dtype}; need 8- or 16-bit")
    level = float(2**bits - 1) if saturation_level is None else float(saturation_level)
    if not (math.isfinite(level) and level > 0):
        raise ImageError(f"{name}: saturation level must be a positive number, got {level}")
    if img.ndim == 3:
        if img.shape[2] in (1, 2):                   # grey (+ alpha)
            clipped = img[:, :, 0] >= level
            img = img[:, :, 0].astype(np.float64)
        elif img.shape[2] in (3, 4):                 # BGR (+ alpha): luma; clipped: any channel
            clipped = (img[:, :, :3] >= level).any(axis=2)
            img = img[:, :, :3].astype(np.float64) @ _BGR_TO_GRAY
        else:
            raise ImageError(f"{name}: unsupported number of channels {img.shape[2]}")
    else:
        clipped = img >= level
        img = img.astype(np.float64)
    if img.shape[1] < 3:
        raise ImageError(f"{name}: image is {img.shape[1]} px wide; need at least 3")
    return LineImage(img, clipped, bits, level, name)


def read_line_image(path) -> np.ndarray:
    """Pixels of :func:`load_line_image`, shape (rows, width), float64, DN."""
    return load_line_image(path).pixels
