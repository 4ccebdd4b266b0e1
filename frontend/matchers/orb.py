"""ORB keypoints + Hamming ratio-test matching (same caching as the SIFT matcher)."""

from __future__ import annotations

import cv2

from frontend.matchers.sift import KeypointMatcher


class OrbMatcher(KeypointMatcher):
    """ORB (oriented FAST + rotated BRIEF) with Hamming brute-force kNN and the ratio test."""

    name = "orb"
    norm = cv2.NORM_HAMMING
    border_px = 16

    def _detector(self, n: int) -> cv2.Feature2D:
        # ORB needs a finite budget; the whole-orthophoto pass gets a larger one
        return cv2.ORB.create(nfeatures=n if n > 0 else 20 * self.cfg.max_keypoints, edgeThreshold=15,
                              patchSize=15, fastThreshold=10)
