"""Row stripes: how a full-frame computation keeps its temporaries a few MB whatever the frame size.

Every stage that needs temporaries larger than its output (a focus measure's filter buffers, the
running best's masks, the peak fit, index → mm) runs over stripes of :data:`STRIPE_ROWS` rows.
A filter needs the rows around a stripe too (its *halo*): :func:`halo_stripes` reads them, and
since the border rule then applies only at the frame's own edges, the result is the full-frame
one exactly (``tests/test_measures.py`` checks it bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import cv2

__all__ = ["STRIPE_ROWS", "stripes", "halo_stripes", "each_stripe", "stripe_workers"]

#: Rows per stripe: 128 rows of a 2048-pixel float32 frame are 1 MB.
STRIPE_ROWS = 128


def stripes(height: int, rows: int = STRIPE_ROWS) -> Iterator[slice]:
    """Consecutive row slices covering ``0 … height`` (the last one may be shorter)."""
    for y0 in range(0, height, rows):
        yield slice(y0, min(height, y0 + rows))


def halo_stripes(
    height: int, halo: int, rows: int = STRIPE_ROWS
) -> Iterator[tuple[slice, slice, slice]]:
    """``(out, src, crop)`` per stripe: ``out`` the rows it produces, ``src`` those rows widened by
    ``halo`` on each side (clipped to the frame), ``crop`` where ``out`` lies inside ``src``."""
    for out in stripes(height, rows):
        a0, a1 = max(0, out.start - halo), min(height, out.stop + halo)
        yield out, slice(a0, a1), slice(out.start - a0, out.stop - a0)


#: The most threads :func:`each_stripe` runs.
MAX_STRIPE_WORKERS = 4


def stripe_workers() -> int:
    """Threads for :func:`each_stripe`: as many as OpenCV is allowed (``cv2.setNumThreads``; the
    viewer's engine sets 1, so its passes stay on one core), at most :data:`MAX_STRIPE_WORKERS`."""
    return max(1, min(cv2.getNumThreads(), MAX_STRIPE_WORKERS))


def each_stripe(fn: Callable[[slice], None], height: int, rows: int = STRIPE_ROWS) -> None:
    """``fn(r)`` for row stripes ``r`` covering ``height``, on :func:`stripe_workers` threads
    (NumPy and OpenCV release the GIL in their loops). With n threads the stripes are ``rows / n``
    tall, so that the temporaries in flight are those of one ``rows`` stripe, as on one thread.
    ``fn`` must write only its own rows. The first error is raised once every stripe is done."""
    n = stripe_workers()
    if n == 1 or height <= rows:
        for r in stripes(height, rows):
            fn(r)
        return
    with ThreadPoolExecutor(n, thread_name_prefix="modar-stripe") as pool:
        for future in [pool.submit(fn, r) for r in stripes(height, max(1, rows // n))]:
            future.result()
