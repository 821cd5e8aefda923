"""Image and file I/O of stacks and outputs: atomic writes, and images read within a pixel budget
(headers first) and written by their suffix (RGB inside MODAR, BGR on disk)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from .headers import DEFAULT_MAX_PIXELS, check_budget, image_header, max_file_bytes
from .png import encode_png
from .stackmeta import StackError

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "write_npy",
    "read_image",
    "write_image",
    "encode_image",
    "IMAGE_SUFFIXES",
]

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> None:
    """Write a file through a temporary sibling and a rename (no torn files): ``write(fh)`` fills
    the open temporary file, so a large array goes to disk without a copy in memory.

    The file gets the usual permissions (0666 less the umask), not mkstemp's private 0600.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    atomic_write(path, lambda fh: fh.write(data))


def write_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """An array as ``.npy``, atomically, straight from the array to the file (no copy)."""
    atomic_write(path, lambda fh: np.save(fh, np.asarray(array), allow_pickle=False))


def read_image(
    path: str | os.PathLike,
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    expect_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """Read a PNG / TIFF / JPEG / BMP as H×W (gray) or H×W×3 (RGB), 8- or 16-bit, unchanged otherwise.

    The header is read first: a file of another format, above ``max_pixels`` pixels, or (with
    ``expect_size``, (height, width)) of another size is refused before a pixel is decoded.
    Alpha is dropped. Raises :class:`StackError` naming the file for every problem.
    """
    path = Path(path)
    if not path.is_file():
        raise StackError(f"{path}: image file not found")
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > max_file_bytes(max_pixels):
                raise StackError(
                    f"{path}: {size / 1e6:.0f} MB is larger than any image within the limit of "
                    f"{max_pixels / 1e6:g} megapixels (raise it with --max-megapixels if the file is genuine)"
                )
            data = fh.read()
    except OSError as exc:
        raise StackError(f"{path}: cannot read ({exc.strerror or exc})") from None
    header = image_header(data, where=str(path), error=StackError)
    check_budget(
        header.width, header.height, max_pixels=max_pixels, where=str(path), error=StackError
    )
    if expect_size is not None and (header.height, header.width) != tuple(expect_size):
        h, w = expect_size
        raise StackError(
            f"{path}: frame is {header.width}×{header.height} but the stack's frames are {w}×{h}"
        )
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise StackError(
            f"{path}: OpenCV cannot decode this {header.format.upper()} ({str(exc).strip().splitlines()[-1]})"
        ) from None
    if image is None:
        raise StackError(f"{path}: not a readable PNG/TIFF/JPEG/BMP image")
    if image.shape[:2] != (header.height, header.width):
        raise StackError(
            f"{path}: decodes to {image.shape[1]}×{image.shape[0]} but its header says "
            f"{header.width}×{header.height}"
        )
    if image.dtype not in (np.uint8, np.uint16):
        raise StackError(f"{path}: unsupported pixel type {image.dtype} (expected 8- or 16-bit)")
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        elif image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB, dst=image)  # in place: no second frame
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        else:
            raise StackError(f"{path}: unsupported channel count {image.shape[2]}")
    return np.ascontiguousarray(image)


def write_image(path: str | os.PathLike, image: np.ndarray, *, jpeg_quality: int = 95) -> None:
    """Write an RGB or gray uint8/uint16 image atomically; the format follows the suffix."""
    atomic_write_bytes(path, encode_image(path, image, jpeg_quality=jpeg_quality))


def encode_image(path: str | os.PathLike, image: np.ndarray, *, jpeg_quality: int = 95) -> bytes:
    """The bytes :func:`write_image` writes to ``path`` (its suffix names the format), so that an
    image can be encoded before its file may be written (``modar depth``: the composite, while
    the depth map is computed)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(
            f"{path}: unsupported image suffix {suffix!r} (use one of {', '.join(IMAGE_SUFFIXES)})"
        )
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"{path}: images are written as uint8 or uint16, got {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"{path}: expected H×W or H×W×3, got shape {image.shape}")
    if image.size == 0:
        raise ValueError(f"{path}: an empty image ({image.shape}) has no pixels to write")
    if suffix == ".png" and (image.ndim == 2 or image.dtype == np.uint8):
        # Chosen for speed: MODAR's own encoder (modar.png: ISA-L's deflate after the "up"
        # filter), 3.5x OpenCV's zlib level 1 with run-length matching on the 3 MP composite.
        return encode_png(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    params: list[int] = []
    if suffix in (".jpg", ".jpeg"):
        if image.dtype != np.uint8:
            raise ValueError(f"{path}: JPEG holds 8-bit images only")
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    ok, buf = cv2.imencode(suffix, image, params)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode the image")
    return buf.tobytes()


# --------------------------------------------------------------------------- metadata blocks
