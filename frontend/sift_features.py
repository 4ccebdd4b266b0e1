"""SIFT keypoints described on the image's own resolution instead of OpenCV's doubled one.

OpenCV's SIFT doubles the image before building its pyramid (the first octave is -1), and it describes
each keypoint on the pyramid level it was found on. On small images most keypoints come from that
doubled octave (a 262x350 ground BEV: 79 % of 1000), where a descriptor samples 4 times as many
pixels as it would on the image itself, for the same patch of ground. :func:`detect_and_compute`
keeps the detection as it is (the same keypoints, positions, scales and orientations, to the bit) and
describes the doubled octave's keypoints on the image's own first level instead: OpenCV's
``compute`` then builds a pyramid from octave 0 and samples each patch at half the density.

Measured on sim set-like seeds 11-13 (478 frames, the ground-flow calibrator's features): the
calibrator and ground odometry took 150 -> 132 ms of CPU per frame (a second alternated run: 166 ->
128); one call on a 262x350 flow BEV, on one thread, 60 -> 48-53 ms (its descriptors 31-42 ms on
the doubled octave, 12-17 ms on octave 0; this machine's speed varies up to 2x between runs, so
these are ranges over runs alternated in one window); pitch error median 0.081 -> 0.089 deg, p95 0.309 -> 0.316 deg; roll
p95 0.236 -> 0.227 deg; ground odometry pairs 458 -> 460 of 473, step error p95 0.121 -> 0.128 m.
It pays only where descriptors cost more than the second pyramid ``compute`` builds: on VO's
960x540 frames with 1500 keypoints it did not (VO alone on the same seeds: CPU 289 -> 323 ms per
frame, step error p95 0.303 -> 0.314 m), so VO describes as OpenCV does.
"""

from __future__ import annotations

import cv2
import numpy as np


def _octave(kp: cv2.KeyPoint) -> int:
    o = kp.octave & 255
    return o - 256 if o >= 128 else o


def detect_and_compute(sift: cv2.SIFT, gray: np.ndarray, mask: np.ndarray | None, *,
                       base_descriptors: bool = True) -> tuple[list[cv2.KeyPoint], np.ndarray | None]:
    """``sift.detectAndCompute(gray, mask)``; with ``base_descriptors``, the keypoints of the doubled
    octave (-1) are described on octave 0, layer 0 (the image's own resolution, its least blurred
    level) instead of on the doubled image. The keypoints returned have the detector's positions,
    sizes and orientations (their ``octave`` field names the level described)."""
    if not base_descriptors:
        kps, des = sift.detectAndCompute(gray, mask)
        return list(kps), des
    kps = list(sift.detect(gray, mask))
    if not kps:
        return [], None
    relabelled = [cv2.KeyPoint(k.pt[0], k.pt[1], k.size, k.angle, k.response, 0, k.class_id)
                  if _octave(k) < 0 else k for k in kps]
    out, des = sift.compute(gray, relabelled)
    return list(out), des
