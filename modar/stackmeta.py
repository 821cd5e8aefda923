"""The metadata blocks of a stack: its errors, the camera and calibration blocks, and how a frame's
focus setting becomes the distance in focus (the stack format's contract, :mod:`modar.stack`)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .optics import LiquidLens, object_distance_mm

__all__ = [
    "StackError",
    "StackExistsError",
    "Camera",
    "Calibration",
    "setting_to_distance_mm",
    "ASSUMED_HFOV_DEG",
    "assumed_intrinsics",
]

#: Horizontal field of view assumed for a stack without a camera block (``modar depth
#: --assume-hfov-deg`` and the viewer: one guess, so both clouds of a stack have one shape).
ASSUMED_HFOV_DEG = 60.0


def assumed_intrinsics(width: int, height: int, hfov_deg: float = ASSUMED_HFOV_DEG) -> np.ndarray:
    """A centred pinhole K for a ``hfov_deg`` horizontal field of view (square pixels)."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


_CAMERA_KEYS = {"focal_length_mm", "f_number", "pixel_pitch_mm", "width", "height", "K", "model"}
_CALIBRATION_KEYS = {
    "base_focal_length_mm",
    "lens_to_sensor_mm",
    "volts_to_dpt",
    "min_volts",
    "max_volts",
    "rail_focus_mm",
    "source",
    "residuals_mm",
}


class StackError(ValueError):
    """A focal stack (or its stack.json) is invalid; the message names the file and field."""


class StackExistsError(StackError):
    """A stack folder or stack.json is already there and replacing it was not asked for."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        super().__init__(f"{self.path}: already exists (use --force to replace it)")


# --------------------------------------------------------------------------- small helpers


def _number(where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise StackError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise StackError(f"{where}: must be finite, got {value!r}")
    if positive and v <= 0:
        raise StackError(f"{where}: must be positive, got {value!r}")
    return v


def _check_keys(where: str, obj: Any, allowed: set[str]) -> Mapping[str, Any]:
    if not isinstance(obj, Mapping):
        raise StackError(f"{where}: expected an object, got {type(obj).__name__}")
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise StackError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(allowed))}"
        )
    return obj


@dataclass(frozen=True)
class Camera:
    """What is known of the camera: enough to turn depth into a metric point cloud.

    Either ``focal_length_mm`` and ``pixel_pitch_mm`` (principal point at the image centre) or
    an explicit 3×3 intrinsic matrix ``K`` in pixels.
    """

    focal_length_mm: float | None = None
    f_number: float | None = None
    pixel_pitch_mm: float | None = None
    width: int | None = None
    height: int | None = None
    K: tuple[tuple[float, float, float], ...] | None = None
    model: str | None = None

    @property
    def aperture_mm(self) -> float | None:
        """Aperture diameter ``f / N`` (mm), when both are known."""
        if self.focal_length_mm and self.f_number:
            return self.focal_length_mm / self.f_number
        return None

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """3×3 intrinsic matrix in pixels for an image of ``width``×``height``.

        Raises ``ValueError`` when neither K nor focal length + pixel pitch are known.
        """
        if self.K is not None:
            return np.array(self.K, dtype=np.float64)
        if not (self.focal_length_mm and self.pixel_pitch_mm):
            raise ValueError(
                "camera: need focal_length_mm and pixel_pitch_mm (or an explicit K) for intrinsics"
            )
        fpx = self.focal_length_mm / self.pixel_pitch_mm
        return np.array(
            [[fpx, 0.0, (width - 1) / 2.0], [0.0, fpx, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )

    def to_json(self) -> dict:
        out: dict[str, Any] = {}
        for key in ("focal_length_mm", "f_number", "pixel_pitch_mm", "width", "height", "model"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        if self.K is not None:
            out["K"] = [list(map(float, row)) for row in self.K]
        return out

    @classmethod
    def from_json(cls, obj: Any, where: str = "camera") -> Camera:
        obj = _check_keys(where, obj, _CAMERA_KEYS)
        kw: dict[str, Any] = {}
        for key in ("focal_length_mm", "f_number", "pixel_pitch_mm"):
            if key in obj:
                kw[key] = _number(f"{where}.{key}", obj[key], positive=True)
        for key in ("width", "height"):
            if key in obj:
                v = obj[key]
                if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                    raise StackError(f"{where}.{key}: expected a positive integer, got {v!r}")
                kw[key] = v
        if "model" in obj:
            if not isinstance(obj["model"], str):
                raise StackError(f"{where}.model: expected a string")
            kw["model"] = obj["model"]
        if "K" in obj:
            K = obj["K"]
            if not (
                isinstance(K, list)
                and len(K) == 3
                and all(isinstance(r, list) and len(r) == 3 for r in K)
            ):
                raise StackError(f"{where}.K: expected a 3×3 list of numbers")
            kw["K"] = tuple(
                tuple(_number(f"{where}.K[{i}][{j}]", v) for j, v in enumerate(r))
                for i, r in enumerate(K)
            )
            if kw["K"][0][0] <= 0 or kw["K"][1][1] <= 0:
                raise StackError(f"{where}.K: focal lengths K[0][0] and K[1][1] must be positive")
        return cls(**kw)


@dataclass(frozen=True)
class Calibration:
    """How focus settings become distances.

    ``volts_to_dpt`` (polynomial, constant term first) gives the tunable lens power from the drive
    voltage; with ``base_focal_length_mm`` and ``lens_to_sensor_mm`` the thin-lens model turns
    that power into the distance in focus. ``rail_focus_mm`` is the fixed focus distance of a
    camera moved along a rail: a frame at ``rail_mm`` is in focus at ``rail_focus_mm + rail_mm``
    measured from the camera's position at ``rail_mm = 0``.
    """

    base_focal_length_mm: float | None = None
    lens_to_sensor_mm: float | None = None
    volts_to_dpt: tuple[float, ...] | None = None
    min_volts: float | None = None
    max_volts: float | None = None
    rail_focus_mm: float | None = None
    source: str | None = None
    residuals_mm: tuple[float, ...] | None = None

    @classmethod
    def from_lens(cls, lens: LiquidLens, *, source: str | None = None) -> Calibration:
        return cls(
            base_focal_length_mm=lens.base_focal_length_mm,
            lens_to_sensor_mm=lens.lens_to_sensor_mm,
            volts_to_dpt=tuple(lens.volts_to_dpt),
            min_volts=lens.min_volts,
            max_volts=lens.max_volts,
            source=source,
        )

    def lens(self) -> LiquidLens | None:
        """The liquid-lens model, when the calibration has one."""
        if self.base_focal_length_mm is None or self.lens_to_sensor_mm is None:
            return None
        coeffs = self.volts_to_dpt if self.volts_to_dpt is not None else (0.0, 0.0)
        kw: dict[str, Any] = {}
        if self.min_volts is not None:
            kw["min_volts"] = self.min_volts
        if self.max_volts is not None:
            kw["max_volts"] = self.max_volts
        return LiquidLens(self.base_focal_length_mm, self.lens_to_sensor_mm, tuple(coeffs), **kw)

    def to_json(self) -> dict:
        out: dict[str, Any] = {}
        for key in (
            "base_focal_length_mm",
            "lens_to_sensor_mm",
            "min_volts",
            "max_volts",
            "rail_focus_mm",
            "source",
        ):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        if self.volts_to_dpt is not None:
            out["volts_to_dpt"] = list(self.volts_to_dpt)
        if self.residuals_mm is not None:
            out["residuals_mm"] = list(self.residuals_mm)
        return out

    @classmethod
    def from_json(cls, obj: Any, where: str = "calibration") -> Calibration:
        obj = _check_keys(where, obj, _CALIBRATION_KEYS)
        kw: dict[str, Any] = {}
        for key in ("base_focal_length_mm", "lens_to_sensor_mm", "rail_focus_mm"):
            if key in obj:
                kw[key] = _number(f"{where}.{key}", obj[key], positive=True)
        for key in ("min_volts", "max_volts"):
            if key in obj:
                kw[key] = _number(f"{where}.{key}", obj[key])
        for key in ("volts_to_dpt", "residuals_mm"):
            if key in obj:
                seq = obj[key]
                if not isinstance(seq, list) or (key == "volts_to_dpt" and len(seq) < 2):
                    raise StackError(
                        f"{where}.{key}: expected a list of numbers"
                        + (" (at least 2)" if key == "volts_to_dpt" else "")
                    )
                kw[key] = tuple(_number(f"{where}.{key}[{i}]", v) for i, v in enumerate(seq))
        if "source" in obj:
            if not isinstance(obj["source"], str):
                raise StackError(f"{where}.source: expected a string")
            kw["source"] = obj["source"]
        cal = cls(**kw)
        if (
            cal.min_volts is not None
            and cal.max_volts is not None
            and not cal.min_volts < cal.max_volts
        ):
            raise StackError(
                f"{where}: min_volts ({cal.min_volts}) must be below max_volts ({cal.max_volts})"
            )
        return cal


def setting_to_distance_mm(
    kind: str,
    value: float,
    *,
    camera: Camera | None,
    calibration: Calibration | None,
    where: str = "frame",
) -> float:
    """Distance in focus (mm) for one focus setting; raises :class:`StackError` naming ``where``."""
    if kind == "distance_mm":
        if value <= 0:
            raise StackError(f"{where}: distance_mm must be positive, got {value!r}")
        return value
    cal = calibration or Calibration()
    if kind in ("volts", "diopters"):
        if (
            cal.base_focal_length_mm is None
            or cal.lens_to_sensor_mm is None
            or (kind == "volts" and cal.volts_to_dpt is None)
        ):
            need = "base_focal_length_mm, lens_to_sensor_mm" + (
                " and volts_to_dpt" if kind == "volts" else ""
            )
            raise StackError(
                f"{where}: a '{kind}' setting needs a calibration block with {need}; the stack has none"
            )
        lens = cal.lens()
        assert lens is not None
        if kind == "volts":
            if (
                cal.min_volts is not None
                and value < cal.min_volts
                or cal.max_volts is not None
                and value > cal.max_volts
            ):
                raise StackError(
                    f"{where}: volts {value} outside the calibrated range {cal.min_volts} … {cal.max_volts} V"
                )
            distance = lens.focus_distance_mm(value)
        else:
            distance = lens.focus_distance_for_dpt(value)
    elif kind == "lens_to_sensor_mm":
        f = cal.base_focal_length_mm or (camera.focal_length_mm if camera else None)
        if f is None:
            raise StackError(
                f"{where}: a 'lens_to_sensor_mm' setting needs a focal length "
                "(camera.focal_length_mm or calibration.base_focal_length_mm)"
            )
        if value <= f:
            raise StackError(
                f"{where}: lens_to_sensor_mm {value} must exceed the focal length {f} mm"
            )
        distance = object_distance_mm(f, value)
    elif kind == "rail_mm":
        if cal.rail_focus_mm is None:
            raise StackError(
                f"{where}: a 'rail_mm' setting needs calibration.rail_focus_mm; the stack has none"
            )
        distance = cal.rail_focus_mm + value
    else:  # pragma: no cover - guarded by the key check
        raise StackError(f"{where}: unknown focus setting {kind!r}")
    if not math.isfinite(distance) or distance <= 0:
        raise StackError(
            f"{where}: {kind} = {value} puts the focus at {distance} mm (at or beyond infinity); "
            "check the setting and calibration"
        )
    return float(distance)
