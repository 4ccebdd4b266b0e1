"""The pinhole camera, its mounting, and the ground plane.

Frames (see docs/sequence-format.md):

- body: origin at the camera's optical centre, x forward (level), y left, z up; yaw is the body's
  heading, radians counter-clockwise from east.
- camera: OpenCV, x right, y down, z forward (along the optical axis).
- ground ("body-level ground"): the body frame's x, y at the ground point below the optical
  centre, z = 0 on the ground, which is ``height_m`` below the optical centre.

Angles: ``pitch`` positive when the camera looks down; ``roll`` positive when the image content
appears rotated clockwise (the right end of the horizon is lower than the left end).
``R_body_from_cam(pitch, roll) = Ry(pitch) @ R_body_from_cam_level @ Rz(-roll)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: columns are the camera axes (x right, y down, z forward) in the level body frame (x fwd, y left, z up)
R_BODY_FROM_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_body_from_cam(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Rotation taking camera-frame vectors to the level body frame, for a camera pitched down by
    ``pitch_rad`` and rolled by ``roll_rad`` (sign convention in the module docstring)."""
    return rot_y(pitch_rad) @ R_BODY_FROM_CAM_LEVEL @ rot_z(-roll_rad)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, pixel centres at integer coordinates, plus OpenCV's
    (k1, k2, p1, p2, k3) distortion."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float,
                  distortion: tuple[float, ...] = (0.0,) * 5) -> Intrinsics:
        """Square pixels, principal point at the image centre ((w-1)/2, (h-1)/2)."""
        f = float((width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0))
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0,
                   tuple(float(d) for d in distortion))  # type: ignore[arg-type]

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(abs(d) > 0 for d in self.distortion)

    @property
    def vfov_rad(self) -> float:
        return float(2.0 * np.arctan((self.height / 2.0) / self.fy))

    @property
    def hfov_rad(self) -> float:
        return float(2.0 * np.arctan((self.width / 2.0) / self.fx))

    def scaled(self, s: float) -> Intrinsics:
        """The intrinsics of the image resized by factor ``s`` (pixel-centre convention kept)."""
        return Intrinsics(int(round(self.width * s)), int(round(self.height * s)), self.fx * s, self.fy * s,
                          (self.cx + 0.5) * s - 0.5, (self.cy + 0.5) * s - 0.5, self.distortion)

    # --- distortion (OpenCV's radial-tangential model) -----------------------------------------
    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) ideal normalised coordinates -> distorted normalised coordinates."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort_normalized(self, xy_d: np.ndarray, iterations: int = 20, tol: float = 1e-15) -> np.ndarray:
        """Inverse of :meth:`distort_normalized` by fixed-point iteration (as OpenCV does), at most
        ``iterations`` steps, stopping once no point moves by more than ``tol`` (normalised units) in
        a step: typical lenses converge in 5-8 steps."""
        if not self.has_distortion:
            return np.asarray(xy_d, dtype=np.float64)
        k1, k2, p1, p2, k3 = self.distortion
        xd, yd = np.asarray(xy_d, dtype=np.float64).T  # views: nothing below writes into them
        x, y = xd, yd
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xn = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
            yn = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
            step = max(float(np.max(np.abs(xn - x), initial=0.0)), float(np.max(np.abs(yn - y), initial=0.0)))
            x, y = xn, yn
            if step <= tol:
                break
        return np.stack([x, y], axis=1)

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) pixels (u, v); NaN for points with z <= 0."""
        p = np.atleast_2d(np.asarray(p_cam, dtype=np.float64))
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / z[:, None]
        xy[z <= 1e-9] = np.nan
        if self.has_distortion:
            xy = self.distort_normalized(xy)
        return np.stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy], axis=1)

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) camera-frame ray directions with z = 1 (distortion removed)."""
        uv = np.atleast_2d(np.asarray(uv_px, dtype=np.float64))
        xy = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=1)
        xy = self.undistort_normalized(xy)
        return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


@dataclass(frozen=True)
class CameraMount:
    """Intrinsics plus the camera's height above the ground and (optionally known) pitch/roll."""

    intrinsics: Intrinsics
    height_m: float
    pitch_deg: float | None = None
    roll_deg: float | None = None
    lever_arm_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))


def ground_points_cam(rays: np.ndarray, height_m: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """(N, 3) camera-frame rays -> (N, 3) camera-frame points where they meet the ground ``height_m`` below
    the camera, for a camera at that pitch and roll; NaN where the ray does not hit the ground ahead."""
    rays = np.asarray(rays, dtype=np.float64)
    dz = rays @ R_body_from_cam(pitch_rad, roll_rad)[2]  # each ray's vertical component, body frame
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dz < -1e-9, height_m / -dz, np.nan)
    return rays * s[:, None]


def ground_from_pixel(intr: Intrinsics, height_m: float, pitch_rad: float, roll_rad: float,
                      uv_px: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) ground points (x forward, y left, metres from the camera's ground
    point); NaN where the ray does not hit the ground ahead."""
    p_cam = ground_points_cam(intr.rays(uv_px), height_m, pitch_rad, roll_rad)
    return (p_cam @ R_body_from_cam(pitch_rad, roll_rad).T)[:, :2]


def pixel_from_ground(intr: Intrinsics, height_m: float, pitch_rad: float, roll_rad: float,
                      xy_ground_m: np.ndarray) -> np.ndarray:
    """(N, 2) ground points (x forward, y left, m) -> (N, 2) pixels; NaN behind the camera."""
    xy = np.atleast_2d(np.asarray(xy_ground_m, dtype=np.float64))
    p_body = np.concatenate([xy, np.full((len(xy), 1), -height_m)], axis=1)
    p_cam = p_body @ R_body_from_cam(pitch_rad, roll_rad)  # = (R^T p)^T
    return intr.project(p_cam)


def ground_homography(intr: Intrinsics, height_m: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """3x3 H with pixel ~ H @ (x_fwd_m, y_left_m, 1) for the undistorted pinhole camera."""
    R_cam_from_body = R_body_from_cam(pitch_rad, roll_rad).T
    # p_cam = R (x, y, -h) = [r1 r2 -h r3] (x, y, 1)
    M = np.column_stack([R_cam_from_body[:, 0], R_cam_from_body[:, 1], -height_m * R_cam_from_body[:, 2]])
    return intr.K @ M
