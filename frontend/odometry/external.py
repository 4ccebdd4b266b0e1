"""Odometry from another system's trajectory (ORB-SLAM, wheel odometry, KISS-ICP's own output...).

Two file formats:

- TUM: one pose per line, ``t x y z qx qy qz qw`` (seconds, metres, Hamilton quaternion, pose of
  the sensor in the trajectory's world frame); ``#`` comments. Poses are interpolated at each
  frame's time (position linearly, rotation by slerp); a frame more than ``external_max_gap_s``
  from the nearest pose on either side, or outside the file's time span, gets status ``no-pose``.
- KITTI: one pose per line, 12 numbers (the 3x4 row-major ``[R | t]``), line k = frame row k of
  frames.csv (``OdometryFrame.index``). A frame whose index has no line gets ``no-pose``.

``external_frame`` says which frame the poses describe: ``body`` (x forward, y left, z up) or
``camera`` (OpenCV x right, y down, z forward, as ORB-SLAM and the KITTI odometry benchmark write
them), or ``auto`` (the default): decided from the motion itself (:mod:`fusion.core.pose_frame`: the
axis that carries the forward motion, the axis of the turns), a KITTI file being camera-frame unless
its motion clearly says body; a file whose motion decides nothing is refused. A frame given that the
motion confidently contradicts (a KITTI file declared body-frame: its forward motion is along z) is
replaced by the motion's, with a note, unless ``external_frame_strict``. Camera poses are turned
into body motion with the mount's rotation ``R_body_from_cam(pitch, roll)`` (sequence.yaml's
pitch/roll, else 0). ``external_scale`` multiplies the translations (for a
monocular SLAM's arbitrary scale). Covariance: the OdometryConfig floor only (the file has none).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from frontend.odometry.common import OdometryFrame, OdometryResult, fail, make_delta, planar_from_T
from fusion.core.camera import CameraMount, R_body_from_cam
from fusion.core.config import OdometryConfig
from fusion.core.errors import InputError
from fusion.core.pose_frame import detect_frame_poses
from fusion.core.types import OdometryDelta


class PoseFile:
    """A trajectory read from a TUM or KITTI file: ``T`` (N, 4, 4) poses, ``t`` (N,) seconds or None
    (KITTI files carry no times)."""

    def __init__(self, path: str | Path, fmt: str = "auto") -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(self.path, "trajectory file not found")
        rows: list[list[float]] = []
        lines: list[int] = []
        try:
            content = self.path.read_bytes().decode("utf-8-sig")
        except OSError as e:
            raise InputError(self.path, f"cannot read ({e.strerror})") from None
        except UnicodeDecodeError as e:
            raise InputError(self.path, f"not UTF-8 text (byte {e.start})") from None
        for k, text in enumerate(content.splitlines(), start=1):
            s = text.strip()
            if not s or s.startswith("#"):
                continue
            try:
                rows.append([float(v) for v in s.replace(",", " ").split()])
            except ValueError:
                raise InputError(self.path, f"expected numbers, got {s[:60]!r}", line=k) from None
            lines.append(k)
        if not rows:
            raise InputError(self.path, "no poses in the file")
        n0 = len(rows[0])
        if fmt == "auto":
            fmt = {8: "tum", 12: "kitti"}.get(n0, "")
            if not fmt:
                raise InputError(self.path, f"{n0} numbers per line; expected 8 (TUM: t x y z qx qy qz qw) or "
                                 "12 (KITTI: 3x4 row-major)", line=lines[0])
        width = 8 if fmt == "tum" else 12
        for r, ln in zip(rows, lines, strict=True):
            if len(r) != width:
                raise InputError(self.path, f"{len(r)} numbers; a {fmt.upper()} line has {width}", line=ln)
        a = np.array(rows, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            k = int(np.nonzero(~np.all(np.isfinite(a), axis=1))[0][0])
            raise InputError(self.path, "non-finite value", line=lines[k])
        self.format = fmt
        n = len(a)
        self.T = np.tile(np.eye(4), (n, 1, 1))
        if fmt == "tum":
            self.t: np.ndarray | None = a[:, 0]
            bad = np.nonzero(np.diff(self.t) <= 0)[0]
            if len(bad):
                raise InputError(self.path, f"time {self.t[bad[0] + 1]!r} is not after {self.t[bad[0]]!r}; "
                                 "expected strictly increasing times", line=lines[bad[0] + 1])
            q = a[:, 4:8]
            norm = np.linalg.norm(q, axis=1)
            if np.any(norm < 1e-9):
                k = int(np.argmax(norm < 1e-9))
                raise InputError(self.path, "zero quaternion", line=lines[k])
            self.T[:, :3, :3] = Rotation.from_quat(q / norm[:, None]).as_matrix()  # scipy: x, y, z, w
            self.T[:, :3, 3] = a[:, 1:4]
        else:
            self.t = None
            self.T[:, :3, :4] = a.reshape(-1, 3, 4)
        self._slerp = Slerp(self.t, Rotation.from_matrix(self.T[:, :3, :3])) if self.t is not None and n > 1 else None

    def __len__(self) -> int:
        return len(self.T)

    def at_time(self, t: float, max_gap_s: float) -> np.ndarray | None:
        """The pose (4x4) interpolated at time ``t`` (s), or None outside the span or across a gap."""
        if self.t is None:
            raise ValueError(f"{self.path}: a KITTI pose file has no times; use at_index")
        ts = self.t
        if len(ts) == 1:
            return self.T[0].copy() if abs(t - ts[0]) <= 1e-9 else None
        if t < ts[0] - 1e-9 or t > ts[-1] + 1e-9:
            return None
        k = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1))
        if ts[k] - ts[k - 1] > max_gap_s and min(t - ts[k - 1], ts[k] - t) > 1e-9:
            return None
        tc = float(np.clip(t, ts[0], ts[-1]))
        w = (tc - ts[k - 1]) / (ts[k] - ts[k - 1])
        T = np.eye(4)
        T[:3, :3] = self._slerp([tc]).as_matrix()[0]  # type: ignore[misc]
        T[:3, 3] = (1 - w) * self.T[k - 1, :3, 3] + w * self.T[k, :3, 3]
        return T

    def at_index(self, k: int) -> np.ndarray | None:
        return self.T[k].copy() if 0 <= k < len(self.T) else None


class ExternalOdometry:
    """Deltas between consecutive frames from a :class:`PoseFile` (see the module docstring)."""

    name = "external"

    def __init__(self, cfg: OdometryConfig, camera: CameraMount | None = None,
                 path: str | Path | None = None) -> None:
        self.cfg = cfg
        p = path if path is not None else cfg.external_path
        if p is None:
            raise ValueError("external odometry needs a trajectory file (odometry.external_path)")
        self.poses = PoseFile(p, cfg.external_format)
        self.frame: str = cfg.external_frame
        #: the auto decision in one line for the run's notes ("" when the frame was given)
        self.note = ""
        if self.frame == "auto":
            d = detect_frame_poses(self.poses.T, fmt=self.poses.format, path=self.poses.path).require_confident(
                "give it with odometry.external_frame=body|camera (skyfix fuse --frame)")
            self.frame, self.note = d.frame, d.note()
        elif not cfg.external_frame_strict:
            d = detect_frame_poses(self.poses.T, fmt=self.poses.format, path=self.poses.path)
            if d.confident and d.by == "motion" and d.frame != self.frame:
                self.note = (f"{self.poses.path}: given as {self.frame}-frame poses, but {d.reason}: read as "
                             f"{d.frame}-frame (odometry.external_frame_strict=true keeps {self.frame})")
                self.frame = d.frame
        T_bs = np.eye(4)
        if self.frame == "camera":
            pitch = np.deg2rad(camera.pitch_deg) if camera is not None and camera.pitch_deg is not None else 0.0
            roll = np.deg2rad(camera.roll_deg) if camera is not None and camera.roll_deg is not None else 0.0
            T_bs[:3, :3] = R_body_from_cam(pitch, roll)
        self.T_bs, self.T_sb = T_bs, np.linalg.inv(T_bs)
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[int, np.ndarray | None] | None = None

    def pose(self, frame: OdometryFrame) -> np.ndarray | None:
        if self.poses.t is None:
            if frame.index < 0:
                raise ValueError(f"frame {frame.frame}: a KITTI pose file needs OdometryFrame.index (the row)")
            return self.poses.at_index(frame.index)
        return self.poses.at_time(frame.t, self.cfg.external_max_gap_s)

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        P = self.pose(frame)
        prev, self._prev = self._prev, (frame.frame, P)
        if prev is None:
            return None
        i, P_i = prev
        if P_i is None or P is None:
            return fail(i, frame.frame, "no-pose")
        T_si_sj = np.linalg.inv(P_i) @ P
        T_si_sj[:3, 3] *= self.cfg.external_scale
        dx, dy, dyaw = planar_from_T(self.T_bs @ T_si_sj @ self.T_sb)
        return OdometryResult(i, frame.frame, "ok", make_delta(self.cfg, i, frame.frame, dx, dy, dyaw, None,
                                                               self.name), len(self.poses))


def deltas_from_file(path: str | Path, frame_ids: np.ndarray, times_s: np.ndarray, cfg: OdometryConfig,
                     camera: CameraMount | None = None, notes: list[str] | None = None) -> list[OdometryDelta]:
    """All deltas between consecutive frames (ids, times in seconds) from a TUM/KITTI pose file;
    pairs without a pose on both sides are left out. The frame decision (``external_frame: auto``)
    is appended to ``notes``."""
    odo = ExternalOdometry(cfg, camera, path)
    if notes is not None and odo.note:
        notes.append(odo.note)
    out: list[OdometryDelta] = []
    for k, (f, t) in enumerate(zip(frame_ids, times_s, strict=True)):
        r = odo.push(OdometryFrame(int(f), float(t), index=k))
        if r is not None and r.delta is not None:
            out.append(r.delta)
    return out
