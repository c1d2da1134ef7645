"""Still images: read and write RGB uint8 arrays, and get an image's size from its header."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from .._atomic import atomic_output
from ..errors import MediaError

__all__ = ["IMAGE_SUFFIXES", "image_size", "read_image", "write_image"]

#: Suffixes treated as still images (folders of frames, ``read_image``).
IMAGE_SUFFIXES: tuple[str, ...] = (
    ".jpg", ".jpeg", ".png", ".ppm", ".pgm", ".pnm", ".bmp", ".tif", ".tiff", ".webp",
)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as RGB.

    Parameters
    ----------
    path
        Any format OpenCV decodes (JPEG, PNG, PPM, BMP, TIFF, ...). Grey images are expanded to
        three channels, alpha is dropped, 16-bit images are scaled to 8 bits.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` uint8 RGB, C-contiguous.

    Raises
    ------
    MediaError
        The file is missing or cannot be decoded (the message names it).
    """
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)  # not cv2.imread: it fails on non-ASCII paths
    except FileNotFoundError:
        raise MediaError(f"image {path}: no such file") from None
    except OSError as exc:
        raise MediaError(f"image {path}: cannot be read ({exc.strerror or exc})") from None
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise MediaError(f"image {path}: not a readable image (empty, corrupt or unknown format)")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def write_image(path: str | os.PathLike, rgb: np.ndarray, *, quality: int = 95) -> None:
    """Write an RGB (or grey) uint8 image, atomically; the format comes from the suffix.

    Parameters
    ----------
    path
        Destination, e.g. ``.png`` (lossless) or ``.jpg``.
    rgb
        ``(H, W, 3)`` RGB or ``(H, W)`` grey, uint8.
    quality
        JPEG quality (1-100); ignored by other formats.

    Raises
    ------
    MediaError
        Unknown suffix, unsuitable array, or the file cannot be written.
    """
    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or not (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
        raise MediaError(f"image {path}: expected (H, W, 3) or (H, W) uint8, got "
                         f"{rgb.shape} {rgb.dtype}")
    bgr = rgb if rgb.ndim == 2 else rgb[:, :, ::-1]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if path.suffix.lower() in (
        ".jpg", ".jpeg") else []
    try:
        ok, buf = cv2.imencode(path.suffix, np.ascontiguousarray(bgr), params)
    except cv2.error:
        ok = False
    if not ok:
        raise MediaError(f"image {path}: cannot encode an image with suffix {path.suffix!r}")
    try:
        with atomic_output(path) as tmp:
            buf.tofile(tmp)
    except OSError as exc:
        raise MediaError(f"image {path}: cannot be written ({exc.strerror or exc})") from None


def _png_size(head: bytes) -> tuple[int, int] | None:
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    return None


def _jpeg_size(f) -> tuple[int, int] | None:
    f.seek(2)
    while True:
        byte = f.read(1)
        while byte and byte != b"\xff":
            byte = f.read(1)
        while byte == b"\xff":  # markers may be padded with extra 0xFF bytes
            byte = f.read(1)
        if not byte:
            return None
        marker = byte[0]
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # no length field
            continue
        seg = f.read(2)
        if len(seg) < 2:
            return None
        length = struct.unpack(">H", seg)[0]
        # SOF0..SOF15 hold the frame size, except DHT (C4), JPG (C8) and DAC (CC).
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            sof = f.read(5)
            if len(sof) < 5:
                return None
            height, width = struct.unpack(">HH", sof[1:5])
            return (width, height) if width and height else None
        f.seek(length - 2, os.SEEK_CUR)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """Return an image's ``(width, height)``, from the PNG/JPEG header where possible.

    Other formats (and headers this does not understand) are decoded with OpenCV.

    Raises
    ------
    MediaError
        The file is missing or not an image.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(32)
            size = _png_size(head)
            if size is None and head[:2] == b"\xff\xd8":
                size = _jpeg_size(f)
    except FileNotFoundError:
        raise MediaError(f"image {path}: no such file") from None
    except OSError as exc:
        raise MediaError(f"image {path}: cannot be read ({exc.strerror or exc})") from None
    if size is not None:
        return int(size[0]), int(size[1])
    height, width = read_image(path).shape[:2]
    return width, height
