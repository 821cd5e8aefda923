"""Row stripes: how a full-frame computation keeps its temporaries a few MB whatever the frame size.

Every stage that needs temporaries larger than its output (a focus measure's filter buffers, the
running best's masks, the peak fit, index → mm) runs over stripes of :data:`STRIPE_ROWS` rows.
A filter needs the rows around a stripe too (its *halo*): :func:`halo_stripes` reads them, and
since the border rule then applies only at the frame's own edges, the result is the full-frame
one exactly (``tests/test_measures.py`` checks it bit for bit).
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["STRIPE_ROWS", "stripes", "halo_stripes"]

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
