"""Focal stacks in memory and on disk (``stack.json`` + frame images).

The on-disk format, version 1 (documented in the README, section "The stack format"):

.. code-block:: json

    {
      "modar_stack": 1,
      "frames": [
        {"file": "frame_000.png", "volts": 31.5, "meta": {"exposure_us": 5000}},
        {"file": "frame_001.png", "volts": 32.0}
      ],
      "camera": {"focal_length_mm": 12.0, "f_number": 6.0, "pixel_pitch_mm": 0.0069},
      "calibration": {"base_focal_length_mm": 12.0, "lens_to_sensor_mm": 12.448,
                      "volts_to_dpt": [-14.39, 0.3913]},
      "ground_truth": {"depth_file": "gt_depth.npy"},
      "meta": {"generator": "modar simulate thesis-scene"}
    }

Each frame names its image and exactly one focus setting: ``distance_mm`` (always accepted,
no calibration needed), ``volts`` or ``diopters`` (need the calibration's lens model),
``lens_to_sensor_mm`` (needs a focal length) or ``rail_mm`` (needs ``rail_focus_mm``).
Frames may be listed in any order; a :class:`FocalStack` orders them by focus distance, near
to far.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .headers import DEFAULT_MAX_PIXELS, npy_header
from .imageio import IMAGE_SUFFIXES, atomic_write_bytes, read_image, write_image, write_npy
from .jsonio import dumps, read_json
from .outputs import OutputSet
from .stackmeta import (
    Calibration,
    Camera,
    StackError,
    StackExistsError,
    _check_keys,
    _number,
    setting_to_distance_mm,
)

__all__ = [
    "FORMAT_VERSION",
    "SETTING_KINDS",
    "StackError",
    "StackExistsError",
    "Camera",
    "Calibration",
    "FrameInfo",
    "FocalStack",
    "load_stack",
    "read_image",
    "write_image",
    "atomic_write_bytes",
    "write_npy",
    "check_stack_target",
    "check_replaceable_stack",
]

FORMAT_VERSION = 1
SETTING_KINDS = ("distance_mm", "volts", "diopters", "lens_to_sensor_mm", "rail_mm")
#: Largest stack.json read (see :mod:`modar.jsonio`).
MAX_STACK_JSON_BYTES = 16 * 1024 * 1024

_TOP_KEYS = {"modar_stack", "frames", "camera", "calibration", "ground_truth", "meta"}
_FRAME_KEYS = {"file", "meta", *SETTING_KINDS}
_GT_KEYS = {"depth_file"}


@dataclass(frozen=True)
class FrameInfo:
    """One frame of a stack: its image file (or in-memory index), focus setting and distance."""

    file: str
    setting: str
    value: float
    distance_mm: float
    meta: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict:
        out: dict[str, Any] = {"file": self.file, self.setting: self.value}
        if self.meta:
            out["meta"] = dict(self.meta)
        return out


# --------------------------------------------------------------------------- the stack


class FocalStack:
    """An ordered focal stack: frames near to far, with optional camera, calibration and truth.

    Images are read lazily from ``root`` (or held in memory when built with
    :meth:`from_arrays`); iterate with :meth:`iter_images` to stream them one at a time.
    """

    def __init__(
        self,
        frames: Sequence[FrameInfo],
        *,
        root: str | os.PathLike | None = None,
        camera: Camera | None = None,
        calibration: Calibration | None = None,
        ground_truth_file: str | None = None,
        meta: Mapping[str, Any] | None = None,
        images: Sequence[np.ndarray] | None = None,
        ground_truth_mm: np.ndarray | None = None,
        max_pixels: int = DEFAULT_MAX_PIXELS,
    ) -> None:
        if len(frames) < 2:
            raise StackError(
                f"{root or 'stack'}: a focal stack needs at least 2 frames, got {len(frames)}"
            )
        order = sorted(range(len(frames)), key=lambda i: frames[i].distance_mm)
        self.frames: list[FrameInfo] = [frames[i] for i in order]
        self.root = Path(root) if root is not None else None
        self.camera = camera
        self.calibration = calibration
        self.ground_truth_file = ground_truth_file
        self.meta: dict[str, Any] = dict(meta or {})
        self._images = [images[i] for i in order] if images is not None else None
        self._ground_truth = ground_truth_mm
        self.max_pixels = int(max_pixels)  # the pixel budget of each frame read from disk
        self._shape: tuple[int, ...] | None = None
        if self._images is not None:
            for i, img in enumerate(self._images):
                self._check_shape(i, np.asarray(img))

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        images: Sequence[np.ndarray],
        *,
        settings: Sequence[float],
        setting: str = "distance_mm",
        camera: Camera | None = None,
        calibration: Calibration | None = None,
        ground_truth_mm: np.ndarray | None = None,
        frame_meta: Sequence[Mapping[str, Any]] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> FocalStack:
        """Build a stack from in-memory images (RGB or gray, uint8/uint16) and their settings."""
        if setting not in SETTING_KINDS:
            raise StackError(
                f"setting: expected one of {', '.join(SETTING_KINDS)}, got {setting!r}"
            )
        if len(images) != len(settings):
            raise StackError(f"{len(images)} images but {len(settings)} settings")
        infos = []
        for i, value in enumerate(settings):
            where = f"frame {i}"
            v = _number(f"{where}.{setting}", value)
            d = setting_to_distance_mm(
                setting, v, camera=camera, calibration=calibration, where=where
            )
            m = dict(frame_meta[i]) if frame_meta is not None else {}
            infos.append(FrameInfo(f"frame_{i:03d}.png", setting, v, d, m))
        _check_duplicates(infos, "stack")
        for i, img in enumerate(images):
            if np.asarray(img).dtype not in (np.uint8, np.uint16):
                raise StackError(
                    f"frame {i}: images must be uint8 or uint16, got {np.asarray(img).dtype}"
                )
        gt = None
        if ground_truth_mm is not None:
            gt = np.asarray(ground_truth_mm, dtype=np.float32)
        stack = cls(
            infos,
            camera=camera,
            calibration=calibration,
            meta=meta,
            images=list(images),
            ground_truth_mm=gt,
            ground_truth_file="gt_depth.npy" if gt is not None else None,
        )
        if gt is not None and gt.shape != stack.shape[:2]:
            raise StackError(f"ground truth has shape {gt.shape}, frames are {stack.shape[:2]}")
        return stack

    # -- properties -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        where = f" at {self.root}" if self.root else ""
        return f"<FocalStack {len(self)} frames{where}, {self.distances_mm[0]:.1f} … {self.distances_mm[-1]:.1f} mm>"

    @property
    def distances_mm(self) -> np.ndarray:
        """Focus distance of each frame (mm), increasing."""
        return np.array([f.distance_mm for f in self.frames], dtype=np.float64)

    @property
    def setting_kind(self) -> str:
        return self.frames[0].setting

    @property
    def settings(self) -> np.ndarray:
        """The focus setting of each frame, in :attr:`setting_kind` units, in distance order."""
        return np.array([f.value for f in self.frames], dtype=np.float64)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of one frame (H, W) or (H, W, 3); reads the first frame if needed."""
        if self._shape is None:
            self._check_shape(0, self.image(0))
        assert self._shape is not None
        return self._shape

    @property
    def has_ground_truth(self) -> bool:
        return self._ground_truth is not None or self.ground_truth_file is not None

    def _where(self, i: int) -> str:
        f = self.frames[i]
        return (
            str(self.root / f.file)
            if self.root is not None
            else f"frame {i} ({f.setting}={f.value})"
        )

    def _check_shape(self, i: int, image: np.ndarray) -> None:
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise StackError(
                f"{self._where(i)}: expected a gray (H×W) or RGB (H×W×3) image, got shape {image.shape}"
            )
        if self._shape is None:
            self._shape = tuple(image.shape)
            self._dtype = image.dtype
            return
        if image.shape[:2] != self._shape[:2]:
            raise StackError(
                f"{self._where(i)}: frame is {image.shape[1]}×{image.shape[0]} but the stack's frames are "
                f"{self._shape[1]}×{self._shape[0]}"
            )
        ch, ch0 = (
            (image.shape[2] if image.ndim == 3 else 1),
            (self._shape[2] if len(self._shape) == 3 else 1),
        )
        if ch != ch0:
            raise StackError(
                f"{self._where(i)}: frame has {ch} channel(s) but the stack's frames have {ch0}"
            )
        if image.dtype != self._dtype:
            raise StackError(
                f"{self._where(i)}: frame is {image.dtype} but the stack's frames are {self._dtype}"
            )

    # -- pixels ---------------------------------------------------------------------------
    def image(self, i: int) -> np.ndarray:
        """Frame ``i`` (distance order) as uint8/uint16, gray or RGB; checked against frame 0."""
        if self._images is not None:
            img = np.asarray(self._images[i])
        else:
            assert self.root is not None
            if self._shape is None and i != 0:
                self.shape  # noqa: B018 - establishes the reference shape from frame 0
            # Once frame 0 set the size, a frame of another size is refused from its header.
            img = read_image(
                self.root / self.frames[i].file,
                max_pixels=self.max_pixels,
                expect_size=self._shape[:2] if self._shape is not None else None,
            )
        if self._shape is None and i != 0:
            self.shape  # noqa: B018 - establishes the reference shape from frame 0
        self._check_shape(i, img)
        return img

    def iter_images(self, indices: Sequence[int] | None = None) -> Iterator[np.ndarray]:
        """Stream frames one at a time (near to far); only one is held by the stack at a time."""
        for i in range(len(self)) if indices is None else indices:
            yield self.image(i)

    def validate_images(self) -> None:
        """Read every frame once; raises :class:`StackError` naming the first bad one."""
        for _ in self.iter_images():
            pass
        if self.has_ground_truth:
            self.ground_truth()

    def ground_truth(self) -> np.ndarray | None:
        """Ground-truth depth (float32 mm, NaN = unknown) or ``None``."""
        if (
            self._ground_truth is None
            and self.ground_truth_file is not None
            and self.root is not None
        ):
            path = self.root / self.ground_truth_file
            if not path.is_file():
                raise StackError(f"{path}: ground_truth.depth_file not found")
            # The header first: its shape must be the frames' before a byte of data is loaded.
            shape, _dtype, _offset = npy_header(path, error=StackError)
            if len(shape) != 2:
                raise StackError(f"{path}: ground truth must be H×W, got shape {shape}")
            if shape != self.shape[:2]:
                raise StackError(
                    f"{path}: ground truth is {shape[1]}×{shape[0]} but frames are {self.shape[1]}×{self.shape[0]}"
                )
            try:
                gt = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise StackError(f"{path}: not a readable .npy array ({exc})") from None
            self._ground_truth = gt.astype(np.float32)
        return self._ground_truth

    def subset(self, indices: Sequence[int]) -> FocalStack:
        """A stack of some of the frames (indices in distance order), sharing the same files."""
        idx = list(indices)
        images = [self.image(i) for i in idx] if self._images is not None else None
        return FocalStack(
            [self.frames[i] for i in idx],
            root=self.root,
            camera=self.camera,
            calibration=self.calibration,
            ground_truth_file=self.ground_truth_file,
            meta=self.meta,
            images=images,
            ground_truth_mm=self._ground_truth,
            max_pixels=self.max_pixels,
        )

    # -- disk -----------------------------------------------------------------------------
    def to_json(self, files: Sequence[str] | None = None) -> dict:
        frames = []
        for i, f in enumerate(self.frames):
            info = f.to_json()
            if files is not None:
                info["file"] = files[i]
            frames.append(info)
        out: dict[str, Any] = {"modar_stack": FORMAT_VERSION, "frames": frames}
        if self.camera is not None:
            out["camera"] = self.camera.to_json()
        if self.calibration is not None:
            out["calibration"] = self.calibration.to_json()
        if self.has_ground_truth:
            out["ground_truth"] = {"depth_file": self.ground_truth_file or "gt_depth.npy"}
        if self.meta:
            out["meta"] = self.meta
        return out

    def save(
        self,
        path: str | os.PathLike,
        *,
        image_format: str = "png",
        jpeg_quality: int = 95,
        overwrite: bool = False,
    ) -> Path:
        """Write the stack to folder ``path`` atomically (temporary sibling folder, then rename).

        Frames are written as ``frame_000.<image_format>`` … in distance order. An existing
        folder is replaced only with ``overwrite=True`` and only when it is empty or a valid
        stack whose ``stack.json`` lists every file in it (:func:`check_replaceable_stack`);
        a folder holding anything else is refused, so nothing but the old stack is deleted.
        ``path`` may be neither this stack's own folder nor one containing it.
        """
        fmt = image_format.lower().lstrip(".")
        if "." + fmt not in IMAGE_SUFFIXES:
            raise ValueError(f"image_format: expected png, tif or jpg, got {image_format!r}")
        with _stack_output(
            path, overwrite=overwrite, inputs=[self.root] if self.root is not None else []
        ) as out:
            files = []
            for i, image in enumerate(self.iter_images()):
                name = f"frame_{i:03d}.{fmt}"
                write_image(out.file(name), image, jpeg_quality=jpeg_quality)
                files.append(name)
            doc = self.to_json(files)
            gt = self.ground_truth()
            if gt is not None:
                np.save(out.file(doc["ground_truth"]["depth_file"]), gt.astype(np.float32))
            atomic_write_bytes(out.file("stack.json"), dumps(doc).encode())
        return out.target


def _stack_output(
    path: str | os.PathLike, *, overwrite: bool, inputs: Sequence[Path] = ()
) -> OutputSet:
    """The output set of a stack folder under the ``--force`` rule."""

    def rule(folder: Path) -> None:
        if not overwrite:
            raise StackExistsError(folder)
        check_replaceable_stack(folder)

    return OutputSet(path, replaceable=rule, inputs=inputs, what="stack folder")


def check_stack_target(
    path: str | os.PathLike, *, overwrite: bool = False, inputs: Sequence[Path] = ()
) -> Path:
    """Refuse now what :meth:`FocalStack.save` would refuse after the work (capture, render)."""
    out = _stack_output(path, overwrite=overwrite, inputs=inputs)
    out.check()
    return out.target


def _files_in(folder: Path) -> list[str]:
    """Every non-folder entry under ``folder`` (symlinks not followed), as normalised relative paths."""
    found = []
    for top, dirs, files in os.walk(folder, followlinks=False):
        rel_top = Path(top).relative_to(folder)
        found += [os.path.normpath(rel_top / f) for f in files]
        found += [os.path.normpath(rel_top / d) for d in dirs if (Path(top) / d).is_symlink()]
    return sorted(found)


def check_replaceable_stack(folder: str | os.PathLike) -> None:
    """The ``--force`` rule: raise unless ``folder`` may be replaced by a new stack.

    Allowed: an empty folder, or a valid stack whose ``stack.json`` lists every file in the
    folder (its frames and ground truth; folders holding only those are fine). Anything else —
    a folder that merely holds a file named ``stack.json``, an invalid stack, one file the
    stack.json does not list — raises :class:`StackError` naming the folder and the culprit.
    """
    folder = Path(folder)
    present = _files_in(folder)
    if not present:
        return
    if "stack.json" not in present:
        raise StackError(
            f"{folder}: exists and is not a MODAR stack folder (no stack.json); refusing to replace it"
        )
    try:
        stack = load_stack(folder)
    except StackError as exc:
        raise StackError(
            f"{folder}: exists and is not a valid MODAR stack folder ({exc}); refusing to replace it"
        ) from None
    listed = {"stack.json", *(os.path.normpath(f.file) for f in stack.frames)}
    if stack.ground_truth_file:
        listed.add(os.path.normpath(stack.ground_truth_file))
    extra = [f for f in present if f not in listed]
    if extra:
        more = f" and {len(extra) - 1} more" if len(extra) > 1 else ""
        raise StackError(
            f"{folder}: holds {extra[0]!r}{more}, which its stack.json does not list; refusing to "
            "replace the folder (move those files away or choose another folder)"
        )


def _check_duplicates(infos: Sequence[FrameInfo], where: str) -> None:
    seen: dict[float, int] = {}
    for i, f in enumerate(infos):
        if f.value in seen:
            raise StackError(
                f"{where}: frames {seen[f.value]} and {i} have the same focus setting {f.setting} = {f.value}"
            )
        seen[f.value] = i
    dist: dict[float, int] = {}
    for i, f in enumerate(infos):
        key = round(f.distance_mm, 9)
        if key in dist:
            raise StackError(
                f"{where}: frames {dist[key]} and {i} focus at the same distance {f.distance_mm} mm"
            )
        dist[key] = i


def _confined(root: Path, rel: str, where: str, allow_outside: bool) -> Path:
    """``root / rel``, refused when it resolves (``..``, symlinks) outside ``root``."""
    if "\x00" in rel:
        raise StackError(f"{where}: {rel!r} contains a NUL character")
    if Path(rel).is_absolute():
        raise StackError(f"{where}: {rel!r} must be a path relative to the stack folder")
    path = root / rel
    if not allow_outside:
        base, real = root.resolve(), path.resolve()
        if not (real == base or base in real.parents):
            how = "through a symlink" if ".." not in Path(rel).parts else "with '..'"
            raise StackError(
                f"{where}: {rel!r} leads outside the stack folder ({how}); stack files must lie inside it "
                "(--allow-outside / allow_outside=True reads it anyway)"
            )
    return path


def load_stack(
    path: str | os.PathLike, *, max_pixels: int = DEFAULT_MAX_PIXELS, allow_outside: bool = False
) -> FocalStack:
    """Load a stack folder (or its ``stack.json``) and validate its metadata.

    Frame images are checked for existence here and decoded lazily; size, channel and bit-depth
    mismatches raise :class:`StackError` naming the frame when it is read (see
    :meth:`FocalStack.validate_images`).

    Parameters
    ----------
    path : path
        The stack folder or its stack.json (at most 16 MiB, nested at most 64 deep).
    max_pixels : int
        Pixel budget of each frame, checked from its header before it is decoded.
    allow_outside : bool
        Let frame and ground-truth paths lead outside the stack folder (``..``, symlinks);
        by default they must resolve inside it.
    """
    path = Path(path)
    doc_path = path if path.suffix == ".json" else path / "stack.json"
    root = doc_path.parent
    if not root.exists():
        raise StackError(f"{root}: no such stack folder")
    if not doc_path.is_file():
        raise StackError(
            f"{doc_path}: not found (a stack is a folder with stack.json and the frame images; "
            f"for a folder of images, write one with `modar stack init {root}`)"
        )
    doc = read_json(doc_path, max_bytes=MAX_STACK_JSON_BYTES, error=StackError)
    where = str(doc_path)
    doc = _check_keys(where, doc, _TOP_KEYS)
    if "modar_stack" not in doc:
        raise StackError(
            f"{where}: missing 'modar_stack' (the format version, currently {FORMAT_VERSION})"
        )
    if doc["modar_stack"] != FORMAT_VERSION or isinstance(doc["modar_stack"], bool):
        raise StackError(
            f"{where}: modar_stack = {doc['modar_stack']!r}, this MODAR reads version {FORMAT_VERSION}"
        )
    camera = Camera.from_json(doc["camera"], f"{where}: camera") if "camera" in doc else None
    calibration = (
        Calibration.from_json(doc["calibration"], f"{where}: calibration")
        if "calibration" in doc
        else None
    )
    frames_doc = doc.get("frames")
    if not isinstance(frames_doc, list):
        raise StackError(f"{where}: 'frames' must be a list of frame objects")
    if len(frames_doc) < 2:
        raise StackError(f"{where}: a focal stack needs at least 2 frames, got {len(frames_doc)}")
    infos: list[FrameInfo] = []
    kind0: str | None = None
    for i, fr in enumerate(frames_doc):
        fw = f"{where}: frames[{i}]"
        fr = _check_keys(fw, fr, _FRAME_KEYS)
        file = fr.get("file")
        if not isinstance(file, str) or not file:
            raise StackError(f"{fw}: 'file' must name the frame's image")
        frame_path = _confined(root, file, f"{fw}.file", allow_outside)
        kinds = [k for k in SETTING_KINDS if k in fr]
        if len(kinds) != 1:
            raise StackError(
                f"{fw} ({file}): needs exactly one focus setting of {', '.join(SETTING_KINDS)}; "
                f"found {len(kinds) or 'none'}"
            )
        kind = kinds[0]
        if kind0 is None:
            kind0 = kind
        elif kind != kind0:
            raise StackError(
                f"{fw} ({file}): uses '{kind}' but frames[0] uses '{kind0}'; one stack uses one kind of setting"
            )
        value = _number(f"{fw} ({file}).{kind}", fr[kind])
        if kind == "distance_mm" and value <= 0:
            raise StackError(f"{fw} ({file}).distance_mm: must be positive, got {value!r}")
        meta = fr.get("meta", {})
        if not isinstance(meta, Mapping):
            raise StackError(f"{fw} ({file}).meta: expected an object")
        distance = setting_to_distance_mm(
            kind, value, camera=camera, calibration=calibration, where=f"{fw} ({file})"
        )
        if not frame_path.is_file():
            raise StackError(f"{frame_path}: frame image not found (listed in {where} frames[{i}])")
        infos.append(FrameInfo(file, kind, value, distance, dict(meta)))
    _check_duplicates(infos, where)
    gt_file = None
    if "ground_truth" in doc:
        gt = _check_keys(f"{where}: ground_truth", doc["ground_truth"], _GT_KEYS)
        gt_file = gt.get("depth_file")
        if not isinstance(gt_file, str) or not gt_file:
            raise StackError(f"{where}: ground_truth.depth_file must name a .npy file")
        if not _confined(
            root, gt_file, f"{where}: ground_truth.depth_file", allow_outside
        ).is_file():
            raise StackError(f"{root / gt_file}: ground_truth.depth_file not found")
    meta = doc.get("meta", {})
    if not isinstance(meta, Mapping):
        raise StackError(f"{where}: meta: expected an object")
    return FocalStack(
        infos,
        root=root,
        camera=camera,
        calibration=calibration,
        ground_truth_file=gt_file,
        meta=meta,
        max_pixels=max_pixels,
    )
