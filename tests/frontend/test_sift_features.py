"""SIFT with the doubled octave described at the image's own resolution (frontend/sift_features.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from frontend.sift_features import detect_and_compute


def _texture(seed: int = 0, shape: tuple[int, int] = (260, 340)) -> np.ndarray:
    """Asphalt-like grain: blurred noise at two scales, uint8."""
    rng = np.random.default_rng(seed)
    fine = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 1.2)
    coarse = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 4.0)
    img = 128 + 40 * fine / fine.std() + 25 * coarse / coarse.std()
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def sift() -> cv2.SIFT:
    return cv2.SIFT.create(nfeatures=600, contrastThreshold=0.01)


def test_detection_is_opencvs_and_unchanged_without_the_option(sift: cv2.SIFT) -> None:
    img = _texture()
    ref_k, ref_d = sift.detectAndCompute(img, None)
    k, d = detect_and_compute(sift, img, None, base_descriptors=True)
    assert len(k) == len(ref_k) == len(d)
    assert any((kk.octave & 255) == 255 for kk in ref_k)  # the doubled octave is really there
    for a, b in zip(k, ref_k, strict=True):  # same keypoints, in the same order
        assert a.pt == b.pt and a.size == b.size and a.angle == b.angle
    k0, d0 = detect_and_compute(sift, img, None, base_descriptors=False)
    assert np.array_equal(d0, ref_d) and [x.pt for x in k0] == [x.pt for x in ref_k]


def test_descriptors_match_a_moved_copy(sift: cv2.SIFT) -> None:
    """A copy turned by 6 deg, shifted by (4.3, -2.7) px and with grey-level noise (sigma 12): the
    ratio-test matches of the base-level descriptors land on the true positions, and they are as
    many as OpenCV's own give within 5 % (describing them on octave 1, half the resolution,
    gives 9 % fewer here)."""
    img = _texture(1)
    h, w = img.shape
    M = cv2.getRotationMatrix2D((w / 2, h / 2), 6.0, 1.0)
    M[:, 2] += (4.3, -2.7)
    moved = cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    moved = np.clip(moved + np.random.default_rng(2).normal(0, 12, moved.shape), 0, 255).astype(np.uint8)
    bf = cv2.BFMatcher(cv2.NORM_L2)

    def correct(base: bool) -> tuple[int, int]:
        ka, da = detect_and_compute(sift, img, None, base_descriptors=base)
        kb, db = detect_and_compute(sift, moved, None, base_descriptors=base)
        good = [m[0] for m in bf.knnMatch(da, db, k=2) if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        pa = np.array([ka[m.queryIdx].pt for m in good])
        pb = np.array([kb[m.trainIdx].pt for m in good])
        err = np.linalg.norm(pa @ M[:, :2].T + M[:, 2] - pb, axis=1)
        return int((err < 1.0).sum()), len(good)

    ok_base, n_base = correct(True)
    ok_ref, _ = correct(False)
    assert ok_base >= 0.9 * n_base  # the matches it makes are right
    assert ok_base >= 0.95 * ok_ref  # and as many as the doubled-level descriptors give
    assert ok_base >= 150, (ok_base, n_base, ok_ref)


def test_no_keypoints_gives_none(sift: cv2.SIFT) -> None:
    k, d = detect_and_compute(sift, np.full((80, 80), 128, np.uint8), None)
    assert k == [] and d is None
