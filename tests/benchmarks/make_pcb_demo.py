"""Make the bundled real-photo demo ``assets/pcb/`` from the pcb focal stack (MIT).

Run from the repository root::

    python tests/benchmarks/make_pcb_demo.py [--source DIR]   # default /work/shared/data/focus-stack-pcb

The source: 7 JPEG frames 2048×1536 (pcb_001 … pcb_007, focus near → far) of a circuit board,
the focus-stack project's example images by Petteri Aimonen, with its ``LICENSE.md``. The
bundle: each frame halved (``cv2.INTER_AREA``, an exact 2×2 mean) to 1024×768, written as JPEG
(quality 95), ``LICENSE.md`` copied unchanged beside them, and a ``stack.json`` whose notes say
where every number comes from. Written as one set (a staging sibling, then moved into place);
an existing bundle is replaced only when it holds nothing but the bundle's own files. The same
source gives the same files with the same OpenCV build.

Focus distances: the source did not record them. The frames get the placeholder that
``bench_real.py`` (``modar stack init --near 250 --far 400``) and ``public/layout.py``
(``layout_pcb``: 4.0, 3.75 … 2.5 dpt) already give this stack: 250 → 400 mm, evenly spaced in
diopters. The composite and the depth *order* are right, the millimetres are not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import cv2

from modar.imageio import read_image, write_image
from modar.jsonio import dumps
from modar.outputs import OutputSet, output_folder_rule
from modar.stack import atomic_write_bytes, load_stack
from modar.stackinit import diopter_spaced_mm

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SOURCE = Path("/work/shared/data/focus-stack-pcb")  # as public/layout.py's PCB_DIR
DEFAULT_DEST = ROOT / "assets" / "pcb"
SOURCE_FILES = tuple(f"pcb_{k:03d}.jpg" for k in range(1, 8))
LICENSE = "LICENSE.md"
#: The placeholder focus distances of bench_real.py / public/layout.py (see the module docstring).
NEAR_MM, FAR_MM = 250.0, 400.0
SCALE = 0.5
JPEG_QUALITY = (
    95  # as the rendered demo; 1.5 MB for the 7 frames (90: 1.0 MB, visible 8×8 blocks in the blur)
)
#: Every file the script writes: an existing bundle holding anything else is never replaced.
BUNDLE_FILES = (*SOURCE_FILES, LICENSE, "stack.json")
COMMAND = "python tests/benchmarks/make_pcb_demo.py"


def stack_document(size_wh: tuple[int, int], source_size_wh: tuple[int, int]) -> dict[str, Any]:
    """The bundle's stack.json: one nominal ``distance_mm`` per frame and notes on every number."""
    distances = diopter_spaced_mm(NEAR_MM, FAR_MM, len(SOURCE_FILES))
    frames = [
        {
            "file": name,
            "distance_mm": round(d, 6),
            "meta": {"nominal_dpt": round(1000.0 / d, 6), "source_frame": k + 1},
        }
        for k, (name, d) in enumerate(zip(SOURCE_FILES, distances))
    ]
    w, h = size_wh
    sw, sh = source_size_wh
    return {
        "modar_stack": 1,
        "frames": frames,
        "meta": {
            "description": (
                "Real photographs, not a render: a circuit board, 7 frames taken while the focus "
                "moved from near (the header pins in front, sharp in pcb_001) to far (the barcode "
                "card behind, sharp in pcb_007). Real sensor noise; frames may differ by small "
                "shifts and scale changes. No ground truth."
            ),
            "source": (
                "the example images of the focus-stack project by Petteri Aimonen "
                f"(pcb_001.jpg … pcb_007.jpg, {sw}×{sh} JPEG)"
            ),
            "licence": "MIT, Copyright (c) 2019 Petteri Aimonen: LICENSE.md beside the frames",
            "focus_distances": (
                "not recorded by the source. Nominal: 250 → 400 mm evenly in diopters "
                "(4.0, 3.75 … 2.5 dpt), the placeholder tests/benchmarks/bench_real.py "
                "(`modar stack init --near 250 --far 400`) and tests/benchmarks/public/layout.py "
                "(layout_pcb) give this stack: the depth order is right, the millimetres are not."
            ),
            "camera": (
                "no camera block: the pixel pitch is not known (the EXIF gives only a 2.5 mm "
                "f/1.8 lens and a 4032×3024 sensor), so the point cloud assumes a field of view."
            ),
            "ground_truth": None,
            "layout": {
                "size": [w, h],
                "scale": SCALE,
                "resize": "cv2.INTER_AREA",
                "jpeg_quality": JPEG_QUALITY,
                "opencv": cv2.__version__,
            },
            "command": COMMAND,
        },
    }


def make_bundle(source: Path, dest: Path) -> Path:
    """Write the bundle of ``source`` into ``dest`` as one set; returns ``dest``.

    Raises ``ValueError`` naming the file when the source lacks a frame or its licence, or when
    the frames differ in size.
    """
    missing = [n for n in (*SOURCE_FILES, LICENSE) if not (source / n).is_file()]
    if missing:
        raise ValueError(f"{source}: missing {', '.join(missing)} (expected the pcb stack)")
    frames = [read_image(source / n) for n in SOURCE_FILES]
    sh, sw = frames[0].shape[:2]
    for name, img in zip(SOURCE_FILES, frames):
        if img.shape != frames[0].shape or img.ndim != 3:
            raise ValueError(f"{source / name}: {img.shape}, expected {frames[0].shape} (RGB)")
    small = [cv2.resize(f, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA) for f in frames]
    h, w = small[0].shape[:2]
    with OutputSet(dest, replaceable=output_folder_rule(BUNDLE_FILES), what="demo folder") as out:
        for name, img in zip(SOURCE_FILES, small):
            write_image(out.file(name), img, jpeg_quality=JPEG_QUALITY)
        atomic_write_bytes(out.file(LICENSE), (source / LICENSE).read_bytes())
        doc = stack_document((w, h), (sw, sh))
        atomic_write_bytes(out.file("stack.json"), dumps(doc).encode())
    load_stack(dest).validate_images()  # what the viewer and `modar depth --demo pcb` will open
    return dest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="the pcb stack's folder")
    p.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="bundle folder to write")
    args = p.parse_args(argv)
    try:
        dest = make_bundle(args.source, args.dest)
    except (ValueError, OSError) as exc:
        print(f"make_pcb_demo.py: {exc}", file=sys.stderr)
        return 2
    total = sum(f.stat().st_size for f in dest.iterdir())
    print(f"wrote {dest}/: {len(SOURCE_FILES)} frames, {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
