"""Matchers: register a BEV against an aerial window.

Each matcher is a small class built from :class:`fusion.core.config.MatcherConfig` with one method,
``match(bev, window)``, which returns either :class:`Matches` (sparse correspondences, to be fitted
robustly by ``frontend.registration``) or :class:`DenseAlignment` (a direct estimate of the
transform, from the dense correlation matcher). Find them in :data:`MATCHERS`; heavy imports
(onnxruntime) happen inside the factories.

Pixel frames: ``xy_bev_px`` are BEV pixels (layout in ``frontend.ipm``), ``xy_window_px`` are pixels of
the :class:`frontend.aerial.AerialWindow`; both (u right, v down), pixel centres at integers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from fusion.core.config import MatcherConfig
from fusion.core.errors import ConfigError


@dataclass(frozen=True)
class Matches:
    """Sparse correspondences. ``xy_bev_px``, ``xy_window_px``: (N, 2) float32 pixels; ``scores``: (N,)
    float32, higher is better (a matcher's own confidence)."""

    xy_bev_px: np.ndarray
    xy_window_px: np.ndarray
    scores: np.ndarray
    n_keypoints_bev: int = 0
    n_keypoints_window: int = 0

    def __post_init__(self) -> None:
        for name in ("xy_bev_px", "xy_window_px"):
            a = np.asarray(getattr(self, name), dtype=np.float32).reshape(-1, 2)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "scores", np.asarray(self.scores, dtype=np.float32).reshape(-1))
        if not (len(self.xy_bev_px) == len(self.xy_window_px) == len(self.scores)):
            raise ValueError("Matches: xy_bev_px, xy_window_px and scores must have the same length")

    def __len__(self) -> int:
        return len(self.scores)

    @classmethod
    def empty(cls, n_keypoints_bev: int = 0, n_keypoints_window: int = 0) -> Matches:
        z = np.zeros((0, 2), np.float32)
        return cls(z, z, np.zeros(0, np.float32), n_keypoints_bev, n_keypoints_window)


@dataclass(frozen=True)
class DenseAlignment:
    """A direct BEV -> window estimate: ``xy_window = R(rotation_rad) @ (xy_bev - origin_bev_px) + camera_window_px``
    in pixel coordinates (u right, v down; a positive ``rotation_rad`` turns the BEV clockwise on
    screen). ``cov_camera_px``: 2x2 covariance (px^2) of ``camera_window_px``; ``sigma_rotation_rad``.
    ``score``: peak correlation in [-1, 1]; ``peak_ratio``: best peak / best peak elsewhere (>= 1)."""

    camera_window_px: tuple[float, float]
    rotation_rad: float
    cov_camera_px: np.ndarray
    sigma_rotation_rad: float
    score: float
    peak_ratio: float
    origin_bev_px: tuple[float, float]
    n_support_px: int = 0
    surface: np.ndarray | None = field(default=None, repr=False)

    def matrix(self) -> np.ndarray:
        """2x3 BEV px -> window px."""
        c, s = np.cos(self.rotation_rad), np.sin(self.rotation_rad)
        R = np.array([[c, -s], [s, c]])
        t = np.asarray(self.camera_window_px) - R @ np.asarray(self.origin_bev_px)
        return np.hstack([R, t[:, None]])


class Matcher(Protocol):
    name: str

    def match(self, bev, window) -> Matches | DenseAlignment: ...  # noqa: ANN001


def gray_u8(image: np.ndarray) -> np.ndarray:
    """HxW[x3] uint8 (BGR) -> HxW uint8 grey."""
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def eroded(valid: np.ndarray, px: int) -> np.ndarray:
    """The bool mask shrunk by ``px`` pixels (as uint8 0/255, OpenCV's mask type)."""
    m = valid.astype(np.uint8) * 255
    return cv2.erode(m, np.ones((2 * px + 1, 2 * px + 1), np.uint8)) if px > 0 else m


def _sift(cfg: MatcherConfig) -> Matcher:
    from frontend.matchers.sift import SiftMatcher
    return SiftMatcher(cfg)


def _orb(cfg: MatcherConfig) -> Matcher:
    from frontend.matchers.orb import OrbMatcher
    return OrbMatcher(cfg)


def _xfeat(cfg: MatcherConfig) -> Matcher:
    from frontend.matchers.onnx_xfeat import XFeatMatcher
    return XFeatMatcher(cfg)


def _lightglue(cfg: MatcherConfig) -> Matcher:
    from frontend.matchers.onnx_lightglue import LightGlueMatcher
    return LightGlueMatcher(cfg)


def _dense(cfg: MatcherConfig) -> Matcher:
    from frontend.matchers.dense import DenseMatcher
    return DenseMatcher(cfg)


MATCHERS: dict[str, Callable[[MatcherConfig], Matcher]] = {
    "sift": _sift,
    "orb": _orb,
    "xfeat": _xfeat,
    "superpoint-lightglue": _lightglue,
    "dense": _dense,
}


def make_matcher(cfg: MatcherConfig) -> Matcher:
    """The matcher named ``cfg.name``; an unknown name raises ConfigError listing the supported ones."""
    factory = MATCHERS.get(cfg.name)
    if factory is None:
        raise ConfigError(f"matcher.name: unknown matcher {cfg.name!r}; supported: {', '.join(MATCHERS)}")
    return factory(cfg)
