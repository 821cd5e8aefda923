"""Data bundled with MODAR (installed as ``modar_assets``): the demo focal stacks and their licences.

Two demos, chosen with ``--demo NAME`` (``modar depth``, ``modar mesh``, ``modar stack info``,
``modar-viewer``):

- ``render`` (the default): ``demo/``, a 24-frame recording of the simulated ``thesis-scene``
  with its ground truth (``README.md`` beside this file gives the command that regenerates it
  bit-for-bit);
- ``pcb``: ``pcb/``, real photographs — the 7-frame circuit-board stack of the focus-stack
  project's examples (MIT, ``pcb/LICENSE.md``) at 1024×768, made by
  ``tests/benchmarks/make_pcb_demo.py``; no ground truth, nominal focus distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

_HERE = Path(__file__).resolve().parent

#: Folder of the bundled rendered demo stack (the default demo).
DEMO_STACK = _HERE / "demo"
#: Folder of the bundled real-photo demo stack.
PCB_STACK = _HERE / "pcb"


@dataclass(frozen=True)
class Demo:
    """A bundled demo stack: its ``--demo`` name, its folder and what it is (for the viewer)."""

    name: str
    path: Path
    title: str
    """Short name: what the command lines and the viewer's status call it."""
    about: str
    """One or two sentences (Markdown): rendered or real, its source, licence and ground truth."""
    note: str = ""
    """What a user of the command line must know about its numbers (empty: nothing)."""


#: The bundled demos by ``--demo`` name; the first is the default.
DEMOS: dict[str, Demo] = {
    "render": Demo(
        "render",
        DEMO_STACK,
        "the bundled rendered demo",
        "**Demo: rendered** — a simulated copy of the thesis' test scene (a checkerboard floor and a "
        "wall at 1065 mm, 24 frames through a modelled liquid lens), rendered by `modar simulate "
        "thesis-scene`, with ground-truth depth.",
    ),
    "pcb": Demo(
        "pcb",
        PCB_STACK,
        "the bundled real-photo demo (pcb)",
        "**Demo: real photos** — a circuit board, 7 frames from near (the header pins) to far (the "
        "barcode card), from the focus-stack project's examples by Petteri Aimonen (MIT licence, "
        "`LICENSE.md` beside the frames), reduced to 1024×768. No ground truth; the focus distances "
        "were not recorded, so they are nominal (250–400 mm): the depth order is right, the "
        "millimetres are not.",
        "real photos; focus distances nominal, not recorded: the depth order is right, the "
        "millimetres are not",
    ),
}
DEFAULT_DEMO = "render"


def demo(name: str) -> Demo:
    """The bundled demo called ``name``; ``ValueError`` naming the choices for any other name."""
    try:
        return DEMOS[name]
    except KeyError:
        raise ValueError(
            f"--demo {name!r}: no such demo; choose one of {', '.join(DEMOS)}"
        ) from None
