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

import os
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
    ``score``: peak correlation in [-1, 1]; ``peak_ratio``: best peak / best peak elsewhere (>= 1);
    ``alias_prob``: the posterior probability that the true pose is one of the other modes;
    ``at_cover_edge``: the peak lies next to placements left out for too little orthophoto cover."""

    camera_window_px: tuple[float, float]
    rotation_rad: float
    cov_camera_px: np.ndarray
    sigma_rotation_rad: float
    score: float
    peak_ratio: float
    origin_bev_px: tuple[float, float]
    n_support_px: int = 0
    alias_prob: float = 0.0  # posterior mass of the other modes (0: one clear peak)
    surface: np.ndarray | None = field(default=None, repr=False)
    at_cover_edge: bool = False

    def matrix(self) -> np.ndarray:
        """2x3 BEV px -> window px."""
        c, s = np.cos(self.rotation_rad), np.sin(self.rotation_rad)
        R = np.array([[c, -s], [s, c]])
        t = np.asarray(self.camera_window_px) - R @ np.asarray(self.origin_bev_px)
        return np.hstack([R, t[:, None]])


class Matcher(Protocol):
    name: str

    def match(self, bev, window) -> Matches | DenseAlignment | None: ...  # noqa: ANN001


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


def open_onnx_session(path: str | os.PathLike[str] | None, threads: int, inputs: dict[str, str], outputs: dict[str, str],
                      what: str) -> object:
    """An onnxruntime CPU session for ``path`` whose graph has the named ``inputs``/``outputs`` with the given
    element types (e.g. ``{"images": "tensor(float)"}``). Raises InputError naming the model file when it is
    absent, not loadable, or lacks a name. onnxruntime is imported here, not at module import."""
    from pathlib import Path

    from fusion.core.errors import InputError

    if path is None:
        raise ConfigError(f"matcher.model_path: the {what} matcher needs an ONNX model file")
    p = Path(path)
    if not p.is_file():
        raise InputError(p, f"{what} model file not found")
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own pybind exception types
        raise InputError(p, f"not a loadable ONNX model for the {what} matcher ({type(e).__name__}: "
                            f"{str(e).splitlines()[0][:200]})") from None
    have_in = {i.name: i.type for i in sess.get_inputs()}
    have_out = {o.name: o.type for o in sess.get_outputs()}
    for kind, need, have in (("input", inputs, have_in), ("output", outputs, have_out)):
        for name, typ in need.items():
            if name not in have:
                raise InputError(p, f"the {what} model has no {kind} named {name!r} (it has {sorted(have)}); "
                                    f"expected {kind}s {sorted(need)}", field=name)
            if have[name] != typ:
                raise InputError(p, f"{kind} {name!r} is {have[name]}, expected {typ}", field=name)
    return sess


def fit_into(shape_hw: tuple[int, int], sizes_hw: list[tuple[int, int]]) -> float:
    """The common scale (<= 1) at which every image of ``sizes_hw`` fits into ``shape_hw``."""
    H, W = shape_hw
    return float(min([1.0] + [min(H / h, W / w) for h, w in sizes_hw]))


def place(image: np.ndarray, scale: float, shape_hw: tuple[int, int]) -> np.ndarray:
    """``image`` resized by ``scale`` into the top-left of a zero canvas of ``shape_hw`` (same channels)."""
    if scale != 1.0:
        image = cv2.resize(image, (max(1, int(round(image.shape[1] * scale))), max(1, int(round(image.shape[0] * scale)))),
                           interpolation=cv2.INTER_AREA)
    out = np.zeros(shape_hw + image.shape[2:], image.dtype)
    h, w = min(image.shape[0], shape_hw[0]), min(image.shape[1], shape_hw[1])
    out[:h, :w] = image[:h, :w]
    return out


def on_valid(xy_px: np.ndarray, valid_mask_u8: np.ndarray) -> np.ndarray:
    """(N,) bool: whether each (u, v) lands on a non-zero pixel of the mask."""
    h, w = valid_mask_u8.shape
    u = np.round(xy_px[:, 0]).astype(int)
    v = np.round(xy_px[:, 1]).astype(int)
    ok = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    ok[ok] = valid_mask_u8[v[ok], u[ok]] > 0
    return ok
