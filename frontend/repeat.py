"""Frames that repeat the previous one: a frozen feed, a lens cap, a decoder that repeats frames.

A camera that sees nothing new gives the odometry zero motion with a small sigma and the localizer the
same fix again: that is right for a vehicle at a standstill and badly wrong for a frozen feed while the
vehicle moves. :class:`RepeatDetector` only says which frames add nothing to the previous one; the
pipeline decides with the GPS whether the vehicle stood still (zero-motion odometry) or the feed froze
(no odometry and no fix from those frames).

Two frames repeat when the mean absolute difference of their gray images, halved in size, is below
``max_mean_abs_diff`` gray levels: a sensor's own noise keeps a real camera's frames of a still scene
apart (sigma 2.5 gray levels of noise give a mean difference of about 1.4 at half size), while a
repeated frame differs by nothing or by its compression alone.
"""

from __future__ import annotations

import cv2
import numpy as np

#: mean absolute gray difference (half size) under which two frames repeat
MAX_MEAN_ABS_DIFF = 0.35


def _signature(image: np.ndarray) -> np.ndarray:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return cv2.resize(g, (max(g.shape[1] // 2, 1), max(g.shape[0] // 2, 1)), interpolation=cv2.INTER_AREA)


class RepeatDetector:
    """``repeats(image)``: does ``image`` repeat the last image given (module docstring)?"""

    def __init__(self, max_mean_abs_diff: float = MAX_MEAN_ABS_DIFF) -> None:
        self.max_mean_abs_diff = max_mean_abs_diff
        self._last: np.ndarray | None = None

    def repeats(self, image: np.ndarray) -> bool:
        sig = _signature(image)
        last, self._last = self._last, sig
        if last is None or last.shape != sig.shape:
            return False
        return float(cv2.absdiff(last, sig).mean()) < self.max_mean_abs_diff
