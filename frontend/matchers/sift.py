"""SIFT keypoints + ratio-test matching of a BEV against an aerial window.

The aerial side's keypoints are computed once on the whole orthophoto (``AerialBase``, at the BEV's
gsd) and cached there; a window takes the cached keypoints that fall on its valid pixels and maps
them to window pixels. SIFT descriptors are rotation invariant, so the window's rotation does not
change them. With ``cache_aerial_features`` false, each window is detected afresh (the baseline).
"""

from __future__ import annotations

import cv2
import numpy as np

from frontend.matchers import Matches, eroded, gray_u8
from fusion.core.config import MatcherConfig


class KeypointMatcher:
    """Shared detect/describe/ratio-test logic; subclasses set ``name``, ``norm`` and ``_detector``."""

    name = "keypoints"
    norm = cv2.NORM_L2
    border_px = 4

    def __init__(self, cfg: MatcherConfig) -> None:
        self.cfg = cfg
        self._bev_det = self._detector(cfg.max_keypoints)
        self._base_det = self._detector(0)
        self._bf = cv2.BFMatcher(self.norm)

    def _detector(self, n: int) -> cv2.Feature2D:  # pragma: no cover - abstract
        raise NotImplementedError

    def _detect(self, det: cv2.Feature2D, gray: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        kps, desc = det.detectAndCompute(gray, mask)
        xy = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        return xy, desc

    def window_features(self, window) -> tuple[np.ndarray, np.ndarray | None]:  # noqa: ANN001
        """(N, 2) float32 window px and (N, D) descriptors of the window's keypoints."""
        base = window.base
        if base is None or not self.cfg.cache_aerial_features:
            return self._detect(self._base_det, gray_u8(window.image), eroded(window.valid, self.border_px))
        key = f"{self.name}:keypoints"
        xy_base, desc = base.cached(key, lambda: self._detect(self._base_det, gray_u8(base.image),  # type: ignore[misc]
                                                              eroded(base.valid, self.border_px)))
        if desc is None or len(xy_base) == 0:
            return np.zeros((0, 2), np.float32), None
        A = np.vstack([window.base_from_window, [0.0, 0.0, 1.0]])
        W = np.linalg.inv(A)
        xy = xy_base @ W[:2, :2].T + W[:2, 2]
        h, w = window.valid.shape
        ui, vi = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
        b = self.border_px
        inside = (ui >= b) & (vi >= b) & (ui < w - b) & (vi < h - b)
        inside[inside] = window.valid[vi[inside], ui[inside]]
        return xy[inside].astype(np.float32), desc[inside]

    def match(self, bev, window) -> Matches:  # noqa: ANN001
        """Ratio-test matches (N, 2) BEV px <-> (N, 2) window px; scores = 1 - ratio."""
        xy_b, d_b = self._detect(self._bev_det, gray_u8(bev.image), eroded(bev.valid, self.border_px))
        xy_w, d_w = self.window_features(window)
        if d_b is None or d_w is None or len(xy_b) < 2 or len(xy_w) < 2:
            return Matches.empty(len(xy_b), len(xy_w))
        knn = self._bf.knnMatch(d_b, d_w, k=2)
        ib, iw, sc = [], [], []
        for pair in knn:
            if len(pair) < 2:
                continue
            m, n = pair
            if m.distance < self.cfg.ratio * n.distance:
                ib.append(m.queryIdx)
                iw.append(m.trainIdx)
                sc.append(1.0 - m.distance / max(n.distance, 1e-9))
        if not ib:
            return Matches.empty(len(xy_b), len(xy_w))
        return Matches(xy_b[ib], xy_w[iw], np.array(sc, np.float32), len(xy_b), len(xy_w))


class SiftMatcher(KeypointMatcher):
    """SIFT (OpenCV main module) with L2 brute-force kNN and Lowe's ratio test (``cfg.ratio``)."""

    name = "sift"
    norm = cv2.NORM_L2

    def _detector(self, n: int) -> cv2.Feature2D:
        return cv2.SIFT.create(nfeatures=n, contrastThreshold=self.cfg.sift_contrast)
