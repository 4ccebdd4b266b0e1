"""Value checks of the input files (docs/sequence-format.md): types, finite numbers, physical ranges.

Each check raises :class:`~fusion.core.errors.InputError` naming the file, the key and the range
expected, and shows the offending value as the file wrote it (``true``, ``.nan``, ``1717934686.08``;
never a numpy repr).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import AllowInfNan, Strict, StrictInt

from fusion.core.errors import InputError
from fusion.core.messages import show

#: a finite number: an int or a float, never a bool or a string (YAML ``true`` is not 1)
Number = Annotated[float, Strict(), AllowInfNan(False)]
Integer = StrictInt

#: the camera's optical centre above the ground: a pedestrian's chest to a truck's roof
HEIGHT_M = (0.2, 5.0)
PITCH_DEG = (-90.0, 90.0)
#: beyond 45 deg the horizon is closer to vertical than to horizontal: a sideways camera whose images
#: should be rotated; the calibration searches |roll| <= 45 at most (calibration.max_search_roll_deg)
ROLL_DEG = (-45.0, 45.0)
#: fx, fy at most this many image widths: a 0.6 deg field of view, far narrower than any ground camera
FOCAL_MAX_WIDTHS = 100.0
MAX_IMAGE_PX = 100_000
#: the GNSS antenna within this many metres of the camera (an articulated truck is ~18 m long)
LEVER_ARM_MAX_M = 20.0

#: epoch seconds beyond these are taken for finer units (Unix time: 1.7e9 s = 1.7e12 ms = 1.7e15 us)
_TIME_UNITS = ((1e17, "nanoseconds"), (1e14, "microseconds"), (1e11, "milliseconds"))

def check_range(path: Path | None, key: str, v: float, lo: float, hi: float, unit: str, *,
                open_lo: bool = False) -> None:
    """``lo <= v <= hi`` (``lo < v`` with ``open_lo``), else an InputError naming ``key`` and the range."""
    ok = math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi
    if not ok:
        left = "(" if open_lo else "["
        raise InputError(path, f"expected {unit} in {left}{lo:g}, {hi:g}], got {show(v)}", field=key)


def check_finite(path: Path | None, key: str, values: Sequence[float] | np.ndarray) -> None:
    for k, v in enumerate(np.asarray(values, dtype=np.float64).ravel()):
        if not math.isfinite(float(v)):
            raise InputError(path, f"expected finite numbers, got {show(float(v))} at position {k + 1}", field=key)


def check_intrinsics(path: Path | None, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                     prefix: str = "camera.") -> None:
    """Image size, focal lengths and principal point of a pinhole camera, in pixels."""
    for key, n in (("width", width), ("height", height)):
        check_range(path, prefix + key, n, 0, MAX_IMAGE_PX, "pixels", open_lo=True)
    f_max = FOCAL_MAX_WIDTHS * width
    for key, f in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(f) and 0 < f <= f_max):
            raise InputError(path, f"expected a focal length in pixels in (0, {f_max:g}] ({FOCAL_MAX_WIDTHS:g} "
                             f"times the image width {width}), got {show(f)}", field=prefix + key)
    check_range(path, prefix + "cx", cx, 0, width, "pixels inside the image (0 to the width)")
    check_range(path, prefix + "cy", cy, 0, height, "pixels inside the image (0 to the height)")


def check_mount(path: Path | None, height_m: float, pitch_deg: float | None, roll_deg: float | None,
                lever_arm_m: Sequence[float] = (0.0, 0.0, 0.0), prefix: str = "camera.") -> None:
    """The camera's height above the ground, its known pitch/roll and the GNSS lever arm."""
    check_range(path, prefix + "height_m", height_m, *HEIGHT_M, "metres above the ground")
    if pitch_deg is not None:
        check_range(path, prefix + "pitch_deg", pitch_deg, *PITCH_DEG, "degrees (positive looking down)")
    if roll_deg is not None:
        check_range(path, prefix + "roll_deg", roll_deg, *ROLL_DEG, "degrees (a sideways camera's images "
                    "must be rotated upright)")
    lever = np.asarray(lever_arm_m, dtype=np.float64)
    check_finite(path, "gps.lever_arm_m", lever)
    if np.any(np.abs(lever) > LEVER_ARM_MAX_M):
        raise InputError(path, f"expected metres within +-{LEVER_ARM_MAX_M:g} of the camera, got "
                         f"[{', '.join(show(float(v)) for v in lever)}]", field="gps.lever_arm_m")


def check_rigid_transform(path: Path | None, key: str, T: np.ndarray) -> None:
    """A 4x4 rigid transform: finite, bottom row 0 0 0 1, a rotation block (orthonormal, det +1)."""
    check_finite(path, key, T)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(path, f"expected the last row 0 0 0 1, got {' '.join(show(float(v)) for v in T[3])}",
                         field=key)
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-2) and np.linalg.det(R) > 0):
        raise InputError(path, "expected a rotation in the top-left 3x3 (orthonormal, determinant +1)", field=key)


def time_unit(t: float) -> str | None:
    """The unit an epoch time this large is in when it is not seconds, or None when it may be seconds."""
    a = abs(float(t))
    return next((name for lim, name in _TIME_UNITS if a > lim), None)

