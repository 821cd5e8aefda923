"""MODAR's PNG encoder: standard files that OpenCV (libpng) decodes to the same pixels."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from modar.imageio import encode_image, read_image, write_image
from modar.png import DEFLATE, encode_png

SHAPES = [(1, 1), (1, 7), (9, 1), (37, 53), (130, 11)]  # the last: three blocks of rows


def _decoded(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None, "libpng refused the file"
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i : i + 4])
        kind, body = data[i + 4 : i + 8], data[i + 8 : i + 8 + n]
        (crc,) = struct.unpack(">I", data[i + 8 + n : i + 12 + n])
        assert crc == zlib.crc32(kind + body), kind
        out.append((kind, body))
        i += 12 + n
    return out


@pytest.mark.parametrize("deflater", [None, zlib], ids=["default", "zlib"])
@pytest.mark.parametrize("shape", SHAPES, ids=str)
@pytest.mark.parametrize("kind", ["gray8", "rgb8", "gray16"])
def test_encoded_pngs_decode_to_the_same_pixels(kind, shape, deflater):
    rng = np.random.default_rng(len(kind) + shape[0] * 100 + shape[1])
    if kind == "rgb8":
        image = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    elif kind == "gray8":
        image = rng.integers(0, 256, shape, dtype=np.uint8)
    else:
        image = rng.integers(0, 65536, shape, dtype=np.uint16)
    data = encode_png(image, deflater)
    back = _decoded(data)
    assert back.dtype == image.dtype and np.array_equal(back, image)
    kinds = [k for k, _ in _chunks(data)]
    assert kinds == [b"IHDR", b"IDAT", b"IEND"]


@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_an_indexed_png_decodes_to_its_palette_colours(shape):
    rng = np.random.default_rng(shape[0] * 7 + shape[1])
    palette = rng.integers(0, 256, (200, 3), dtype=np.uint8)
    index = rng.integers(0, 200, shape, dtype=np.uint8)
    data = encode_png(index, palette=palette)
    assert [k for k, _ in _chunks(data)] == [b"IHDR", b"PLTE", b"IDAT", b"IEND"]
    assert _chunks(data)[0][1][9] == 3  # colour type: palette indices
    assert np.array_equal(_decoded(data), palette[index])


def test_a_palette_is_checked():
    index = np.zeros((4, 5), np.uint8)
    with pytest.raises(ValueError, match="N×3 uint8"):
        encode_png(index, palette=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="1 … 256 colours"):
        encode_png(index, palette=np.zeros((257, 3), np.uint8))
    with pytest.raises(ValueError, match="H×W uint8"):
        encode_png(np.zeros((4, 5, 3), np.uint8), palette=np.zeros((4, 3), np.uint8))
    with pytest.raises(ValueError, match="index 9 is past the palette's 4 colours"):
        encode_png(index + 9, palette=np.zeros((4, 3), np.uint8))


def test_the_project_writer_uses_it_and_the_reader_reads_it(tmp_path):
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    depth = rng.integers(0, 65536, (20, 30), dtype=np.uint16)
    assert encode_image("x.png", rgb) == encode_png(rgb)
    write_image(tmp_path / "rgb.png", rgb)
    write_image(tmp_path / "depth.png", depth)
    assert np.array_equal(read_image(tmp_path / "rgb.png"), rgb)
    assert np.array_equal(read_image(tmp_path / "depth.png"), depth)
    # 16-bit colour stays with OpenCV's encoder (MODAR writes no such image, a caller may)
    rgb16 = rng.integers(0, 65536, (5, 6, 3), dtype=np.uint16)
    assert np.array_equal(_decoded(encode_image("x.png", rgb16)), rgb16)


def test_a_smooth_image_compresses_and_isal_is_there():
    """The installed package deflates with ISA-L (a dependency where it has wheels, as
    pyproject.toml's marker says); the up filter makes a smooth gradient nearly free."""
    import platform

    if platform.machine() in ("x86_64", "AMD64", "aarch64", "arm64"):
        assert DEFLATE == "isal"
    ramp = np.tile(np.arange(256, dtype=np.uint8), (256, 1))
    assert len(encode_png(ramp)) < ramp.size // 20


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((4, 4), np.float32),
        np.zeros((4, 4, 4), np.uint8),
        np.zeros((0, 3), np.uint8),
        np.zeros((4, 4, 3), np.uint16),
        np.zeros(5, np.uint8),
    ],
    ids=["float", "rgba", "empty", "rgb16", "1d"],
)
def test_what_it_does_not_write_is_refused(bad):
    with pytest.raises(ValueError, match="encode_png"):
        encode_png(bad)


@pytest.mark.parametrize("deflater", [None, zlib], ids=["default", "zlib"])
def test_matches_across_blocks_of_rows_survive_the_reused_buffer(deflater):
    """A pattern repeating every 5 rows: the deflate refers back into the previous block, whose
    filtered bytes the encoder has overwritten by then (the deflater must hold its own window)."""
    rng = np.random.default_rng(9)
    image = np.tile(rng.integers(0, 256, (5, 40, 3), dtype=np.uint8), (60, 1, 1))
    data = encode_png(image, deflater)
    assert np.array_equal(_decoded(data), image) and len(data) < image.size // 10


def test_an_empty_image_is_refused_with_its_file_name():
    with pytest.raises(ValueError, match=r"depth\.png: an empty image"):
        encode_image("out/depth.png", np.zeros((0, 5), np.uint16))
