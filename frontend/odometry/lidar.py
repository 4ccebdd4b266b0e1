"""LiDAR odometry through KISS-ICP (PyPI kiss-icp 1.3), turned into planar deltas in the body frame.

KISS-ICP returns the LiDAR's pose in the first scan's frame, ``P_k = T_lidar0_from_lidark``. The
motion between two scans in the LiDAR frame is ``inv(P_i) @ P_j``; in the body frame it is
``T_body_from_lidar @ inv(P_i) @ P_j @ inv(T_body_from_lidar)`` (the extrinsic from sequence.yaml's
``lidar.T_body_from_lidar``), reduced to (dx, dy, dyaw) with :func:`planar_from_T`.

Ground removal (``lidar_ground_clearance_m``, default 0.3 m; None: off): points less than that
above the ground plane (body z < -camera height + clearance; the body origin is the camera's optical
centre) are dropped before KISS-ICP. On flat ground a spinning LiDAR's ground returns form rings
fixed to the sensor; point-to-point ICP holds on to them and under-estimates the motion along the
road (measured on the simulator's ``lidar`` preset: -2.4 % along-track scale and 2.2 % drift with
the ground, 0.4 % and 0.35 % without). Planar odometry needs only x, y and yaw, which the walls,
cars and trees constrain. It needs the camera height (``ground_height_m``); without it nothing is
removed.

Covariance model (KISS-ICP gives none): the floor of OdometryConfig (sigma of dx, dy =
``max(min_sigma_m, sigma_frac * step)``, sigma of dyaw = ``sigma_yaw_deg + sigma_yaw_deg_per_m * step``),
plus an ICP term: KISS-ICP's adaptive threshold ``tau`` (its running estimate of how far the
constant-velocity prediction is off, m) spread over the ``n`` registered points,
``sigma_icp = tau / sqrt(n)`` per axis and ``sigma_icp / 10 m`` in yaw. The ICP term is small
against the floor for a healthy scan; it grows when the scan is sparse or the motion erratic.
Scans with fewer than ``min_points`` points after preprocessing are refused (``few-points``), and a
step faster than ``max_speed_mps`` is refused as ``implausible-motion`` (the map is still updated:
KISS-ICP has no undo).
"""

from __future__ import annotations

import numpy as np

from frontend.odometry.common import OdometryFrame, OdometryResult, fail, make_delta, planar_from_T
from fusion.core.config import OdometryConfig


def kiss_config(cfg: OdometryConfig):  # -> kiss_icp.config.KISSConfig
    """A KISSConfig from skyfix's odometry section: load_config(None) (its defaults), then ranges,
    voxel size, deskew, iteration cap and thread count (fixed once per process by KISS-ICP)."""
    from kiss_icp.config import load_config

    kc = load_config(None)
    kc.data.max_range = float(cfg.max_range_m)
    kc.data.min_range = float(cfg.min_range_m)
    kc.data.deskew = bool(cfg.deskew)
    kc.mapping.voxel_size = float(cfg.voxel_size_m)
    kc.registration.max_num_iterations = int(cfg.max_icp_iterations)
    kc.registration.max_num_threads = int(cfg.threads)
    return kc


class KissIcpOdometry:
    """``push(frame)`` with ``frame.scan`` (N, >=3) in the LiDAR frame -> the delta since the last scan.

    ``T_body_from_lidar``: 4x4 (None: the LiDAR frame is the body frame). ``scan_times``: pass
    per-point times through ``frame.scan`` column 4 only when ``cfg.deskew`` is on (column 3 of a
    KITTI scan is intensity, never a time)."""

    name = "kiss-icp"

    def __init__(self, cfg: OdometryConfig, T_body_from_lidar: np.ndarray | None = None,
                 ground_height_m: float | None = None) -> None:
        from kiss_icp.kiss_icp import KissICP

        self.cfg = cfg
        self._KissICP = KissICP
        self.T_bl = np.eye(4) if T_body_from_lidar is None else np.asarray(T_body_from_lidar, dtype=np.float64)
        if self.T_bl.shape != (4, 4):
            raise ValueError(f"T_body_from_lidar must be 4x4, got {self.T_bl.shape}")
        self.T_lb = np.linalg.inv(self.T_bl)
        self.ground_height_m = ground_height_m
        self.kc = kiss_config(cfg)
        self.reset()

    def reset(self) -> None:
        self.icp = self._KissICP(self.kc)
        self._prev: tuple[int, float, np.ndarray] | None = None
        self.poses: list[np.ndarray] = []

    def register(self, points: np.ndarray) -> tuple[np.ndarray, int]:
        """Feed one scan (N, >=3) to KISS-ICP; returns its pose T_lidar0_from_lidar (4x4) and the
        number of points it registered."""
        pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)
        keep = None
        if self.cfg.lidar_ground_clearance_m is not None and self.ground_height_m is not None:
            z_body = pts @ self.T_bl[2, :3] + self.T_bl[2, 3]
            keep = z_body > -self.ground_height_m + self.cfg.lidar_ground_clearance_m
            pts = np.ascontiguousarray(pts[keep])
        times = np.array([])
        if self.cfg.deskew and points.shape[1] >= 5:
            times = np.ascontiguousarray(points[:, 4] if keep is None else points[keep, 4], dtype=np.float64)
            if np.ptp(times) <= 0:  # constant times abort KISS-ICP's deskew (SIGABRT)
                times = np.array([])
        _, source = self.icp.register_frame(pts, times)
        pose = self.icp.last_pose.copy()
        self.poses.append(pose)
        return pose, len(source)

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        if frame.scan is None or len(frame.scan) == 0:
            return None if self._prev is None else fail(self._prev[0], frame.frame, "no-scan")
        scan = np.asarray(frame.scan)
        if scan.ndim != 2 or scan.shape[1] < 3:
            raise ValueError(f"frame {frame.frame}: scan must be (N, >=3), got {scan.shape}")
        pose, n_src = self.register(scan)
        prev, self._prev = self._prev, (frame.frame, frame.t, pose)
        if prev is None:
            return None
        i, t_i, pose_i = prev
        if n_src < self.cfg.min_points:
            return fail(i, frame.frame, "few-points", n_src)
        T_li_lj = np.linalg.inv(pose_i) @ pose
        T_bi_bj = self.T_bl @ T_li_lj @ self.T_lb
        dx, dy, dyaw = planar_from_T(T_bi_bj)
        step = float(np.hypot(dx, dy))
        dt = frame.t - t_i
        if dt > 0 and step / dt > self.cfg.max_speed_mps:
            return fail(i, frame.frame, "implausible-motion", n_src)
        tau = float(self.icp.adaptive_threshold.get_threshold())
        s_icp = tau / np.sqrt(max(n_src, 1))
        fit = np.diag([s_icp**2, s_icp**2, (s_icp / 10.0) ** 2])
        d = make_delta(self.cfg, i, frame.frame, dx, dy, dyaw, fit, self.name)
        return OdometryResult(i, frame.frame, "ok", d, n_src, tau)
