"""Odometry sources: relative motion between consecutive frames, with a covariance, or a reason.

``ODOMETRY`` maps each source name to its factory; ``make_odometry(cfg.odometry, camera, ...)``
builds the configured one. Every source has ``push(OdometryFrame) -> OdometryResult | None``
(None for the first frame it sees) and ``reset()``; they are streaming: feed frames in order, one
at a time; a source holds only the previous frame's features / pose.

| name | input per frame | method |
| --- | --- | --- |
| ``ground`` | image or the calibrator's ground features (+ pitch/roll) | homography of the road between frames, metric from the camera height |
| ``bev`` | image (+ pitch/roll) | rigid fit (dx, dy, dyaw) between consecutive metric BEVs (frontend/ipm.py) |
| ``vo`` | image (+ pitch/roll) | essential matrix (MAGSAC) + recoverPose, scale from the camera height |
| ``kiss-icp`` | LiDAR scan | KISS-ICP poses through the LiDAR-to-body extrinsic |
| ``external`` | time / row index | a TUM or KITTI pose file from another system |

``auto`` picks ``kiss-icp`` when the sequence has LiDAR, else the camera chain: ``cfg.camera_primary``
(``ground`` by default: on the simulator's set-like sequences its per-pair errors were less than half
of vo's, which were about half of bev's, see benchmarks/bench_odometry.py, and it reuses the
calibrator's features) with the others, in the order ground, vo, bev, as per-pair fallbacks
(``cfg.vo_fallback``; False: the primary alone). Heavy imports (kiss_icp) happen inside the factories.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from frontend.odometry.common import (
    OdometryFrame,
    OdometryResult,
    OdometrySource,
    T_from_planar,
    integrate,
    planar_from_T,
)
from fusion.core.camera import CameraMount
from fusion.core.config import CalibrationConfig, IpmConfig, OdometryConfig

__all__ = ["ODOMETRY", "OdometryFrame", "OdometryResult", "OdometrySource", "FallbackOdometry", "NoOdometry", "make_odometry",
           "run_source", "integrate", "planar_from_T", "T_from_planar"]

Factory = Callable[[OdometryConfig, CameraMount, IpmConfig, "np.ndarray | None"], OdometrySource]


def _ground(cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig, T_bl: np.ndarray | None,
            calibration: CalibrationConfig | None = None) -> OdometrySource:
    from frontend.odometry.ground import GroundOdometry

    return GroundOdometry(cfg, camera, calibration)


def _bev(cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig, T_bl: np.ndarray | None) -> OdometrySource:
    from frontend.odometry.bev import BevOdometry

    return BevOdometry(cfg, camera, ipm)


def _vo(cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig, T_bl: np.ndarray | None) -> OdometrySource:
    from frontend.odometry.vo import MonoVo

    return MonoVo(cfg, camera)


def _kiss(cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig, T_bl: np.ndarray | None) -> OdometrySource:
    from frontend.odometry.lidar import KissIcpOdometry

    return KissIcpOdometry(cfg, T_bl, None if camera is None else camera.height_m)


def _external(cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig,
              T_bl: np.ndarray | None) -> OdometrySource:
    from frontend.odometry.external import ExternalOdometry

    return ExternalOdometry(cfg, camera)


ODOMETRY: dict[str, Factory] = {"ground": _ground, "bev": _bev, "vo": _vo, "kiss-icp": _kiss, "external": _external}


class FallbackOdometry:
    """``primary`` on every pair; where it fails, or gives only a constant-speed step length
    (source ``*-cv``), each of ``secondaries`` in turn registers the same pair
    (``register_pair(prev, cur)``; they run only then; this holds the previous frame) until one gives a
    full result. The result names its producer in ``delta.source``; a constant-speed result is kept
    when nothing better comes; when all fail, the primary's reason is returned."""

    def __init__(self, primary: OdometrySource, *secondaries: Any) -> None:  # secondaries: have register_pair
        self.primary, self.secondaries = primary, secondaries
        self.name = "+".join([primary.name] + [s.name for s in secondaries])
        self._prev: OdometryFrame | None = None

    @staticmethod
    def _weak(r: OdometryResult) -> bool:
        return r.ok and r.delta is not None and r.delta.source.endswith("-cv")

    def reset(self) -> None:
        self.primary.reset()
        self._prev = None

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        prev, self._prev = self._prev, frame
        a = self.primary.push(frame)
        if a is None or prev is None:
            return a
        best = a
        if not (a.ok and not self._weak(a)):
            for s in self.secondaries:
                b = s.register_pair(prev, frame)
                if b.ok and not self._weak(b):
                    best = b
                    break
                if b.ok and not best.ok:
                    best = b
        if best.ok and best.delta is not None and not self._weak(best):
            # every source predicts its next pair from the chain's last good step, not from its own
            # last (which may be many pairs old) or from zero motion
            for s in self.secondaries:
                if hasattr(s, "note_motion"):  # every PairwiseSource
                    s.note_motion(best.delta, frame.t - prev.t, frame.t)
        return best


class NoOdometry:
    """``source: none``: every pair gets the status ``disabled`` (the graph uses GPS alone)."""

    name = "none"

    def __init__(self) -> None:
        self._prev: int | None = None

    def reset(self) -> None:
        self._prev = None

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        prev, self._prev = self._prev, frame.frame
        return None if prev is None else OdometryResult(prev, frame.frame, "disabled")


def make_odometry(cfg: OdometryConfig, camera: CameraMount, *, ipm_cfg: IpmConfig | None = None,
                  lidar: Any = None, T_body_from_lidar: np.ndarray | None = None,
                  has_lidar: bool = False, calibration: CalibrationConfig | None = None) -> OdometrySource:
    """The source ``cfg.source`` names. ``ipm_cfg``: the BEV grid for ``bev`` (default IpmConfig());
    the LiDAR extrinsic (4x4) comes from ``T_body_from_lidar`` or from ``lidar.T_body_from_lidar``
    (sequence.yaml's lidar section, e.g. fusion.io.sequence.LidarMeta; None: identity);
    ``has_lidar``: the sequence has scans (for ``auto``); ``calibration``: the section whose ``flow_*``
    settings the ``ground`` source detects its features with (default CalibrationConfig()). ``none`` gives a source whose every pair is
    ``disabled``. Unknown names raise ValueError listing the supported ones."""
    ipm = ipm_cfg or IpmConfig()
    if T_body_from_lidar is None and lidar is not None:
        T_body_from_lidar = getattr(lidar, "T_body_from_lidar", None)
    name = cfg.source
    if name == "none":
        return NoOdometry()
    if name == "auto":
        if has_lidar:
            return ODOMETRY["kiss-icp"](cfg, camera, ipm, T_body_from_lidar)
        order = [cfg.camera_primary] + [n for n in ("ground", "vo", "bev") if n != cfg.camera_primary]
        chain = [_camera_source(n, cfg, camera, ipm, calibration) for n in order]
        return FallbackOdometry(chain[0], *chain[1:]) if cfg.vo_fallback else chain[0]
    if name not in ODOMETRY:
        raise ValueError(f"unknown odometry source {name!r}; supported: {', '.join(sorted(ODOMETRY))}, auto, none")
    if name == "ground":
        return _ground(cfg, camera, ipm, None, calibration)
    return ODOMETRY[name](cfg, camera, ipm, T_body_from_lidar)


def _camera_source(name: str, cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig,
                   calibration: CalibrationConfig | None) -> OdometrySource:
    if name == "ground":
        return _ground(cfg, camera, ipm, None, calibration)
    return ODOMETRY[name](cfg, camera, ipm, None)


def run_source(source: OdometrySource, frames: Iterable[OdometryFrame]) -> Iterator[OdometryResult]:
    """Push frames through a source, yielding one result per consecutive pair (streaming)."""
    for f in frames:
        r = source.push(f)
        if r is not None:
            yield r
