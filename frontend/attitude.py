"""A camera's attitude to the ground plane (pitch and roll with their sigmas and a status), what every
calibrator shares: the roll gate, the image check, the Kalman step that smooths per-frame measurements,
and the rotation from the level body to the camera."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from fusion.core.errors import InputError

STATUS_OK = "ok"
STATUS_ROLL_GATE = "roll-gate"
STATUS_NO_LINES = "no-lines"
STATUS_NO_VP = "no-vanishing-points"
#: Kalman innovations beyond this many sigmas reset the smoothing to the measurement
INNOVATION_GATE = 5.0


@dataclass(frozen=True)
class Attitude:
    """Camera pitch and roll relative to the ground plane, radians, with 1-sigma uncertainties.

    ``status`` is ``"ok"`` or the reason the frame should not be used (``roll-gate``, ``no-lines``,
    ``no-vanishing-points``); ``method`` names the stage that produced it."""

    pitch_rad: float
    roll_rad: float
    sigma_pitch_rad: float
    sigma_roll_rad: float
    status: str = STATUS_OK
    method: str = ""

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    @property
    def pitch_deg(self) -> float:
        return float(np.rad2deg(self.pitch_rad))

    @property
    def roll_deg(self) -> float:
        return float(np.rad2deg(self.roll_rad))


def gated(att: Attitude, max_abs_roll_deg: float) -> Attitude:
    """Status ``roll-gate`` when |roll| exceeds the limit (an existing non-ok status is kept)."""
    if att.ok and abs(att.roll_rad) > np.deg2rad(max_abs_roll_deg):
        return replace(att, status=STATUS_ROLL_GATE)
    return att


def check_image(image: np.ndarray) -> np.ndarray:
    """The image as HxW uint8 gray; raises InputError for anything else."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2 or img.dtype != np.uint8 or min(img.shape) < 8:
        raise InputError(None, f"expected an HxW or HxWx3 uint8 image, got shape {np.shape(image)} "
                               f"dtype {np.asarray(image).dtype}", field="image")
    return img


def cam_from_level(pitch_rad: np.ndarray | float, roll_rad: np.ndarray | float,
                   b: tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``R_body_from_cam(pitch, roll).T @ b`` with broadcasting: level-body vectors (x fwd, y left, z up)
    -> camera-frame vectors (x right, y down, z forward), as three arrays."""
    bx, by, bz = b
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    x1 = cp * bx - sp * bz  # Ry(-pitch)
    z1 = sp * bx + cp * bz
    cx, cy, cz = -by, -z1, x1  # level body -> level camera
    return cx * cr - cy * sr, cx * sr + cy * cr, cz + 0.0 * cx  # Rz(roll)


def floored_sigmas(att: Attitude, floor_rad: float) -> tuple[float, float]:
    """``att``'s (pitch, roll) sigmas, each at least ``floor_rad``: what the odometry takes
    (CalibrationConfig.attitude_sigma_floor_deg)."""
    return max(float(att.sigma_pitch_rad), floor_rad), max(float(att.sigma_roll_rad), floor_rad)


def kalman_step(prev: Attitude, meas: Attitude, q_pitch_rad: float, q_roll_rad: float) -> Attitude:
    """Fuse this frame's measurement with the previous estimate propagated by a random walk; a failed
    measurement keeps the prediction (and the measurement's status). An innovation beyond
    ``INNOVATION_GATE`` sigmas means the prediction is stale (a bump, a re-mount) or the measurement
    wrong (a horizon fit 4.5 deg off on car-suburban seed 32): the measurement is taken alone, with a
    sigma of at least half the innovation."""
    var_p = prev.sigma_pitch_rad ** 2 + q_pitch_rad ** 2
    var_r = prev.sigma_roll_rad ** 2 + q_roll_rad ** 2
    if not (np.isfinite(meas.pitch_rad) and np.isfinite(meas.roll_rad)):
        return Attitude(prev.pitch_rad, prev.roll_rad, float(np.sqrt(var_p)), float(np.sqrt(var_r)),
                        meas.status, meas.method)

    def fuse(x0: float, v0: float, x1: float, s1: float) -> tuple[float, float]:
        v1 = s1 * s1
        if abs(x1 - x0) > INNOVATION_GATE * np.sqrt(v0 + v1):
            # the prediction is stale or the measurement is wrong, and which is not known
            return x1, float(np.hypot(s1, 0.5 * abs(x1 - x0)))
        k = v0 / (v0 + v1)
        return x0 + k * (x1 - x0), float(np.sqrt(v0 * v1 / (v0 + v1)))

    p, sp = fuse(prev.pitch_rad, var_p, meas.pitch_rad, meas.sigma_pitch_rad)
    r, sr = fuse(prev.roll_rad, var_r, meas.roll_rad, meas.sigma_roll_rad)
    return Attitude(p, r, sp, sr, meas.status, meas.method)
