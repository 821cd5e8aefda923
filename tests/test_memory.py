"""Memory by design (issue 13): the traced peak of a run grows with the pixels, not with the planes.

tracemalloc sees every numpy array (and Python object) on every thread; OpenCV's own buffers and
the interpreter are not in it — those are what ``tests/benchmarks/bench_real.py`` measures as the
whole process's RSS. The bounds are bytes per pixel of the frame: the slope between two
resolutions (what a pixel costs, the fixed costs cancelling) and the peak itself.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from modar.cli import main
from modar.heap import release_free_memory
from modar.pipeline import depth_from_stack
from modar.stack import load_stack

SIZES = ((256, 192), (512, 384))
PLANES = (6, 18, 36)  # 6: the every-plane store (n ≤ 3k); 18 and 36: the window and its ring


def _stack(folder: Path, width: int, height: int, n: int) -> Path:
    """A textured stack on disk (JPEG frames and a stack.json), sharpest in its middle frame."""
    rng = np.random.default_rng(n)
    base = cv2.GaussianBlur((rng.random((height, width, 3)) * 255).astype(np.uint8), (0, 0), 0.8)
    folder.mkdir(parents=True)
    encoded: dict[int, np.ndarray] = {}  # frames the same distance from the middle look alike
    for i in range(n):
        d = abs(i - n // 2)
        if d not in encoded:
            blurred = cv2.GaussianBlur(base, (0, 0), 0.3 + 2.0 * d / n)
            encoded[d] = cv2.imencode(".jpg", blurred, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
        (folder / f"f{i:02d}.jpg").write_bytes(encoded[d].tobytes())
    assert main(["stack", "init", str(folder), "--near", "200", "--far", "600"]) == 0
    return folder


@pytest.fixture(scope="module")
def stacks(tmp_path_factory) -> dict[tuple[int, int, int], Path]:
    root = tmp_path_factory.mktemp("memory")
    out = {(w, h, n): _stack(root / f"{w}x{h}-{n}", w, h, n) for w, h in SIZES for n in PLANES}
    out[(1024, 768, 6)] = _stack(root / "1024x768-6", 1024, 768, 6)
    warm = _stack(root / "warm", 64, 48, 4)  # imports and caches, before anything is traced
    for method in ("default", "thesis"):
        depth_from_stack(load_stack(warm), method)
        assert (
            main(["depth", str(warm), "-o", str(root / f"warm-{method}"), "-q", "--method", method])
            == 0
        )
    return out


def _traced_peak(run) -> int:
    tracemalloc.start()
    try:
        run()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture
def one_stripe_worker():
    """Stripes on the calling thread (:func:`modar.stripes.stripe_workers` follows OpenCV's thread
    count). With two stripe threads the peak depends on how their temporaries happen to overlap:
    the same run varied by up to 0.6 MB at 512×384 (one frame of the flatness margin), so the
    plane-count comparison runs on one; the threaded peak is checked against the budget below."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _peaks(stacks, method) -> dict[tuple[int, int, int], int]:
    peaks = {}
    for w, h in SIZES:
        for n in PLANES:
            stack = load_stack(stacks[(w, h, n)])  # read before tracing: the run is what counts
            peaks[(w, h, n)] = _traced_peak(lambda st=stack: depth_from_stack(st, method))
    return peaks


@pytest.mark.parametrize(
    "method, per_pixel", [("default", 44), ("thesis", 32)]
)  # measured 36 and 19 B/px (52 with 16-bit log codes; main before issue 13: 80 and 67)
def test_the_depth_pipeline_costs_bytes_per_pixel_whatever_the_plane_count(
    stacks, one_stripe_worker, method, per_pixel
):
    peaks = _peaks(stacks, method)
    (w0, h0), (w1, h1) = SIZES
    for n in PLANES:
        slope = (peaks[(w1, h1, n)] - peaks[(w0, h0, n)]) / (w1 * h1 - w0 * h0)
        assert slope < per_pixel, (n, slope)
        assert peaks[(w1, h1, n)] < 64 * w1 * h1, (n, peaks[(w1, h1, n)] / (w1 * h1))
    frame = 3 * w1 * h1  # a decode on the prefetch thread may or may not overlap the peak
    for w, h in SIZES:
        # Flat beyond 3k planes, and the short sweep's store (every plane) never the larger.
        assert peaks[(w, h, 36)] <= peaks[(w, h, 18)] + frame, (w, peaks)
        assert peaks[(w, h, 6)] <= peaks[(w, h, 18)] + frame, (w, peaks)


@pytest.mark.parametrize("method", ["default", "thesis"])
def test_the_stripe_threads_stay_in_the_budget(stacks, method):
    """Two stripe threads hold two half-height stripes' temporaries: the peak at 512×384 stays
    under 64 B/px whatever their timing (measured 42 B/px default, 20–23 thesis)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        peaks = _peaks(stacks, method)
    finally:
        cv2.setNumThreads(before)
    w, h = SIZES[-1]
    for n in PLANES:
        assert peaks[(w, h, n)] < 64 * w * h, (n, peaks[(w, h, n)] / (w * h))


def test_the_cli_run_stays_under_64_bytes_a_pixel(stacks, tmp_path):
    """The whole ``modar depth`` in process (decode, depth, export on its writer threads) at
    1024×768: its traced part of the 64 B/px budget (40 B/px) and the fixed-size pictures (the
    overhead view is 512×512 whatever the frame). Measured 27 MiB; main before issue 13: 64 MiB."""
    w, h = 1024, 768
    folder = stacks[(w, h, 6)]
    peak = _traced_peak(lambda: main(["depth", str(folder), "-o", str(tmp_path / "out"), "-q"]))
    assert (tmp_path / "out" / "summary.json").is_file()
    assert peak < 40 * w * h + 12 * 2**20, peak / (w * h)


def test_release_free_memory_gives_freed_heap_pages_back():
    """glibc keeps freed heap chunks below its mmap threshold; a trim returns them."""

    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096

    if not Path("/proc/self/statm").exists() or not release_free_memory():
        pytest.skip("no /proc or no glibc malloc_trim here")
    chunks = [bytearray(64 * 1024) for _ in range(1600)]  # 100 MB in heap-sized chunks
    for c in chunks:
        c[::4096] = b"x" * len(c[::4096])  # touch every page
    keep = chunks[::16]  # a few live chunks pin the heap: freeing the rest cannot shrink it
    del chunks
    before = rss()
    assert release_free_memory()
    assert rss() < before - 50 * 2**20
    del keep


def test_each_stripe_covers_every_row_once_on_any_thread_count(monkeypatch):
    import cv2

    from modar.stripes import each_stripe

    for threads in (1, 2, 3):
        monkeypatch.setattr(cv2, "getNumThreads", lambda t=threads: t)
        seen = np.zeros(1000, np.int32)

        def mark(rows: slice, seen=seen, threads=threads) -> None:
            seen[rows] += 1  # each call writes its own rows only
            assert rows.stop - rows.start <= 128 // threads or threads == 1

        each_stripe(mark, 1000, 128)
        assert (seen == 1).all(), threads

        def fail(rows: slice) -> None:
            if rows.start >= 500:
                raise ValueError(f"row {rows.start}")

        with pytest.raises(ValueError, match="row"):
            each_stripe(fail, 1000, 128)
