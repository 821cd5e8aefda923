"""PNG encoding for MODAR's outputs: the "up" filter in NumPy, the deflate by ISA-L.

OpenCV's encoder spends its time in zlib's deflate. ISA-L's (the ``isal`` package) deflates the
same filtered rows ~3.5x faster at its level 1, and smaller: on the 3 MP pcb composite 36 ms and
5.64 MB against 132 ms and 5.96 MB (OpenCV, zlib level 1, run-length strategy). Without ``isal``
(a platform with no wheel) the standard library's zlib does the deflate, at OpenCV's speed.

The files are plain PNG (ISO/IEC 15948): 8-bit gray, RGB or palette indices, or 16-bit gray,
one IDAT chunk, every row "up"-filtered (the first against a row of zeros), no interlacing.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

try:  # ISA-L's deflate, zlib-compatible streams
    from isal import isal_zlib as _deflater
except ImportError:  # pragma: no cover - a platform without the wheel
    _deflater = zlib

#: The deflate level (ISA-L's 1 compresses better than its 0 at the same speed).
_LEVEL = 1

__all__ = ["encode_png", "DEFLATE"]

#: Which deflate this process uses: ``"isal"`` or ``"zlib"``.
DEFLATE = "zlib" if _deflater is zlib else "isal"

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_UP = 2
_COLOUR_TYPE = {1: 0, 3: 2}  # channels → PNG colour type (gray, truecolour)
_INDEXED = 3  # the colour type of palette indices


#: Rows filtered and deflated at a time: the filtered copy is a block, not the image.
BLOCK_ROWS = 64


def _chunk_head(kind: bytes, length: int) -> bytes:
    return struct.pack(">I", length) + kind


def _crc(crc: int) -> bytes:
    return struct.pack(">I", crc & 0xFFFFFFFF)


def _up_filtered(rows: np.ndarray, above: np.ndarray | None, out: np.ndarray) -> np.ndarray:
    """``rows``' filter bytes and bytes minus the row above's (``above``: the row before the
    block, None at the top: zeros), into ``out`` (rows × (1 + row bytes) uint8)."""
    out[:, 0] = _FILTER_UP
    if above is None:
        out[0, 1:] = rows[0]
    else:
        np.subtract(rows[0], above, out=out[0, 1:])
    np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])  # modulo 256, as the filter is defined
    return out


def _idat(rows: np.ndarray, deflater) -> list[bytes]:
    """The image data's zlib stream, deflated block by block."""
    z = deflater.compressobj(_LEVEL)
    parts = []
    buf = np.empty((min(BLOCK_ROWS, rows.shape[0]), rows.shape[1] + 1), np.uint8)
    for y in range(0, rows.shape[0], BLOCK_ROWS):
        block = rows[y : y + BLOCK_ROWS]
        above = rows[y - 1] if y else None
        parts.append(z.compress(_up_filtered(block, above, buf[: block.shape[0]]).data))
    parts.append(z.flush())
    return parts


def encode_png(image: np.ndarray, deflater=None, *, palette: np.ndarray | None = None) -> bytes:
    """The PNG bytes of an H×W (gray) or H×W×3 (RGB, in that order) uint8 or uint16 image
    (uint16: gray only, as MODAR writes its depth maps). ``deflater``: a module with zlib's
    ``compressobj(level)`` (default: ISA-L's where installed). ``palette``: N×3 uint8 RGB
    (N ≤ 256) — ``image`` is then H×W uint8 indices into it, an indexed-colour PNG that decodes
    to the palette's colours (a colour-mapped picture in a third of the bytes)."""
    image = np.asarray(image)
    plte = b""
    if palette is not None:
        palette = np.asarray(palette)
        if palette.dtype != np.uint8 or palette.ndim != 2 or palette.shape[1] != 3:
            raise ValueError(
                f"encode_png: the palette must be N×3 uint8, got {palette.dtype} {palette.shape}"
            )
        if not 1 <= palette.shape[0] <= 256:
            raise ValueError(f"encode_png: a palette holds 1 … 256 colours, got {palette.shape[0]}")
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(
                f"encode_png: palette indices must be H×W uint8, got {image.dtype} {image.shape}"
            )
        if image.size and int(image.max()) >= palette.shape[0]:
            raise ValueError(
                f"encode_png: index {int(image.max())} is past the palette's {palette.shape[0]} colours"
            )
        plte = np.ascontiguousarray(palette).tobytes()
    channels = 1 if image.ndim == 2 else (image.shape[2] if image.ndim == 3 else 0)
    if channels not in _COLOUR_TYPE or image.dtype not in (np.uint8, np.uint16):
        raise ValueError(
            f"encode_png: expected an H×W or H×W×3 uint8/uint16 image, got {image.dtype} {image.shape}"
        )
    if image.dtype == np.uint16 and channels != 1:
        raise ValueError("encode_png: 16-bit images are written as gray only")
    h, w = image.shape[:2]
    if h < 1 or w < 1:
        raise ValueError(f"encode_png: empty image {image.shape}")
    samples = image.astype(">u2", copy=False) if image.dtype == np.uint16 else image
    rows = np.ascontiguousarray(samples).view(np.uint8).reshape(h, -1)
    colour_type = _INDEXED if plte else _COLOUR_TYPE[channels]
    ihdr = struct.pack(">IIBBBBB", w, h, 8 * image.dtype.itemsize, colour_type, 0, 0, 0)
    idat = _idat(rows, deflater or _deflater)
    crc = zlib.crc32(b"IDAT")
    for part in idat:
        crc = zlib.crc32(part, crc)
    palette_chunk = [_chunk_head(b"PLTE", len(plte)), plte, _crc(zlib.crc32(b"PLTE" + plte))]
    return b"".join(
        [
            _SIGNATURE,
            *(_chunk_head(b"IHDR", len(ihdr)), ihdr, _crc(zlib.crc32(b"IHDR" + ihdr))),
            *(palette_chunk if plte else []),
            *(_chunk_head(b"IDAT", sum(len(p) for p in idat)), *idat, _crc(crc)),
            *(_chunk_head(b"IEND", 0), _crc(zlib.crc32(b"IEND"))),
        ]
    )
