"""Odometry sources: relative motion between consecutive frames, with a covariance, or a reason.

``ODOMETRY`` maps each source name to its factory; ``make_odometry(cfg.odometry, camera, ...)``
builds the configured one. Every source has ``push(OdometryFrame) -> OdometryResult | None``
(None for the first frame it sees) and ``reset()``; they are streaming: feed frames in order, one
at a time; a source holds only the previous frame's features / pose.

| name | input per frame | method |
| --- | --- | --- |
| ``bev`` | image (+ pitch/roll) | rigid fit (dx, dy, dyaw) between consecutive metric BEVs (frontend/ipm.py) |
| ``vo`` | image (+ pitch/roll) | essential matrix (MAGSAC) + recoverPose, scale from the camera height |
| ``kiss-icp`` | LiDAR scan | KISS-ICP poses through the LiDAR-to-body extrinsic |
| ``external`` | time / row index | a TUM or KITTI pose file from another system |

``auto`` picks ``kiss-icp`` when the sequence has LiDAR, else the camera chain: ``cfg.camera_primary``
(``vo`` by default: on the simulator's set-like sequences its per-pair errors were about half of
bev's, see benchmarks/bench_odometry.py) with the other as the per-pair fallback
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
from fusion.core.config import IpmConfig, OdometryConfig

__all__ = ["ODOMETRY", "OdometryFrame", "OdometryResult", "OdometrySource", "FallbackOdometry", "NoOdometry", "make_odometry",
           "run_source", "integrate", "planar_from_T", "T_from_planar"]

Factory = Callable[[OdometryConfig, CameraMount, IpmConfig, "np.ndarray | None"], OdometrySource]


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


ODOMETRY: dict[str, Factory] = {"bev": _bev, "vo": _vo, "kiss-icp": _kiss, "external": _external}


class FallbackOdometry:
    """``primary`` on every pair; where it fails, or gives only a constant-speed step length
    (source ``*-cv``), ``secondary.register_pair(prev, cur)`` on the same pair (the secondary runs
    only then; this holds the previous frame). The result names its
    producer in ``delta.source``; when both fail, the primary's reason is returned."""

    def __init__(self, primary: OdometrySource, secondary) -> None:  # secondary: has register_pair
        self.primary, self.secondary = primary, secondary
        self.name = f"{primary.name}+{secondary.name}"
        self._prev: OdometryFrame | None = None

    def reset(self) -> None:
        self.primary.reset()
        self._prev = None

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        prev, self._prev = self._prev, frame
        a = self.primary.push(frame)
        weak = a is not None and a.ok and a.delta is not None and a.delta.source.endswith("-cv")
        if a is None or (a.ok and not weak) or prev is None:
            return a
        b = self.secondary.register_pair(prev, frame)
        return b if b.ok else a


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
                  has_lidar: bool = False) -> OdometrySource:
    """The source ``cfg.source`` names. ``ipm_cfg``: the BEV grid for ``bev`` (default IpmConfig());
    the LiDAR extrinsic (4x4) comes from ``T_body_from_lidar`` or from ``lidar.T_body_from_lidar``
    (sequence.yaml's lidar section, e.g. fusion.io.sequence.LidarMeta; None: identity);
    ``has_lidar``: the sequence has scans (for ``auto``). ``none`` gives a source whose every pair is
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
        first, second = ("vo", "bev") if cfg.camera_primary == "vo" else ("bev", "vo")
        primary = ODOMETRY[first](cfg, camera, ipm, None)
        return FallbackOdometry(primary, ODOMETRY[second](cfg, camera, ipm, None)) if cfg.vo_fallback else primary
    if name not in ODOMETRY:
        raise ValueError(f"unknown odometry source {name!r}; supported: {', '.join(sorted(ODOMETRY))}, auto, none")
    return ODOMETRY[name](cfg, camera, ipm, T_body_from_lidar)


def run_source(source: OdometrySource, frames: Iterable[OdometryFrame]) -> Iterator[OdometryResult]:
    """Push frames through a source, yielding one result per consecutive pair (streaming)."""
    for f in frames:
        r = source.push(f)
        if r is not None:
            yield r
