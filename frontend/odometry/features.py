"""Feature detection and ratio-test matching shared by the camera odometry sources (OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np

from fusion.core.config import OdometryConfig


class Features:
    """SIFT or ORB keypoints with descriptors. ``detect(gray, mask) -> (uv_px (N, 2) float64,
    descriptors)``; ``match(da, db) -> (ia, ib)`` index arrays after Lowe's ratio test and a
    mutual (one-to-one) check."""

    def __init__(self, cfg: OdometryConfig) -> None:
        self.kind = cfg.features
        self.ratio = cfg.ratio
        self.det: cv2.Feature2D
        if self.kind == "sift":
            self.det = cv2.SIFT.create(nfeatures=cfg.max_features)
            self.norm = cv2.NORM_L2
        else:
            self.det = cv2.ORB.create(nfeatures=cfg.max_features)
            self.norm = cv2.NORM_HAMMING
        self.bf = cv2.BFMatcher(self.norm)

    def detect(self, gray: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        kps, desc = self.det.detectAndCompute(gray, mask)
        if desc is None or len(kps) == 0:
            return np.zeros((0, 2)), None
        return np.array([k.pt for k in kps], dtype=np.float64), desc

    def match(self, da: np.ndarray | None, db: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if da is None or db is None or len(da) < 2 or len(db) < 2:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        knn = self.bf.knnMatch(da, db, k=2)
        ia, ib, dist = [], [], []
        for m in knn:
            if len(m) == 2 and m[0].distance < self.ratio * m[1].distance:
                ia.append(m[0].queryIdx)
                ib.append(m[0].trainIdx)
                dist.append(m[0].distance)
        a, b = np.array(ia, dtype=int), np.array(ib, dtype=int)
        if len(b) == 0:
            return a, b
        # one-to-one: where several a's chose the same b, keep the closest
        order = np.argsort(np.array(dist), kind="stable")
        _, first = np.unique(b[order], return_index=True)
        keep = np.sort(order[first])
        return a[keep], b[keep]


def to_gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
