"""Poses over time: :class:`Trajectory` (positions in metres in the working CRS, orientations as unit
quaternions ``(w, x, y, z)``) and the rotation helpers its readers and writers share. A planar yaw
``psi`` (radians counter-clockwise from east) is the quaternion ``(cos(psi/2), 0, 0, sin(psi/2))``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


# ---------------------------------------------------------------------------------------------
# rotations
# ---------------------------------------------------------------------------------------------
def quat_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """(N,) yaw (rad, CCW from east, about z up) -> (N, 4) unit quaternions (w, x, y, z)."""
    y = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    q = np.zeros((len(y), 4))
    q[:, 0] = np.cos(y / 2.0)
    q[:, 3] = np.sin(y / 2.0)
    return q


def yaw_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) -> (N,) yaw (rad, CCW from east) of the body x axis."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotmat_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z), normalised here -> (N, 3, 3) rotation matrices."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quat_from_rotmat(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (w, x, y, z), w >= 0."""
    m = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((len(m), 4))
    for k, a in enumerate(m):
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            q = (0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s)
        elif a[0, 0] > a[1, 1] and a[0, 0] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
            q = ((a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s)
        elif a[1, 1] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
            q = ((a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
            q = ((a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s)
        v = np.array(q)
        v /= np.linalg.norm(v)
        out[k] = v if v[0] >= 0 else -v
    return out


# ---------------------------------------------------------------------------------------------
# the trajectory
# ---------------------------------------------------------------------------------------------
@dataclass
class Trajectory:
    """Poses over time in the working CRS.

    ``t`` (N,) float64 seconds (the pose index when ``t_is_index``); ``xyz`` (N, 3) metres, x east,
    y north, z up; ``quat_wxyz`` (N, 4) body-to-world unit quaternions or None where the file has no
    orientation; ``frame`` (N,) int64 frame ids or None; ``sigma_x``/``sigma_y`` (N,) metres or None;
    ``crs`` the working CRS's name ('EPSG:32632') or None where unknown; ``extra`` further per-pose
    columns (N,) by name.
    """

    t: np.ndarray
    xyz: np.ndarray
    quat_wxyz: np.ndarray | None = None
    frame: np.ndarray | None = None
    sigma_x: np.ndarray | None = None
    sigma_y: np.ndarray | None = None
    crs: str | None = None
    t_is_index: bool = False
    source: str = ""
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        n = len(self.t)
        xyz = np.asarray(self.xyz, dtype=np.float64)
        if xyz.ndim == 2 and xyz.shape[1] == 2:
            xyz = np.column_stack([xyz, np.zeros(len(xyz))])
        if xyz.shape != (n, 3):
            raise ValueError(f"{self.source or 'trajectory'}: xyz must be ({n}, 3), got {xyz.shape}")
        self.xyz = xyz
        if self.quat_wxyz is not None:
            q = np.asarray(self.quat_wxyz, dtype=np.float64)
            if q.shape != (n, 4):
                raise ValueError(f"{self.source or 'trajectory'}: quat_wxyz must be ({n}, 4), got {q.shape}")
            self.quat_wxyz = q
        if self.frame is not None:
            self.frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        for name in ("sigma_x", "sigma_y"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, np.asarray(v, dtype=np.float64).reshape(-1))

    @classmethod
    def from_xy_yaw(cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw_rad: np.ndarray | None = None,
                    **kw: object) -> Trajectory:
        """A planar trajectory (z = 0): x, y metres, yaw radians CCW from east (or None)."""
        x = np.asarray(x, dtype=np.float64)
        xyz = np.column_stack([x, np.asarray(y, dtype=np.float64), np.zeros(len(x))])
        q = None if yaw_rad is None else quat_from_yaw(yaw_rad)
        return cls(np.asarray(t, dtype=np.float64), xyz, q, **kw)  # type: ignore[arg-type]

    def __len__(self) -> int:
        return len(self.t)

    @property
    def has_orientation(self) -> bool:
        return self.quat_wxyz is not None

    @property
    def yaw(self) -> np.ndarray:
        """(N,) yaw radians CCW from east; NaN where the trajectory has no orientation."""
        if self.quat_wxyz is None:
            return np.full(len(self), np.nan)
        return yaw_from_quat(self.quat_wxyz)

    @property
    def xy(self) -> np.ndarray:
        return self.xyz[:, :2]

    def subset(self, idx: np.ndarray) -> Trajectory:
        """The poses at integer indices ``idx`` (a new trajectory; arrays copied)."""
        idx = np.asarray(idx, dtype=np.int64)

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.array(a[idx])

        return replace(self, t=self.t[idx].copy(), xyz=self.xyz[idx].copy(), quat_wxyz=take(self.quat_wxyz),
                       frame=take(self.frame), sigma_x=take(self.sigma_x), sigma_y=take(self.sigma_y),
                       extra={k: np.array(v[idx]) for k, v in self.extra.items()})

    def poses_se3(self) -> np.ndarray:
        """(N, 4, 4) world-from-body transforms (identity rotation where there is no orientation)."""
        n = len(self)
        T = np.tile(np.eye(4), (n, 1, 1))
        if self.quat_wxyz is not None:
            T[:, :3, :3] = rotmat_from_quat(self.quat_wxyz)
        T[:, :3, 3] = self.xyz
        return T
