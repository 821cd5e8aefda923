import json
from pathlib import Path

import numpy as np
import pytest

from modar.stack import write_image


def write_stack(folder: Path, images, entries, extra=None):
    """Write images and a stack.json listing ``entries`` (dicts without 'file' get one)."""
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for i, (img, entry) in enumerate(zip(images, entries)):
        entry = dict(entry)
        name = entry.pop("file", f"f{i}.png")
        if img is not None:
            write_image(folder / name, img)
        frames.append({"file": name, **entry})
    doc = {"modar_stack": 1, "frames": frames, **(extra or {})}
    (folder / "stack.json").write_text(json.dumps(doc))
    return folder


@pytest.fixture(autouse=True)
def _private_lock_dir(tmp_path_factory, monkeypatch):
    """Device locks of the tests' drivers live in a folder of this test run, never /run/lock."""
    monkeypatch.setenv("MODAR_LOCK_DIR", str(tmp_path_factory.mktemp("locks")))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def textures(rng):
    return [(rng.random((24, 32)) * 255).astype(np.uint8) for _ in range(3)]


@pytest.fixture
def mm_conversions(monkeypatch):
    """The shape of every map given to ``index_to_mm`` from now on (wherever the pipeline calls
    it); the conversion itself runs as before."""
    import modar.depthmap
    import modar.pipeline

    original, shapes = modar.depthmap.index_to_mm, []

    def spy(index, distances_mm, **kw):
        shapes.append(np.shape(index))
        return original(index, distances_mm, **kw)

    monkeypatch.setattr(modar.depthmap, "index_to_mm", spy)
    monkeypatch.setattr(modar.pipeline, "index_to_mm", spy)
    return shapes
